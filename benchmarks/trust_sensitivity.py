"""The sensitivity of `local` and `softmax-mean` to their parameters, from runs of trust_by_place.py.

    python benchmarks/trust_sensitivity.py DIR... --figure docs/figures/trust-sensitivity.png

Each DIR is the --out of one `trust_by_place.py --rules R --local ... | --softmax ...` run (its name says the
variant, e.g. local-eta100).  Prints, per variant and scenario, the rule's reward (sampled) minus equal
weights per step, mean and 95% t interval over the seeds, and draws them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dwl_cli.experiments.stats import paired


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dirs", type=Path, nargs="+")
    ap.add_argument("--figure", type=Path, default=None)
    a = ap.parse_args()
    rows = {}
    for d in a.dirs:
        for f in sorted(d.glob("*.json")):
            per_seed = json.loads(f.read_text())
            scenario = f.stem.split("-", 1)[1] if "-" in f.stem else f.stem
            rule = next(iter(per_seed[0]["rules"]))
            mine = [s["rules"][rule]["learned"]["reward"] for s in per_seed]
            eq = [s["ground_truth"]["equal"]["step"]["reward"] for s in per_seed]
            rows.setdefault(d.name, {})[scenario] = paired(mine, eq, 1.0)
    scenarios = sorted({s for v in rows.values() for s in v})
    print("| variant | " + " | ".join(scenarios) + " |")
    print("|---|" + "---|" * len(scenarios))
    for name, by in rows.items():
        print(f"| {name} | " + " | ".join(f"{by[s].mean:+.3f} [{by[s].ci_low:+.3f}, {by[s].ci_high:+.3f}]" if s in by else "-"
                                          for s in scenarios) + " |")
    if a.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, len(scenarios), figsize=(3.3 * len(scenarios), 3.6), sharey=False, squeeze=False)
        names = list(rows)
        for c, s in enumerate(scenarios):
            ax = axes[0, c]
            m = [rows[n][s].mean if s in rows[n] else np.nan for n in names]
            lo = [rows[n][s].mean - rows[n][s].ci_low if s in rows[n] else 0 for n in names]
            hi = [rows[n][s].ci_high - rows[n][s].mean if s in rows[n] else 0 for n in names]
            ax.errorbar(m, np.arange(len(names)), xerr=[lo, hi], fmt="o")
            ax.axvline(0, color="grey", lw=0.8)
            ax.set_yticks(np.arange(len(names)))
            ax.set_yticklabels(names if c == 0 else [], fontsize=7)
            ax.set_title(s, fontsize=9)
            ax.set_xlabel("reward - equal per step")
        fig.tight_layout()
        fig.savefig(a.figure, dpi=110)


if __name__ == "__main__":
    main()
