"""``dwbc``: weights from a discriminator between a trusted source and the rest (DWBC, Xu et al., ICML 2022).

d: a logistic regression on [S z, a/s, ||a/s - pi_T(z)||^2] clipped to :data:`D_CLIP`; a trusted sample weighs
alpha - eta / (d (1 - d)) - 1, another d / (1 - d) if d >= 0.5; a source's weight is its share of that loss."""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Needs, Weighing, WeighInput, shares
from dwl_cli.experiments.weighing.kernel import loo_kernel_sums

ALPHA = 10.0
ETA = 0.5
D_CLIP = (0.1, 0.9)
L2 = 1e-6


def logistic_regression(X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray, l2: float = L2) -> np.ndarray:
    """theta (d + 1,): the weighted L2-penalised logistic regression of y (n,) in {0, 1} on X (n, d)
    (standardised coefficients, then the intercept)."""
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
    """d (n,): the sigmoid of ``theta`` on X (n, d), standardised as fitted."""
    Z, _, _ = _standardise(X)
    f = np.hstack([Z, np.ones((len(Z), 1))]) @ theta
    return 0.5 * (1.0 + np.tanh(0.5 * f))


def sample_weights(d: np.ndarray, expert: np.ndarray, alpha: float = ALPHA, eta: float = ETA) -> np.ndarray:
    """DWBC's per-sample loss weights from d (n,), ``expert`` (n,) bool marking the trusted samples."""
    dc = np.clip(np.asarray(d, dtype=float), *D_CLIP)
    return np.where(expert, alpha - eta / (dc * (1.0 - dc)) - 1.0, np.where(dc >= 0.5, dc / (1.0 - dc), 0.0))


def dwbc(inp: WeighInput) -> Weighing:
    if inp.trusted is None or inp.trusted not in inp.names:
        raise ValueError("dwbc needs a trusted source among the names")
    t = inp.names.index(inp.trusted)
    sums = loo_kernel_sums(inp.names, inp.sources, inp.config, inp.act_scale, inp.progress)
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
