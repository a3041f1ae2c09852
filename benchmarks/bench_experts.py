"""The experts' returns on standard Gymnasium envs, and the mean return of the sources graded from them.

    python benchmarks/bench_experts.py [--runs 50] [--env Pendulum-v1 ...]

Needs the ``envs`` extra (gymnasium with box2d and mujoco).  Printed per env: the expert's return over runs
0-19 of seed 0 (mean, min, max, successes), then per grading (noise std as a fraction of half the action
range, lag in steps, the fraction of 10-step blocks corrupted) the mean return and the successes over
``--runs`` runs of seed 7, namespace 3, and the seconds it took.
"""

from __future__ import annotations

import argparse
import time

from dwl_cli.envs.experts import EXPERTS, graded, graded_runs
from dwl_cli.envs.gym_domain import GymDomain

SETTINGS = {"Pendulum-v1": dict(threshold=-400.0, reward_bounds=(-1500.0, 0.0)),
            "LunarLanderContinuous-v3": dict(reward_bounds=(-200.0, 300.0)),
            "InvertedPendulum-v5": dict(reward_bounds=(0.0, 1000.0))}
GRADES = (("noise", (0.0, 0.25, 0.5, 1.0)), ("lag", (0, 2, 5, 10)), ("corrupt", (0.0, 0.1, 0.3, 0.6)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--env", action="append", choices=list(SETTINGS))
    args = ap.parse_args()
    for env_id in args.env or list(SETTINGS):
        dom = GymDomain(env_id, **SETTINGS[env_id])
        eps, ret = graded_runs(dom, graded(dom, EXPERTS[env_id]), 0, range(20))
        wins = sum(e.outcome == "success" for e in eps)
        print(f"{env_id} expert, seed 0 runs 0-19: mean {ret.mean():.1f}, min {ret.min():.1f}, "
              f"max {ret.max():.1f}, success {wins}/20 (threshold {dom.threshold})")
        half = float(dom.act_scale[0])
        for kind, levels in GRADES:
            t0, cells = time.perf_counter(), []
            for level in levels:
                kw = {kind: level * half if kind == "noise" else level}
                eps, ret = graded_runs(dom, graded(dom, EXPERTS[env_id], **kw), 7, range(args.runs), 3)
                cells.append(f"{level}: {ret.mean():.1f} ({sum(e.outcome == 'success' for e in eps)})")
            print(f"  {kind:8s} " + " | ".join(cells) + f"  [{time.perf_counter() - t0:.1f} s]", flush=True)


if __name__ == "__main__":
    main()
