"""The arithmetic of the kernel sums, defined operation by operation: numpy twins of :mod:`dwl_cli.core.jit`.

The policy's kernel sums (:class:`dwl_cli.core.policy.SourceKernel`) are defined here by the float64
operations that compute them, in order, so that the compiled loops (:mod:`dwl_cli.core.jit`) and
these numpy functions give the same bits:

* the log-kernel of a query z and a point x (scaled), d dimensions:
  l = ((((x_0 - z_0)^2 + (x_1 - z_1)^2) + ...) + (x_{d-1} - z_{d-1})^2) * c,  c = -1 / (2 h^2)
  (the direct difference: no cancellation, unlike the expanded dot product a BLAS product needs);
* the weight w = e^(l - shift) by :func:`exp_weights` (below);
* the sums of [w a, w] over a slice of points in ``LANES`` running partial sums, the slice's point
  j in lane j mod LANES, each lane added in point order from 0.0, and the lanes then added by
  halves (:func:`lane_sums`, :func:`fold_lanes`).

**The exponential.**

The kernel weights ``e^l`` (l <= 0, :mod:`dwl_cli.core.policy`) are computed by this one
definition: :func:`exp_reduced`, run here on numpy arrays and compiled by :mod:`dwl_cli.core.jit` into a
scalar function the compiler vectorizes.  Both do the same float64 operations in the same order (no
fused multiply-add, no reassociation: numba's ``fastmath`` is off), so they give the same bits
on every machine; ``numpy.exp`` does not (its SIMD loops differ by an ulp from libm's and from
one CPU to another), and a scalar call of libm's exp in a compiled loop is 5x slower.

    k = round(x / ln 2)        (by adding and subtracting 1.5 * 2^52)
    r = (x - k ln2_hi) - k ln2_lo                       |r| <= ln 2 / 2 (Cody and Waite)
    p = sum_{i <= 13} r^i / i!                          (Estrin's scheme, as written below)
    e^x = p * 2^k              (2^k built from its bits), and 0 for x < ``UNDERFLOW`` (-708)

Error: at most 2 ulp from ``numpy.exp`` on [-708, 0] (tests/test_compiled.py), the truncation
r^14 / 14! below 5e-18 relative.  Weights below e^-708 are taken as 0 instead of subnormal: the
nearest point's weight is at least e^-600 (:data:`~dwl_cli.core.policy`'s shift), so they are
below e^-108 of it.
"""

from __future__ import annotations

import math

import numpy as np

LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01  # ln 2 to 32 bits: k * LN2_HI is exact for |k| < 2^20 (fdlibm)
LN2_LO = 1.90821492927058770002e-10  # ln 2 - LN2_HI
ROUND = 6755399441055744.0  # 1.5 * 2^52: x + ROUND - ROUND is x rounded to an integer
UNDERFLOW = -708.0
"""Below this argument a weight is 0 (e^-708 is about 3e-308, the smallest normal doubles)."""
LANES = 64
"""Running partial sums of the kernel sums (the order a compiled loop can vectorize)."""
SHIFT_BELOW = -600.0
"""A query whose nearest point's log-kernel is below this has its weights taken relative to that point's."""
CLAMP = -720.0  # arguments are clamped here first, so that 2^k's bits stay in range before the select
C2, C3, C4, C5, C6, C7, C8, C9, C10, C11, C12, C13 = (1.0 / math.factorial(i) for i in range(2, 14))


def exp_reduced(xc):
    """(k, p) with e^xc = p * 2^k for a clamped argument xc: the reduction and the polynomial above.

    Elementwise float64 operations only, so that one definition serves numpy arrays here and scalars
    in the compiled loops (:func:`dwl_cli.core.jit.exp_weight` compiles this very function)."""
    kf = (xc * LOG2E + ROUND) - ROUND
    r = (xc - kf * LN2_HI) - kf * LN2_LO
    r2 = r * r
    r4 = r2 * r2
    r8 = r4 * r4
    q0 = (1.0 + r) + r2 * (C2 + C3 * r)
    q1 = (C4 + C5 * r) + r2 * (C6 + C7 * r)
    q2 = (C8 + C9 * r) + r2 * (C10 + C11 * r)
    q3 = C12 + C13 * r
    return kf, (q0 + r4 * q1) + r8 * (q2 + r4 * q3)


def exp_weights(x: np.ndarray) -> np.ndarray:
    """e^x of an array of x <= 0 by the definition above: any shape, float64 -> the same shape."""
    x = np.asarray(x, dtype=float)
    kf, p = exp_reduced(np.maximum(x, CLAMP))
    scale = ((kf.astype(np.int64) + 1023) << 52).view(np.float64)
    return np.where(x < UNDERFLOW, 0.0, p * scale)


def log_kernels(z: np.ndarray, x: np.ndarray, c: float) -> np.ndarray:
    """l of queries z (b, d) and points x (d, L) (columns), c = -1/(2h^2): (b, L) float64."""
    e = x[0][None, :] - z[:, :1]
    s = e * e
    for k in range(1, x.shape[0]):
        e = x[k][None, :] - z[:, k : k + 1]
        s = s + e * e
    return s * c


def lane_sums(w: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The LANES running sums of [w a_0, ..., w a_{q-1}, w]: weights w (b, L), actions a (q, L) -> (b, q + 1, LANES)."""
    b, L = w.shape
    m = -(-L // LANES)
    wp = np.zeros((b, m * LANES))
    wp[:, :L] = w
    ap = np.zeros((a.shape[0], m * LANES))
    ap[:, :L] = a
    wp3 = wp.reshape(b, m, LANES)
    out = np.empty((b, a.shape[0] + 1, LANES))
    for k in range(a.shape[0]):  # reduce over the middle axis: each lane added row after row, from 0.0
        np.add.reduce(wp3 * ap[k].reshape(1, m, LANES), axis=1, initial=0.0, out=out[:, k])
    np.add.reduce(wp3, axis=1, initial=0.0, out=out[:, -1])
    return out


def fold_lanes(lanes: np.ndarray) -> np.ndarray:
    """The sums of LANES running sums, by halves: lanes (..., LANES) -> (...)."""
    s = lanes
    while s.shape[-1] > 1:
        h = s.shape[-1] // 2
        s = s[..., :h] + s[..., h:]
    return s[..., 0]


def slice_sums(z: np.ndarray, x: np.ndarray, a: np.ndarray, c: float, shift: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Over the points x (d, L), a (q, L) of one slice: the sums (b, q + 1) of [w a, w] of queries z (b, d)
    and their largest log-kernel (b,) (-inf for an empty slice); w = e^(l - shift), shift (b,) or 0."""
    if x.shape[1] == 0:
        return np.zeros((len(z), a.shape[0] + 1)), np.full(len(z), -np.inf)
    l = log_kernels(z, x, c)
    top = np.maximum.reduce(l, axis=1)
    w = exp_weights(l if shift is None else l - shift[:, None])
    return fold_lanes(lane_sums(w, a)), top
