"""The kernel weights' exponential, e^x = p 2^k: k = round(x / ln 2), r = (x - k ln2_hi) - k ln2_lo,
p = sum_{i <= 13} r^i / i! (Estrin), 0 below ``UNDERFLOW``; fixed float64 operations, so the same
bits on every machine (within 2 ulp of ``numpy.exp``).  Shared by :mod:`dwl_cli.core.jit` and the policy."""

from __future__ import annotations

import math

LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01  # ln 2 to 32 bits: k * LN2_HI is exact for |k| < 2^20 (fdlibm)
LN2_LO = 1.90821492927058770002e-10  # ln 2 - LN2_HI
ROUND = 6755399441055744.0  # 1.5 * 2^52: x + ROUND - ROUND is x rounded to an integer
UNDERFLOW = -708.0
"""Below this argument a weight is 0 (e^-708 is about 3e-308, the smallest normal doubles)."""
LANES = 64
"""Running partial sums of the kernel sums (the order a compiled loop can vectorize)."""
MIN_ROWS = 5
"""The compiled kernel's points have at least this many rows: fewer dimensions are padded with zero rows."""
GRID_DIMS = 3
"""A source's grid index has this many dimensions (unused ones a single cell)."""
GRID_ROW = 3 + 4 * GRID_DIMS
"""A source's grid index as a row: radius (0: none), exact (1.0: beyond the radius every weight is 0), its
first cell's entry among the cell starts, then per grid dimension its dimension, low edge, cell side and cells."""
SHIFT_BELOW = -600.0
"""A query whose nearest point's log-kernel is below this has its weights taken relative to that point's."""
CLAMP = -720.0  # arguments are clamped here first, so that 2^k's bits stay in range before the select
C2, C3, C4, C5, C6, C7, C8, C9, C10, C11, C12, C13 = (1.0 / math.factorial(i) for i in range(2, 14))


def exp_reduced(xc):
    """(k, p) with e^xc = p * 2^k for a clamped argument xc; elementwise, for arrays or scalars."""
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
