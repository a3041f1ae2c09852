"""``noise-em``: expertise w_i proportional to 1/sigma_i^2, a_j = pi*(z_j) + N(0, sigma_i^2 I), by EM (after ILEED,
Beliaev et al., ICML 2022): pi* the w-weighted leave-one-out kernel prediction (:mod:`.kernel`), sigma_i^2
source i's mean squared residual, from equal weights until no log-weight moves by :data:`TOLERANCE`."""

from __future__ import annotations

import numpy as np

from dwl_cli.core.progress import Progress, stages
from dwl_cli.experiments.weighing.base import Method, Weighing, WeighInput
from dwl_cli.experiments.weighing.kernel import KernelSums, loo_kernel_sums

TOLERANCE = 1e-9
MAX_ITER = 500
VAR_FLOOR = 1e-12


def inverse_variance_em(sums: KernelSums, m: int, *, tolerance: float = TOLERANCE,
                        max_iter: int = MAX_ITER, progress: Progress | None = None) -> dict:
    """The EM on the kernel ``sums`` of m sources: ``weights`` (m,), ``sigma2`` (m,), ``iterations``,
    ``converged`` and ``residual_points`` (m,) (a source without any keeps the others' mean variance);
    ``progress(iterations, max_iter)``."""
    q = sums.act.shape[1]
    w = np.full(m, 1.0 / m)
    sigma2 = np.ones(m)
    used = np.zeros(m, np.int64)
    converged, it = False, 0
    for it in range(1, max_iter + 1):
        pred, ok = sums.pooled(w)
        r2 = np.sum((sums.act - pred) ** 2, axis=1) / q
        for i in range(m):
            mine = ok & (sums.owner == i)
            used[i] = int(mine.sum())
            sigma2[i] = max(float(r2[mine].mean()), VAR_FLOOR) if used[i] else np.nan
        if np.isnan(sigma2).all():
            sigma2[:] = 1.0
        sigma2 = np.where(np.isnan(sigma2), np.nanmean(sigma2), sigma2)
        new = (1.0 / sigma2) / np.sum(1.0 / sigma2)
        step = float(np.max(np.abs(np.log(new) - np.log(w))))
        w = new
        if progress:
            progress(it, max_iter)
        if step < tolerance:
            converged = True
            break
    return {"weights": w, "sigma2": sigma2, "iterations": it, "converged": converged, "residual_points": used}


def noise_em(inp: WeighInput) -> Weighing:
    kernel, em = stages(inp.progress, [1, 1])
    sums = loo_kernel_sums(inp.names, inp.sources, inp.config, inp.act_scale, kernel)
    out = inverse_variance_em(sums, len(inp.names), progress=em)
    return Weighing(out["weights"], {"sigma2": dict(zip(inp.names, map(float, out["sigma2"]))),
                                     "iterations": out["iterations"], "converged": out["converged"],
                                     "residual_points": dict(zip(inp.names, map(int, out["residual_points"])))})


NOISE_EM = Method("noise-em", "noise", "inverse-variance EM over leave-one-out kernel residuals (ILEED-style)", noise_em)
