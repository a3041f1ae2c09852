"""Track geometry: a corridor of constant ``width`` around a centerline of lines and arcs (the pieces'
primitives; the per-piece arrays and ``Location.piece`` index primitives, ``piece_of`` maps them to
pieces).  Metres; headings in radians counter-clockwise from +x; lateral offset positive to the left."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dwl_cli.core.models import TrackConfig
from dwl_cli.core.pieces import ArcPrimitive
from dwl_cli.errors import InputError

TWO_PI = 2.0 * math.pi

MAX_CHECK_POINTS = 4_000_000
"""The most centerline points the overlap check samples (32 MB a coordinate): bounds a track's length per width."""


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


PAIRWISE_POINTS = 1024
"""Up to this many centerline points, the overlap check compares every pair in numpy (arrays of 8 MB at
most); more go to scipy's KD-tree, which takes about 0.2 s to import (every shipped track is shorter)."""


def _close_pairs(x: np.ndarray, y: np.ndarray, r: float) -> np.ndarray:
    if len(x) <= PAIRWISE_POINTS:
        d2 = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
        return np.argwhere(np.triu(d2 <= r * r, 1))
    from scipy.spatial import (
        cKDTree,  # lazy: start-up time (scipy.spatial is slow to import)
    )

    pairs = cKDTree(np.column_stack([x, y])).query_pairs(r, output_type="ndarray")
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if len(pairs) else pairs.reshape(0, 2)


@dataclass(frozen=True)
class Location:
    """Where B positions are: progress (B,) m along the centerline (>= 0), lateral (B,) m signed (left +),
    offset (B,) m to the centerline, tangent (B,) rad, piece (B,) int64 the nearest primitive."""

    progress: np.ndarray
    lateral: np.ndarray
    offset: np.ndarray
    tangent: np.ndarray
    piece: np.ndarray


