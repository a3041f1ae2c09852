"""The baselines of the data's size: ``uniform`` (w_i = 1/m) and ``proportional`` (w_i = n_i / sum_k n_k:
BC on pooled demonstrations, Pomerleau, NIPS 1989)."""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Weighing, WeighInput, shares


def uniform(inp: WeighInput) -> Weighing:
    m = len(inp.names)
    return Weighing(np.full(m, 1.0 / m), {})


def proportional(inp: WeighInput) -> Weighing:
    n = [inp.sources[s].n for s in inp.names]
    return Weighing(shares(n), {"points": dict(zip(inp.names, n))})


UNIFORM = Method("uniform", "counts", "equal weights, w_i = 1/m", uniform)
PROPORTIONAL = Method("proportional", "counts", "w_i proportional to the source's number of points (pooled BC)", proportional)
