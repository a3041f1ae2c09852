"""``best-single``: all the weight on the source that is best alone -- an oracle.

    w_i = 1 if i = argbest_k (success rate_k, mean reward_k) else 0

ranked by success rate first and mean reward second, exactly as the benchmark's ground truth ranks
the sources (:func:`dwl_cli.experiments.benchmark.ranking`); ties go to the first source in store order.

Needs: each source executed alone on the *test* runs (m x R evaluation runs: in `dwl weigh`, runs
0..R-1 of ``--seed``'s evaluation namespace, the runs `dwl evaluate --seed` executes; in the benchmark,
the ground truth's own runs).  It therefore reads the answer it is scored against: it is the reference
"pick the best teacher by testing each" that the other methods are measured against, not a method to
deploy, and every table marks it as an oracle.  Its gap to the best single source is 0 up to the test
runs' noise by construction.
"""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Needs, Weighing, WeighInput


def best_single(inp: WeighInput) -> Weighing:
    """One-hot on the source best alone in ``inp.singles`` (success rate, then reward)."""
    if inp.singles is None:
        raise ValueError("best-single needs each source's single-source evaluation (singles)")
    order = sorted(range(len(inp.names)), key=lambda i: (-inp.singles[inp.names[i]]["success_rate"],
                                                         -inp.singles[inp.names[i]]["reward"], i))
    w = np.zeros(len(inp.names))
    w[order[0]] = 1.0
    return Weighing(w, {"singles": {n: dict(inp.singles[n]) for n in inp.names}, "best": inp.names[order[0]]})


BEST_SINGLE = Method("best-single", "oracle", "ORACLE: all weight on the source best alone on the test runs",
                     best_single, Needs(singles=True), oracle=True)
