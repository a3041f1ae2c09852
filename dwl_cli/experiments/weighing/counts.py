"""The baselines that read nothing but the data's size: ``uniform`` and ``proportional``.

* ``uniform``       w_i = 1/m.  Needs nothing.  The paper's starting point (every w = 1) and the
  "equal weights" every table compares learned weights with.
* ``proportional``  w_i = n_i / sum_k n_k, n_i the source's number of points.  Needs nothing.  It is
  plain behaviour cloning on the pooled data (every sample weight 1) seen through DWL's selection: a
  source's share of an unweighted loss is its share of the points (:mod:`dwl_cli.experiments.weighing.base`,
  "from a per-point weight to a source weight").  Pomerleau, "ALVINN", NIPS 1989; any BC on pooled
  demonstrations.
"""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Weighing, WeighInput, shares


def uniform(inp: WeighInput) -> Weighing:
    """w_i = 1/m."""
    m = len(inp.names)
    return Weighing(np.full(m, 1.0 / m), {})


def proportional(inp: WeighInput) -> Weighing:
    """w_i = n_i / sum_k n_k (the points of each source: ``detail['points']``)."""
    n = [inp.sources[s].n for s in inp.names]
    return Weighing(shares(n), {"points": dict(zip(inp.names, n))})


UNIFORM = Method("uniform", "counts", "equal weights, w_i = 1/m", uniform)
PROPORTIONAL = Method("proportional", "counts", "w_i proportional to the source's number of points (pooled BC)", proportional)
