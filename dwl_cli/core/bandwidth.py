"""The kernel bandwidth h chosen from the data: cross-validation of dwl's own Eq. 1 prediction.

For a source with points (z_j, a_j), j = 1..n, x_j = S z_j the policy's scaling
(:func:`dwl_cli.core.policy.scale`), and N(i) the points left out with point i::

    l_ij        = -||x_i - x_j||^2 / (2 h^2)                       (dwl's log-kernel, Eq. 1)
    a_hat_-i(h) = sum_{j not in N(i)} e^(l_ij - m_i) a_j / sum_{j not in N(i)} e^(l_ij - m_i),
                  m_i = max_{j not in N(i)} l_ij                   (relative to the nearest kept point:
                                                                    a log-sum-exp, never 0/0)
    CV(h)       = 1/n' sum_i [((v_hat - v)/v_max)^2 + ((omega_hat - omega)/omega_max)^2]

the mean over the n' points that have any point left to be predicted from.  The
neighbours of a point are nearly copies of it (consecutive steps at 30 Hz), so
N(i) leaves them out with it:

* **leave-one-run-out** when the source has points from 2 or more runs (the
  store's ``origin_run``): N(i) is point i's whole run;
* otherwise the **+-1 step** window (``WINDOW``): N(i) = {j : |t_j - t_i| <= 1},
  t the step in the run (``origin_step``), or the file order for imported points.

The grid is ``GRID`` = ``np.geomspace(0.01, 0.5, 18)``.  **One global h** is the
argmin of the point-weighted mean of the sources' curves (Eq. 6 compares kernel
values across sources, so they share h); each source's own curve and argmin are
recorded too.  Cost: O(q x r x len(GRID)) per source, in blocks of about ``_BLOCK_VALUES``
kernel values: every point is predicted (q = n) from every point (r = n) up to
``MAX_QUERIES`` = 1000 points; a larger source is cross-validated on ``MAX_QUERIES``
evenly spaced query points (an unbiased estimate of the same CV(h)), predicted from at most
``MAX_REFERENCES`` = 20000 evenly spaced points (thinning a very large source's references
biases h a little upward; a few seconds however large the source).  One demonstration has
600-900 points, so its CV is exact.

How the window and grid were chosen: on seeds 0-9 of the paper track only
(study of issue 13, ``method_choice.txt``), by the regret of the chosen h against
the error on a fresh demonstration by the same teacher (what CV should
estimate): +-1 step had the lowest regret for the expert and novice (0.4%,
15.2%; plain leave-one-out 0.8%, 16.1%; +-15 steps 114%, 26%).  Not on any
reported result.  Wide windows remove the only data of a stretch of track and
pick h ~ 0.1-0.16, which blurs the hairpin.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dwl_cli.core.models import BandwidthSelection, ObsScaling, SourceCurve
from dwl_cli.core.policy import scale
from dwl_cli.core.values import BadValue

GRID: tuple[float, ...] = tuple(float(h) for h in np.geomspace(0.01, 0.5, 18))
"""The bandwidths tried (chosen on paper seeds 0-9, see the module docstring)."""
WINDOW = 1
"""Steps left out either side of a point when its source has a single run."""
MAX_QUERIES = 1000
"""A source with more points is cross-validated on this many evenly spaced query points."""
MAX_REFERENCES = 20000
"""A source with more points predicts its queries from this many evenly spaced points."""
_BLOCK_VALUES = 1 << 19  # kernel values computed at a time (4 MiB per temporary)


@dataclass(frozen=True)
class CVData:
    """One source's points for cross-validation.

    obs (n, 5), act (n, 2) float64; runs (n,) int64 run labels or None (one run); steps (n,) int64
    the step within the run, or None (the order within each run).
    """

    obs: np.ndarray
    act: np.ndarray
    runs: np.ndarray | None = None
    steps: np.ndarray | None = None


def point_labels(n: int, runs: np.ndarray | None, steps: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(run label (n,) int64, step (n,) int64) of n points: ``runs`` (None: one run) and ``steps`` (None or
    negative: the order within each run)."""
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
    """Indices of ``min(n, most)`` evenly spaced points of ``n`` (all of them when n <= most), (k,) int64."""
    if n <= most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, most).round().astype(np.int64))


def window_of(runs: np.ndarray | None) -> str | int:
    """"run" (leave-one-run-out) when ``runs`` holds 2 or more labels, else :data:`WINDOW`."""
    return "run" if runs is not None and len(np.unique(runs)) >= 2 else WINDOW


def left_out(gq: np.ndarray, tq: np.ndarray, gr: np.ndarray, tr: np.ndarray, window: str | int) -> np.ndarray:
    """(b, r) bool: reference point k is left out with query point j (N(j) of the module docstring) -- the
    same run, and with ``window`` an int k also within +-k steps; ``gq``, ``tq`` (b,) and ``gr``, ``tr`` (r,)
    run labels and steps of the same source (:func:`point_labels`)."""
    out = gq[:, None] == gr[None, :]
    if window != "run":
        out &= np.abs(tq[:, None] - tr[None, :]) <= int(window)
    return out


def cv_curve(data: CVData, scaling: ObsScaling, act_scale: Sequence[float], grid: Sequence[float] = GRID,
             window: str | int | None = None) -> tuple[np.ndarray, int]:
    """(CV(h) for each h of ``grid``: (G,) float64, n' the points predicted); n' = 0 gives NaNs.

    ``window``: "run", an int k (+-k steps of the same run), or None (:func:`window_of`).
    """
    x = scale(data.obs, scaling)
    a = np.asarray(data.act, dtype=float)
    n = len(x)
    win = window_of(data.runs) if window is None else window
    g, t = point_labels(n, data.runs, data.steps)
    s = np.asarray(act_scale, dtype=float)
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
                     grid: Sequence[float] = GRID) -> tuple[float, BandwidthSelection]:
    """(h, how): the global CV bandwidth over ``sources`` and its record (curves, argmins, windows).

    A source none of whose points has data left to be predicted from (a single point, or one
    run of 2 points within +-1 step) is left out; BadValue when every source is.
    """
    grid = tuple(float(h) for h in grid)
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
