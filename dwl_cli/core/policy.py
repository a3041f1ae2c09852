"""Per-source kernel regression, source support and source selection (paper Eq. 1 and 6).

For a query z and a source i with points (z_j, a_j), S scaling each observation dimension to [0, 1]:

* log-kernel  l_j = -||S (z_j - z)||^2 / (2 h^2), h the bandwidth;
* prediction  a_i(z) = sum_j softmax(l)_j a_j  (Eq. 1, Nadaraya-Watson), the weights taken relative
  to the nearest point's when it is below e^-600 (never 0/0);
* support     log support_i(z) = max_j l_j  (Eq. 6's "min_j h_j");
* selection   p_i(z) = softmax_i(log w_i + log support_i); a source without data or weight is never chosen.

The sums run in :mod:`dwl_cli.core.jit`.  A cut-off on the border-side flag skips points whose
total kernel mass is below ``CUTOFF_BOUND`` times the mass kept (a prediction then differs from the
dense one by at most ``CUTOFF_BOUND`` x the actions' range; the log-support is the dense one).  A
query's numbers depend on its own points alone, not on the rest of its batch.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.selection import STEP, SourceSelection

CUTOFF_BOUND = 1e-12
"""The cut-off neglects at most this fraction of a query's kernel mass."""
FLAG_DIM = 4
"""The observation dimension the cut-off sorts a source by (the border-side flag)."""
_MIN_KEPT_LOG = math.log(1e-3)  # the cut-off is sized for queries whose kept mass is at least this


@functools.cache
def single_blas_thread() -> None:
    """Limit BLAS to one thread, process-wide, once: its rounding depends on the threads (first computation)."""
    from threadpoolctl import (
        threadpool_limits,  # lazy: start-up time, and no process-wide change at import
    )

    threadpool_limits(limits=1, user_api="blas")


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


def _column(x: Any, k: int) -> np.ndarray:
    """Column ``k`` of an (n, d) array, or of an object read a column at a time (``column(k)``)."""
    return x.column(k) if hasattr(x, "column") else x[:, k]


