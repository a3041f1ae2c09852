"""The compiled inner loops (numba, imported lazily), ``fastmath`` off and libm's functions: the same
bits as the numpy reference in tests/reference.py.  Cached on disk."""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from dwl_cli.core import kernel_math
from dwl_cli.core.kernel_math import CLAMP, LANES, SHIFT_BELOW, UNDERFLOW

_TWO_PI = 2.0 * math.pi


def _njit(fn):
    options = dict(fastmath=False, error_model="numpy", nogil=True)
    try:
        return numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # no writable cache directory (numba: "no locator available"): compile every process
        return numba.njit(cache=False, **options)(fn)


@intrinsic
def _float_from_bits(typingctx, bits):
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


_exp_reduced = numba.njit(inline="always", fastmath=False)(kernel_math.exp_reduced)


@numba.njit(inline="always", fastmath=False)
def exp_weight(x):
    """e^x for x <= 0 by :func:`dwl_cli.core.kernel_math.exp_reduced`, 0 below UNDERFLOW."""
    kf, p = _exp_reduced(x if x >= CLAMP else CLAMP)
    scale = _float_from_bits((np.int64(kf) + 1023) << 52)
    return 0.0 if x < UNDERFLOW else p * scale


# ------------------------------------------------------------------ kernel sums
@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _sq5(x0, x1, x2, x3, x4, z0, z1, z2, z3, z4, j):
    """(x0[j] - z0)^2 + ... + (x4[j] - z4)^2, summed in dimension order."""
    e = x0[j] - z0
    s = e * e
    e = x1[j] - z1
    s = s + e * e
    e = x2[j] - z2
    s = s + e * e
    e = x3[j] - z3
    s = s + e * e
    e = x4[j] - z4
    return s + e * e


@_njit
def _slice_sums(X, A, z, c, lo, hi, shift, lanes, lb, mx):
    """Lane sums of [w a, w] over points lo..hi-1 of X (d, n), d >= 5, A (q, n), w = e^(l - shift),
    l_j = ((x_0j - z_0)^2 + ... ) c in dimension order, point j in lane j mod LANES: action k in row
    k + 1 of lanes (q + 2, LANES), w in row q + 1, row 0 scratch; returns max_j l_j.  lb (LANES,),
    mx (2 LANES,) scratch."""
    lanes[:] = 0.0
    mx[:] = -np.inf
    d, q = X.shape[0], A.shape[0]
    more = d > 5  # dims 0..4 fused, then (c 1.0, the max discarded) the rest added in order
    mf = mx[LANES:] if more else mx[:LANES]
    cf = 1.0 if more else c
    x0, x1, x2, x3, x4 = X[0], X[1], X[2], X[3], X[4]
    z0, z1, z2, z3, z4 = z[0], z[1], z[2], z[3], z[4]
    b0, b1 = A[max(q - 2, 0)], A[q - 1]
    s0, s1, lw = lanes[q - 1], lanes[q], lanes[q + 1]
    for m0 in range(lo, hi, LANES):
        cnt = np.uint64(min(LANES, hi - m0))
        base = np.uint64(m0)
        alive = 0
        for p in range(cnt):
            j = base + p
            v = _sq5(x0, x1, x2, x3, x4, z0, z1, z2, z3, z4, j) * cf
            lb[p] = v
            mf[p] = v if v > mf[p] else mf[p]
            alive += 1 if v - shift >= UNDERFLOW else 0
        if more:
            for k in range(5, d):
                zk, xk = z[k], X[k]
                for p in range(cnt):
                    e = xk[base + p] - zk
                    lb[p] = lb[p] + e * e
            alive = 0
            for p in range(cnt):
                v = lb[p] * c
                lb[p] = v
                mx[p] = v if v > mx[p] else mx[p]
                alive += 1 if v - shift >= UNDERFLOW else 0
        if alive == 0:
            continue
        for p in range(cnt):
            j = base + p
            w = exp_weight(lb[p] - shift)
            lw[p] = lw[p] + w
            s0[p] = s0[p] + w * b0[j]
            s1[p] = s1[p] + w * b1[j]
        for k in range(q - 2):
            lk, ak = lanes[k + 1], A[k]
            for p in range(cnt):
                lk[p] = lk[p] + exp_weight(lb[p] - shift) * ak[base + p]
    top = -np.inf
    for p in range(LANES):
        top = mx[p] if mx[p] > top else top
    return top


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _fold(lanes, tot):
    """tot[a] = the sum of lanes row a + 1 by halves; lanes is overwritten."""
    for a in range(lanes.shape[0] - 1):
        row = lanes[a + 1]
        w = LANES
        while w > 1:
            w //= 2
            for p in range(w):
                row[p] = row[p] + row[p + w]
        tot[a] = row[0]


