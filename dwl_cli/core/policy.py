"""Per-source kernel regression, source support and source selection (paper Eq. 1 and 6).

For a query z and a source i with points (z_j, a_j):

* log-kernel  l_j = -||S (z_j - z)||^2 / (2 h^2), S scaling each observation
  dimension to [0, 1] by the policy's fixed bounds, h the bandwidth;
* prediction  a_i(z) = sum_j softmax(l)_j a_j  (Eq. 1, Nadaraya-Watson); the
  kernels are summed as they are while the nearest point's is above e^-600, and
  relative to the nearest point's beyond (a log-sum-exp), so that far from all
  data it tends to the nearest point's action and is never 0/0;
* support     log support_i(z) = max_j l_j  (the kernel of the nearest point: the
  paper's "min_j h_j" of Eq. 6);
* selection   p_i(z) = w_i support_i(z) / sum_k w_k support_k(z), evaluated
  in log space (log w_i + log support_i, softmax over i).  A source with no data
  or weight 0 (log w = -inf) is never selected.

Each source is prepared once (:class:`SourceKernel`): its points are augmented
so that one matrix product of :func:`product_rows` queries gives their log-kernels, the exact
sums are taken in blocks of at most ``block`` points and chunks of about
``_CHUNK_VALUES`` log-kernels, so that temporaries stay bounded and in cache, and
a **cut-off** on the border-side flag (observation dimension 4)
skips the points whose flag alone puts them so far from the query that their
total kernel mass is below ``CUTOFF_BOUND`` times the mass kept.  The stated
bound: a cut-off prediction differs from the dense one by at most
``CUTOFF_BOUND`` x (max - min of the source's actions) per component; a query
for which this cannot be guaranteed (far from every point on its side) is
computed densely.  The support is the same max over the same nearest points, but
not always the same bits: each l_j is the expanded dot product
z.x_j/h^2 - ||x_j||^2/(2h^2) - ||z||^2/(2h^2), whose terms are up to
(||z|| + ||x_j||)^2/(2h^2) and cancel near the data, and a BLAS product may round
a column differently by its position (the cut-off sorts the points by flag and
takes a slice).  Against the exact log-kernel, every computed l_j (so the
log-support) is within :func:`log_kernel_error` = 16 u (||z|| + max_j ||x_j||)^2 / (2h^2),
u = 2^-53 (the standard bound of a sum of 2d + 6 rounded terms, d = 5), so cut-off
and dense log-supports differ by at most twice that: about 1e-10 at h = 0.01 for
scaled queries in [0, 1]^5, 4e-13 at h = 0.15 (measured: 2.7e-12 at h = 0.01 with
duplicate points).  That is a relative error of the support itself, e^(1e-10) - 1.  At h = 0.05 a flag mismatch of 0.5
weighs e^-50 per point, so a query only visits the points on its own side of
the track (about 3x fewer), and more so at the h of 0.01-0.02 that cross-validation
picks; at h = 0.15 it weighs e^-5.6, the flag never separates points by enough,
and every query is dense.

Importing this module changes no process-wide state and probes nothing (``dwl --help`` and
the modules that only name these classes stay fast and leave the caller's BLAS alone).  The
first computation (:meth:`SourceKernel._sums`, through :func:`product_rows`) limits BLAS to one
thread for the process (:func:`single_blas_thread`) and then checks, once, how many queries a
product may hold; every product is computed after both, so the numbers are those of a single
BLAS thread, as when the limit was set at import.  Setting the limit around each call instead
(threadpoolctl's context manager) would cost more than a step's products; setting it only at
the CLI entry would leave library callers with multi-threaded, differently rounded products.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.selection import STEP, SourceSelection

BLOCK = 8192
CUTOFF_BOUND = 1e-12
"""The cut-off neglects at most this fraction of a query's kernel mass."""
FLAG_DIM = 4
"""The observation dimension the cut-off sorts a source by (the border-side flag)."""
_MIN_KEPT_LOG = math.log(1e-3)  # the cut-off is sized for queries whose kept mass is at least this
_SHIFT_BELOW = -600.0  # below this largest log-kernel, weights are summed relative to the largest

