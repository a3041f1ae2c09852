"""dwl's policy step, simulator step and full step against a plain numpy baseline and the kernel's floor.

    python benchmarks/bench_steps.py [--quick] [--rounds 7] [--bandwidth 0.15]

Every figure is a ratio of two programs run alternately in this process (``sidebyside``: one BLAS
thread, ``--rounds`` rounds, the median over the rounds and, in parentheses, the minimum).  The
baseline is ``benchmarks/baseline.py``: the obvious implementation, one robot and one query at a
time.  The data: three sources (T, A, C) of N points each, expert demonstrations (dwl's scripted
teacher) repeated and jittered by 1%, on the paper track, at bandwidth h.

1. The floor of one query: for each source, the (7,) @ (7, N) product that gives its N
   log-kernels (the points augmented to [x; |x|^2; 1], the query to [z/h^2; -1/2h^2; -|z|^2/2h^2]:
   the least a 5-d Gaussian kernel needs, one pass over 7 numbers a point), the N exponentials in
   place and the (3, N) @ (N,) weighted sums [sum w a; sum w], on preallocated arrays, in blocks
   of points (the fastest here of the whole source, 16k, 4k or 1k points: at 100k points an
   unblocked pass spills the log-kernels out of cache).  The three sources are three such
   products: one (7, 3N) product would cost the same reads and exps.  The support's max_j is
   not counted: a compiled loop takes it in the same pass for free.
2. The policy step at B = 1: dwl's DwlDriver.act (every source's prediction and support, p(z),
   the draw) against the baseline's, on observations of a recorded run, beside the floor.
3. The simulator step (observe: three rays and the observation; step: the unicycle, the
   projection on the centerline, the end test): at B = 1 and per robot at B = 20 and 100.
4. The full step (policy + simulator: dwl_cli.core.rollout.execute of B runs for a fixed number
   of steps) at B = 1, 20, 100, against the baseline running the same runs one at a time.
5. Where dwl's B = 1 step goes: the driver, observe, step (and Track.cast, Track.locate and
   KernelPolicy.predict where they are called: the compiled loops do their work inside the driver
   and the simulator) and the rest, each clocked inside real executions; and what a lone query
   costs against a call with two.
6. The targets of issue 16: the simulator step at B = 1 under 20 us; the full B = 1 step
   within 1.5x the floor.
"""

from __future__ import annotations

import sidebyside as sbs  # first: one BLAS thread, before numpy is imported

# isort: split

import argparse
import time

import baseline as plain
import numpy as np

from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import DwlDriver, KernelPolicy, scale
from dwl_cli.core.rollout import execute
from dwl_cli.core.sim import observe, step
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_track

BLOCK = 32  # queries or steps per call of a timed program
SIM_TARGET_US = 20.0
FLOOR_TARGET = 1.5


def augmented_queries(z: np.ndarray, bandwidth: float) -> np.ndarray:
    """Scaled queries (Q, d) -> (Q, d + 2) [z/h^2, -1/(2h^2), -|z|^2/(2h^2)]: ``za @ [x; |x|^2; 1]`` is the log-kernel."""
    inv = 1.0 / (bandwidth * bandwidth)
    return np.ascontiguousarray(np.column_stack([z * inv, np.full(len(z), -0.5 * inv), -0.5 * inv * (z * z).sum(axis=1)]))


