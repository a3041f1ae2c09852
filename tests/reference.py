"""Plain numpy versions of the compiled inner loops (dwl_cli.core.jit): the reference they are checked against.

Each function does the float64 operations of its compiled counterpart in the same order, so the two give
the same bits (tests/test_compiled.py): the kernel sums (``exp_weights``, ``slice_sums``,
``source_predict``, ``policy_predict``, ``selection_probabilities``, ``ReferenceDriver``) and the
simulator (``locate``, ``cast``, ``step``, ``observe``), built from public inputs only.
"""

from __future__ import annotations

import math

import numpy as np

from dwl_cli.core.kernel_math import CLAMP, LANES, SHIFT_BELOW, UNDERFLOW, exp_reduced
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import CUTOFF_BOUND, FLAG_DIM, NO_SOURCE, scale
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.sim import StepResult
from dwl_cli.core.spaces import clip_action
from dwl_cli.core.track import Location, Track, wrap_angle

CHUNK_VALUES = 1 << 17
"""source_predict computes at most about this many log-kernels at a time."""
MIN_KEPT_LOG = math.log(1e-3)
"""The policy's cut-off is sized for queries whose kept kernel mass is at least this."""


# ------------------------------------------------------------------ kernel sums
def exp_weights(x: np.ndarray) -> np.ndarray:
    """e^x of x <= 0 by kernel_math.exp_reduced: any shape -> the same shape."""
    x = np.asarray(x, dtype=float)
    kf, p = exp_reduced(np.maximum(x, CLAMP))
    scale2k = ((kf.astype(np.int64) + 1023) << 52).view(np.float64)
    return np.where(x < UNDERFLOW, 0.0, p * scale2k)


def log_kernels(z: np.ndarray, x: np.ndarray, c: float) -> np.ndarray:
    """l of queries z (b, d) and points x (d, L): ((x_0 - z_0)^2 + (x_1 - z_1)^2 + ...) * c, (b, L)."""
    e = x[0][None, :] - z[:, :1]
    s = e * e
    for k in range(1, x.shape[0]):
        e = x[k][None, :] - z[:, k : k + 1]
        s = s + e * e
    return s * c