_CHUNK_VALUES = 1 << 17  # log-kernels computed at a time (1 MiB), so that they stay in cache



@functools.cache
def single_blas_thread() -> None:
    """Limit BLAS to one thread, process-wide, once (the first computation calls it, not the import).

    How BLAS splits a product between threads changes its rounding, and dwl's parallelism is
    over processes (--workers, Dask, shards), not threads.
    """
    from threadpoolctl import (
        threadpool_limits,  # lazy: start-up time, and no process-wide change at import
    )

    threadpool_limits(limits=1, user_api="blas")


def _rows_are_independent(rows: int) -> bool:
    """Whether this BLAS computes each query of a ``rows``-query product to the same bits whatever the others.

    A product's rounding may depend on its shape, never on its values, and BLAS
    kernels treat the rows (columns) of a small block alike; this checks it, once,
    on the shapes dwl uses, with a query at every position among different
    neighbours: the log-kernels (rows, d + 2) @ (d + 2, b) and the weighted sums
    (q + 1, b) @ (b, rows).
    """
    rng = np.random.default_rng(12345)
    for n in (1, 5, 64, 1000, BLOCK):
        x, a = rng.standard_normal((7, n)), rng.standard_normal((3, n))
        q, w = rng.standard_normal((rows, 7)), rng.standard_normal((n, rows))
        ref, wref = np.matmul(q, x), np.matmul(a, w)
        for r in range(rows):
            for pos in (0, rows - 1 - r):
                other, wother = rng.standard_normal((rows, 7)), rng.standard_normal((n, rows))
                other[pos], wother[:, pos] = q[r], w[:, r]
                if not (np.array_equal(np.matmul(other, x)[pos], ref[r])
                        and np.array_equal(np.matmul(a, wother)[:, pos], wref[:, r])):
                    return False
    return True


@functools.cache
def product_rows() -> int:
    """Queries per BLAS product of the log-kernels, decided on first use (after :func:`single_blas_thread`).

    A 2-row matrix product reads the points once for two queries (about 2.5x faster per query
    than a matrix-vector product in a batch) and costs no more than one for a single query; 4 or
    8 rows gain under 10% more in a batch but slow the single run (practice) down by 10-20%.  1
    where this BLAS cannot be trusted to give a row the same bits whatever its neighbour (then
    each query has its own matrix-vector product).
    """
    single_blas_thread()
    return 2 if _rows_are_independent(2) else 1


@dataclass(frozen=True)
class SourcePrediction:
    """Predictions of every source for B queries.

    act:         (B, m, 2) float64 each source's Eq. 1 prediction (0 for a source without data)
    log_support: (B, m)    float64 log of each source's support (-inf without data)
    """

    act: np.ndarray
    log_support: np.ndarray


def scale(obs: np.ndarray, config: PolicyConfig) -> np.ndarray:
    """Observations (n, 5) scaled by S to [0, 1] per dimension: (n, 5) float64."""
    low = np.asarray(config.obs_low)
    return (np.asarray(obs, dtype=float) - low) / (np.asarray(config.obs_high) - low)


def log_kernel_error(z: np.ndarray, points: np.ndarray, bandwidth: float) -> np.ndarray:
    """The bound on |computed - exact| of every log-kernel (and log-support) of queries z (B, d)
    against points (n, d), scaled: (B,) float64 (module docstring)."""
    zn = np.sqrt(np.einsum("ij,ij->i", z, z))
    xn = float(np.sqrt(np.einsum("ij,ij->i", points, points).max()))
    return 16 * 2.0**-53 * (zn + xn) ** 2 / (2 * bandwidth * bandwidth)


def augment_queries(z: np.ndarray, bandwidth: float) -> np.ndarray:
    """Scaled queries (B, d) -> (B, 1, d + 2) so that ``za @ [x; ||x||^2; 1]`` is the log-kernel."""
    inv = 1.0 / (bandwidth * bandwidth)
    za = np.empty((z.shape[0], 1, z.shape[1] + 2))
    za[:, 0, :-2] = z * inv
    za[:, 0, -2] = -0.5 * inv
    za[:, 0, -1] = -0.5 * inv * np.einsum("ij,ij->i", z, z)
    return za


