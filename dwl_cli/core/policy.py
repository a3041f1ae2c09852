"""Per-source kernel regression, support and selection (paper Eq. 1, 6), S scaling each observation dimension:
l_j = -||S (z_j - z)||^2 / (2 h^2), a_i(z) = sum_j softmax(l)_j a_j, log support_i(z) = max_j l_j,
p_i(z) = softmax_i(log w_i + log support_i), for observations of any dimension d and actions of any q.  A cut-off
on one scaled dimension (the racetrack's border-side flag; ``PolicyConfig.cut_dim``) skips points whose mass is
below ``CUTOFF_BOUND`` of the kept (a prediction moves by at most that x the actions' range)."""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from dwl_cli.core.kernel_math import GRID_DIMS, GRID_ROW, MIN_ROWS, UNDERFLOW
from dwl_cli.core.models import ObsScaling, PolicyConfig
from dwl_cli.core.selection import STEP, SourceSelection

CUTOFF_BOUND = 1e-12
"""The cut-off neglects at most this fraction of a query's kernel mass."""
FLAG_DIM = 4
"""The observation dimension the cut-off sorts a source by when its config names none (the racetrack's
border-side flag; d - 1 for d <= 4)."""
_MIN_KEPT_LOG = math.log(1e-3)  # the cut-off is sized for queries whose kept mass is at least this
INDEX_MAX_SHARE = 0.01
"""A source's grid index is used when it visits at most this share of the cut-off window's points
(measured: docs/benchmarks.md); else the window is summed densely."""
INDEX_CELL_SPLIT = 2
"""A grid cell's side is about the index radius over this (a query visits about 2 x this + 1 cells a dimension)."""
INDEX_MAX_CELLS = 1 << 20
"""A source's grid has at most this many cells (and at most one a point)."""
_INDEX_PROBES = 32  # the source's own points the share is estimated at
_EXACT_LOG = UNDERFLOW - 1.0  # beyond the exact radius, l < this: every weight is 0, with room for rounding


@functools.cache
def single_blas_thread() -> None:
    """Limit BLAS to one thread, process-wide, once: its rounding depends on the threads (first computation)."""
    from threadpoolctl import (
        threadpool_limits,  # lazy: start-up time, and no process-wide change at import
    )

    threadpool_limits(limits=1, user_api="blas")


@dataclass(frozen=True)
class SourcePrediction:
    """Every source's predictions for B queries: act (B, m, q) (0 without data), log_support (B, m) (-inf)."""

    act: np.ndarray
    log_support: np.ndarray


def cut_dim_of(d: int, config: PolicyConfig | None = None) -> int:
    """The scaled dimension the cut-off sorts d-dimensional points by: the config's ``cut_dim``, else FLAG_DIM
    (d - 1 for d <= FLAG_DIM)."""
    if config is not None and config.cut_dim is not None:
        return config.cut_dim
    return FLAG_DIM if d > FLAG_DIM else d - 1


def scale(obs: np.ndarray, config: ObsScaling) -> np.ndarray:
    """Observations (n, d) scaled by S per dimension, (x - low) / (high - low): (n, d) float64."""
    low = np.asarray(config.obs_low)
    return (np.asarray(obs, dtype=float) - low) / (np.asarray(config.obs_high) - low)


def _column(x: Any, k: int) -> np.ndarray:
    return x.column(k) if hasattr(x, "column") else x[:, k]


