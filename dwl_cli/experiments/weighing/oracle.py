"""``best-single``: all the weight on the source best alone on the test runs (success rate, then reward;
ties to the first) -- an oracle: it reads the runs it is scored on, a reference, not a method to deploy."""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Needs, Weighing, WeighInput


def best_single(inp: WeighInput) -> Weighing:
    if inp.singles is None:
        raise ValueError("best-single needs each source's single-source evaluation (singles)")
    order = sorted(range(len(inp.names)), key=lambda i: (-inp.singles[inp.names[i]]["success_rate"],
                                                         -inp.singles[inp.names[i]]["reward"], i))
    w = np.zeros(len(inp.names))
    w[order[0]] = 1.0
    return Weighing(w, {"singles": {n: dict(inp.singles[n]) for n in inp.names}, "best": inp.names[order[0]]})


BEST_SINGLE = Method("best-single", "oracle", "ORACLE: all weight on the source best alone on the test runs",
                     best_single, Needs(singles=True), oracle=True)
