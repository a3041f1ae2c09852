"""The kernel bandwidth h by cross-validating Eq. 1, leaving out with each point its run (2+ runs) or
+-``WINDOW`` steps: CV(h) = mean_i sum_k ((a_hat_ik - a_ik) / s_k)^2, s (q,) the action scale per dimension
(the racetrack's (v_max, omega_max)).  One global h minimises the point-weighted mean curve over the grid of
the scaling (``GRID`` for bounds, ``STANDARDIZED_GRID``; large sources: ``MAX_QUERIES``, ``MAX_REFERENCES``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dwl_cli.core.models import BandwidthSelection, ObsScaling, PolicyConfig, SourceCurve
from dwl_cli.core.policy import scale
from dwl_cli.core.values import BadValue

GRID: tuple[float, ...] = tuple(float(h) for h in np.geomspace(0.01, 0.5, 18))
"""The bandwidths tried on observations scaled by their bounds to [0, 1]."""
STANDARDIZED_GRID: tuple[float, ...] = tuple(float(h) for h in np.geomspace(0.03, 3.0, 18))
"""The bandwidths tried on standardized observations (unit std per dimension)."""
WINDOW = 1
"""Steps left out either side of a point when its source has a single run."""
MAX_QUERIES = 1000
"""A source with more points is cross-validated on this many evenly spaced query points."""
MAX_REFERENCES = 20000
"""A source with more points predicts its queries from this many evenly spaced points."""
_BLOCK_VALUES = 1 << 19  # kernel values computed at a time (4 MiB per temporary)


@dataclass(frozen=True)
class CVData:
    """One source's points: obs (n, d), act (n, q); runs (n,) int64 or None (one run); steps (n,) or None."""

    obs: np.ndarray
    act: np.ndarray
    runs: np.ndarray | None = None
    steps: np.ndarray | None = None