class SourceKernel:
    """One source's points, prepared for Eq. 1 and Eq. 6 queries in batches.

    points: (n, d) float64 scaled observations, n >= 1; actions: (n, q) float64.

    l_j = -||x_j - z||^2 / (2h^2) is one dot product of the augmented point
    [x_j, ||x_j||^2, 1] with the augmented query [z/h^2, -1/(2h^2), -||z||^2/(2h^2)].
    A query's result is the same to the last bit whatever else is in the batch:
    its log-kernels and its weighted sums come from products of always :func:`product_rows`
    queries (the batch padded with zero rows; a product's rounding depends on its
    shape, and the queries of one small product are computed alike, which
    :func:`_rows_are_independent` checks on first use), its slice of points depends
    on its own flag, and blocks are summed in a fixed order.
    """

    def __init__(self, points: np.ndarray, actions: np.ndarray, bandwidth: float,
                 block: int = BLOCK, cutoff: bool = True):
        x = np.asarray(points, dtype=float)
        a = np.asarray(actions, dtype=float)
        if x.ndim != 2 or x.shape[0] < 1 or a.shape[0] != x.shape[0]:
            raise ValueError(f"points {x.shape} and actions {a.shape} must be (n, d) and (n, q) with n >= 1")
        n, d = x.shape
        self.n, self.q, self.block, self.bandwidth = n, a.shape[1], block, float(bandwidth)
        self._cut_dim = FLAG_DIM if d > FLAG_DIM else d - 1
        order = np.argsort(x[:, self._cut_dim], kind="stable") if cutoff else np.arange(n)
        x, a = x[order], a[order]
        self._flags = x[:, self._cut_dim].copy()
        # (d + 2, n): columns [x_j; ||x_j||^2; 1]
        self._xa = np.ascontiguousarray(np.vstack([x.T, np.einsum("ij,ij->i", x, x)[None], np.ones((1, n))]))
        self._a1t = np.ascontiguousarray(np.vstack([a.T, np.ones((1, n))]))  # (q + 1, n): columns [a_j; 1]
        # the cut-off half-width: n e^(-delta^2 / 2h^2) <= CUTOFF_BOUND * e^_MIN_KEPT_LOG
        log_edge = math.log(CUTOFF_BOUND) + _MIN_KEPT_LOG - math.log(n)
        self._log_edge = log_edge
        self._edge = math.exp(log_edge)
        self._delta = self.bandwidth * math.sqrt(-2.0 * log_edge)
        self._cut = cutoff and (self._flags[-1] - self._flags[0]) > self._delta

    def _sums(self, za: np.ndarray, lo: int, hi: int, shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Over points lo..hi-1: (B, q + 1) sums of [w a, w] and the (B,) largest log-kernel.

        za: (B, 1, d + 2) augmented queries; w = exp(l - shift) (shift 0 when None).
        Point blocks are added in order, and a query's sums do not depend on which
        queries share its chunk, so any chunking gives the same bits.
        """
        B = za.shape[0]
        if hi <= lo:  # no point in the slice: nothing kept, so the bound check sends the query to the dense sum
            return np.zeros((B, self.q + 1)), np.full(B, -np.inf)
        R, d2, q1 = product_rows(), za.shape[2], self.q + 1
        nb = -(-B // R)
        zp = np.zeros((nb, R, d2))  # padded with zero rows (l = 0) to whole R-row products
        zp.reshape(nb * R, d2)[:B] = za[:, 0]
        if shift is not None:
            sp = np.zeros((nb, R, 1))
            sp.reshape(nb * R)[:B] = shift
        acc = top = None
        for s in range(lo, hi, self.block):
            e = min(s + self.block, hi)
            per = max(1, _CHUNK_VALUES // (R * (e - s)))  # R-row products per chunk, so that g stays in cache
            sums, tops = [], []
            for k in range(0, nb, per):
                g = np.matmul(zp[k : k + per], self._xa[:, s:e])  # (c, R, b): one (R, d+2) @ (d+2, b) product each
                tops.append(np.maximum.reduce(g, axis=2).reshape(-1))
                if shift is not None:
                    g -= sp[k : k + per]
                np.exp(g, out=g)
                w = np.matmul(self._a1t[:, s:e], g.transpose(0, 2, 1))  # (c, q+1, R): one (q+1, b) @ (b, R) each
                sums.append(w.transpose(0, 2, 1).reshape(-1, q1))
            part, m = (sums[0], tops[0]) if len(sums) == 1 else (np.concatenate(sums), np.concatenate(tops))
            part, m = part[:B], m[:B]
            if acc is None:
                acc, top = part, m
            else:
                acc += part
                np.maximum(top, m, out=top)
        return acc, top

    def predict(self, queries: np.ndarray, za: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Predictions (B, q) and log-supports max_j l_j (B,) for scaled queries (B, d).

        ``za``: the queries' :func:`augment_queries` at this bandwidth, if already made.
        """
        z = np.asarray(queries, dtype=float)
        B, n = z.shape[0], self.n
        if za is None:
            za = augment_queries(z, self.bandwidth)
        if not self._cut:
            acc, top = self._sums(za, 0, n)
            lo = hi = None
        else:
            f = z[:, self._cut_dim]
            lo = np.searchsorted(self._flags, f - self._delta, side="left")
            hi = np.searchsorted(self._flags, f + self._delta, side="right")
            keys = lo * (n + 1) + hi
            if B == 1 or keys.min() == keys.max():  # one slice for all
                acc, top = self._sums(za, int(lo[0]), int(hi[0]))
            else:
                acc, top = np.empty((B, self.q + 1)), np.empty(B)
                uniq, group = np.unique(keys, return_inverse=True)
                for k, key in enumerate(uniq):
                    rows = np.flatnonzero(group == k)
                    acc[rows], top[rows] = self._sums(za[rows], *divmod(int(key), n + 1))
            # the bound: each neglected point weighs at most e^log_edge
            ok = (top >= self._log_edge) & ((n - (hi - lo)) * self._edge <= CUTOFF_BOUND * acc[:, -1])
            if not ok.all():
                dense = np.flatnonzero(~ok & ((hi - lo) < n))
                if dense.size:
                    lo[dense], hi[dense] = 0, n
                    acc[dense], top[dense] = self._sums(za[dense], 0, n)
        if np.minimum.reduce(top) < _SHIFT_BELOW:  # far from every point: sum relative to the nearest
            for r in np.flatnonzero(top < _SHIFT_BELOW):
                a, b = (0, n) if lo is None else (int(lo[r]), int(hi[r]))
                acc[r : r + 1] = self._sums(za[r : r + 1], a, b, shift=top[r : r + 1])[0]
        return acc[:, :-1] / acc[:, -1:], np.minimum(top, 0.0)


def kernel_regression(
    queries: np.ndarray, points: np.ndarray, actions: np.ndarray, bandwidth: float,
    block: int = BLOCK, cutoff: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Nadaraya-Watson regression with a Gaussian kernel, in scaled coordinates.

    queries: (B, d), points: (n, d) with n >= 1, actions: (n, q).
    Returns the predictions (B, q) and the log-support max_j l_j (B,).
    ``cutoff=False`` is the dense reference; with the cut-off a prediction is
    within CUTOFF_BOUND x the actions' range of it.  See :class:`SourceKernel`.
    """
    return SourceKernel(points, actions, bandwidth, block=block, cutoff=cutoff).predict(queries)


class KernelPolicy:
    """The DWL policy over named sources, fit once and queried for batches.

    ``sources`` maps a source name to (obs (n, 5), act (n, 2)); the order of the
    names is the order of every per-source axis (``names``).
    """

    def __init__(self, config: PolicyConfig, sources: dict[str, tuple[np.ndarray, np.ndarray]]):
        self.config = config
        self.names: tuple[str, ...] = tuple(sources)
        self._kernels = [SourceKernel(scale(o, config), a, config.bandwidth) if len(o) else None
                         for o, a in sources.values()]

    @property
    def has_data(self) -> np.ndarray:
        """(m,) bool: which sources have at least one point."""
        return np.array([k is not None for k in self._kernels], dtype=bool)

    def predict(self, obs: np.ndarray, need: np.ndarray | None = None) -> SourcePrediction:
        """Every source's prediction and support for observations (B, 5).

        ``need``: (B, m) bool, the (query, source) pairs to compute (default all); a
        pair left out gets act 0 and log-support -inf, as a source without data.  A
        query's results do not depend on the other pairs computed.
        """
        zq = scale(np.atleast_2d(obs), self.config)
        B, m = zq.shape[0], len(self.names)
        act = np.zeros((B, m, 2))
        logs = np.full((B, m), -np.inf)
        za = augment_queries(zq, self.config.bandwidth)  # one bandwidth for every source
        every = some = [True] * m
        if need is not None:
            every, some = np.logical_and.reduce(need, axis=0).tolist(), np.logical_or.reduce(need, axis=0).tolist()
        for i, kern in enumerate(self._kernels):
            if kern is None or not some[i]:
                continue
            if every[i]:
                act[:, i], logs[:, i] = kern.predict(zq, za)
            else:
                rows = np.flatnonzero(need[:, i])
                act[rows, i], logs[rows, i] = kern.predict(zq[rows], za[rows])
        return SourcePrediction(act, logs)


def selection_probabilities(log_weights: np.ndarray, log_support: np.ndarray) -> np.ndarray:
    """p_i(z) = w_i support_i / sum_k w_k support_k (Eq. 6, normalised), in log space.

    log_weights: (m,) or (B, m) float64 (-inf for a source without weight);
    log_support: (B, m) float64.  Returns (B, m) float64 rows summing to 1.
    """
    s = np.asarray(log_weights, dtype=float) + log_support
    top = np.max(s, axis=1, keepdims=True)
    if not np.all(np.isfinite(top)):
        raise ValueError("no source has both data and a weight")
    e = np.exp(s - top)
    return e / e.sum(axis=1, keepdims=True)


class DwlDriver:
    """Drives a batch with the DWL policy: at each step sample a source from p(z), execute its prediction.

    ``rngs[b]`` samples robot ``b``'s sources (uniforms drawn in chunks of
    ``_CHUNK`` steps, the same numbers as one draw a step); ``log_weights`` is
    (m,) for all robots or (B, m), one row per robot.  All robots start at step
    0, so a robot's k steps are steps 0..k-1 of the batch; after the run
    ``chosen[b]`` ((k,) int16) and ``probs[b]`` ((k, m) float64) hold robot b's
    choices and p(z_t).

    ``selection`` (:class:`~dwl_cli.core.selection.SourceSelection`) says when a source is drawn: at
    every step (the paper), every N steps, or once per run, each draw from
    q(z) = (1 - gamma) p(z) + gamma / m' over the m' sources with data and weight.
    ``decision_probs[b]`` ((k, m)) holds, at each step, the q of the draw that chose its source.  With
    the paper's selection this draws exactly the numbers it always has.  ``lean``: between draws only
    the held source's prediction is computed, so that ``probs`` there is 1 for it and 0 elsewhere
    rather than p(z_t); the robots do exactly the same (for callers that use p only at the draws).
    """

    _CHUNK = 256

    def __init__(self, policy: KernelPolicy, log_weights: np.ndarray, rngs: list[np.random.Generator],
                 selection: SourceSelection = STEP, lean: bool = False):
        self.policy = policy
        self.selection = selection
        self.lean = lean
        B, m = len(rngs), len(policy.names)
        lw = np.broadcast_to(np.asarray(log_weights, dtype=float), (B, m))
        self.log_weights = np.where(policy.has_data[None, :], lw, -np.inf)  # (B, m): one row per robot
        self._need = np.isfinite(self.log_weights)  # (B, m): a source of weight 0 is never chosen, so never computed
        self.rngs = rngs
        self._u = np.zeros((B, self._CHUNK))
        self._pick = np.zeros((self._CHUNK, B), dtype=np.int16)  # (steps so far, B), grown as needed
        self._p = np.zeros((self._CHUNK, B, m))
        self._held = np.zeros(B, dtype=np.int64)  # (B,): the source each robot's last draw chose
        self._steps = np.zeros(B, dtype=np.int64)

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc) -> np.ndarray:
        ix = slice(None) if len(rows) == len(self.rngs) else rows  # every robot of the batch: a slice, cheaper
        hold, gamma = self.selection.hold, self.selection.gamma
        decide = (t == 0) if hold == 0 else (t % hold == 0)
        need = self._need[ix]
        if self.lean and not decide:  # only the held source acts: compute its prediction alone
            need = np.zeros_like(need)
            need[np.arange(len(rows)), self._held[ix]] = True
        pred = self.policy.predict(obs, need=need)
        p = selection_probabilities(self.log_weights[ix], pred.log_support)
        if t % self._CHUNK == 0:
            for b in rows:
                self._u[b] = self.rngs[b].random(self._CHUNK)
        if t >= len(self._pick):
            self._pick = np.concatenate([self._pick, np.zeros_like(self._pick)])
            self._p = np.concatenate([self._p, np.zeros_like(self._p)])
        if decide:
            q = self._mixed(p, self._need[ix]) if gamma > 0 else p
            u = self._u[ix, t % self._CHUNK]
            self._held[ix] = np.minimum((np.cumsum(q, axis=1) < u[:, None]).sum(axis=1), p.shape[1] - 1)
        pick = self._held[ix]
        self._pick[t, ix] = pick
        self._p[t, ix] = p
        self._steps[ix] += 1
        return pred.act[np.arange(len(rows)), pick]

    @property
    def chosen(self) -> list[np.ndarray]:
        """Per robot, the source chosen at each of its steps: (k,) int16."""
        return [self._pick[: k, b].copy() for b, k in enumerate(self._steps)]

    @property
    def probs(self) -> list[np.ndarray]:
        """Per robot, p(z_t) at each of its steps: (k, m) float64."""
        return [self._p[: k, b].copy() for b, k in enumerate(self._steps)]

    def _mixed(self, p: np.ndarray, avail: np.ndarray) -> np.ndarray:
        """q = (1 - gamma) p + gamma / m' over the m' available sources: p, avail (B, m)."""
        g = self.selection.gamma
        return (1 - g) * p + g * avail / avail.sum(axis=1, keepdims=True)

    @property
    def decision_probs(self) -> list[np.ndarray]:
        """Per robot, the q(z) of the draw that chose each step's source: (k, m) float64 (p(z_t) per step
        under the paper's selection).  Derived from p at the draws, so the step loop keeps no copy of it."""
        hold, out = self.selection.hold, []
        for b, k in enumerate(self._steps):
            t = np.arange(k)
            p = self._p[(np.zeros(k, dtype=np.int64) if hold == 0 else t - t % hold), b]
            out.append(self._mixed(p, np.broadcast_to(self._need[b], p.shape)) if self.selection.gamma > 0 else p)
        return out


class GroupedDriver:
    """Drives one batch whose rows belong to several :class:`DwlDriver` s in turn (one policy each).

    Rows ``0 .. b0-1`` are the first driver's robots, the next ``b1`` the second's, and
    so on.  Each driver sees only its own rows, renumbered from 0, and a query's
    prediction does not depend on the rest of its batch, so each robot does exactly
    what it would do in its driver's batch alone: several seeds' policies step together.
    """

    def __init__(self, drivers: Sequence[DwlDriver]):
        self.drivers = list(drivers)
        sizes = [len(d.rngs) for d in self.drivers]
        self._offset = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._group = np.repeat(np.arange(len(sizes)), sizes)

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc) -> np.ndarray:
        out = np.empty((len(rows), 2))
        group = self._group[rows]
        for k, drv in enumerate(self.drivers):
            sel = np.flatnonzero(group == k)
            if sel.size:
                out[sel] = drv.act(rows[sel] - self._offset[k], t, obs[sel], state[sel], None)
        return out