class SourceKernel:
    """One source's points for Eq. 1 and 6: points (n, d) scaled (raw with ``config``), actions (n, q),
    n >= 1; read by ``column(k)`` if they have one; ``out`` (x (max(d, MIN_ROWS), n), a (q, n), cols (n,) int32)
    the arrays to keep them in, x's rows after d set to zero.

    With the cut-off, a grid index over up to GRID_DIMS other dimensions (cells sorted by column in ``_cols``,
    ``_starts`` (cells + 1,), its row ``_grid`` (GRID_ROW,)) visits only the window's points within a radius:
    the radius beyond which every weight is 0 (the same sums), or else the cut-off's half-width (the bound
    checked per query); the first that visits at most INDEX_MAX_SHARE of the window, else none.  ``index``
    "exact", "bound" or False forces one or none."""

    def __init__(self, points: np.ndarray, actions: np.ndarray, bandwidth: float, cutoff: bool = True, *,
                 config: PolicyConfig | None = None, out: tuple[np.ndarray, ...] | None = None,
                 index: str | bool | None = None):
        x = points if hasattr(points, "column") else np.asarray(points, dtype=float)
        a = actions if hasattr(actions, "column") else np.asarray(actions, dtype=float)
        if x.ndim != 2 or x.shape[0] < 1 or a.ndim != 2 or a.shape[0] != x.shape[0]:
            raise ValueError(f"points {x.shape} and actions {a.shape} must be (n, d) and (n, q) with n >= 1")
        n, d = x.shape
        self.n, self.d, self.q, self.bandwidth = n, d, a.shape[1], float(bandwidth)
        self._cut_dim = cut_dim_of(d, config)
        if self._cut_dim >= d:
            raise ValueError(f"the cut-off dimension {self._cut_dim} must be below the points' dimension {d}")
        if config is None:
            def column(k: int) -> np.ndarray:
                return _column(x, k)
        else:
            low = np.asarray(config.obs_low)
            span = np.asarray(config.obs_high) - low

            def column(k: int) -> np.ndarray:
                return (_column(x, k) - low[k]) / span[k]  # scale(x)[:, k], the same numbers
        flags = column(self._cut_dim)  # read once: a column of a stored array is a read of the file
        order = np.argsort(flags, kind="stable") if cutoff else np.arange(n)
        xs, acts, cols = out if out is not None and len(out) == 3 else (
            *(out or (np.empty((max(d, MIN_ROWS), n)), np.empty((self.q, n)))), np.empty(n, np.int32))
        for k in range(d):
            np.take(flags if k == self._cut_dim else column(k), order, out=xs[k])
        xs[d:] = 0.0  # padding: a zero term (x - z)^2 for a zero z, the same sums
        for k in range(self.q):
            np.take(_column(a, k), order, out=acts[k])
        self._sorted(xs, acts, cols, cutoff, index)

    def _sorted(self, xs: np.ndarray, acts: np.ndarray, cols: np.ndarray, cutoff: bool, index: str | bool | None) -> None:
        """The kernel of its n points sorted by flag, in xs (rows, n), acts (q, n), cols (n,): the cut-off and the index."""
        n, d = self.n, self.d
        self._x, self._a = xs, acts  # (max(d, MIN_ROWS), n), (q, n)
        self._flags = xs[self._cut_dim]  # a row: contiguous
        self._c = -0.5 / (self.bandwidth * self.bandwidth)
        # the cut-off half-width: n e^(-delta^2 / 2h^2) <= CUTOFF_BOUND * e^_MIN_KEPT_LOG
        log_edge = math.log(CUTOFF_BOUND) + _MIN_KEPT_LOG - math.log(n)
        self._log_edge = log_edge
        self._edge = math.exp(log_edge)
        self._delta = self.bandwidth * math.sqrt(-2.0 * log_edge)
        self._cut = bool(cutoff and (self._flags[-1] - self._flags[0]) > self._delta)
        self._cols, self._grid, self._starts = cols, np.zeros(GRID_ROW), np.zeros(2, np.int64)
        self.index_share = 1.0  # the share of the window's points a query visits, estimated
        if cutoff and d > 1 and index is not False:
            self._index(d, index)

    def _moved(self, out: tuple[np.ndarray, np.ndarray, np.ndarray]) -> SourceKernel:
        """This kernel with its arrays copied into ``out`` (x, a, cols as the constructor's)."""
        k = copy.copy(self)
        for dst, src in zip(out, (self._x, self._a, self._cols)):
            dst[...] = src
        k._x, k._a, k._cols = out
        k._flags = k._x[k._cut_dim]
        return k

    def _grown(self, points: np.ndarray, actions: np.ndarray, config: PolicyConfig,
               out: tuple[np.ndarray, np.ndarray, np.ndarray]) -> SourceKernel:
        """This cut-off kernel (of raw points scaled by ``config``) with raw points (k, d), actions (k, q) appended,
        in ``out`` (x (rows, n + k), a (q, n + k), cols (n + k,)): the numbers of a kernel built of all n + k."""
        z, a = scale(points, config), np.asarray(actions, dtype=float)
        if z.shape[1:] != (self.d,) or a.shape != (len(z), self.q):
            raise ValueError(f"points {z.shape} and actions {a.shape} must be (k, {self.d}) and (k, {self.q})")
        order = np.argsort(z[:, self._cut_dim], kind="stable")
        z, a = z[order], a[order]
        # a stable sort of all n + k puts each new point after every old one of an equal flag
        at = np.searchsorted(self._flags, z[:, self._cut_dim], side="right") + np.arange(len(z))
        old = np.ones(self.n + len(z), dtype=bool)
        old[at] = False
        take = np.empty(self.n + len(z), np.int64)  # column j of the merged: column take[j] of old then new
        take[old], take[at] = np.arange(self.n), self.n + np.arange(len(z))
        xs, acts, cols = out
        for dst, was, add in ((xs, self._x, z), (acts, self._a, a)):
            for r in range(add.shape[1]):
                np.take(np.concatenate([was[r], add[:, r]]), take, out=dst[r])
        xs[self.d:] = 0.0
        k = copy.copy(self)
        k.n = self.n + len(z)
        k._sorted(xs, acts, cols, True, None)
        return k

    def _index(self, d: int, force: str | bool | None) -> None:
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        probes = self._x[:, np.unique(np.linspace(0, self.n - 1, _INDEX_PROBES).astype(np.int64))].T.copy()
        lows, highs = self._x[:d].min(axis=1), self._x[:d].max(axis=1)
        for kind, radius in (("exact", self.bandwidth * math.sqrt(-2.0 * _EXACT_LOG)), ("bound", self._delta)):
            if force not in (None, kind):
                continue
            grid = _grid(lows, highs, self._cut_dim, radius, min(INDEX_MAX_CELLS, self.n))
            grid[1] = 1.0 if kind == "exact" else 0.0
            starts = np.empty(int(np.prod(grid[6::4])) + 1, np.int64)
            jit.index_build(self._x, 0, self.n, grid, starts, self._cols)
            share = jit.index_share(self._x, 0, self._flags, self._cut, self._cut_dim, self._delta, grid, starts,
                                    self._cols, probes)
            if grid[6] * grid[10] * grid[14] > 1 and (force or share <= INDEX_MAX_SHARE):
                self._grid, self._starts, self.index_share = grid, starts, share
                return

    def predict(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictions (B, q) and log-supports max_j l_j (B,) for scaled queries (B, d)."""
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        z = np.ascontiguousarray(queries, dtype=float)
        B = z.shape[0]
        act, logs = np.empty((B, 1, self.q)), np.empty((B, 1))
        x, a = np.ascontiguousarray(self._x), np.ascontiguousarray(self._a)  # a copy only for a policy's kernel
        jit.policy_predict(x, a, self._flags, np.array([0, self.n]), self._params()[None, :], np.array([self._cut]),
                           self._grid[None, :], self._starts, self._cols, z, np.ones((B, 1), dtype=bool), CUTOFF_BOUND,
                           act, logs)
        single_blas_thread()  # after numba's first call, which loads scipy's own BLAS: limited too
        return act[:, 0], logs[:, 0]

    def _params(self) -> np.ndarray:
        return np.array([self._c, self._cut_dim, self._delta, self._log_edge, self._edge])

    @property
    def indexed(self) -> bool:
        """Whether queries visit the grid index (else the cut-off window, densely)."""
        return bool(self._grid[0] > 0)


def _grid(lows: np.ndarray, highs: np.ndarray, skip: int, radius: float, most: int) -> np.ndarray:
    """A grid row (GRID_ROW,) over the GRID_DIMS dimensions (but ``skip``) of the most cells of side about
    radius / INDEX_CELL_SPLIT within lows..highs (d,), at most ``most`` cells; unused dimensions 1 cell."""
    span = highs - lows
    cells = np.where(span > 0, np.floor(np.minimum(span * INDEX_CELL_SPLIT / radius, 1e9)), 1.0).clip(1.0)
    cells[skip] = 0.0
    dims = [int(k) for k in np.argsort(-cells, kind="stable")[:GRID_DIMS] if cells[k] > 1]
    m = np.array([cells[k] for k in dims])
    while m.size and np.prod(m) > max(most, 1):
        m = np.maximum(np.floor(m * (max(most, 1) / np.prod(m)) ** (1 / m.size)), 1.0)
    grid = np.zeros(GRID_ROW)
    grid[0] = radius
    for g in range(GRID_DIMS):
        k, mk = (dims[g], m[g]) if g < len(dims) else (0, 1.0)
        grid[3 + 4 * g: 7 + 4 * g] = (k, lows[k], span[k] / mk if mk > 1 else 1.0, mk)
    return grid


def kernel_regression(
    queries: np.ndarray, points: np.ndarray, actions: np.ndarray, bandwidth: float, cutoff: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 1 of queries (B, d) on points (n, d), actions (n, q): predictions (B, q), log-supports (B,)."""
    return SourceKernel(points, actions, bandwidth, cutoff=cutoff).predict(queries)


class KernelPolicy:
    """The DWL policy over named sources: ``sources`` maps a name to (obs (n, d), act (n, q)), in ``names`` order;
    without any point, d is the config's and q an empty source's (n = 0, 2-D) or 1."""

    def __init__(self, config: PolicyConfig, sources: dict[str, tuple[np.ndarray, np.ndarray]]):
        self.config = config
        self.names: tuple[str, ...] = tuple(sources)
        dims = {(np.shape(o)[1:], np.shape(a)[1:]) for o, a in sources.values() if len(o)}
        if len(dims) > 1:
            raise ValueError(f"every source's points must have the same dimensions, got {sorted(dims)}")
        empty = [np.shape(a)[1:] for _, a in sources.values() if np.ndim(a) == 2]
        (dx, da), = dims or {((config.dim,), empty[0] if empty else (1,))}
        d, q = (dx[0] if len(dx) == 1 else 0), (da[0] if len(da) == 1 else 0)  # else SourceKernel refuses them
        if dims and d != config.dim:
            raise ValueError(f"the points have {d} observation dimensions but the policy's scaling has {config.dim}")
        self.d, self.q = d, q
        self._allocate([len(o) for o, _ in sources.values()], d, q)
        self._kernels = [SourceKernel(o, a, config.bandwidth, config=config, out=self._out(i)) if len(o) else None
                         for i, (o, a) in enumerate(sources.values())]
        self._gather()

    def _allocate(self, sizes: Sequence[int], d: int, q: int) -> None:
        # the sources side by side, for one compiled call a step (jit.policy_predict); a source without data is
        # empty.  The points are kept once: each source's kernel holds views of these arrays.
        self._offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._x_all = np.empty((max(d, MIN_ROWS), self._offsets[-1]))  # padded as SourceKernel says
        self._a_all = np.empty((q, self._offsets[-1]))
        self._cols_all = np.empty(self._offsets[-1], np.int32)  # each source's grid index: its columns by cell

    def _out(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lo, hi = self._offsets[i], self._offsets[i + 1]
        return self._x_all[:, lo:hi], self._a_all[:, lo:hi], self._cols_all[lo:hi]

    def _gather(self) -> None:
        ks = [k for k in self._kernels if k is not None]
        self._flags_all = self._x_all[ks[0]._cut_dim] if ks else np.zeros(0)  # each kernel's flags, side by side
        self._params = np.array([np.zeros(5) if k is None else k._params() for k in self._kernels]).reshape(-1, 5)
        self._cuts = np.array([k is not None and k._cut for k in self._kernels], dtype=bool)
        # the grid rows (m, GRID_ROW), each pointing (column 2) at its cells' starts, side by side in _starts_all
        starts = [np.zeros(2, np.int64) if k is None else k._starts for k in self._kernels]
        self._starts_all = np.concatenate(starts or [np.zeros(2, np.int64)])
        self._grids = np.array([np.zeros(GRID_ROW) if k is None else k._grid for k in self._kernels]).reshape(-1, GRID_ROW)
        self._grids[:, 2] = np.concatenate([[0], np.cumsum([len(s) for s in starts])])[:-1]

    @property
    def sizes(self) -> dict[str, int]:
        """Each source's number of points, in ``names`` order."""
        return dict(zip(self.names, map(int, np.diff(self._offsets))))

    def extended(self, new: dict[str, tuple[np.ndarray, np.ndarray]]) -> KernelPolicy:
        """This policy with new points (obs (k, d), act (k, q)) appended to sources, a name it lacks a new source
        after its own (in ``new``'s order): the numbers of ``KernelPolicy`` of the points concatenated.  A
        source without new points keeps its order and index; a grown one merges its new points in."""
        names = self.names + tuple(n for n in new if n not in self.names)
        grow = {n: v for n, v in new.items() if len(v[0])}
        if not any(k is not None for k in self._kernels):
            return KernelPolicy(self.config, {n: grow.get(n, (np.zeros((0, self.d)), np.zeros((0, self.q))))
                                              for n in names})
        sizes = [n + len(grow[name][0]) if name in grow else n for name, n in
                 zip(names, [*np.diff(self._offsets), *[0] * (len(names) - len(self.names))])]
        ks = [k for k in self._kernels if k is not None]
        out = KernelPolicy.__new__(KernelPolicy)
        out.config, out.names, out.d, out.q = self.config, names, self.d, self.q
        out._allocate(sizes, ks[0].d, ks[0].q)
        kernels = []
        for i, name in enumerate(names):
            old = self._kernels[i] if i < len(self._kernels) else None
            if old is None:
                o, a = grow.get(name, ((), ()))
                kernels.append(SourceKernel(o, a, self.config.bandwidth, config=self.config, out=out._out(i))
                               if len(o) else None)
            else:
                kernels.append(old._grown(*grow[name], self.config, out._out(i)) if name in grow else
                               old._moved(out._out(i)))
        out._kernels = kernels
        out._gather()
        return out

    @property
    def has_data(self) -> np.ndarray:
        """(m,) bool: which sources have at least one point."""
        return np.array([k is not None for k in self._kernels], dtype=bool)

    def predict(self, obs: np.ndarray, need: np.ndarray | None = None) -> SourcePrediction:
        """Every source's prediction for observations (B, d); ``need`` (B, m) bool: the pairs to compute
        (default all; the others as a source without data)."""
        zq = np.ascontiguousarray(scale(np.atleast_2d(obs), self.config))
        B, m = zq.shape[0], len(self.names)
        act = np.zeros((B, m, self._a_all.shape[0]))
        logs = np.full((B, m), -np.inf)
        if m:
            from dwl_cli.core import jit  # lazy: start-up time (numba)

            has = self.has_data
            pairs = np.broadcast_to(has, (B, m)) if need is None else (need & has)
            jit.policy_predict(self._x_all, self._a_all, self._flags_all, self._offsets, self._params, self._cuts,
                               self._grids, self._starts_all, self._cols_all, zq, np.ascontiguousarray(pairs),
                               CUTOFF_BOUND, act, logs)
            single_blas_thread()
        return SourcePrediction(act, logs)


NO_SOURCE = "no source has both data and a weight"


def selection_probabilities(log_weights: np.ndarray, log_support: np.ndarray) -> np.ndarray:
    """p (B, m), Eq. 6 in log space: log_weights (m,) or (B, m) (-inf: no weight), log_support (B, m)."""
    from dwl_cli.core import jit  # lazy: start-up time (numba)

    log_support = np.ascontiguousarray(log_support, dtype=float)
    lw = np.ascontiguousarray(np.broadcast_to(np.asarray(log_weights, dtype=float), log_support.shape))
    p = np.empty(log_support.shape)
    if not jit.selection(lw, log_support, p):
        raise ValueError(NO_SOURCE)
    return p


class DwlDriver:
    """Drives a batch with the DWL policy: each draw from q(z) = (1 - gamma) p(z) + gamma / m' as
    ``selection`` says; ``lean``: between draws only the held source is computed; ``trust[b]``: robot b's
    state-dependent log-weights.  Afterwards ``chosen[b]`` (k,) int16, ``probs[b]`` (k, m) p(z_t)."""

    _CHUNK = 256

    def __init__(self, policy: KernelPolicy, log_weights: np.ndarray, rngs: list[np.random.Generator],
                 selection: SourceSelection = STEP, lean: bool = False, trust: Sequence[Any] | None = None):
        self.policy = policy
        self.trust = None if trust is None else list(trust)  # per robot: a state-dependent trust, or None
        self._trust_lw = None if trust is None else np.zeros((len(rngs), len(policy.names)))
        # per robot, the index of its trust among the distinct ones (-1: none): grouped once, not at every draw
        self._trusts = list({id(x): x for x in self.trust or () if x is not None}.values())
        index = {id(x): k for k, x in enumerate(self._trusts)}
        self._group = np.array([index.get(id(x), -1) for x in self.trust or ()], dtype=np.int64)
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
        self._obs_low = np.asarray(policy.config.obs_low, dtype=float)  # for jit.drive's scaling
        self._obs_high = np.asarray(policy.config.obs_high, dtype=float)

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc) -> np.ndarray:
        ix = slice(None) if len(rows) == len(self.rngs) else rows  # every robot of the batch: a slice, cheaper
        hold, gamma = self.selection.hold, self.selection.gamma
        decide = (t == 0) if hold == 0 else (t % hold == 0)
        need = self._need[ix]
        if self.lean and not decide:  # only the held source acts: compute its prediction alone
            need = np.zeros_like(need)
            need[np.arange(len(rows)), self._held[ix]] = True
        if t % self._CHUNK == 0:
            for b in rows:
                self._u[b] = self.rngs[b].random(self._CHUNK)
        if t >= len(self._pick):
            self._pick = np.concatenate([self._pick, np.zeros_like(self._pick)])
            self._p = np.concatenate([self._p, np.zeros_like(self._p)])
        u = self._u[ix, t % self._CHUNK]
        lw = self.log_weights[ix]
        if self.trust is not None:  # the state-dependent weights at the draw, kept until the next one
            if decide:
                self._trust_lw[ix] = self._trusted(rows, obs, lw)
            lw = self._trust_lw[ix]
        greedy = decide and self.selection.greedy
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        pol = self.policy
        held = self._held if isinstance(ix, slice) else self._held[ix]  # every robot: drawn in place
        p, a = np.empty((len(rows), len(pol.names))), np.empty((len(rows), pol._a_all.shape[0]))
        ok = jit.drive(np.ascontiguousarray(obs, dtype=float), self._obs_low, self._obs_high, pol._x_all,
                       pol._a_all, pol._flags_all, pol._offsets, pol._params, pol._cuts, pol._grids, pol._starts_all,
                       pol._cols_all, np.ascontiguousarray(need), CUTOFF_BOUND, np.ascontiguousarray(lw),
                       np.ascontiguousarray(self._need[ix]), np.ascontiguousarray(u), float(gamma), bool(decide),
                       bool(greedy), held, p, a)
        single_blas_thread()
        if not ok:
            raise ValueError(NO_SOURCE)
        if held is not self._held:
            self._held[ix] = held
        self._pick[t, ix] = self._held[ix]
        self._p[t, ix] = p
        self._steps[ix] += 1
        return a

    def compiled_parts(self) -> list[tuple[int, DwlDriver]]:
        """The drivers of the compiled episode (:func:`dwl_cli.core.sim.simulate`): this one, from row 0."""
        return [(0, self)]

    @property
    def size(self) -> int:
        return len(self.rngs)

    @property
    def trusted(self) -> bool:
        return self.trust is not None

    @property
    def chunk(self) -> int:
        """The steps whose draws are made at a time (the same numbers whatever it is)."""
        return self._CHUNK

    def next_decision(self, t: int) -> int:
        """The first step after t at which a source is drawn (the last step + 1 if none)."""
        hold = self.selection.hold
        return np.iinfo(np.int64).max if hold == 0 else (t // hold + 1) * hold

    def decides(self, t: int) -> bool:
        hold = self.selection.hold
        return (t == 0) if hold == 0 else (t % hold == 0)

    def begin_chunk(self, rows: np.ndarray, t: int) -> None:
        """At step t (a multiple of :attr:`chunk`): the next draws of robots ``rows`` (b,), room for the steps."""
        for b in rows:
            self._u[b] = self.rngs[b].random(self._CHUNK)
        while t + self._CHUNK > len(self._pick):
            self._pick = np.concatenate([self._pick, np.zeros_like(self._pick)])
            self._p = np.concatenate([self._p, np.zeros_like(self._p)])

    def set_trust(self, rows: np.ndarray, obs: np.ndarray) -> None:
        """At a draw: robots ``rows`` (b,)' state-dependent log-weights at observations obs (b, d)."""
        self._trust_lw[rows] = self._trusted(rows, obs, self.log_weights[rows])

    def advance(self, sim: Any, first: int, rows: tuple[int, int], t0: int, t1: int) -> None:
        """Steps t0..t1-1 of the running robots of simulator rows ``rows`` (b0, b1), this driver's from ``first``,
        in one compiled loop (``sim``: :class:`dwl_cli.core.sim.EpisodeArrays`)."""
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        pol, sel = self.policy, self.selection
        lw = self.log_weights if self.trust is None else self._trust_lw
        selection = np.array([sel.hold, sel.gamma, self.lean, sel.greedy], dtype=float)
        rc = jit.episode(sim.state, sim.noise, sim.steps, sim.code, sim.prog, sim.rec, sim.col, sim.rec_t0,
                         sim.robot, sim.rad, sim.seg, sim.arc, sim.table, pol._x_all, pol._a_all, pol._flags_all,
                         pol._offsets, pol._params, pol._cuts, pol._grids, pol._starts_all, pol._cols_all,
                         self._obs_low, self._obs_high, CUTOFF_BOUND, lw,
                         self._need, self._u, selection, self._held, self._pick, self._p, first, rows[0], rows[1],
                         t0, t1)
        single_blas_thread()
        if rc == jit.NO_SOURCE:
            raise ValueError(NO_SOURCE)
        self._steps[rows[0] - first : rows[1] - first] = sim.steps[rows[0] : rows[1]]

    def _trusted(self, rows: np.ndarray, obs: np.ndarray, lw: np.ndarray) -> np.ndarray:
        z = scale(np.atleast_2d(obs), self.policy.config)
        out = np.array(lw, dtype=float)
        group = self._group[rows]
        for k in np.unique(group[group >= 0]):
            sel = np.flatnonzero(group == k)
            out[sel] = np.where(np.isfinite(lw[sel]), self._trusts[k].log_weights(z[sel]), -np.inf)
        return out

    @property
    def chosen(self) -> list[np.ndarray]:
        """Per robot, the source chosen at each of its steps: (k,) int16."""
        return [self._pick[: k, b].copy() for b, k in enumerate(self._steps)]

    @property
    def probs(self) -> list[np.ndarray]:
        """Per robot, p(z_t) at each of its steps: (k, m) float64."""
        return [self._p[: k, b].copy() for b, k in enumerate(self._steps)]

    def _mixed(self, p: np.ndarray, avail: np.ndarray) -> np.ndarray:
        g = self.selection.gamma
        return (1 - g) * p + g * avail / avail.sum(axis=1, keepdims=True)

    @property
    def decision_probs(self) -> list[np.ndarray]:
        """Per robot, the q(z) (k, m) of the draw that chose each step's source."""
        hold, out = self.selection.hold, []
        for b, k in enumerate(self._steps):
            t = np.arange(k)
            p = self._p[(np.zeros(k, dtype=np.int64) if hold == 0 else t - t % hold), b]
            out.append(self._mixed(p, np.broadcast_to(self._need[b], p.shape)) if self.selection.gamma > 0 else p)
        return out


class GroupedDriver:
    """Drives one batch whose consecutive rows belong to several :class:`DwlDriver` s, each as if alone."""

    def __init__(self, drivers: Sequence[DwlDriver]):
        self.drivers = list(drivers)
        sizes = [len(d.rngs) for d in self.drivers]
        self._offset = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._group = np.repeat(np.arange(len(sizes)), sizes)

    def compiled_parts(self) -> list[tuple[int, DwlDriver]]:
        return [(int(off), d) for off, d in zip(self._offset, self.drivers)]

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc) -> np.ndarray:
        out = np.empty((len(rows), self.drivers[0].policy.q))
        group = self._group[rows]
        for k, drv in enumerate(self.drivers):
            sel = np.flatnonzero(group == k)
            if sel.size:
                mine = None if state is None else state[sel]  # a stepped domain has no racetrack state
                out[sel] = drv.act(rows[sel] - self._offset[k], t, obs[sel], mine, None)
        return out
