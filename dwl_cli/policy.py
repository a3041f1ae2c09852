"""Per-source kernel regression, source support and source selection (paper Eq. 1 and 6).

For a query z and a source i with points (z_j, a_j):

* log-kernel  l_j = -||S (z_j - z)||^2 / (2 h^2), S scaling each observation
  dimension to [0, 1] by the policy's fixed bounds, h the bandwidth;
* prediction  a_i(z) = sum_j softmax(l)_j a_j  (Eq. 1, Nadaraya-Watson), computed
  as a log-sum-exp with the largest log-kernel subtracted, so that far from all
  data it tends to the nearest point's action and is never 0/0;
* support     log support_i(z) = max_j l_j  (the kernel of the nearest point: the
  paper's "min_j h_j" of Eq. 6);
* selection   p_i(z) = w_i support_i(z) / sum_k w_k support_k(z), evaluated
  in log space (log w_i + log support_i, softmax over i).  A source with no data
  or weight 0 (log w = -inf) is never selected.

Points are processed in blocks of at most ``block`` columns so that the
temporaries stay bounded whatever the size of a source.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from dwl_cli.config import PolicyConfig

BLOCK = 8192

# One BLAS thread: how BLAS splits a product between threads changes its rounding,
# and dwl's parallelism is over processes (--workers, Dask, shards), not threads.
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


def kernel_regression(
    queries: np.ndarray, points: np.ndarray, actions: np.ndarray, bandwidth: float, block: int = BLOCK
) -> tuple[np.ndarray, np.ndarray]:
    """Nadaraya-Watson regression with a Gaussian kernel, in scaled coordinates.

    queries: (B, d), points: (n, d) with n >= 1, actions: (n, q).
    Returns the predictions (B, q) and the log-support max_j l_j (B,).

    l_j = -||x_j - z||^2 / (2h^2) = (z.x_j - ||x_j||^2 / 2) / h^2 - ||z||^2 / (2h^2); the
    last term is the same for every j, so the weights are computed from the
    first and it is added back only to the support.  Temporaries are (B, block)
    at most.  A query's result is the same to the last bit whatever else is in
    the batch: its distance products are one single-threaded BLAS matrix-vector
    product of its own (a matrix-matrix product rounds an element differently
    with the matrix's size), and the weighted sums are einsum loops, row by row.
    """
    q = np.asarray(queries, dtype=float)
    B = q.shape[0]
    inv = 1.0 / (bandwidth * bandwidth)
    half_qq = 0.5 * np.einsum("ij,ij->i", q, q) * inv
    qs = q * inv
    run_max = np.full(B, -np.inf)
    run_sum = np.zeros(B)
    run_act = np.zeros((B, actions.shape[1]))
    for lo in range(0, points.shape[0], block):
        x = points[lo : lo + block]
        g = np.empty((B, x.shape[0]))
        for b in range(B):  # one matrix-vector product per query: its rounding cannot depend on the others
            np.dot(x, qs[b], out=g[b])
        g -= 0.5 * inv * np.einsum("ij,ij->i", x, x)
        m = g.max(axis=1)
        new_max = np.maximum(run_max, m)
        shrink = np.exp(run_max - new_max)
        g -= new_max[:, None]
        np.exp(g, out=g)
        run_sum = run_sum * shrink + g.sum(axis=1)
        weighted = [np.einsum("ij,j->i", g, np.ascontiguousarray(actions[lo : lo + block, k])) for k in range(actions.shape[1])]
        run_act = run_act * shrink[:, None] + np.column_stack(weighted)
        run_max = new_max
    return run_act / run_sum[:, None], np.minimum(run_max - half_qq, 0.0)


class KernelPolicy:
    """The DWL policy over named sources, fit once and queried for batches.

    ``sources`` maps a source name to (obs (n, 5), act (n, 2)); the order of the
    names is the order of every per-source axis (``names``).
    """

    def __init__(self, config: PolicyConfig, sources: dict[str, tuple[np.ndarray, np.ndarray]]):
        self.config = config
        self.names: tuple[str, ...] = tuple(sources)
        self._points = [scale(o, config) if len(o) else None for o, _ in sources.values()]
        self._actions = [np.asarray(a, dtype=float) for _, a in sources.values()]

    @property
    def has_data(self) -> np.ndarray:
        """(m,) bool: which sources have at least one point."""
        return np.array([p is not None for p in self._points], dtype=bool)

    def predict(self, obs: np.ndarray) -> SourcePrediction:
        """Every source's prediction and support for observations (B, 5)."""
        zq = scale(np.atleast_2d(obs), self.config)
        B, m = zq.shape[0], len(self.names)
        act = np.zeros((B, m, 2))
        logs = np.full((B, m), -np.inf)
        for i, (x, a) in enumerate(zip(self._points, self._actions)):
            if x is not None:
                act[:, i], logs[:, i] = kernel_regression(zq, x, a, self.config.bandwidth)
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
    """

    _CHUNK = 256

    def __init__(self, policy: KernelPolicy, log_weights: np.ndarray, rngs: list[np.random.Generator]):
        self.policy = policy
        B, m = len(rngs), len(policy.names)
        lw = np.broadcast_to(np.asarray(log_weights, dtype=float), (B, m))
        self.log_weights = np.where(policy.has_data[None, :], lw, -np.inf)  # (B, m): one row per robot
        self.rngs = rngs
        self._u = np.zeros((B, self._CHUNK))
        self._pick = np.zeros((self._CHUNK, B), dtype=np.int16)  # (steps so far, B), grown as needed
        self._p = np.zeros((self._CHUNK, B, m))
        self._steps = np.zeros(B, dtype=np.int64)

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: np.ndarray, loc) -> np.ndarray:
        pred = self.policy.predict(obs)
        p = selection_probabilities(self.log_weights[rows], pred.log_support)
        if t % self._CHUNK == 0:
            for b in rows:
                self._u[b] = self.rngs[b].random(self._CHUNK)
        if t >= len(self._pick):
            self._pick = np.concatenate([self._pick, np.zeros_like(self._pick)])
            self._p = np.concatenate([self._p, np.zeros_like(self._p)])
        u = self._u[rows, t % self._CHUNK]
        pick = np.minimum((np.cumsum(p, axis=1) < u[:, None]).sum(axis=1), p.shape[1] - 1)
        self._pick[t, rows] = pick
        self._p[t, rows] = p
        self._steps[rows] += 1
        return pred.act[np.arange(len(rows)), pick]

    @property
    def chosen(self) -> list[np.ndarray]:
        """Per robot, the source chosen at each of its steps: (k,) int16."""
        return [self._pick[: k, b].copy() for b, k in enumerate(self._steps)]

    @property
    def probs(self) -> list[np.ndarray]:
        """Per robot, p(z_t) at each of its steps: (k, m) float64."""
        return [self._p[: k, b].copy() for b, k in enumerate(self._steps)]
