"""Print the README's table of the paper's claims per update rule, from `dwl reproduce` outputs.

    for rule in paper baseline normalized; do dwl reproduce --seeds 5 --update $rule --out results-$rule; done
    python benchmarks/claims_table.py results-paper results-baseline results-normalized
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dwl_cli.core.stats import mean_ci


def fmt(vals: list[float], digits: int = 3) -> str:
    m, h = mean_ci(vals)
    return f"{m:.{digits}f} ± {h:.{digits}f}"


def main(dirs: list[str]) -> None:
    print("| update rule | seeds | (a) unequal | (b) learned ≥ equal | (c) near best single | (d) consistent relearn "
          "| ranking agreement | speed learned − equal m/s | speed T / A / C alone m/s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d in dirs:
        s = json.loads((Path(d) / "summary.json").read_text())
        res = s["results"]
        k = len(res)
        held = [sum(r["claims"][i]["held"] for r in res) for i in range(4)]
        agree = [r["relearn"]["ranking_agreement"] for r in res]
        diff, single = [], {n: [] for n in ("T", "A", "C")}
        for r in res:
            conds = {c["name"]: c for c in r["evaluation"]["conditions"]}
            diff.append(conds["all-learned"]["mean_speed"]["mean"] - conds["all-equal"]["mean_speed"]["mean"])
            for n in single:
                if n in conds:
                    single[n].append(conds[n]["mean_speed"]["mean"])
        alone = " / ".join(fmt(v) if v else "-" for v in single.values())
        print(f"| {s['settings']['rule']} | {k} | {held[0]}/{k} | {held[1]}/{k} | {held[2]}/{k} | {held[3]}/{k} "
              f"| {fmt(agree, 2)} | {fmt(diff, 4)} | {alone} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["results"])
