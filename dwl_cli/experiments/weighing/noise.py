"""``noise-em``: each source's expertise as the inverse of its action noise, estimated by EM -- the idea of
ILEED (Beliaev, Shih, Ermon, Sadigh & Pedarsani, "Imitation Learning by Estimating Expertise of
Demonstrators", ICML 2022), adapted to kernel regression.

ILEED models each demonstrator's actions as the one optimal policy degraded by the demonstrator's
(state-dependent) lack of expertise, and learns the policy and every demonstrator's expertise jointly,
by maximum likelihood.  In dwl's terms, with one expertise per source (DWL has one weight per source):

    a_j = pi*(z_j) + e_j,   e_j ~ N(0, sigma_i^2 I) in scaled action units (a/s, s = (v_max, omega_max)),
    j a point of source i, expertise w_i = 1 / sigma_i^2.

The maximum-likelihood pair (pi*, sigma) is found by alternating its two conditional maximisations (an
EM in which the latent pi* is estimated by its weighted kernel regression, i.e. iteratively reweighted
least squares):

    E  pi_hat_-j = sum_i w_i sum_{k in i, k not in N(j)} K_jk a_k / sum_i w_i sum_{k in i, k not in N(j)} K_jk
       (every source's leave-one-out kernel prediction pooled with precision weights: :mod:`.kernel`)
    M  sigma_i^2 = mean over the points j of i of ||a_j / s - pi_hat_-j||^2 / q,   w_i = (1/sigma_i^2) / sum_k (1/sigma_k^2)

from equal weights, until no log-weight moves by more than :data:`TOLERANCE` (at most :data:`MAX_ITER`
rounds).  Leaving each point (and its near-copies, :func:`dwl_cli.core.bandwidth.left_out`) out of its
own prediction is what keeps a source from explaining its own noise away; the kernel is the store's
(the same h as the policy), so there is no free parameter.  sigma_i^2 is floored at :data:`VAR_FLOOR`.

Needs: the points alone.  No labels, no trusted source, no evaluation runs.  What it measures is
*consistency*: a source whose actions agree with the others' (and its own neighbours') where they
overlap; a consistent but poor driver (smooth and slow) scores well, and a source unlike all others is
judged by its own neighbours alone.
"""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Weighing, WeighInput
from dwl_cli.experiments.weighing.kernel import KernelSums, loo_kernel_sums

TOLERANCE = 1e-9
MAX_ITER = 500
VAR_FLOOR = 1e-12


def inverse_variance_em(sums: KernelSums, m: int, *, tolerance: float = TOLERANCE,
                        max_iter: int = MAX_ITER) -> dict:
    """The EM of the module docstring on precomputed kernel ``sums`` of m sources.

    Returns ``weights`` (m,) summing to 1, ``sigma2`` (m,) each source's residual variance per action
    dimension, ``iterations``, ``converged`` and ``residual_points`` (m,): the points with a prediction.
    A source none of whose points has a prediction keeps the mean variance of the others.
    """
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
        if step < tolerance:
            converged = True
            break
    return {"weights": w, "sigma2": sigma2, "iterations": it, "converged": converged, "residual_points": used}


def noise_em(inp: WeighInput) -> Weighing:
    """w_i = 1/sigma_i^2 normalised, sigma_i^2 by the EM of the module docstring."""
    sums = loo_kernel_sums(inp.names, inp.sources, inp.config, inp.act_scale)
    out = inverse_variance_em(sums, len(inp.names))
    return Weighing(out["weights"], {"sigma2": dict(zip(inp.names, map(float, out["sigma2"]))),
                                     "iterations": out["iterations"], "converged": out["converged"],
                                     "residual_points": dict(zip(inp.names, map(int, out["residual_points"])))})


NOISE_EM = Method("noise-em", "noise", "inverse-variance EM over leave-one-out kernel residuals (ILEED-style)", noise_em)