def lane_sums(w: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The LANES running sums of [w a_0, ..., w a_{q-1}, w], point j in lane j mod LANES: (b, q + 1, LANES)."""
    b, L = w.shape
    m = -(-L // LANES)
    wp = np.zeros((b, m * LANES))
    wp[:, :L] = w
    ap = np.zeros((a.shape[0], m * LANES))
    ap[:, :L] = a
    wp3 = wp.reshape(b, m, LANES)
    out = np.empty((b, a.shape[0] + 1, LANES))
    for k in range(a.shape[0]):
        np.add.reduce(wp3 * ap[k].reshape(1, m, LANES), axis=1, initial=0.0, out=out[:, k])
    np.add.reduce(wp3, axis=1, initial=0.0, out=out[:, -1])
    return out


def fold_lanes(lanes: np.ndarray) -> np.ndarray:
    """The sums of LANES running sums, added by halves: (..., LANES) -> (...)."""
    s = lanes
    while s.shape[-1] > 1:
        h = s.shape[-1] // 2
        s = s[..., :h] + s[..., h:]
    return s[..., 0]


def slice_sums(z, x, a, c, shift=None):
    """Sums (b, q + 1) of [w a, w] over points x (d, L), a (q, L) and the largest log-kernel (b,)."""
    if x.shape[1] == 0:
        return np.zeros((len(z), a.shape[0] + 1)), np.full(len(z), -np.inf)
    l = log_kernels(z, x, c)
    top = np.maximum.reduce(l, axis=1)
    w = exp_weights(l if shift is None else l - shift[:, None])
    return fold_lanes(lane_sums(w, a)), top


def source_predict(points, actions, bandwidth, queries, cutoff=True, chunk=CHUNK_VALUES, cut_dim=None):
    """SourceKernel(points, actions, bandwidth, cutoff).predict(queries): (B, q), (B,); cut_dim None: FLAG_DIM
    (d - 1 for d <= FLAG_DIM), as a config without one."""
    x, a = np.asarray(points, dtype=float), np.asarray(actions, dtype=float)
    n, d = x.shape
    h = float(bandwidth)
    if cut_dim is None:
        cut_dim = FLAG_DIM if d > FLAG_DIM else d - 1
    order = np.argsort(x[:, cut_dim], kind="stable") if cutoff else np.arange(n)
    X, A = np.ascontiguousarray(x[order].T), np.ascontiguousarray(a[order].T)
    flags, c = X[cut_dim], -0.5 / (h * h)
    log_edge = math.log(CUTOFF_BOUND) + MIN_KEPT_LOG - math.log(n)
    edge, delta = math.exp(log_edge), h * math.sqrt(-2.0 * log_edge)
    cut = bool(cutoff and (flags[-1] - flags[0]) > delta)
    z = np.ascontiguousarray(queries, dtype=float)
    B = z.shape[0]
    if cut:
        lo = np.searchsorted(flags, z[:, cut_dim] - delta, side="left")
        hi = np.searchsorted(flags, z[:, cut_dim] + delta, side="right")
    else:
        lo, hi = np.zeros(B, dtype=np.int64), np.full(B, n, dtype=np.int64)

    def sums(zr, lo_, hi_, shift):
        per = max(1, chunk // max(1, hi_ - lo_))
        parts = [slice_sums(zr[k : k + per], X[:, lo_:hi_], A[:, lo_:hi_], c, None if shift is None else shift[k : k + per])
                 for k in range(0, len(zr), per)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def by_slice(rows, shift=None):
        keys = lo[rows] * (n + 1) + hi[rows]
        for key in np.unique(keys):
            r = rows[keys == key]
            acc[r], top[r] = sums(z[r], *divmod(int(key), n + 1), None if shift is None else shift[r])

    acc, top = np.empty((B, A.shape[0] + 1)), np.empty(B)
    by_slice(np.arange(B))
    if cut:  # each neglected point weighs at most e^log_edge
        ok = (top >= log_edge) & ((n - (hi - lo)) * edge <= CUTOFF_BOUND * acc[:, -1])
        dense = np.flatnonzero(~ok & ((hi - lo) < n))
        if dense.size:
            lo[dense], hi[dense] = 0, n
            by_slice(dense)
    far = np.flatnonzero(top < SHIFT_BELOW)
    if far.size:
        by_slice(far, top.copy())
    return acc[:, :-1] / acc[:, -1:], np.minimum(top, 0.0)


def policy_predict(config: PolicyConfig, sources: dict, obs: np.ndarray, need: np.ndarray | None = None):
    """KernelPolicy(config, sources).predict(obs, need): act (B, m, q), log_support (B, m)."""
    z = scale(np.atleast_2d(obs), config)
    B, m = z.shape[0], len(sources)
    q = next((np.shape(a)[1] for o, a in sources.values() if len(o) or np.ndim(a) == 2), 1)
    act, logs = np.zeros((B, m, q)), np.full((B, m), -np.inf)
    for i, (o, a) in enumerate(sources.values()):
        rows = np.arange(B) if need is None else np.flatnonzero(need[:, i])
        if len(o) and rows.size:
            act[rows, i], logs[rows, i] = source_predict(scale(o, config), a, config.bandwidth, z[rows],
                                                         cut_dim=config.cut_dim)
    return act, logs


def selection_probabilities(log_weights, log_support):
    """p = softmax(log w + log support) per row, the sum added in source order: (B, m)."""
    s = np.asarray(log_weights, dtype=float) + log_support
    top = np.maximum.reduce(s, axis=1)[:, None]
    if not np.all(np.isfinite(top)):
        raise ValueError(NO_SOURCE)
    e = exp_weights(s - top)
    total = e[:, 0]
    for i in range(1, e.shape[1]):
        total = total + e[:, i]
    return e / total[:, None]


class ReferenceDriver:
    """DwlDriver(KernelPolicy(config, sources), log_weights, rngs, selection, lean) for all robots at every step."""

    def __init__(self, config: PolicyConfig, sources: dict, log_weights, rngs, selection=SourceSelection(),
                 lean=False):
        self.config, self.sources, self.rngs, self.selection, self.lean = config, sources, rngs, selection, lean
        B, m = len(rngs), len(sources)
        has = np.array([len(o) > 0 for o, _ in sources.values()])
        self.log_weights = np.where(has, np.broadcast_to(np.asarray(log_weights, dtype=float), (B, m)), -np.inf)
        self.need = np.isfinite(self.log_weights)
        self.held = np.zeros(B, dtype=np.int64)
        self.chosen, self.probs = [], []

    def act(self, t: int, obs: np.ndarray) -> np.ndarray:
        hold, g = self.selection.hold, self.selection.gamma
        decide = (t == 0) if hold == 0 else (t % hold == 0)
        B = len(self.rngs)
        need = self.need
        if self.lean and not decide:
            need = np.zeros_like(need)
            need[np.arange(B), self.held] = True
        u = np.array([rng.random() for rng in self.rngs])
        act, logs = policy_predict(self.config, self.sources, obs, need)
        p = selection_probabilities(self.log_weights, logs)
        if decide and self.selection.greedy:
            self.held = np.argmax(p, axis=1)
        elif decide:
            q = (1 - g) * p + g * self.need / self.need.sum(axis=1, keepdims=True) if g > 0 else p
            self.held = np.minimum((np.cumsum(q, axis=1) < u[:, None]).sum(axis=1), p.shape[1] - 1)
        self.chosen.append(self.held.copy())
        self.probs.append(p)
        return act[np.arange(B), self.held]


# ------------------------------------------------------------------ simulator
def atan2_libm(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """atan2 as libm computes it (numpy's SIMD arctan2 differs in the last bit for some arguments)."""
    y, x = np.broadcast_arrays(np.asarray(y, dtype=float), np.asarray(x, dtype=float))
    return np.array(list(map(math.atan2, y.ravel().tolist(), x.ravel().tolist())), dtype=float).reshape(y.shape)


def locate(track: Track, x: np.ndarray, y: np.ndarray) -> Location:
    """track.locate(x, y): every position against every piece at once."""
    t = track
    x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[:, None]
    L = t.piece_length[None, :]
    c, s, half, r = np.cos(t.heading0), np.sin(t.heading0), 0.5 * t.sweep, np.where(t.is_arc, t.radius, 1.0)
    dx, dy = x - t.px, y - t.py
    s_str, lat_str = dx * c + dy * s, -dx * s + dy * c
    fx, fy = x - t.cx, y - t.cy
    rho = np.hypot(fx, fy)
    delta = wrap_angle(t.sign * (atan2_libm(fy, fx) - t.phi0) - half) + half
    s_loc = np.where(t.is_arc, r * delta, s_str)
    lat = np.where(t.is_arc, t.sign * (r - rho), lat_str)
    inside = (s_loc >= 0.0) & (s_loc <= L)
    ex, ey, _ = t.point_at(t.s0 + t.piece_length - 1e-12)
    dist = np.where(inside, np.abs(lat), np.minimum(np.hypot(dx, dy), np.hypot(x - ex, y - ey)))
    k = np.argmin(dist, axis=1)
    rows = np.arange(x.shape[0])
    sl = s_loc[rows, k]
    sl = np.where(k == len(t.s0) - 1, np.maximum(sl, 0.0), sl.clip(0.0, t.piece_length[k]))
    progress = np.maximum(t.s0[k] + sl, 0.0)
    tangent = t.heading0[k] + np.where(t.is_arc[k], t.sign[k] * sl.clip(0, t.piece_length[k]) / r[k], 0.0)
    return Location(progress, lat[rows, k], dist[rows, k], tangent, k)


def _borders(t: Track):
    """The borders' columns: segments (x, y, dx, dy, side), arcs (cx, cy, r^2, cos m, sin m, lim, side)."""
    hw, seg, arcs = t.half_width, [], []
    for i in range(len(t.s0)):
        for side, off in ((1, hw), (0, -hw)):
            if t.is_arc[i]:
                arcs.append((t.cx[i], t.cy[i], t.radius[i] - t.sign[i] * off, t.phi0[i], t.sign[i] * t.sweep[i], side))
            else:
                nx, ny = -math.sin(t.heading0[i]), math.cos(t.heading0[i])
                L = t.piece_length[i]
                seg.append((t.px[i] + off * nx, t.py[i] + off * ny, L * math.cos(t.heading0[i]),
                            L * math.sin(t.heading0[i]), side))
    seg, arc = np.array(seg, dtype=float).reshape(-1, 5), np.array(arcs, dtype=float).reshape(-1, 6)
    cx, cy, r, phi0, sw, sd = (np.ascontiguousarray(arc[:, j]) for j in range(6))
    mid = phi0 + 0.5 * sw
    lim = r * np.cos(0.5 * np.abs(sw)) - 1e-12 * r
    return tuple(np.ascontiguousarray(seg[:, j]) for j in range(5)), (cx, cy, r * r, np.cos(mid), np.sin(mid), lim, sd)


def cast(track: Track, ox, oy, angle, max_range):
    """track.cast(ox, oy, angle, max_range): every ray against every border at once."""
    seg, arc = _borders(track)
    ux, uy = np.cos(angle)[..., None], np.sin(angle)[..., None]
    oxe, oye = ox[:, None, None], oy[:, None, None]
    best, side = np.full(angle.shape, np.inf), np.full(angle.shape, 0.5)
    if len(seg[0]):
        ax, ay, dx, dy, sd = seg
        wx, wy = ax - oxe, ay - oye
        den = ux * dy - uy * dx
        ok = np.abs(den) > 1e-12
        den = np.where(ok, den, 1.0)
        t = (wx * dy - wy * dx) / den
        u = (wx * uy - wy * ux) / den
        t = np.where(ok & (t >= 0) & (u >= 0) & (u <= 1), t, np.inf)
        k = np.argmin(t, axis=-1)
        best = np.minimum.reduce(t, axis=-1)
        side = np.where(best < np.inf, sd[k], side)
    if len(arc[0]):
        cx, cy, r2, mx, my, lim, sd = arc
        fx, fy = oxe - cx, oye - cy
        b = ux * fx + uy * fy
        disc = b * b - (fx * fx + fy * fy - r2)
        sq = np.sqrt(np.maximum(disc, 0.0))
        fm, um = fx * mx + fy * my, ux * mx + uy * my
        t = np.empty((2,) + disc.shape)
        np.subtract(-b, sq, out=t[0])
        np.subtract(sq, b, out=t[1])
        t[(disc < 0) | (t < 0) | (fm + t * um < lim)] = np.inf
        t = np.minimum(t[0], t[1])
        k = np.argmin(t, axis=-1)
        tmin = np.minimum.reduce(t, axis=-1)
        better = tmin < best
        best, side = np.where(better, tmin, best), np.where(better, sd[k], side)
    far = best > max_range
    return np.where(far, max_range, best), np.where(far, 0.5, side)


def step(track: Track, robot: RobotConfig, state, action, noise) -> StepResult:
    """sim.step: clip the action, move the unicycle, locate, end."""
    a = clip_action(action, robot)
    dv_max = robot.accel * robot.dt
    v = state[:, 3] + (a[:, 0] - state[:, 3]).clip(-dv_max, dv_max)
    v_exec = np.maximum(v * (1.0 + robot.speed_noise * noise[:, 0]), 0.0)
    dtheta = a[:, 1] * robot.dt * (1.0 + robot.turn_noise * noise[:, 1])
    mid = state[:, 2] + 0.5 * dtheta
    s2 = np.empty_like(state)
    s2[:, 0] = state[:, 0] + v_exec * robot.dt * np.cos(mid)
    s2[:, 1] = state[:, 1] + v_exec * robot.dt * np.sin(mid)
    s2[:, 2] = state[:, 2] + dtheta
    s2[:, 3] = v
    loc = locate(track, s2[:, 0], s2[:, 1])
    won = loc.progress >= track.length
    return StepResult(s2, a, v_exec, loc, won, ~won & (loc.offset > track.half_width))


def observe(track: Track, robot: RobotConfig, state, noise) -> np.ndarray:
    """sim.observe: state (B, 4), noise (B, 3) -> z (B, 5)."""
    angles = state[:, 2:3] + np.radians(np.asarray(robot.sensor_angles_deg))[None, :]
    dist, side = cast(track, state[:, 0], state[:, 1], angles, robot.max_range)
    ranges = (dist * (1.0 + robot.sensor_noise * noise)).clip(0.0, robot.max_range)
    z = np.empty((state.shape[0], 5))
    z[:, :3] = ranges
    z[:, 3] = (ranges[:, 0] / np.maximum(ranges[:, 2], 1e-9)).clip(0.0, robot.ratio_max)
    z[:, 4] = side[:, 1]
    return z
