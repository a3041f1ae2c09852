"""Leave-one-out kernel sums, by which ``noise-em`` and ``dwbc`` predict actions: for the N stacked points and
each source i, over its points k not left out with j (:func:`dwl_cli.core.bandwidth.left_out`), with
l_jk = -||S z_j - S z_k||^2 / (2 h^2): c_ji = max l_jk, mass_ji = sum e^(l_jk - c_ji), act_sum_ji = sum e^(l_jk - c_ji) a_k / s."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from dwl_cli.core.bandwidth import left_out, point_labels, window_of
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.policy import scale
from dwl_cli.core.progress import Progress
from dwl_cli.experiments.weighing.base import SourceData

_BLOCK_VALUES = 1 << 19  # kernel values computed at a time (4 MiB per temporary)


@dataclass(frozen=True)
class KernelSums:
    """owner (N,) int64; x (N, 5) and act (N, 2) scaled; log_top, mass (N, m), act_sum (N, m, 2) (module docstring)."""

    owner: np.ndarray
    x: np.ndarray
    act: np.ndarray
    log_top: np.ndarray
    mass: np.ndarray
    act_sum: np.ndarray

    def pooled(self, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(prediction (N, 2), ok (N,) bool): each point predicted from every source's kept points, source i's
        weighted by ``weights[i]``; ok is False where no kept point has weight."""
        w = np.asarray(weights, dtype=float)
        lt = np.where(w[None, :] > 0, self.log_top, -np.inf)
        top = lt.max(axis=1)
        ok = np.isfinite(top)
        rel = np.zeros_like(lt)
        rel[ok] = np.exp(lt[ok] - top[ok, None]) * w[None, :]  # (N, m), 0 for a source without kept points
        den = (rel * self.mass).sum(axis=1)
        num = np.einsum("jm,jmq->jq", rel, self.act_sum)
        pred = np.zeros_like(self.act)
        pred[ok] = num[ok] / den[ok, None]
        return pred, ok

    def of_source(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(prediction (N, 2), ok (N,)): each point predicted by source i's kept points alone (Eq. 1)."""
        ok = np.isfinite(self.log_top[:, i])
        pred = np.zeros_like(self.act)
        pred[ok] = self.act_sum[ok, i] / self.mass[ok, i, None]
        return pred, ok


def loo_kernel_sums(names: Sequence[str], sources: Mapping[str, SourceData], config: PolicyConfig,
                    act_scale: Sequence[float], progress: Progress | None = None) -> KernelSums:
    """The sums of every point against every source's kept points (module docstring); ``progress(rows done, rows)``."""
    s = np.asarray(act_scale, dtype=float)
    xs = [scale(sources[n].obs, config) for n in names]
    acts = [np.asarray(sources[n].act, dtype=float) / s for n in names]
    labels = [point_labels(sources[n].n, sources[n].runs, sources[n].steps) for n in names]
    windows = [window_of(sources[n].runs) for n in names]
    owner = np.concatenate([np.full(len(x), i, np.int64) for i, x in enumerate(xs)])
    x_all, a_all = np.concatenate(xs), np.concatenate(acts)
    g_all = np.concatenate([g for g, _ in labels])
    t_all = np.concatenate([t for _, t in labels])
    N, m = len(x_all), len(names)
    c = -0.5 / config.bandwidth ** 2
    log_top, mass, act_sum = np.full((N, m), -np.inf), np.zeros((N, m)), np.zeros((N, m, a_all.shape[1]))
    sq = np.einsum("ij,ij->i", x_all, x_all)
    for i, (xr, ar, (gr, tr)) in enumerate(zip(xs, acts, labels)):
        sqr = np.einsum("ij,ij->i", xr, xr)
        block = max(1, _BLOCK_VALUES // max(1, len(xr)))
        for lo in range(0, N, block):
            q = np.arange(lo, min(N, lo + block))
            d2 = np.maximum(sq[q, None] + sqr[None, :] - 2.0 * (x_all[q] @ xr.T), 0.0)
            own = owner[q] == i
            if own.any():
                d2[own] = np.where(left_out(g_all[q][own], t_all[q][own], gr, tr, windows[i]), np.inf, d2[own])
            l = c * d2  # noqa: E741 - the module docstring's l_jk
            top = l.max(axis=1)
            kept = np.isfinite(top)
            e = np.zeros_like(l)
            e[kept] = np.exp(l[kept] - top[kept, None])
            log_top[q, i] = top
            mass[q, i] = e.sum(axis=1)
            act_sum[q, i] = e @ ar
            if progress:
                progress(i * N + q[-1] + 1, m * N)
    return KernelSums(owner, x_all, a_all, log_top, mass, act_sum)
