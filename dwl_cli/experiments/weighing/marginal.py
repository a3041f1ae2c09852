"""The marginal value of each source, measured by executions (u: :mod:`~dwl_cli.experiments.weighing.base`):

``leave-one-out`` phi_i = u(N) - u(N \\ {i}) (Cook 1977); ``shapley`` phi_i, the exact Shapley value of u over
every subset (Data Shapley, Ghorbani & Zou, ICML 2019).  w_i = max(phi_i, 0) / sum_k max(phi_k, 0)
(:func:`~dwl_cli.experiments.weighing.base.values_to_weights`)."""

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
    u, full = _values(inp), frozenset(inp.names)
    phi = [value(u, full) - value(u, full - {n}) for n in inp.names]
    return Weighing(values_to_weights(phi), {"phi": dict(zip(inp.names, phi)), "u_all": value(u, full)})


def shapley_values(names: tuple[str, ...], u) -> list[float]:
    """Exact Shapley values of the game ``u(frozenset) -> float`` over ``names``."""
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
    u = _values(inp)
    phi = shapley_values(inp.names, lambda s: value(u, s))
    return Weighing(values_to_weights(phi), {"phi": dict(zip(inp.names, phi)),
                                             "values": {",".join(sorted(s)): float(u[s]) for s in all_subsets(inp.names)}})


LEAVE_ONE_OUT = Method("leave-one-out", "marginal", "phi_i = u(all) - u(all but i), by evaluation runs",
                       leave_one_out, Needs(subsets=without_each))
SHAPLEY = Method("shapley", "marginal", "exact Shapley value of each source over all subsets, by evaluation runs",
                 shapley, Needs(subsets=all_subsets), max_sources=SHAPLEY_MAX_SOURCES)

__all__ = ["LEAVE_ONE_OUT", "SHAPLEY", "SHAPLEY_MAX_SOURCES", "leave_one_out", "shapley", "shapley_values"]
