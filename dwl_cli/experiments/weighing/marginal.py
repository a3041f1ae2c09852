"""The marginal value of each source, measured by executions: ``leave-one-out`` and exact ``shapley``.

With u(S) the value of the DWL policy of the sources S (equal weights, per step; success rate + mean
reward over R evaluation runs, u({}) = 0: :mod:`dwl_cli.experiments.weighing.base`), N the m sources:

* ``leave-one-out``  phi_i = u(N) - u(N \\ {i})                                       (m + 1 subsets)
  The leave-one-out influence of a training set (Cook, "Detection of influential observation in linear
  regression", Technometrics 1977), here of a whole source.
* ``shapley``        phi_i = sum_{S in N \\ {i}} |S|! (m - |S| - 1)! / m! [u(S + {i}) - u(S)]   (2^m - 1 subsets)
  The Shapley value of the game u (Shapley, "A value for n-person games", 1953), as Data Shapley uses it
  to value training data (Ghorbani & Zou, ICML 2019), computed exactly over every subset: m <= 4 sources
  (15 subsets) unless forced, since the cost doubles with each source.

Weights: w_i = max(phi_i, 0) / sum_k max(phi_k, 0) -- a source whose presence does not add value gets
none; if no phi_i is positive, the sources of the largest phi share the weight
(:func:`~dwl_cli.experiments.weighing.base.values_to_weights`).  This map is ours (the papers rank or drop data by
value); it keeps the sign's meaning and the order, and has no free parameter.

Needs: R evaluation runs per subset, on the weighing namespace of ``--seed`` (never the test runs that
score the weights): (m + 1) R and (2^m - 1) R runs.  Both share the subsets they have in common, so they
meet the same numbers.
"""

from __future__ import annotations

from itertools import combinations
from math import factorial

from dwl_cli.experiments.weighing.base import (
    Method,
    Needs,
    Weighing,
    WeighInput,
    all_subsets,
    value,
    values_to_weights,
    without_each,
)

SHAPLEY_MAX_SOURCES = 4
"""Exact Shapley over all subsets is refused beyond this many sources unless forced (2^m - 1 subsets' runs)."""


def _values(inp: WeighInput) -> dict:
    if inp.values is None:
        raise ValueError("this method needs the values of subsets of the sources (values)")
    return inp.values


def leave_one_out(inp: WeighInput) -> Weighing:
    """phi_i = u(N) - u(N without i); w from phi (module docstring)."""
    u, full = _values(inp), frozenset(inp.names)
    phi = [value(u, full) - value(u, full - {n}) for n in inp.names]
    return Weighing(values_to_weights(phi), {"phi": dict(zip(inp.names, phi)), "u_all": value(u, full)})


def shapley_values(names: tuple[str, ...], u) -> list[float]:
    """Exact Shapley values of the game ``u(subset) -> float`` over ``names`` (u of the empty set is u(frozenset()))."""
    m = len(names)
    out = []
    for n in names:
        others = [o for o in names if o != n]
        phi = 0.0
        for k in range(m):
            c = factorial(k) * factorial(m - k - 1) / factorial(m)
            phi += c * sum(u(frozenset(S) | {n}) - u(frozenset(S)) for S in combinations(others, k))
        out.append(phi)
    return out


def shapley(inp: WeighInput) -> Weighing:
    """Exact Shapley values of u over the sources; w from phi (module docstring)."""
    u = _values(inp)
    phi = shapley_values(inp.names, lambda s: value(u, s))
    return Weighing(values_to_weights(phi), {"phi": dict(zip(inp.names, phi)),
                                             "values": {",".join(sorted(s)): float(u[s]) for s in all_subsets(inp.names)}})


LEAVE_ONE_OUT = Method("leave-one-out", "marginal", "phi_i = u(all) - u(all but i), by evaluation runs",
                       leave_one_out, Needs(subsets=without_each))
SHAPLEY = Method("shapley", "marginal", "exact Shapley value of each source over all subsets, by evaluation runs",
                 shapley, Needs(subsets=all_subsets), max_sources=SHAPLEY_MAX_SOURCES)

__all__ = ["LEAVE_ONE_OUT", "SHAPLEY", "SHAPLEY_MAX_SOURCES", "leave_one_out", "shapley", "shapley_values"]
