"""``dwbc``: weights from a discriminator between a trusted source and the rest -- DWBC (Xu, Zhan, Yin &
Qin, "Discriminator-Weighted Offline Imitation Learning from Suboptimal Demonstrations", ICML 2022),
with a plain logistic-regression discriminator (numpy and scipy; no deep learning).

DWBC has a small expert set D_e and a larger set D_o of unknown quality.  A discriminator d(s, a, log pi(a|s))
is trained to tell D_e from D_o, and the policy's behaviour-cloning loss weights each sample by d
(the authors' code, github.com/ryanxhr/DWBC, ``algos/DWBC.py``; equal batches from D_e and D_o, so each
term is a mean over its set):

    L_d  = mean_e[-log d] + mean_o[-log(1 - d)]                        (the default, pu_learning off)
    L_pi = alpha mean_e[-log pi] - mean_e[-log pi (eta / (d (1 - d)) + 1)] + mean_o[-log pi (1 / (1 - d) - 1)]

with d clipped to [0.1, 0.9], a D_o sample's weight set to 0 where d < 0.5, alpha = 10 and eta = 0.5
(the code's defaults).  So a D_e sample weighs alpha - eta / (d (1 - d)) - 1 and a D_o sample
d / (1 - d) (0 below d = 0.5).

**Adapted to dwl.**  D_e is the trusted source's points, D_o every other source's.  pi is the trusted
source's own kernel policy (Eq. 1 over its points; each trusted point predicted leaving itself and its
near-copies out, :mod:`.kernel`), and log pi(a|z) enters as the squared scaled residual
||a/s - pi_T(z)||^2 (a Gaussian log-density up to its scale and sign, which the linear discriminator absorbs).
The discriminator is logistic regression on [S z (5), a/s (2), that residual] (standardised), fitted
by L-BFGS with an L2 penalty of :data:`L2` on the standardised coefficients (only so that separable data
has a finite optimum; clipping d makes the outputs the same).  A source's DWL weight is its share of the
weighted loss (:mod:`dwl_cli.experiments.weighing.base`): the trusted source mean_e[alpha - eta / (d (1 - d)) - 1],
source i of D_o (1 / n_o) sum_{j in i} d_j / (1 - d_j) [d_j >= 0.5].

Needs: a trusted source (``--trusted``, default the store's only ``teacher``-kind source).  No evaluation
runs.  It measures how much a source looks like the trusted one; it is only as good as that trust.
"""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Needs, Weighing, WeighInput, shares
from dwl_cli.experiments.weighing.kernel import loo_kernel_sums

ALPHA = 10.0
ETA = 0.5
D_CLIP = (0.1, 0.9)
L2 = 1e-6


def logistic_regression(X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray, l2: float = L2) -> np.ndarray:
    """theta (d + 1,): the weighted L2-penalised logistic regression of y (n,) in {0, 1} on X (n, d),
    coefficients of the standardised features then the intercept (:func:`discriminate` applies it)."""
    from scipy.optimize import (
        minimize,  # lazy: start-up time (half a second; every command imports the registry)
    )

    Z, _, _ = _standardise(X)
    A = np.hstack([Z, np.ones((len(Z), 1))])
    sw = np.asarray(sample_weight, dtype=float)
    y = np.asarray(y, dtype=float)

    def loss(theta: np.ndarray) -> tuple[float, np.ndarray]:
        f = A @ theta
        p = 0.5 * (1.0 + np.tanh(0.5 * f))  # sigmoid without overflow
        beta = theta[:-1]
        value = float(np.sum(sw * (np.logaddexp(0.0, f) - y * f)) + 0.5 * l2 * beta @ beta)
        grad = A.T @ (sw * (p - y))
        grad[:-1] += l2 * beta
        return value, grad

    res = minimize(loss, np.zeros(A.shape[1]), jac=True, method="L-BFGS-B", options={"maxiter": 1000})
    return res.x


def _standardise(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=float)
    mu, sd = X.mean(axis=0), X.std(axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    return (X - mu) / sd, mu, sd


def discriminate(X: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """d (n,) = sigmoid of the fitted logistic regression ``theta`` on X (n, d) (standardised as it was fitted)."""
    Z, _, _ = _standardise(X)
    f = np.hstack([Z, np.ones((len(Z), 1))]) @ theta
    return 0.5 * (1.0 + np.tanh(0.5 * f))


def sample_weights(d: np.ndarray, expert: np.ndarray, alpha: float = ALPHA, eta: float = ETA) -> np.ndarray:
    """DWBC's per-sample loss weights from d (n,) (clipped to :data:`D_CLIP`): alpha - eta / (d (1 - d)) - 1 for
    a trusted sample (``expert`` True), d / (1 - d) for another with d >= 0.5, else 0."""
    dc = np.clip(np.asarray(d, dtype=float), *D_CLIP)
    return np.where(expert, alpha - eta / (dc * (1.0 - dc)) - 1.0, np.where(dc >= 0.5, dc / (1.0 - dc), 0.0))


def dwbc(inp: WeighInput) -> Weighing:
    """The module docstring's weights: the trusted source's and each other source's share of DWBC's weighted loss."""
    if inp.trusted is None or inp.trusted not in inp.names:
        raise ValueError("dwbc needs a trusted source among the names")
    t = inp.names.index(inp.trusted)
    sums = loo_kernel_sums(inp.names, inp.sources, inp.config, inp.act_scale)
    pred, ok = sums.of_source(t)
    r2 = np.sum((sums.act - pred) ** 2, axis=1)
    r2 = np.where(ok, r2, r2[ok].max() if ok.any() else 0.0)  # no trusted prediction: as unlike it as any
    X = np.hstack([sums.x, sums.act, r2[:, None]])
    expert = sums.owner == t
    n_e, n_o = int(expert.sum()), int((~expert).sum())
    theta = logistic_regression(X, expert.astype(float), np.where(expert, 1.0 / n_e, 1.0 / max(n_o, 1)))
    d = discriminate(X, theta)
    sw = sample_weights(d, expert)
    totals = [float(sw[expert].mean()) if i == t else float(sw[sums.owner == i].sum() / n_o) for i in range(len(inp.names))]
    dc = np.clip(d, *D_CLIP)
    return Weighing(shares(totals), {
        "trusted": inp.trusted, "alpha": ALPHA, "eta": ETA,
        "mean_d": {n: float(dc[sums.owner == i].mean()) for i, n in enumerate(inp.names)},
        "kept": {n: float(np.mean(dc[sums.owner == i] >= 0.5)) for i, n in enumerate(inp.names) if i != t},
        "loss_share": dict(zip(inp.names, totals))})


DWBC = Method("dwbc", "discriminator", "discriminator-weighted BC against a trusted source (DWBC, ICML 2022)", dwbc,
              Needs(trusted=True))