class SourceKernel:
    """One source's points, prepared for Eq. 1 and Eq. 6 queries in batches.

    points: (n, d) float64 scaled observations, n >= 1; actions: (n, q) float64.  Kept sorted by
    the flag (stable), by dimension: x (d, n), a (q, n); c = -1 / (2 h^2) the log-kernel's factor.

    For :class:`KernelPolicy`, which keeps one copy of the points (a big store's points are most of
    its memory): ``config`` says the points are raw observations, scaled here one dimension at a time
    (:func:`scale`'s numbers, without a scaled (n, d) copy), and ``out`` (x (d, n), a (q, n)) are the
    arrays to keep the sorted points in (views of the policy's side-by-side arrays).  ``points`` and
    ``actions`` may also be read a column at a time: any object with ``shape`` (n, d) and ``column(k)``
    -> (n,) float64, so that the policy's copy is the only one.
    """

    def __init__(self, points: np.ndarray, actions: np.ndarray, bandwidth: float, cutoff: bool = True, *,
                 config: PolicyConfig | None = None, out: tuple[np.ndarray, np.ndarray] | None = None):
        x = points if hasattr(points, "column") else np.asarray(points, dtype=float)
        a = actions if hasattr(actions, "column") else np.asarray(actions, dtype=float)
        if x.ndim != 2 or x.shape[0] < 1 or a.ndim != 2 or a.shape[0] != x.shape[0]:
            raise ValueError(f"points {x.shape} and actions {a.shape} must be (n, d) and (n, q) with n >= 1")
        n, d = x.shape
        self.n, self.q, self.bandwidth = n, a.shape[1], float(bandwidth)
        self._cut_dim = FLAG_DIM if d > FLAG_DIM else d - 1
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
        xs, acts = out if out is not None else (np.empty((d, n)), np.empty((self.q, n)))
        for k in range(d):
            np.take(flags if k == self._cut_dim else column(k), order, out=xs[k])
        for k in range(self.q):
            np.take(_column(a, k), order, out=acts[k])
        self._x, self._a = xs, acts  # (d, n), (q, n)
        self._flags = xs[self._cut_dim]  # a row: contiguous
        self._c = -0.5 / (self.bandwidth * self.bandwidth)
        # the cut-off half-width: n e^(-delta^2 / 2h^2) <= CUTOFF_BOUND * e^_MIN_KEPT_LOG
        log_edge = math.log(CUTOFF_BOUND) + _MIN_KEPT_LOG - math.log(n)
        self._log_edge = log_edge
        self._edge = math.exp(log_edge)
        self._delta = self.bandwidth * math.sqrt(-2.0 * log_edge)
        self._cut = bool(cutoff and (self._flags[-1] - self._flags[0]) > self._delta)

    def predict(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictions (B, q) and log-supports max_j l_j (B,) for scaled queries (B, d)."""
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        z = np.ascontiguousarray(queries, dtype=float)
        B = z.shape[0]
        act, logs = np.empty((B, 1, self.q)), np.empty((B, 1))
        x, a = np.ascontiguousarray(self._x), np.ascontiguousarray(self._a)  # a copy only for a policy's kernel
        jit.policy_predict(x, a, self._flags, np.array([0, self.n]), self._params()[None, :], np.array([self._cut]), z,
                           np.ones((B, 1), dtype=bool), CUTOFF_BOUND, act, logs)
        single_blas_thread()  # after numba's first call, which loads scipy's own BLAS: limited too
        return act[:, 0], logs[:, 0]

    def _params(self) -> np.ndarray:
        """(5,) float64: c, the flag's dimension, the cut-off's delta, log_edge and edge (jit.policy_predict's row)."""
        return np.array([self._c, self._cut_dim, self._delta, self._log_edge, self._edge])


def kernel_regression(
    queries: np.ndarray, points: np.ndarray, actions: np.ndarray, bandwidth: float, cutoff: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Nadaraya-Watson regression with a Gaussian kernel, in scaled coordinates.

    queries: (B, d), points: (n, d) with n >= 1, actions: (n, q).
    Returns the predictions (B, q) and the log-support max_j l_j (B,).
    ``cutoff=False`` is the dense reference; with the cut-off a prediction is
    within CUTOFF_BOUND x the actions' range of it.  See :class:`SourceKernel`.
    """
    return SourceKernel(points, actions, bandwidth, cutoff=cutoff).predict(queries)


class KernelPolicy:
    """The DWL policy over named sources, fit once and queried for batches.

    ``sources`` maps a source name to (obs (n, 5), act (n, 2)); the order of the
    names is the order of every per-source axis (``names``).
    """

    def __init__(self, config: PolicyConfig, sources: dict[str, tuple[np.ndarray, np.ndarray]]):
        self.config = config
        self.names: tuple[str, ...] = tuple(sources)
        # the sources side by side, for one compiled call a step (jit.policy_predict); a source without data is
        # empty.  The points are kept once: each source's kernel holds views of these arrays.
        sizes = [len(o) for o, _ in sources.values()]
        dims = {(np.shape(o)[1:], np.shape(a)[1:]) for o, a in sources.values() if len(o)}
        if len(dims) > 1:
            raise ValueError(f"every source's points must have the same dimensions, got {sorted(dims)}")
        (dx, da), = dims or {((5,), (2,))}
        d, q = (dx[0] if len(dx) == 1 else 0), (da[0] if len(da) == 1 else 0)  # else SourceKernel refuses them
        self._offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._x_all, self._a_all = np.empty((d, self._offsets[-1])), np.empty((q, self._offsets[-1]))
        self._kernels = [SourceKernel(o, a, config.bandwidth, config=config,
                                      out=(self._x_all[:, lo:hi], self._a_all[:, lo:hi])) if len(o) else None
                         for (o, a), lo, hi in zip(sources.values(), self._offsets[:-1], self._offsets[1:])]
        ks = [k for k in self._kernels if k is not None]
        self._flags_all = self._x_all[ks[0]._cut_dim] if ks else np.zeros(0)  # each kernel's flags, side by side
        self._params = np.array([np.zeros(5) if k is None else k._params() for k in self._kernels]).reshape(-1, 5)
        self._cuts = np.array([k is not None and k._cut for k in self._kernels], dtype=bool)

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
        zq = np.ascontiguousarray(scale(np.atleast_2d(obs), self.config))
        B, m = zq.shape[0], len(self.names)
        act = np.zeros((B, m, self._a_all.shape[0]))
        logs = np.full((B, m), -np.inf)
        if m:
            from dwl_cli.core import jit  # lazy: start-up time (numba)

            has = self.has_data
            pairs = np.broadcast_to(has, (B, m)) if need is None else (need & has)
            jit.policy_predict(self._x_all, self._a_all, self._flags_all, self._offsets, self._params, self._cuts, zq,
                               np.ascontiguousarray(pairs), CUTOFF_BOUND, act, logs)
            single_blas_thread()
        return SourcePrediction(act, logs)


NO_SOURCE = "no source has both data and a weight"


def selection_probabilities(log_weights: np.ndarray, log_support: np.ndarray) -> np.ndarray:
    """p_i(z) = w_i support_i / sum_k w_k support_k (Eq. 6, normalised), in log space.

    log_weights: (m,) or (B, m) float64 (-inf for a source without weight);
    log_support: (B, m) float64.  Returns (B, m) float64 rows summing to 1.
    """
    from dwl_cli.core import jit  # lazy: start-up time (numba)

    log_support = np.ascontiguousarray(log_support, dtype=float)
    lw = np.ascontiguousarray(np.broadcast_to(np.asarray(log_weights, dtype=float), log_support.shape))
    p = np.empty(log_support.shape)
    if not jit.selection(lw, log_support, p):
        raise ValueError(NO_SOURCE)
    return p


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
    ``trust[b]``: robot b's state-dependent log-weights (``log_weights(z)``, :mod:`dwl_cli.core.rules.local`),
    evaluated at each draw and kept until the next, in place of ``log_weights`` where a source has data.
    """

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
        args = (np.ascontiguousarray(obs, dtype=float), self._obs_low, self._obs_high, pol._x_all,
                pol._a_all, pol._flags_all, pol._offsets, pol._params, pol._cuts, np.ascontiguousarray(need),
                CUTOFF_BOUND, np.ascontiguousarray(lw), np.ascontiguousarray(self._need[ix]),
                np.ascontiguousarray(u), float(gamma))
        ok = jit.drive(*args, bool(decide and not greedy), held, p, a)
        if ok and greedy:  # p first, then the most probable source's action
            held[:] = np.argmax(p, axis=1)
            ok = jit.drive(*args, False, held, p, a)
        single_blas_thread()
        if not ok:
            raise ValueError(NO_SOURCE)
        if held is not self._held:
            self._held[ix] = held
        self._pick[t, ix] = self._held[ix]
        self._p[t, ix] = p
        self._steps[ix] += 1
        return a

    def _trusted(self, rows: np.ndarray, obs: np.ndarray, lw: np.ndarray) -> np.ndarray:
        """The log-weights (len(rows), m) at these observations: each robot's trust's where it has one."""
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