class Track:
    """The geometry of a :class:`~dwl_cli.core.models.TrackConfig`; InputError (naming ``source``) for an
    arc tighter than half the width or a corridor that overlaps itself."""

    def __init__(self, config: TrackConfig, source: str = "track") -> None:
        self.config = config
        self.name = config.name
        self.width = float(config.width)
        self.half_width = 0.5 * self.width
        # the track is built from its pieces' primitives (lines and arcs): piece_of[j] is primitive j's piece
        prims = [(i, q) for i, p in enumerate(config.pieces) for q in p.primitives()]
        n = len(prims)
        px, py, th = np.zeros(n), np.zeros(n), np.zeros(n)
        s0, length = np.zeros(n), np.zeros(n)
        is_arc = np.zeros(n, dtype=bool)
        radius, sign, sweep = np.full(n, np.inf), np.zeros(n), np.zeros(n)
        x, y = config.start.x, config.start.y
        h = math.radians(config.start.heading_deg)
        s = 0.0
        for j, (i, q) in enumerate(prims):
            px[j], py[j], th[j], s0[j] = x, y, h, s
            if isinstance(q, ArcPrimitive):
                if q.radius <= self.half_width:
                    field = f"pieces[{i}].radius" if hasattr(config.pieces[i], "radius") else f"pieces[{i}]"
                    raise InputError(
                        f"{source}: field '{field}': {q.radius} m is not more than half the "
                        f"width ({self.half_width} m), so the corridor folds over itself. "
                        "Use a larger radius or a narrower track."
                    )
                is_arc[j], radius[j] = True, q.radius
                sign[j] = q.sign
                sweep[j] = q.sweep
                length[j] = q.radius * sweep[j]
                cx, cy = x - sign[j] * q.radius * math.sin(h), y + sign[j] * q.radius * math.cos(h)
                h2 = h + sign[j] * sweep[j]
                x, y = cx + sign[j] * q.radius * math.sin(h2), cy - sign[j] * q.radius * math.cos(h2)
                h = h2
            else:
                length[j] = q.length
                x, y = x + q.length * math.cos(h), y + q.length * math.sin(h)
            s += length[j]
        self.piece_of = np.array([i for i, _ in prims], dtype=np.int64)
        self.px, self.py, self.heading0, self.s0, self.piece_length = px, py, th, s0, length
        self.is_arc, self.radius, self.sign, self.sweep = is_arc, radius, sign, sweep
        self.length = float(s)
        self.end = (x, y, h)
        # arc centres and start angles (phi of the start point seen from the centre)
        self.cx = np.where(is_arc, px - sign * np.where(is_arc, radius, 0) * np.sin(th), 0.0)
        self.cy = np.where(is_arc, py + sign * np.where(is_arc, radius, 0) * np.cos(th), 0.0)
        self.phi0 = th - sign * (math.pi / 2)
        self._build_borders()
        # jit.locate's piece table (16, P), rows as in jit._locate_one (radius 1 for straights)
        self._piece_table = np.ascontiguousarray(np.vstack([
            px, py, np.cos(th), np.sin(th), 0.5 * sweep, np.where(is_arc, radius, 1.0), self.cx, self.cy, sign,
            self.phi0, is_arc.astype(float), length, self._end_x, self._end_y, s0, th]))
        self._check_overlap(source)

    # ------------------------------------------------------------ geometry
    def point_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centerline (x, y, heading) at arc lengths ``s`` ((n,) float64, clipped to [0, length])."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1)
        d = s - self.s0[i]
        arc = self.is_arc[i]
        r = np.where(arc, self.radius[i], 1.0)
        ang = np.where(arc, self.sign[i] * d / r, 0.0)
        h = self.heading0[i] + ang
        xs = self.px[i] + d * np.cos(self.heading0[i])
        ys = self.py[i] + d * np.sin(self.heading0[i])
        xa = self.cx[i] + self.sign[i] * r * np.sin(h)
        ya = self.cy[i] - self.sign[i] * r * np.cos(h)
        return np.where(arc, xa, xs), np.where(arc, ya, ys), h

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, positive turning left) at arc lengths ``s`` ((n,) float64)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1)
        return np.where(self.is_arc[i], self.sign[i] / self.radius[i], 0.0)

    def locate(self, x: np.ndarray, y: np.ndarray) -> Location:
        """Project positions ``x, y`` ((B,) float64) onto the nearest piece of the centerline."""
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        x = np.ascontiguousarray(x, dtype=float)
        y = np.ascontiguousarray(y, dtype=float)
        B = x.shape[0]
        out = np.empty((4, B))
        piece = np.empty(B, dtype=np.int64)
        jit.locate(x, y, self._piece_table, out[0], out[1], out[2], out[3], piece)
        return Location(out[0], out[1], out[2], out[3], piece)

    # ------------------------------------------------------------ borders and rays
    def _build_borders(self) -> None:
        ex, ey, _ = self.point_at(self.s0 + self.piece_length - 1e-12)
        # exact piece ends (point_at clips the last one at the track length)
        self._end_x, self._end_y = ex, ey
        hw = self.half_width
        seg, arcs = [], []
        for i in range(len(self.s0)):
            for side, off in ((1, hw), (0, -hw)):  # side 1 = left border, 0 = right border
                if self.is_arc[i]:
                    r = self.radius[i] - self.sign[i] * off
                    arcs.append((self.cx[i], self.cy[i], r, self.phi0[i], self.sign[i] * self.sweep[i], side))
                else:
                    nx, ny = -math.sin(self.heading0[i]), math.cos(self.heading0[i])
                    ax, ay = self.px[i] + off * nx, self.py[i] + off * ny
                    L = self.piece_length[i]
                    dx, dy = L * math.cos(self.heading0[i]), L * math.sin(self.heading0[i])
                    seg.append((ax, ay, dx, dy, side))
        self._seg = np.array(seg, dtype=float).reshape(-1, 5)
        self._arc = np.array(arcs, dtype=float).reshape(-1, 6)
        cx, cy, r, phi0, sw, sd = (np.ascontiguousarray(c) for c in self._arc.T)  # numpy's SIMD cos: contiguous
        # a point h (from the centre) on the circle is on the arc iff its angle from the arc's middle
        # direction m is at most half the sweep: h . m >= r cos(half), less a margin that keeps the
        # end points (where the next border starts) inside
        mid = phi0 + 0.5 * sw
        lim = r * np.cos(0.5 * np.abs(sw)) - 1e-12 * r
        # jit.cast's tables: segments (S, 5) (x, y, dx, dy, side), arcs (A, 7) (cx, cy, r^2, m, lim, side)
        self._arc_table = np.ascontiguousarray(np.column_stack([cx, cy, r * r, np.cos(mid), np.sin(mid), lim, sd])).reshape(-1, 7)
        self._seg_table = np.ascontiguousarray(self._seg)

    def cast(self, ox: np.ndarray, oy: np.ndarray, angle: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """Rays from ox, oy (B,) at headings angle (B, R): ``dist`` (B, R) to the first border (at most
        ``max_range``) and ``side`` (B, R): 1 left border, 0 right, 0.5 nothing in range."""
        from dwl_cli.core import jit  # lazy: start-up time (numba)

        angle = np.ascontiguousarray(angle, dtype=float)
        dist, side = np.empty(angle.shape), np.empty(angle.shape)
        jit.cast(np.ascontiguousarray(ox, dtype=float), np.ascontiguousarray(oy, dtype=float), angle,
                 self._seg_table, self._arc_table, float(max_range), dist, side)
        return dist, side

    # ------------------------------------------------------------ validation
    def _check_overlap(self, source: str) -> None:
        """Refuse centerline points more than pi width / 2 apart along the track but less than a width apart."""
        step = min(0.05, self.width / 4)
        n = max(2, int(math.ceil(self.length / step)) + 1)
        if n > MAX_CHECK_POINTS:
            raise InputError(
                f"{source}: field 'width': a corridor {self.width} m wide on a {self.length:.6g} m centerline needs "
                f"{n} points to check for overlaps, more than {MAX_CHECK_POINTS}; use a track at most "
                f"{MAX_CHECK_POINTS * step:.6g} m long at this width, or a wider corridor."
            )
        s = np.linspace(0.0, self.length, n)
        x, y, _ = self.point_at(s)
        gap = math.pi * self.width / 2 + 2 * step
        pairs = _close_pairs(x, y, self.width - 1e-9)
        if len(pairs):
            far = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > gap
            if far.any():
                i, j = pairs[far][0]
                d = math.hypot(x[i] - x[j], y[i] - y[j])
                raise InputError(
                    f"{source}: field 'pieces': the corridor overlaps itself: the centerline at "
                    f"{min(s[i], s[j]):.2f} m and at {max(s[i], s[j]):.2f} m is {d:.2f} m apart, less than "
                    f"the width {self.width} m. Change the pieces or narrow the track."
                )

    def borders(self, ds: float = 0.02) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centerline, left and right border, each (n, 2), sampled every ``ds`` m (for drawing)."""
        x, y = self.polyline(ds)
        heading = np.arctan2(np.gradient(y), np.gradient(x))
        centre = np.column_stack([x, y])
        normal = np.column_stack([-np.sin(heading), np.cos(heading)])
        return centre, centre + self.half_width * normal, centre - self.half_width * normal

    def polyline(self, ds: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
        """Centerline sampled every ``ds`` m: x, y, each (n,) float64 (for plots and checks)."""
        s = np.linspace(0.0, self.length, max(2, int(math.ceil(self.length / ds)) + 1))
        x, y, _ = self.point_at(s)
        return x, y