# ------------------------------------------------------------------ the grid index over a source's points
_DEBRUIJN = np.uint64(0x022FDD63CC95386D)
_DEBRUIJN_BIT = np.array([0, 1, 2, 53, 3, 7, 54, 27, 4, 38, 41, 8, 34, 55, 48, 28, 62, 5, 39, 46, 44, 42, 22, 9,
                          24, 35, 59, 56, 49, 18, 29, 11, 63, 52, 6, 26, 37, 40, 33, 47, 61, 45, 43, 21, 23, 58,
                          17, 10, 51, 25, 36, 32, 60, 20, 57, 16, 50, 31, 19, 15, 30, 14, 13, 12], dtype=np.int64)


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _cell(v, low, side, m):
    """The cell (0..m-1) of coordinate v: floor((v - low) / side), clamped; non-decreasing in v."""
    u = np.floor((v - low) / side)
    if not u > 0.0:  # also NaN
        return np.int64(0)
    return np.int64(u) if u < m else np.int64(m - 1)


@_njit
def index_build(X, off, n, grid, starts, cols):
    """Points off..off+n-1 of X (d, N) by grid cell (``grid`` (kernel_math.GRID_ROW,)): starts (cells + 1,) the first entry
    of each cell in cols (n,) int32, which holds each cell's columns (0..n-1), ascending (a counting sort)."""
    m0, m1, m2 = np.int64(grid[6]), np.int64(grid[10]), np.int64(grid[14])
    k0, k1, k2 = np.int64(grid[3]), np.int64(grid[7]), np.int64(grid[11])
    cell = np.empty(n, np.int64)
    starts[:] = 0
    for j in range(n):
        c = ((_cell(X[k0, off + j], grid[4], grid[5], m0) * m1 + _cell(X[k1, off + j], grid[8], grid[9], m1)) * m2
             + _cell(X[k2, off + j], grid[12], grid[13], m2))
        cell[j] = c
        starts[c + 1] += 1
    for c in range(starts.shape[0] - 1):
        starts[c + 1] += starts[c]
    fill = starts[:-1].copy()
    for j in range(n):
        c = cell[j]
        cols[fill[c]] = j
        fill[c] += 1


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _cell_range(z, g, r, gp):
    k, low, side, m = np.int64(gp[3 + 4 * g]), gp[4 + 4 * g], gp[5 + 4 * g], gp[6 + 4 * g]
    return _cell(z[k] - r, low, side, m), _cell(z[k] + r, low, side, m)


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _gap(z, g, c, gp):
    """The distance along grid dimension g from z to cell c (its edge cells reach to infinity)."""
    k, low, side, m = np.int64(gp[3 + 4 * g]), gp[4 + 4 * g], gp[5 + 4 * g], gp[6 + 4 * g]
    v = z[k]
    below = low + c * side
    above = low + (c + 1) * side
    if c > 0 and v < below:
        return below - v
    if c < m - 1 and v > above:
        return v - above
    return 0.0


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _mark(z, lo, hi, gp, starts, cols, bits, mark):
    """Every point of columns lo..hi-1 in a cell within the radius gp[0] of z: their count and (with ``mark``)
    bit j - lo of bits set; returns (count, first word, last word)."""
    r = gp[0]
    rr = r * r * (1.0 + 1e-9)
    a0, b0 = _cell_range(z, 0, r, gp)
    a1, b1 = _cell_range(z, 1, r, gp)
    a2, b2 = _cell_range(z, 2, r, gp)
    m1, m2 = np.int64(gp[10]), np.int64(gp[14])
    count, wlo, whi = 0, np.int64(bits.shape[0]), np.int64(-1)
    for c0 in range(a0, b0 + 1):
        g0 = _gap(z, 0, c0, gp)
        g0 = g0 * g0
        for c1 in range(a1, b1 + 1):
            g1 = _gap(z, 1, c1, gp)
            g1 = g0 + g1 * g1
            if g1 > rr:
                continue
            for c2 in range(a2, b2 + 1):
                g2 = _gap(z, 2, c2, gp)
                if g1 + g2 * g2 > rr:
                    continue
                cell = (c0 * m1 + c1) * m2 + c2
                s, e = starts[cell], starts[cell + 1]
                if s == e:
                    continue
                s, e = s + np.searchsorted(cols[s:e], lo), s + np.searchsorted(cols[s:e], hi)
                count += e - s
                if mark and e > s:
                    for t in range(s, e):
                        j = np.int64(cols[t]) - lo
                        bits[j >> 6] |= np.uint64(1) << np.uint64(j & 63)
                    w = (np.int64(cols[s]) - lo) >> 6
                    wlo = w if w < wlo else wlo
                    w = (np.int64(cols[e - 1]) - lo) >> 6
                    whi = w if w > whi else whi
    return count, wlo, whi