def point_labels(n: int, runs: np.ndarray | None, steps: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(run label (n,), step (n,)) int64; steps None or negative: the order within each run."""
    g = np.zeros(n, np.int64) if runs is None else np.asarray(runs, np.int64)
    if steps is None or np.any(np.asarray(steps) < 0):
        t = np.empty(n, np.int64)
        for lab in np.unique(g):
            idx = np.flatnonzero(g == lab)
            t[idx] = np.arange(len(idx))
    else:
        t = np.asarray(steps, np.int64)
    return g, t


def _evenly(n: int, most: int) -> np.ndarray:
    if n <= most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, most).round().astype(np.int64))


def window_of(runs: np.ndarray | None) -> str | int:
    """"run" (leave-one-run-out) when ``runs`` holds 2 or more labels, else :data:`WINDOW`."""
    return "run" if runs is not None and len(np.unique(runs)) >= 2 else WINDOW


def left_out(gq: np.ndarray, tq: np.ndarray, gr: np.ndarray, tr: np.ndarray, window: str | int) -> np.ndarray:
    """(b, r) bool: reference k is in N(j) of query j (same run, and within +-window steps for an int)."""
    out = gq[:, None] == gr[None, :]
    if window != "run":
        out &= np.abs(tq[:, None] - tr[None, :]) <= int(window)
    return out


def grid_for(scaling: ObsScaling) -> tuple[float, ...]:
    """The bandwidths tried for observations scaled by ``scaling``: GRID (bounds) or STANDARDIZED_GRID."""
    return STANDARDIZED_GRID if scaling.method == "standardize" else GRID


def _act_scale(act_scale: Sequence[float], q: int) -> np.ndarray:
    s = np.asarray(act_scale, dtype=float)
    if s.shape != (q,) or not np.all(np.isfinite(s) & (s > 0)):
        raise ValueError(f"the action scale must be {q} positive numbers, one per action dimension, got {s.tolist()}")
    return s


def cv_curve(data: CVData, scaling: ObsScaling, act_scale: Sequence[float], grid: Sequence[float] | None = None,
             window: str | int | None = None) -> tuple[np.ndarray, int]:
    """(CV(h) (G,) over ``grid`` (None: :func:`grid_for`), n' the points predicted; NaNs if none); ``act_scale``
    (q,) s_k per action dimension; window None: :func:`window_of`."""
    x = scale(data.obs, scaling)
    a = np.asarray(data.act, dtype=float)
    n = len(x)
    win = window_of(data.runs) if window is None else window
    g, t = point_labels(n, data.runs, data.steps)
    s = _act_scale(act_scale, a.shape[1])
    grid = grid_for(scaling) if grid is None else grid
    h2 = 2.0 * np.asarray(grid, dtype=float) ** 2
    sse, used = np.zeros(len(h2)), 0
    qi, ri = _evenly(n, MAX_QUERIES), _evenly(n, MAX_REFERENCES)
    xr, ar, gr, tr = x[ri], a[ri], g[ri], t[ri]
    sq, sqr = np.einsum("ij,ij->i", x, x), np.einsum("ij,ij->i", xr, xr)
    block = max(1, _BLOCK_VALUES // len(ri))
    for lo in range(0, len(qi), block):
        q = qi[lo:lo + block]
        d2 = np.maximum(sq[q, None] + sqr[None, :] - 2.0 * (x[q] @ xr.T), 0.0)  # (b, r)
        out = left_out(g[q], t[q], gr, tr, win)
        d2[out] = np.inf
        near = d2.min(axis=1)
        ok = np.isfinite(near)
        if not ok.any():
            continue
        rel, err_a = d2[ok] - near[ok, None], a[q][ok]
        used += int(ok.sum())
        for k, w2 in enumerate(h2):
            w = np.exp(-rel / w2)  # (b', r), 1 at the nearest kept point, 0 where left out
            pred = (w @ ar) / w.sum(axis=1, keepdims=True)
            sse[k] += float(np.sum(((pred - err_a) / s) ** 2))
    return (sse / used if used else np.full(len(h2), np.nan)), used


def select_bandwidth(sources: Mapping[str, CVData], scaling: ObsScaling, act_scale: Sequence[float],
                     grid: Sequence[float] | None = None) -> tuple[float, BandwidthSelection]:
    """(h, its record): the global CV bandwidth over ``grid`` (None: :func:`grid_for` the scaling), ``act_scale``
    (q,) per action dimension; a source with nothing to predict from is left out, BadValue when every source is."""
    grid = tuple(float(h) for h in (grid_for(scaling) if grid is None else grid))
    per: dict[str, SourceCurve] = {}
    total, n = np.zeros(len(grid)), 0
    for name, data in sources.items():
        if len(data.obs) < 2:
            continue
        curve, used = cv_curve(data, scaling, act_scale, grid)
        if not used:
            continue
        per[name] = SourceCurve(curve=tuple(map(float, curve)), argmin=grid[int(np.argmin(curve))],
                                window=window_of(data.runs), points=used)
        total += used * curve
        n += used
    if not n:
        counts = ", ".join(f"{k}: {len(v.obs)}" for k, v in sources.items()) or "no source"
        raise BadValue("bandwidth", "auto has nothing to cross-validate: no point has another point left to "
                       f"predict it from ({counts} points); give a fixed bandwidth or more data.")
    curve = total / n
    h = grid[int(np.argmin(curve))]
    return h, BandwidthSelection(method="cv", grid=grid, curve=tuple(map(float, curve)), sources=per, points=n)


def standardized_policy(sources: Mapping[str, CVData], act_scale: Sequence[float],
                        bandwidth: float | None = None) -> PolicyConfig:
    """The "standardize" policy of the sources' points: S from all their observations, h ``bandwidth`` (fixed)
    or, for None, :func:`select_bandwidth` over the sources with ``act_scale`` (q,)."""
    obs = np.concatenate([d.obs for d in sources.values()])
    if bandwidth is not None:
        return PolicyConfig.standardized(obs, bandwidth, BandwidthSelection(method="fixed"))
    h, how = select_bandwidth(sources, PolicyConfig.standardized(obs), act_scale)
    return PolicyConfig.standardized(obs, h, how)