class Floor:
    """The floor of one query's kernel arithmetic over three sources (module docstring, 1).

    The points are cut into preallocated blocks of ``block`` (one block: the whole source), so
    that a block's log-kernels stay in cache between the product, the exponentials and the sums;
    :func:`fastest_floor` picks the block that is fastest on this machine.
    """

    def __init__(self, data: dict, config: PolicyConfig, queries: np.ndarray, block: int):
        self.block = block
        self.xa, self.a1 = [], []  # per block of points: (7, b) augmented points, (3, b) [a; 1]
        for obs, act in data.values():
            x = scale(obs, config)
            xa = np.vstack([x.T, (x * x).sum(axis=1), np.ones(len(x))])
            a1 = np.vstack([act.T, np.ones(len(x))])
            for s in range(0, len(x), block):
                self.xa.append(np.ascontiguousarray(xa[:, s : s + block]))
                self.a1.append(np.ascontiguousarray(a1[:, s : s + block]))
        self.buf = [np.empty(xa.shape[1]) for xa in self.xa]
        self.out = [np.empty(3) for _ in self.xa]
        self.za = augmented_queries(scale(queries, config), config.bandwidth)  # (Q, 7)
        self.src = [np.dot(self.za[0], xa) for xa in self.xa]  # realistic log-kernels for the exponentials alone

    def query(self) -> int:
        for z in self.za[:BLOCK]:
            for xa, a1, buf, out in zip(self.xa, self.a1, self.buf, self.out):
                np.dot(z, xa, out=buf)
                np.exp(buf, out=buf)
                np.dot(a1, buf, out=out)
        return BLOCK

    def product(self) -> int:
        for z in self.za[:BLOCK]:
            for xa, buf in zip(self.xa, self.buf):
                np.dot(z, xa, out=buf)
        return BLOCK

    def exps(self) -> int:
        for _ in range(BLOCK):
            for src, buf in zip(self.src, self.buf):
                np.exp(src, out=buf)
        return BLOCK

    def sums(self) -> int:
        for _ in range(BLOCK):
            for a1, src, out in zip(self.a1, self.src, self.out):
                np.dot(a1, src, out=out)
        return BLOCK


def fastest_floor(data: dict, config: PolicyConfig, queries: np.ndarray, rounds: int) -> Floor:
    """The :class:`Floor` of the fastest block (the whole source, 16384, 4096 or 1024 points) here."""
    n = len(next(iter(data.values()))[0])
    floors = {b: Floor(data, config, queries, b) for b in dict.fromkeys([n] + [b for b in (16384, 4096, 1024) if b < n])}
    t = sbs.alternate({b: f.query for b, f in floors.items()}, rounds, 0.1)
    return floors[min(t, key=lambda b: sbs.med(t[b]))]


def recorded_run(policy: KernelPolicy, track: Track, robot: RobotConfig):
    """One execution of the policy: its episode (observations, poses, speeds, actions) for realistic inputs."""
    return execute(policy, np.zeros(3), RacetrackDomain(track, robot), 12345, [0])[0].episode


def spread(ep) -> np.ndarray:
    """BLOCK step indices spread over a recorded run (its straights and its bends)."""
    return np.linspace(0, ep.steps - 1, BLOCK).astype(int)


def policy_programs(policy: KernelPolicy, mine: plain.PlainPolicy, obs: np.ndarray) -> dict:
    rng = np.random.default_rng(0)
    rows, zs = np.arange(1), [o[None] for o in obs]

    def dwl() -> int:
        drv = DwlDriver(policy, np.zeros(3), [np.random.default_rng(0)])
        for t, z in enumerate(zs):
            drv.act(rows, t, z, None, None)
        return BLOCK

    def base() -> int:
        for z in obs:
            mine.act(z, rng.random())
        return BLOCK

    return {"dwl": dwl, "baseline": base}