DENSE_WORD = 12
"""A word of the index's marks with at least this many bits is summed as a whole block of LANES points."""


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _popcount(w):
    w = w - ((w >> np.uint64(1)) & np.uint64(0x5555555555555555))
    w = (w & np.uint64(0x3333333333333333)) + ((w >> np.uint64(2)) & np.uint64(0x3333333333333333))
    w = (w + (w >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return np.int64((w * np.uint64(0x0101010101010101)) >> np.uint64(56))


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _index_sums(X, A, z, c, base, end, bits, wlo, whi, lanes, lb, mx, pos):
    """:func:`_slice_sums` (shift 0) over the marked points of columns base..end-1 (and every point of a word
    with DENSE_WORD marks or more): bit p of word k is column base + 64 k + p, in lane p, added in ascending
    column order; the words are cleared.  Returns (max_j l_j, the points summed).  pos (LANES,) int64 scratch."""
    lanes[:] = 0.0
    mx[:] = -np.inf
    d, q = X.shape[0], A.shape[0]
    x0, x1, x2, x3, x4 = X[0], X[1], X[2], X[3], X[4]
    z0, z1, z2, z3, z4 = z[0], z[1], z[2], z[3], z[4]
    b0, b1 = A[max(q - 2, 0)], A[q - 1]
    s0, s1, lw = lanes[q - 1], lanes[q], lanes[q + 1]
    kept = 0
    for k in range(wlo, whi + 1):
        word = bits[k]
        if word == 0:
            continue
        bits[k] = 0
        m0 = base + 64 * k
        if _popcount(word) >= DENSE_WORD:  # the whole block, as _slice_sums sums it (contiguous: vectorized)
            cnt = min(LANES, end - m0)
            kept += cnt
            for p in range(cnt):
                lb[p] = _sq5(x0, x1, x2, x3, x4, z0, z1, z2, z3, z4, m0 + p)
            for r in range(5, d):
                zr, xr = z[r], X[r]
                for p in range(cnt):
                    e = xr[m0 + p] - zr
                    lb[p] = lb[p] + e * e
            for p in range(cnt):
                v = lb[p] * c
                lb[p] = v
                mx[p] = v if v > mx[p] else mx[p]
            for p in range(cnt):
                j = m0 + p
                w = exp_weight(lb[p])
                lw[p] = lw[p] + w
                s0[p] = s0[p] + w * b0[j]
                s1[p] = s1[p] + w * b1[j]
            for r in range(q - 2):
                lk, ak = lanes[r + 1], A[r]
                for p in range(cnt):
                    lk[p] = lk[p] + exp_weight(lb[p]) * ak[m0 + p]
            continue
        cnt = 0  # else the marked points alone, by their columns
        while word != 0:
            low = word & (~word + np.uint64(1))
            pos[cnt] = m0 + _DEBRUIJN_BIT[np.int64((low * _DEBRUIJN) >> np.uint64(58))]
            word ^= low
            cnt += 1
        kept += cnt
        for t in range(cnt):
            lb[t] = _sq5(x0, x1, x2, x3, x4, z0, z1, z2, z3, z4, pos[t])
        for r in range(5, d):
            zr, xr = z[r], X[r]
            for t in range(cnt):
                e = xr[pos[t]] - zr
                lb[t] = lb[t] + e * e
        for t in range(cnt):
            v = lb[t] * c
            p = pos[t] - m0
            mx[p] = v if v > mx[p] else mx[p]
            w = exp_weight(v)
            j = pos[t]
            lw[p] = lw[p] + w
            s0[p] = s0[p] + w * b0[j]
            s1[p] = s1[p] + w * b1[j]
            for r in range(q - 2):
                lanes[r + 1, p] = lanes[r + 1, p] + w * A[r, j]
    top = -np.inf
    for p in range(LANES):
        top = mx[p] if mx[p] > top else top
    return top, kept


@_njit
def index_share(X, off, flags, cut, cut_dim, delta, gp, starts, cols, Z):
    """The mean over queries Z (B, d) of the share of the points in the cut-off window that the index visits."""
    n = flags.shape[0]
    bits = np.zeros(1, np.uint64)
    share = 0.0
    for b in range(Z.shape[0]):
        lo, hi = 0, n
        if cut:
            lo = np.searchsorted(flags, Z[b, cut_dim] - delta, side="left")
            hi = np.searchsorted(flags, Z[b, cut_dim] + delta, side="right")
        if hi > lo:
            share += _mark(Z[b], lo, hi, gp, starts, cols, bits, False)[0] / (hi - lo)
    return share / max(Z.shape[0], 1)


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def scratch_words(offsets):
    """The bit words :func:`_query` needs for the largest source of ``offsets``: (words,) uint64, zero."""
    most = 0
    for i in range(offsets.shape[0] - 1):
        most = max(most, offsets[i + 1] - offsets[i])
    return np.zeros(most // 64 + 1, np.uint64)


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _query(X, A, off, flags, z, c, cut, cut_dim, delta, log_edge, edge, bound, gp, starts, cols, bits, pos, lanes,
           lb, mx, tot, act, logs, b, i):
    """One query z (d,) of the source at columns off.. of X (d, N), A: writes act[b, i] (q,) and logs[b, i].
    With an index (gp[0] > 0; its cells' starts and cols; bits (words,) zero and pos (LANES,) int64 scratch),
    the points within its radius first: kept when the bound holds (exact: every other point weighs 0), else
    as without."""
    n, q = flags.shape[0], A.shape[0]
    lo, hi = 0, n
    if cut:
        f = z[cut_dim]
        lo = np.searchsorted(flags, f - delta, side="left")
        hi = np.searchsorted(flags, f + delta, side="right")
    if gp[0] > 0.0 and hi > lo:
        _, wlo, whi = _mark(z, lo, hi, gp, starts, cols, bits, True)
        top, kept = _index_sums(X, A, z, c, off + lo, off + hi, bits, wlo, whi, lanes, lb, mx, pos)
        _fold(lanes, tot)
        if gp[1] != 0.0:  # every point outside weighs 0: the window's sums
            kept = hi - lo
        ok = top >= SHIFT_BELOW
        if ok and (cut or gp[1] == 0.0):
            ok = (top >= log_edge) and ((n - kept) * edge <= bound * tot[q])
        if ok:
            for a in range(q):
                act[b, i, a] = tot[a] / tot[q]
            logs[b, i] = top if top <= 0.0 else 0.0
            return
    top = _slice_sums(X, A, z, c, off + lo, off + hi, 0.0, lanes, lb, mx)
    _fold(lanes, tot)
    if cut:  # the bound: each neglected point weighs at most e^log_edge
        ok = (top >= log_edge) and ((n - (hi - lo)) * edge <= bound * tot[q])
        if not ok and hi - lo < n:
            lo, hi = 0, n
            top = _slice_sums(X, A, z, c, off + lo, off + hi, 0.0, lanes, lb, mx)
            _fold(lanes, tot)
    if top < SHIFT_BELOW:  # far from every point: weights relative to the nearest
        _slice_sums(X, A, z, c, off + lo, off + hi, top, lanes, lb, mx)
        _fold(lanes, tot)
    for a in range(q):
        act[b, i, a] = tot[a] / tot[q]
    logs[b, i] = top if top <= 0.0 else 0.0


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _probabilities(lw, ls, e, p):
    """p (m,) = softmax(lw + ls), Eq. 6 for one query; False when no source has data and weight."""
    m = lw.shape[0]
    top = -np.inf
    for i in range(m):
        e[i] = lw[i] + ls[i]
        top = e[i] if e[i] > top else top
    if not np.isfinite(top):
        return False
    for i in range(m):
        e[i] = exp_weight(e[i] - top)
    s = e[0]
    for i in range(1, m):
        s = s + e[i]
    for i in range(m):
        p[i] = e[i] / s
    return True


@_njit
def selection(log_weights, log_support, p):
    """p (B, m) of log_weights, log_support (B, m); False when a row has no source with data and weight."""
    e = np.empty(p.shape[1])
    for b in range(p.shape[0]):
        if not _probabilities(log_weights[b], log_support[b], e, p[b]):
            return False
    return True


@_njit
def policy_predict(X, A, flags, offsets, params, cut, grids, starts, cols, Z, need, bound, act, logs):
    """Every needed (query, source) pair: source i is columns offsets[i]..offsets[i+1]-1 of X (d, N), A (q, N),
    flags (N,); params (m, 5) c, cut_dim, delta, log_edge, edge; its index grids[i] (kernel_math.GRID_ROW,), its cells'
    starts from grids[i, 2] in starts, its cols at offsets[i].. of cols (N,); Z (B, d), zeros after its d if
    X has more rows; writes act (B, m, q), logs (B, m)."""
    q = A.shape[0]
    bits, pos = scratch_words(offsets), np.empty(LANES, np.int64)
    lanes = np.empty((q + 2, LANES))
    lb, mx, tot = np.empty(LANES), np.empty(2 * LANES), np.empty(q + 1)
    if Z.shape[1] < X.shape[0]:
        Zp = np.zeros((Z.shape[0], X.shape[0]))
        Zp[:, : Z.shape[1]] = Z
        Z = Zp
    for i in range(offsets.shape[0] - 1):
        off = offsets[i]
        fl, cl = flags[off : offsets[i + 1]], cols[off : offsets[i + 1]]
        st = starts[np.int64(grids[i, 2]) :]
        c, cut_dim, delta, log_edge, edge = params[i, 0], np.int64(params[i, 1]), params[i, 2], params[i, 3], params[i, 4]
        for b in range(Z.shape[0]):
            if need[b, i]:
                _query(X, A, off, fl, Z[b], c, cut[i], cut_dim, delta, log_edge, edge, bound, grids[i], st, cl, bits,
                       pos, lanes, lb, mx, tot, act, logs, b, i)


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _drive_one(obs, low, high, pol, need, bound, lw, avail, u, gamma, decide, greedy, held, work, p, act):
    """One robot of :func:`drive`: obs (d,), lw, avail, need (m,) -> p (m,), act (q,); returns (ok, held).
    pol: the policy's (X, A, flags, offsets, params, cut, grids, starts, cols); work: scratch arrays."""
    X, A, flags, offsets, params, cut, grids, starts, cols = pol
    z, pa, ls, e, bits, pos, lanes, lb, mx, tot = work
    m, q = lw.shape[0], A.shape[0]
    for k in range(obs.shape[0]):
        z[0, k] = (obs[k] - low[k]) / (high[k] - low[k])  # policy.scale
    for i in range(m):
        pa[0, i] = 0.0
        ls[0, i] = -np.inf
        if need[i]:
            off = offsets[i]
            _query(X, A, off, flags[off : offsets[i + 1]], z[0], params[i, 0], cut[i], np.int64(params[i, 1]),
                   params[i, 2], params[i, 3], params[i, 4], bound, grids[i], starts[np.int64(grids[i, 2]) :],
                   cols[off : offsets[i + 1]], bits, pos, lanes, lb, mx, tot, pa, ls, 0, i)
    if not _probabilities(lw, ls[0], e, p):
        return False, held
    if decide and greedy:  # the most probable source (numpy.argmax: the first)
        held = 0
        for i in range(1, m):
            held = i if p[i] > p[held] else held
    elif decide:  # the draw: the number of cumulative q below u
        navail = 0
        for i in range(m):
            navail += 1 if avail[i] else 0
        count, c = 0, 0.0
        for i in range(m):
            qi = p[i]
            if gamma > 0:
                qi = (1.0 - gamma) * qi + (gamma * (1.0 if avail[i] else 0.0)) / navail
            c = qi if i == 0 else c + qi
            count += 1 if c < u else 0
        held = count if count < m - 1 else m - 1
    for k in range(q):
        act[k] = pa[0, held, k]
    return True, held


@_njit
def drive(obs, low, high, X, A, flags, offsets, params, cut, grids, starts, cols, need, bound, log_weights, avail, u,
          gamma, decide, greedy, held, p, act):
    """:meth:`dwl_cli.core.policy.DwlDriver.act` for B robots: writes p (B, m), act (B, q) and, at a
    ``decide`` step, held (B,) (drawn, or the most probable source if ``greedy``); False if a robot has no
    source with data and weight."""
    B, m, q = obs.shape[0], log_weights.shape[1], A.shape[0]
    lanes = np.empty((q + 2, LANES))
    lb, mx, tot = np.empty(LANES), np.empty(2 * LANES), np.empty(q + 1)
    z = np.zeros((1, X.shape[0]))  # zeros after its d, as X's rows
    pa, ls, e = np.zeros((1, m, q)), np.empty((1, m)), np.empty(m)
    bits, pos = scratch_words(offsets), np.empty(LANES, np.int64)
    pol = (X, A, flags, offsets, params, cut, grids, starts, cols)
    work = (z, pa, ls, e, bits, pos, lanes, lb, mx, tot)
    for b in range(B):
        ok, held[b] = _drive_one(obs[b], low, high, pol, need[b], bound, log_weights[b], avail[b], u[b], gamma, decide,
                                 greedy, held[b], work, p[b], act[b])
        if not ok:
            return False
    return True


# ------------------------------------------------------------------ track
@numba.njit(inline="always", fastmath=False)
def _max(a, b):
    return a if a >= b else b  # numpy.maximum


@numba.njit(inline="always", fastmath=False)
def _min(a, b):
    return a if a <= b else b  # numpy.minimum


@numba.njit(inline="always", fastmath=False)
def _clip(x, lo, hi):
    m = x if x > lo else lo  # numpy.clip
    return m if m < hi else hi


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _locate_one(x, y, T, last):
    P = T.shape[1]
    best, k = np.inf, 0
    best_s, best_lat = 0.0, 0.0
    for i in range(P):
        px, py, c, s, half, r = T[0, i], T[1, i], T[2, i], T[3, i], T[4, i], T[5, i]
        dx, dy = x - px, y - py
        if T[10, i] != 0.0:  # an arc
            fx, fy = x - T[6, i], y - T[7, i]
            rho = math.hypot(fx, fy)
            alpha = math.atan2(fy, fx)
            a = T[8, i] * (alpha - T[9, i]) - half
            delta = ((a + math.pi) % _TWO_PI - math.pi) + half
            s_loc = r * delta
            lat = T[8, i] * (r - rho)
        else:
            s_loc = dx * c + dy * s
            lat = -dx * s + dy * c
        if s_loc >= 0.0 and s_loc <= T[11, i]:
            dist = abs(lat)
        else:
            dist = _min(math.hypot(dx, dy), math.hypot(x - T[12, i], y - T[13, i]))
        if dist < best or i == 0:
            best, k, best_s, best_lat = dist, i, s_loc, lat
    L = T[11, k]
    sl = _max(best_s, 0.0) if k == last else _clip(best_s, 0.0, L)
    progress = _max(T[14, k] + sl, 0.0)
    turn = T[8, k] * _clip(sl, 0.0, L) / T[5, k] if T[10, k] != 0.0 else 0.0
    return progress, best_lat, best, T[15, k] + turn, k


@_njit
def locate(xs, ys, T, progress, lateral, offset, tangent, piece):
    """:meth:`dwl_cli.core.track.Track.locate`: xs, ys (B,) -> the outputs (B,)."""
    last = T.shape[1] - 1
    for b in range(xs.shape[0]):
        progress[b], lateral[b], offset[b], tangent[b], piece[b] = _locate_one(xs[b], ys[b], T, last)


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _cast_one(ox, oy, ang, seg, arc, max_range):
    ux, uy = math.cos(ang), math.sin(ang)
    best, side = np.inf, 0.5
    if seg.shape[0]:
        tmin, k = np.inf, 0
        for i in range(seg.shape[0]):
            wx, wy = seg[i, 0] - ox, seg[i, 1] - oy
            dx, dy = seg[i, 2], seg[i, 3]
            den = ux * dy - uy * dx
            ok = abs(den) > 1e-12
            if not ok:
                den = 1.0
            t = (wx * dy - wy * dx) / den
            u = (wx * uy - wy * ux) / den
            if not (ok and t >= 0 and u >= 0 and u <= 1):
                t = np.inf
            if t < tmin:
                tmin, k = t, i
        best = tmin
        if best < np.inf:
            side = seg[k, 4]
    if arc.shape[0]:
        tmin, k = np.inf, 0
        for i in range(arc.shape[0]):
            fx, fy = ox - arc[i, 0], oy - arc[i, 1]
            b = ux * fx + uy * fy
            disc = b * b - (fx * fx + fy * fy - arc[i, 2])
            sq = math.sqrt(_max(disc, 0.0))
            fm, um = fx * arc[i, 3] + fy * arc[i, 4], ux * arc[i, 3] + uy * arc[i, 4]
            miss = disc < 0
            lim = arc[i, 5]
            t0, t1 = -b - sq, sq - b
            if miss or t0 < 0 or fm + t0 * um < lim:
                t0 = np.inf
            if miss or t1 < 0 or fm + t1 * um < lim:
                t1 = np.inf
            t = _min(t0, t1)
            if t < tmin:
                tmin, k = t, i
        if tmin < best:
            best, side = tmin, arc[k, 6]
    if best > max_range:
        return max_range, 0.5
    return best, side


@_njit
def cast(ox, oy, angle, seg, arc, max_range, dist, side):
    """:meth:`dwl_cli.core.track.Track.cast`: ox, oy (B,), angle (B, R) -> dist, side (B, R)."""
    for b in range(angle.shape[0]):
        for j in range(angle.shape[1]):
            dist[b, j], side[b, j] = _cast_one(ox[b], oy[b], angle[b, j], seg, arc, max_range)


# ------------------------------------------------------------------ simulator
@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _observe_one(x, y, h, noise, rad, seg, arc, max_range, sensor_noise, ratio_max, z):
    """One robot of :func:`observe`: pose x, y, h, noise (R,) -> z (5,)."""
    for j in range(rad.shape[0]):
        dist, side = _cast_one(x, y, h + rad[j], seg, arc, max_range)
        z[j] = _clip(dist * (1.0 + sensor_noise * noise[j]), 0.0, max_range)
        if j == 1:
            z[4] = side
    z[3] = _clip(z[0] / _max(z[2], 1e-9), 0.0, ratio_max)


@_njit
def observe(state, noise, rad, seg, arc, max_range, sensor_noise, ratio_max, z):
    """:func:`dwl_cli.core.sim.observe`: state (B, 4), noise (B, R) -> z (B, 5)."""
    for b in range(state.shape[0]):
        _observe_one(state[b, 0], state[b, 1], state[b, 2], noise[b], rad, seg, arc, max_range, sensor_noise,
                     ratio_max, z[b])


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _step_one(state, action, noise, v_max, omega_max, dt, accel, speed_noise, turn_noise, T, out, act):
    """One robot of :func:`step`: state (4,), action (2,), noise (2,) -> out (4,), act (2,); returns
    (v_exec, progress, lateral, offset, tangent, piece)."""
    dv_max = accel * dt
    vt = _clip(action[0], 0.0, v_max)
    om = _clip(action[1], -omega_max, omega_max)
    act[0], act[1] = vt, om
    v0 = state[3]
    v = v0 + _clip(vt - v0, -dv_max, dv_max)
    ve = _max(v * (1.0 + speed_noise * noise[0]), 0.0)
    dth = om * dt * (1.0 + turn_noise * noise[1])
    mid = state[2] + 0.5 * dth
    x = state[0] + ve * dt * math.cos(mid)
    y = state[1] + ve * dt * math.sin(mid)
    out[0], out[1], out[2], out[3] = x, y, state[2] + dth, v
    p, lat, off, tan, k = _locate_one(x, y, T, T.shape[1] - 1)
    return ve, p, lat, off, tan, k


@_njit
def step(state, action, noise, v_max, omega_max, dt, accel, speed_noise, turn_noise, T, length, half_width,
         out, act, v_exec, progress, lateral, offset, tangent, piece, won, lost):
    """:func:`dwl_cli.core.sim.step` for B robots: writes ``out`` (B, 4), ``act`` (B, 2) and the rest (B,)."""
    for b in range(state.shape[0]):
        v_exec[b], progress[b], lateral[b], offset[b], tangent[b], piece[b] = _step_one(
            state[b], action[b], noise[b], v_max, omega_max, dt, accel, speed_noise, turn_noise, T, out[b], act[b])
        won[b] = progress[b] >= length
        lost[b] = (not won[b]) and offset[b] > half_width


# ------------------------------------------------------------------ episode
RUNNING, SUCCESS, OUT_OF_BOUNDS = 0, 1, 2
NO_SOURCE = -1


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _advance(state, b, row, z, a2, s2, ve, pr, off, length, half_width, steps, prog, code, t):
    """Record robot b's step t in ``row`` (12,) (z, the executed action, the pose before, v_exec, progress),
    move it to ``s2`` and mark its outcome."""
    for j in range(5):
        row[j] = z[j]
    row[5], row[6] = a2[0], a2[1]
    row[7], row[8], row[9] = state[b, 0], state[b, 1], state[b, 2]
    row[10], row[11] = ve, pr
    for j in range(4):
        state[b, j] = s2[j]
    steps[b] = t + 1
    prog[b] = pr
    if pr >= length:
        code[b] = SUCCESS
    elif off > half_width:
        code[b] = OUT_OF_BOUNDS


@_njit
def episode(state, noise, steps, code, prog, rec, col, rec_t0, robot, rad, seg, arc, T,
            X, A, flags, offsets, params, cut, grids, starts, cols, low, high, bound, log_weights, need, u, selection,
            held, pick, P, first, b0, b1, t0, t1):
    """Steps t0..t1-1 of robots b0..b1-1 (rows of the simulator's arrays) that are still running, each step
    observe, drive (the rows' policy, its robots from row ``first``), clip, step and record in one loop.

    Simulator: state (B, 4), noise (B, CHUNK, 5), steps (B,) int64, code (B,) int8 (RUNNING, SUCCESS,
    OUT_OF_BOUNDS), prog (B,) progress, rec (L, c, 12) the record of steps rec_t0.., col (B,) each row's column
    of rec; robot (11,) v_max, omega_max, dt, accel, speed_noise, turn_noise, sensor_noise, max_range,
    ratio_max, length, half_width.  Driver (rows first..): log_weights, need (b, m), u (b, c) its numbers of
    steps t mod c, selection (4,)
    hold, gamma, lean, greedy, held (b,), pick (cap, b) int16, P (cap, b, m).  Returns 0, or NO_SOURCE."""
    B, m, q = state.shape[0], log_weights.shape[1], A.shape[0]
    chunk = noise.shape[1]
    v_max, omega_max, dt, accel = robot[0], robot[1], robot[2], robot[3]
    speed_noise, turn_noise, sensor_noise, max_range = robot[4], robot[5], robot[6], robot[7]
    ratio_max, length, half_width = robot[8], robot[9], robot[10]
    hold, gamma, lean, greedy = np.int64(selection[0]), selection[1], selection[2] != 0.0, selection[3] != 0.0
    lanes = np.empty((q + 2, LANES))
    lb, mx, tot = np.empty(LANES), np.empty(2 * LANES), np.empty(q + 1)
    zs = np.zeros((1, X.shape[0]))
    pa, ls, e = np.zeros((1, m, q)), np.empty((1, m)), np.empty(m)
    bits, pos = scratch_words(offsets), np.empty(LANES, np.int64)
    pol = (X, A, flags, offsets, params, cut, grids, starts, cols)
    work = (zs, pa, ls, e, bits, pos, lanes, lb, mx, tot)
    z, a, a2, s2 = np.empty(5), np.empty(q), np.empty(2), np.empty(4)
    pairs = np.empty(m, dtype=np.bool_)
    for b in range(b0, b1):
        r = b - first
        for t in range(t0, t1):
            if code[b] != RUNNING:
                break
            nz = noise[b, t % chunk]
            _observe_one(state[b, 0], state[b, 1], state[b, 2], nz[2:], rad, seg, arc, max_range, sensor_noise,
                         ratio_max, z)
            decide = (t == 0) if hold == 0 else (t % hold == 0)
            for i in range(m):
                pairs[i] = need[r, i] if (decide or not lean) else (i == held[r])
            ok, h = _drive_one(z, low, high, pol, pairs, bound, log_weights[r], need[r], u[r, t % u.shape[1]], gamma,
                               decide, greedy, held[r], work, P[t, r], a)
            if not ok:
                return NO_SOURCE
            held[r] = h
            pick[t, r] = h
            ve, pr, lat, off, tan, k = _step_one(state[b], a, nz, v_max, omega_max, dt, accel, speed_noise,
                                                 turn_noise, T, s2, a2)
            _advance(state, b, rec[t - rec_t0, col[b]], z, a2, s2, ve, pr, off, length, half_width, steps, prog, code,
                     t)
    return 0


# ------------------------------------------------------------------ the scripted teacher
@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _curvature(s, curv, length):
    """:meth:`dwl_cli.core.track.Track.curvature_at` of one arc length; curv (4, P) s0, is_arc, sign, radius."""
    s = _clip(s, 0.0, length)
    i = np.searchsorted(curv[0], s, side="right") - 1
    i = 0 if i < 0 else (curv.shape[1] - 1 if i > curv.shape[1] - 1 else i)
    return curv[2, i] / curv[3, i] if curv[1, i] != 0.0 else 0.0


@numba.njit(inline="always", fastmath=False, error_model="numpy")
def _desired(progress, lateral, heading_err, v, k, ahead, preview, band, curv, length, out):
    """:meth:`dwl_cli.core.teachers.ScriptedTeacher.desired` of one perceived state -> out (2,); k (14,) the
    profile's numbers (see :func:`teach`), ahead (11,) horizon x fractions, preview (20,) seconds ahead,
    band (20,) 2 slew t."""
    v_top, two_brake, delay_dt, bd, cfom, om_max = k[0], k[1], k[2], k[3], k[4], k[5]
    hg, lg, lookahead = k[6], k[7], k[8]
    now = progress + delay_dt * _max(v, 0.0)
    v_des = np.inf
    for j in range(ahead.shape[0]):
        kappa = abs(_curvature(now + ahead[j], curv, length))
        vc = _min(v_top, cfom / _max(kappa, 1e-9))
        dist_to = _max(ahead[j] - bd, 0.0)
        w = math.sqrt(vc * vc + two_brake * dist_to)
        v_des = w if j == 0 else _min(v_des, w)
    vv = _max(v, 0.05)
    lo, hi = -np.inf, np.inf
    for j in range(preview.shape[0]):
        w_req = _curvature(now + vv * preview[j], curv, length) * vv
        lo = w_req - band[j] if j == 0 else _max(lo, w_req - band[j])
        hi = w_req + band[j] if j == 0 else _min(hi, w_req + band[j])
    wish = _curvature(now + lookahead * _max(vv, 0.2), curv, length) * vv
    ff = _min(_max(wish, lo), hi) if lo <= hi else 0.5 * (lo + hi)
    omega = ff - hg * heading_err - lg * lateral
    out[0], out[1] = v_des, _min(_max(omega, -om_max), om_max)


@_njit
def teach(state, noise, steps, code, prog, lat, tan, rec, col, rec_t0, robot, rad, seg, arc, T,
          k, ahead, preview, band, curv, seen, eps, setpoint, press, first, b0, b1, t0, t1):
    """:class:`dwl_cli.core.teachers.ScriptedTeacher` driving steps t0..t1-1 of robots b0..b1-1 in one loop, as
    :func:`episode` (its simulator arrays, and lat, tan (B,) the lateral offset and tangent now).  Teacher
    (rows first..): k (14,) v_top, 2 brake, delay dt, brake_distance, corner_factor omega_max, omega_max,
    heading_gain, lateral_gain, lookahead, noise, speed_step, turn_step, delay, interval; seen (b, delay + 1,
    4), eps (b, c, 2) its perception noise of steps t mod c, setpoint (b, 2), press (cap, b, 2) int8 the presses."""
    chunk = noise.shape[1]
    v_max, omega_max, dt, accel = robot[0], robot[1], robot[2], robot[3]
    speed_noise, turn_noise, sensor_noise, max_range = robot[4], robot[5], robot[6], robot[7]
    ratio_max, length, half_width = robot[8], robot[9], robot[10]
    pnoise, steps_sv, delay, interval = k[9], k[10:12], np.int64(k[12]), np.int64(k[13])
    z, a2, s2, want, sn, now = np.empty(5), np.empty(2), np.empty(4), np.empty(2), np.empty(4), np.empty(4)
    lows, highs = np.array([0.0, -omega_max]), np.array([v_max, omega_max])
    for b in range(b0, b1):
        r = b - first
        for t in range(t0, t1):
            if code[b] != RUNNING:
                break
            nz = noise[b, t % chunk]
            _observe_one(state[b, 0], state[b, 1], state[b, 2], nz[2:], rad, seg, arc, max_range, sensor_noise,
                         ratio_max, z)
            now[0], now[1] = prog[b], lat[b]
            now[2] = (state[b, 2] - tan[b] + math.pi) % _TWO_PI - math.pi  # track.wrap_angle
            now[3] = state[b, 3]
            if t == 0:
                for j in range(delay + 1):
                    seen[r, j] = now
            seen[r, t % (delay + 1)] = now
            for j in range(4):
                sn[j] = seen[r, (t + 1) % (delay + 1), j] if delay else now[j]
            if pnoise > 0:
                sn[1] = sn[1] + pnoise * eps[r, t % eps.shape[1], 0]
                sn[2] = sn[2] + pnoise * eps[r, t % eps.shape[1], 1]
            _desired(sn[0], sn[1], sn[2], sn[3], k, ahead, preview, band, curv, length, want)
            press[t, r, 0], press[t, r, 1] = 0, 0
            if t % interval == 0:  # teachers.press_keys
                for j in range(2):
                    gap = want[j] - setpoint[r, j]
                    pj = (1.0 if gap > 0 else -1.0) if abs(gap) > 0.5 * steps_sv[j] else 0.0
                    setpoint[r, j] = _min(_max(setpoint[r, j] + pj * steps_sv[j], lows[j]), highs[j])
                    press[t, r, j] = np.int8(pj)
            ve, pr, la, off, tn, kk = _step_one(state[b], setpoint[r], nz, v_max, omega_max, dt, accel, speed_noise,
                                                turn_noise, T, s2, a2)
            _advance(state, b, rec[t - rec_t0, col[b]], z, a2, s2, ve, pr, off, length, half_width, steps, prog, code,
                     t)
            lat[b], tan[b] = la, tn
    return 0