def sim_inputs(ep, B: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """BLOCK steps of B robots: states (B, 4) from a recorded run, its actions, fresh noise (B, 5)."""
    k = ep.steps
    out = []
    for t in range(BLOCK):
        i = (np.arange(B) * 7 + t * k // BLOCK) % k
        state = np.column_stack([ep.pose[i], ep.speed[i]])
        out.append((state, ep.act[i], rng.standard_normal((B, 5))))
    return out


def sim_programs(track: Track, robot: RobotConfig, mine: plain.PlainTrack, inputs) -> dict:
    B = inputs[0][0].shape[0]

    def dwl() -> int:
        for s, a, n in inputs:
            observe(track, robot, s, n[:, 2:])
            step(track, robot, s, a, n[:, :2])
        return BLOCK * B

    def base() -> int:
        for s, a, n in inputs:
            for b in range(B):
                plain.observe(mine, s[b], n[b, 2:])
                s2, _ = plain.move(s[b], a[b], n[b, :2])
                mine.locate(s2[0], s2[1])
        return BLOCK * B

    return {"dwl": dwl, "baseline": base}


def full_programs(policy: KernelPolicy, mine: plain.PlainPolicy, track: Track, ptrack: plain.PlainTrack,
                  B: int, steps: int) -> tuple[dict, dict]:
    robot = RobotConfig(time_limit=steps * RobotConfig().dt)
    ended = {"dwl": 0, "baseline": 0}

    def dwl() -> int:
        runs = execute(policy, np.zeros(3), RacetrackDomain(track, robot), 0, range(B))
        ended["dwl"] = sum(r.episode.steps < steps for r in runs)
        return sum(r.episode.steps for r in runs)

    def base() -> int:
        done = 0
        for b in range(B):
            ep = plain.run_episode(mine, ptrack, *plain.generators(0, b, 0), max_steps=steps)
            ended["baseline"] += ep["steps"] < steps
            done += ep["steps"]
        return done

    return {"dwl": dwl, "baseline": base}, ended


class Breakdown:
    """dwl's B = 1 step, its parts timed inside real executions (module docstring, 5).

    For the duration of :meth:`run`, Track.cast and Track.locate of this track, the simulator's
    ``observe`` and ``step``, ``DwlDriver.act`` and ``KernelPolicy.predict`` are wrapped with a clock (this process only;
    a wrapper costs well under 1 us against parts of tens of us).
    """

    def __init__(self, policy: KernelPolicy, track: Track, steps: int):
        self.policy, self.track, self.robot = policy, track, RobotConfig(time_limit=steps * RobotConfig().dt)
        self.spent: dict[str, float] = {}

    def _timed(self, name: str, fn):
        spent = self.spent

        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
        return wrapper

    def run(self, runs: int) -> dict[str, float]:
        """us per step of each part over ``runs`` executions, and of the whole."""
        from dwl_cli.core import sim

        self.spent = {}
        saved = sim.observe, sim.step, DwlDriver.act, KernelPolicy.predict
        self.track.cast = self._timed("cast", Track.cast.__get__(self.track))
        self.track.locate = self._timed("locate", Track.locate.__get__(self.track))
        sim.observe, sim.step = self._timed("observe", saved[0]), self._timed("sim.step", saved[1])
        DwlDriver.act = self._timed("policy", saved[2])
        KernelPolicy.predict = self._timed("kernels", saved[3])
        try:
            t, steps = time.perf_counter(), 0
            for i in range(runs):
                steps += execute(self.policy, np.zeros(3), RacetrackDomain(self.track, self.robot), 0, [i])[0].episode.steps
            self.spent["whole"] = time.perf_counter() - t
        finally:
            sim.observe, sim.step, DwlDriver.act, KernelPolicy.predict = saved
            del self.track.cast, self.track.locate
        return {k: v / steps * 1e6 for k, v in self.spent.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 1k and 10k, B = 1 and 20, 3 rounds: under 30 s")
    ap.add_argument("--rounds", type=int, help="rounds of each program, alternating (default 7; --quick 3)")
    ap.add_argument("--bandwidth", type=float, default=0.15,
                    help="kernel bandwidth h (default 0.15: every query is dense; at 0.05 the flag cut-off applies)")
    args = ap.parse_args()
    rounds = args.rounds or (3 if args.quick else 7)
    sample = 0.05 if args.quick else 0.2
    sizes = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000]
    batches = [1, 20] if args.quick else [1, 20, 100]
    horizon = {1_000: 150, 10_000: 60, 100_000: 12}  # steps of each full-step run (none ends earlier)
    if args.quick:
        horizon = {n: 30 for n in horizon}
    robot = RobotConfig()
    config = PolicyConfig(bandwidth=args.bandwidth)
    track, ptrack = Track(load_track("paper")), plain.PlainTrack(sbs.TRACKS / "paper.toml")
    sbs.header(f"bench_steps.py{' --quick' if args.quick else ''}: h = {args.bandwidth}, 3 sources x N points, "
               f"paper track, {rounds} rounds; ratios are medians over the rounds (min in parentheses)")

    # ---- 1, 2: floor and policy step at B = 1
    policy_rows, floor_us, full_rows, floors = [], {}, [], {}
    floor_parts = []
    pols = {}
    for n in sizes:
        data = sbs.sources(n, "expert", track)
        policy, mine = KernelPolicy(config, data), plain.PlainPolicy(data, args.bandwidth)
        ep = recorded_run(policy, track, robot)
        pols[n] = (policy, mine, data, ep.obs[spread(ep)])
        floor = fastest_floor(data, config, ep.obs[spread(ep)], rounds)
        floors[n] = floor
        progs = {**policy_programs(policy, mine, ep.obs[spread(ep)]), "floor": floor.query,
                 "product": floor.product, "exps": floor.exps, "sums": floor.sums}
        t = sbs.alternate(progs, rounds, sample)
        floor_us[n] = sbs.med(t["floor"]) * 1e6
        floor_parts.append(f"| {n:,} | {floor.block:,} | {sbs.med(t['product']) * 1e6:.1f} | {sbs.med(t['exps']) * 1e6:.1f} "
                           f"| {sbs.med(t['sums']) * 1e6:.1f} | **{floor_us[n]:.1f}** |")
        policy_rows.append(f"| {n:,} | {sbs.med(t['dwl']) * 1e6:.0f} | {sbs.med(t['baseline']) * 1e6:.0f} "
                           f"| {sbs.fmt_ratio(t['baseline'], t['dwl'])} | {sbs.fmt_ratio(t['dwl'], t['floor'])} "
                           f"| {sbs.fmt_ratio(t['baseline'], t['floor'])} |")
        print(f"  measured N = {n:,}: policy step", flush=True)
    print()
    print("**Floor of one query** (3 sources x N points; us, median over the rounds):\n")
    print("| N per source | block | (7,) @ (7, N) products | N exps | (3, N) @ (N,) sums | floor (all three, one loop) |")
    print("|---|---|---|---|---|---|")
    print("\n".join(floor_parts))
    print()
    print("**Policy step, one query (B = 1)**: dwl's driver against the baseline's, beside the floor:\n")
    print("| N per source | dwl us | baseline us | dwl speed / baseline speed | dwl / floor | baseline / floor |")
    print("|---|---|---|---|---|---|")
    print("\n".join(policy_rows))
    print(flush=True)

    # ---- 3: simulator step
    ep = recorded_run(pols[sizes[0]][0], track, robot)
    sim_rows, sim_b1 = [], None
    for B in [1, 20, 100]:
        t = sbs.alternate(sim_programs(track, robot, ptrack, sim_inputs(ep, B, np.random.default_rng(B))), rounds, sample)
        if B == 1:
            sim_b1 = t["dwl"]
        sim_rows.append(f"| {B} | {sbs.med(t['dwl']) * 1e6:.1f} | {sbs.med(t['baseline']) * 1e6:.1f} "
                        f"| {sbs.fmt_ratio(t['baseline'], t['dwl'])} |")
    print("**Simulator step** (observe + step; us per robot-step):\n")
    print("| B | dwl us per robot | baseline us per robot | dwl speed / baseline speed |")
    print("|---|---|---|---|")
    print("\n".join(sim_rows))
    print(flush=True)

    # ---- 4: full step
    full_b1 = {}
    for n in sizes:
        policy, mine = pols[n][:2]
        for B in batches:
            progs, ended = full_programs(policy, mine, track, ptrack, B, horizon[n])
            if B == 1:  # the floor in the same rounds, for dwl's full step / floor
                progs["floor"] = floors[n].query
            t = sbs.alternate(progs, rounds, sample)
            fl = t.get("floor")
            if B == 1:
                full_b1[n] = (t["dwl"], fl)
            over = sbs.fmt_ratio(t["dwl"], fl) if fl else f"{sbs.med(t['dwl']) * 1e6 / floor_us[n]:.2f}x"
            note = f" ({ended['dwl']} / {ended['baseline']} runs ended early)" if any(ended.values()) else ""
            full_rows.append(f"| {n:,} | {B} | {horizon[n]} | {sbs.med(t['dwl']) * 1e6:.0f} "
                             f"| {sbs.med(t['baseline']) * 1e6:.0f} | **{sbs.fmt_ratio(t['baseline'], t['dwl'])}**{note} "
                             f"| {over} |")
            print(f"  measured N = {n:,}, B = {B}: full step", flush=True)
    print()
    print("**Full step** (policy + simulator; `execute` of B runs of a fixed number of steps against the baseline "
          "running the same runs one at a time; us per robot-step; dwl / floor: at B = 1 the floor of one query "
          "timed in the same rounds, at B > 1 the floor above, per robot-step):\n")
    print("| N per source | B | steps a run | dwl us | baseline us | dwl speed / baseline speed | dwl / floor |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(full_rows))
    print(flush=True)

    # ---- 5: where the B = 1 step goes
    n_b = 10_000 if 10_000 in sizes else sizes[-1]
    bd = Breakdown(pols[n_b][0], track, 300)
    bd.run(1)  # warm up
    shares = [bd.run(2 if args.quick else 5) for _ in range(rounds)]
    m = {k: sbs.med([s[k] for s in shares]) for k in shares[0]}
    # With the compiled loops a driver's step is one compiled call (kernels, p(z) and the draw) and the simulator's
    # observe and step call compiled loops, not Track.cast / Track.locate: a part that is never called is left out.
    parts = {"policy: DwlDriver.act, the whole (the kernels, p(z), the draw)": m["policy"]}
    if m.get("kernels"):
        parts["  of it, the 3 sources' kernels (KernelPolicy.predict)"] = m["kernels"]
    parts["observe (3 rays, noise, clip, ratio, flag)"] = m["observe"]
    if m.get("cast"):
        parts["  of it, Track.cast"] = m["cast"]
    parts["sim.step (clip, unicycle, projection on the centerline, end test)"] = m["sim.step"]
    if m.get("locate"):
        parts["  of it, Track.locate"] = m["locate"]
    parts["simulate's loop and execute, the rest (noise draws, recording, run set-up and results)"] = (
        m["whole"] - m["policy"] - m["observe"] - m["sim.step"])
    print(f"**Where dwl's B = 1 step goes** (N = {n_b:,} per source, runs of 300 steps, each part clocked inside "
          f"the runs; us per step, median over {rounds} rounds):\n")
    print("| part | us | share |")
    print("|---|---|---|")
    for k, v in parts.items():
        print(f"| {k} | {v:.1f} | {100 * v / m['whole']:.0f}% |")  # an "of it" row is within the row above
    print(f"| the whole step | {m['whole']:.1f} | 100% |")
    print(f"| (the floor of the kernel arithmetic, 1) | {floor_us[n_b]:.1f} | {100 * floor_us[n_b] / m['whole']:.0f}% |")
    queries = pols[n_b][3]
    calls = {b: (lambda b=b: pols[n_b][0].predict(queries[:b]) and 1) for b in (1, 2)}
    t = sbs.alternate(calls, 10 * rounds, 0.02)  # many short rounds: the ratio is near 1 and the machine bursty
    print(f"\nKernelPolicy.predict of one query takes {sbs.fmt_ratio(t[1], t[2])} the time of a call with two "
          f"({10 * rounds} rounds; near 0.5x when a call's cost is its queries', near 1x when it is the call's own)\n")

    # ---- 6: targets
    print("**Targets** (issue 16):\n")
    print("| target | measured | met? |")
    print("|---|---|---|")
    s1 = sbs.med(sim_b1) * 1e6
    print(f"| simulator step at B = 1 under {SIM_TARGET_US:.0f} us | {s1:.1f} us | {'yes' if s1 < SIM_TARGET_US else 'no'} |")
    for n in sizes:
        dwl_t, fl = full_b1[n]
        lo, md = sbs.ratio(dwl_t, fl)
        print(f"| full B = 1 step within {FLOOR_TARGET}x the floor, N = {n:,} | {md:.2f}x ({lo:.2f}) "
              f"| {'yes' if md <= FLOOR_TARGET else 'no'} |")


if __name__ == "__main__":
    main()
