"""Track geometry against hand-worked numbers and a brute-force ray caster."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dwl_cli.core.models import Arc, Straight, TrackConfig
from dwl_cli.core.track import Track, wrap_angle
from dwl_cli.errors import InputError
from dwl_cli.files.loaders import load_track, shipped_names

PI = math.pi
R2 = math.sqrt(2.0)


@pytest.fixture(scope="module")
def paper() -> Track:
    """The paper's geometry in a 0.8 m corridor: the hand-worked numbers below assume that width."""
    return Track(TrackConfig.model_validate({**load_track("paper").model_dump(), "width": 0.8}))


TRACKS = {name: Track(load_track(name)) for name in shipped_names("tracks")}
PAPER = TRACKS["paper"]
MIRRORED = TRACKS["paper-mirrored"]

# arcs only: left 120 deg R 1.5, right 150 deg R 1.0, left 90 deg R 2.0
CIRCLES = Track(TrackConfig(name="circles", width=0.8, pieces=[
    Arc(type="arc", radius=1.5, angle_deg=120, direction="left"),
    Arc(type="arc", radius=1.0, angle_deg=150, direction="right"),
    Arc(type="arc", radius=2.0, angle_deg=90, direction="left"),
]))


# ---------------------------------------------------------------- lengths and pieces
def test_paper_length_to_the_millimetre(paper):
    assert abs(paper.length - 10.340) < 5e-4
    assert paper.config.length == pytest.approx(paper.length, abs=1e-12)
    # by hand: 1.2 + 0.8 + 0.8 + 0.9426554 of straights, 1.2 pi/2 + 0.75 pi + 1.5 pi/2 of arcs
    assert paper.length == pytest.approx(3.7426554 + 2.1 * PI, abs=1e-12)


def test_mirrored_has_the_same_length(paper):
    assert MIRRORED.length == pytest.approx(paper.length, abs=1e-12)


def test_chicane_length():
    ch = TRACKS["chicane"]
    by_hand = 1.0 + PI / 3 + PI / 3 + 1.0 + 0.8 * 5 * PI / 6 + 1.5 + 2.0 * PI / 4 + 1.0
    assert ch.length == pytest.approx(by_hand, abs=1e-12)


def test_paper_turns_both_ways_and_has_a_turn_too_tight_for_full_speed(paper):
    arcs = [p for p in paper.config.pieces if isinstance(p, Arc)]
    assert {a.direction for a in arcs} == {"left", "right"}
    # at 1 m/s the turn-rate limit 0.52 rad/s needs a radius of 1/0.52 = 1.92 m
    tight = [a for a in arcs if a.radius < 1.0 / 0.52]
    assert tight
    assert min(a.radius for a in arcs) == 0.75


# piece starts of the paper track, by hand: (s, x, y, heading)
PAPER_STARTS = [
    (0.0, 0.0, 0.0, 0.0),
    (1.2, 1.2, 0.0, 0.0),
    (1.2 + 0.6 * PI, 2.4, 1.2, PI / 2),
    (2.0 + 0.6 * PI, 2.4, 2.0, PI / 2),
    (2.0 + 1.35 * PI, 3.9, 2.0, -PI / 2),
    (2.8 + 1.35 * PI, 3.9, 1.2, -PI / 2),
    (2.8 + 2.1 * PI, 5.4, -0.3, 0.0),
]


def test_paper_piece_starts_by_hand(paper):
    s, x, y, h = (np.array(c) for c in zip(*PAPER_STARTS))
    np.testing.assert_allclose(paper.s0, s, atol=1e-12)
    px, py, ph = paper.point_at(s)
    np.testing.assert_allclose(px, x, atol=1e-12)
    np.testing.assert_allclose(py, y, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(ph - h), 0.0, atol=1e-12)
    ex, ey, eh = paper.point_at(np.array([paper.length]))
    assert (ex[0], ey[0], eh[0]) == pytest.approx((6.3426554, -0.3, 0.0), abs=1e-9)
    assert paper.end == pytest.approx((6.3426554, -0.3, 0.0), abs=1e-9)


@pytest.mark.parametrize("name", sorted(TRACKS))
def test_point_at_is_continuous_at_piece_boundaries(name):
    tr = TRACKS[name]
    for s0 in tr.s0[1:]:
        a = np.array(tr.point_at(np.array([s0 - 1e-9])))
        b = np.array(tr.point_at(np.array([s0])))
        np.testing.assert_allclose(a, b, atol=1e-8)


def test_point_at_clips_to_the_track(paper):
    x, y, h = paper.point_at(np.array([-1.0, paper.length + 1.0]))
    assert (x[0], y[0], h[0]) == (0.0, 0.0, 0.0)
    assert (x[1], y[1]) == pytest.approx((6.3426554, -0.3), abs=1e-9)


def test_mid_arc_points_by_hand(paper):
    # half way round the first arc (centre (1.2, 1.2), R 1.2): angle -45 deg from the centre
    s = 1.2 + 1.2 * PI / 4
    x, y, h = paper.point_at(np.array([s]))
    assert (x[0], y[0], h[0]) == pytest.approx((1.2 + 1.2 / R2, 1.2 - 1.2 / R2, PI / 4), abs=1e-12)
    # apex of the right hairpin (centre (3.15, 2.0), R 0.75): straight up from the centre, heading 0
    s = PAPER_STARTS[3][0] + 0.75 * PI / 2
    x, y, h = paper.point_at(np.array([s]))
    assert (x[0], y[0], wrap_angle(h)[0]) == pytest.approx((3.15, 2.75, 0.0), abs=1e-12)


def test_curvature(paper):
    s = np.array([0.5, 1.5, 3.5, 5.0, 6.5, 8.0, 10.0])
    np.testing.assert_allclose(paper.curvature_at(s), [0, 1 / 1.2, 0, -1 / 0.75, 0, 1 / 1.5, 0], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(s=st.floats(0.0, 10.34))
def test_mirrored_centerline_is_the_mirror_image(s):
    x, y, h = PAPER.point_at(np.array([s]))
    mx, my, mh = MIRRORED.point_at(np.array([s]))
    assert (mx[0], my[0]) == pytest.approx((x[0], -y[0]), abs=1e-12)
    assert wrap_angle(mh + h)[0] == pytest.approx(0.0, abs=1e-12)
    assert MIRRORED.curvature_at(np.array([s]))[0] == -PAPER.curvature_at(np.array([s]))[0]


# ---------------------------------------------------------------- locate
@pytest.mark.parametrize("name", sorted(TRACKS) + ["circles"])
@settings(max_examples=60, deadline=None)
@given(frac=st.floats(0.0, 1.0))
def test_locate_centerline_points(name, frac):
    tr = TRACKS.get(name, CIRCLES)
    s = frac * tr.length
    x, y, h = tr.point_at(np.array([s]))
    loc = tr.locate(x, y)
    assert loc.progress[0] == pytest.approx(s, abs=1e-9)
    assert loc.lateral[0] == pytest.approx(0.0, abs=1e-9)
    assert loc.offset[0] == pytest.approx(0.0, abs=1e-9)
    assert wrap_angle(loc.tangent - h)[0] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("name", sorted(TRACKS) + ["circles"])
@settings(max_examples=60, deadline=None)
@given(frac=st.floats(0.0, 1.0), side=st.floats(-0.999, 0.999))
def test_locate_offset_along_left_normal(name, frac, side):
    tr = TRACKS.get(name, CIRCLES)
    s, d = frac * tr.length, side * tr.half_width
    x, y, h = tr.point_at(np.array([s]))
    px, py = x - d * np.sin(h), y + d * np.cos(h)
    loc = tr.locate(px, py)
    assert loc.lateral[0] == pytest.approx(d, abs=1e-9)
    assert loc.offset[0] == pytest.approx(abs(d), abs=1e-9)
    assert loc.progress[0] == pytest.approx(s, abs=1e-9)


def test_locate_by_hand_and_batched(paper):
    # (3.15, 2.3) is 0.3 m above the centre (3.15, 2.0) of the right hairpin (R 0.75): 0.45 m from its
    # apex towards the centre, which lies on the right, so lateral -0.45; (1.2 + 1.6/sqrt2, 1.2 - 1.6/sqrt2)
    # is on the outer (right) border half way round the first left arc
    xs = np.array([0.5, 0.5, 3.15, 1.2 + 1.6 / R2, -0.1, 6.3426554 + 0.1])
    ys = np.array([0.1, -0.3, 2.3, 1.2 - 1.6 / R2, 0.0, -0.3])
    loc = paper.locate(xs, ys)
    s_apex = PAPER_STARTS[3][0] + 0.75 * PI / 2
    np.testing.assert_allclose(loc.lateral[:4], [0.1, -0.3, -0.45, -0.4], atol=1e-12)
    np.testing.assert_allclose(loc.progress[:4], [0.5, 0.5, s_apex, 1.2 + 1.2 * PI / 4], atol=1e-12)
    np.testing.assert_array_equal(loc.piece[:4], [0, 0, 3, 1])
    # behind the open start: progress clipped at 0, offset is the distance to the start point
    assert (loc.progress[4], loc.offset[4]) == pytest.approx((0.0, 0.1), abs=1e-12)
    # past the end: progress runs on beyond the length (that is how a finish is detected)
    assert loc.progress[5] == pytest.approx(paper.length + 0.1, abs=1e-9)
    for i in range(len(xs)):
        one = paper.locate(xs[i:i + 1], ys[i:i + 1])
        assert (one.progress[0], one.lateral[0], one.piece[0]) == (loc.progress[i], loc.lateral[i], loc.piece[i])


# ---------------------------------------------------------------- cast, by hand
def test_cast_by_hand_on_paper(paper):
    angles = np.array([[PI / 4, 0.0, -PI / 4, PI, PI / 2, -PI / 2]])
    dist, side = paper.cast(np.array([0.5]), np.array([0.0]), angles, 3.0)
    # the +-45 deg rays meet y = +-0.4 at x = 0.9, still on the first straight
    assert dist[0, 0] == pytest.approx(0.4 * R2, abs=1e-12) and side[0, 0] == 1.0
    assert dist[0, 2] == pytest.approx(0.4 * R2, abs=1e-12) and side[0, 2] == 0.0
    # the centre ray meets the outer (right) border of the first arc, radius 1.6 about (1.2, 1.2)
    assert dist[0, 1] == pytest.approx(1.2 - 0.5 + math.sqrt(1.6**2 - 1.2**2), abs=1e-12)
    assert side[0, 1] == 0.0
    # backwards out of the open start: nothing within range
    assert (dist[0, 3], side[0, 3]) == (3.0, 0.5)
    # straight across the corridor
    assert (dist[0, 4], side[0, 4]) == (pytest.approx(0.4, abs=1e-12), 1.0)
    assert (dist[0, 5], side[0, 5]) == (pytest.approx(0.4, abs=1e-12), 0.0)


def test_cast_ignores_the_part_of_a_circle_that_is_not_on_its_arc():
    """A straight then a 90 deg left arc of radius 1 about (1, 1), in a 0.6 m corridor."""
    bend = Track(TrackConfig(name="bend", width=0.6, pieces=[
        Straight(type="straight", length=1.0), Arc(type="arc", radius=1.0, angle_deg=90, direction="left")]))
    # from the centre: west the rays cross both border circles at 180 deg, outside the arcs' -90..0 deg
    angles = np.array([[PI, -PI / 2, 0.0, -PI / 4]])
    dist, side = bend.cast(np.array([1.0]), np.array([1.0]), angles, 3.0)
    assert (dist[0, 0], side[0, 0]) == (3.0, 0.5)
    # south: the left border at its seam with the straight's (1, 0.3); east: the arc's other end (1.7, 1)
    assert (dist[0, 1], side[0, 1]) == (pytest.approx(0.7, abs=1e-12), 1.0)
    assert (dist[0, 2], side[0, 2]) == (pytest.approx(0.7, abs=1e-12), 1.0)
    # south-east: mid-arc, inner border first
    assert (dist[0, 3], side[0, 3]) == (pytest.approx(0.7, abs=1e-12), 1.0)


def test_cast_caps_at_max_range_and_batches(paper):
    ox, oy = np.array([0.5, 3.15]), np.array([0.0, 2.75])
    angles = np.array([[0.0, PI / 4], [0.0, -PI / 2]])
    dist, side = paper.cast(ox, oy, angles, 1.0)
    assert dist.shape == side.shape == (2, 2)
    assert (dist[0, 0], side[0, 0]) == (1.0, 0.5)  # the border 1.758 m away is out of range
    assert (dist[0, 1], side[0, 1]) == (pytest.approx(0.4 * R2, abs=1e-12), 1.0)
    # from the hairpin apex heading 0: ahead is tangent; straight down (-90 deg) meets the inner
    # (right) border at radius 0.35, 0.4 m away
    assert (dist[1, 1], side[1, 1]) == (pytest.approx(0.4, abs=1e-12), 0.0)


# ---------------------------------------------------------------- cast, brute force
def border_segments(tr: Track, ds: float = 5e-4):
    """Both borders as fine polylines (vertices exactly on the borders): (M, 4) segments, (M,) sides."""
    segs, sides = [], []
    for s0, L in zip(tr.s0, tr.piece_length):
        s = np.linspace(s0, s0 + L - 1e-13, max(2, int(math.ceil(L / ds)) + 1))
        x, y, h = tr.point_at(s)
        for side, off in ((1.0, tr.half_width), (0.0, -tr.half_width)):
            bx, by = x - off * np.sin(h), y + off * np.cos(h)
            segs.append(np.column_stack([bx[:-1], by[:-1], bx[1:], by[1:]]))
            sides.append(np.full(len(s) - 1, side))
    return np.concatenate(segs), np.concatenate(sides)


def brute_cast(segs, sides, ox, oy, ang, max_range):
    ux, uy = math.cos(ang), math.sin(ang)
    ax, ay, bx, by = segs.T
    dx, dy = bx - ax, by - ay
    den = ux * dy - uy * dx
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = ((ax - ox) * dy - (ay - oy) * dx) / den
        u = ((ax - ox) * uy - (ay - oy) * ux) / den
    ok = (np.abs(den) > 1e-15) & (t >= 0) & (u >= 0) & (u <= 1)
    if not ok.any():
        return max_range, 0.5
    k = np.argmin(np.where(ok, t, np.inf))
    return (float(t[k]), float(sides[k])) if t[k] <= max_range else (max_range, 0.5)


BRUTE = {"circles": CIRCLES, "paper": PAPER, "chicane": TRACKS["chicane"]}
SEGS = {name: border_segments(tr) for name, tr in BRUTE.items()}


@pytest.mark.parametrize("name", sorted(BRUTE))
@settings(max_examples=150, deadline=None)
@given(frac=st.floats(0.0, 1.0), lat=st.floats(-0.95, 0.95), ang=st.floats(-PI, PI))
@pytest.mark.slow
def test_cast_matches_brute_force_polyline(name, frac, lat, ang):
    tr = BRUTE[name]
    s, d = frac * tr.length, lat * tr.half_width
    x, y, h = tr.point_at(np.array([s]))
    ox, oy = float(x[0] - d * np.sin(h[0])), float(y[0] + d * np.cos(h[0]))
    # skip rays that graze a border circle (a polyline chord and the true arc disagree there)
    ux, uy = math.cos(ang), math.sin(ang)
    for i in np.flatnonzero(tr.is_arc):
        fx, fy = tr.cx[i] - ox, tr.cy[i] - oy
        perp = abs(fx * uy - fy * ux)
        for r in (tr.radius[i] - tr.half_width, tr.radius[i] + tr.half_width):
            assume(abs(perp - r) > 0.02)
    dist, side = tr.cast(np.array([ox]), np.array([oy]), np.array([[ang]]), 3.0)
    bd, bs = brute_cast(*SEGS[name], ox, oy, ang, 3.0)
    assert dist[0, 0] == pytest.approx(bd, abs=1e-3)
    if bd < 3.0 - 1e-2:
        assert side[0, 0] == bs
    elif bd >= 3.0:
        assert dist[0, 0] == 3.0


def test_a_piece_type_is_its_primitives_and_the_track_is_built_from_them():
    """A piece made of two arcs (not registered: built without validation) gives exactly the track
    of the two arc pieces written out; piece_of maps its primitives back to it."""
    from typing import Literal

    from pydantic import BaseModel

    from dwl_cli.core.pieces import PIECES, STRICT
    from dwl_cli.core.pieces.base import arc

    assert list(PIECES) == ["straight", "arc"]

    class SBend(BaseModel):
        model_config = STRICT
        type: Literal["s_bend"]
        radius: float

        def primitives(self):
            return (arc(self.radius, 45.0, "left"), arc(self.radius, 45.0, "right"))

    start = [Straight(type="straight", length=1.0)]
    written = TrackConfig(name="s", width=0.6, pieces=start + [Arc(type="arc", radius=1.0, angle_deg=45.0, direction=d)
                                                              for d in ("left", "right")])
    bend = TrackConfig.model_construct(name="s", description="", width=0.6, start=written.start,
                                       pieces=start + [SBend(type="s_bend", radius=1.0)])
    a, b = Track(written), Track(bend)
    assert bend.length == written.length == a.length == b.length
    assert a.end == b.end and all(np.array_equal(u, v) for u, v in zip(a.borders(), b.borders()))
    ox, oy, angle = np.full(16, 0.5), np.linspace(-0.2, 0.2, 16), np.linspace(-3.0, 3.0, 48).reshape(16, 3)
    assert all(np.array_equal(u, v) for u, v in zip(a.cast(ox, oy, angle, 3.0), b.cast(ox, oy, angle, 3.0)))
    assert a.piece_of.tolist() == [0, 1, 2] and b.piece_of.tolist() == [0, 1, 1]
    with pytest.raises(InputError, match=r"field 'pieces\[1\].radius'"):
        Track(bend.model_copy(update={"pieces": start + [SBend(type="s_bend", radius=0.2)]}))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(0, 300), r=st.floats(0.05, 2.0), seed=st.integers(0, 2**32 - 1))
@pytest.mark.slow
def test_close_pairs_pairwise_and_by_kd_tree_are_the_same_pairs_in_the_same_order(n, r, seed, monkeypatch):
    """Short tracks are checked pairwise in numpy, long ones with scipy's KD-tree: the same pairs i < j at
    most r apart, in lexicographic order, either way (so a refusal names the same pair)."""
    from dwl_cli.core import track

    x, y = np.random.default_rng(seed).uniform(0, 5, (2, n))
    pairwise = track._close_pairs(x, y, r)
    with monkeypatch.context() as m:
        m.setattr(track, "PAIRWISE_POINTS", -1)
        by_tree = track._close_pairs(x, y, r)
    d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    want = [(i, j) for i in range(n) for j in range(i + 1, n) if d[i, j] <= r * (1 - 1e-12)]
    assert pairwise.shape[1] == 2 and np.array_equal(pairwise, by_tree)
    assert set(map(tuple, pairwise.tolist())) >= set(want)
    assert pairwise.tolist() == sorted(pairwise.tolist())


def test_a_long_track_is_checked_by_kd_tree_and_refused_the_same_way():
    """A track of more centerline points than PAIRWISE_POINTS goes to the KD-tree, and is refused or
    accepted as a short one is: test_config's return leg (out along y = 0, a hairpin back along y = 1,
    a 20-degree arc, then a straight descending towards the first leg), with an 80 m first leg."""
    from dwl_cli.core import track

    def leg(length):
        return TrackConfig(name="long", width=0.8, pieces=[
            Straight(type="straight", length=80.0),
            Arc(type="arc", radius=0.5, angle_deg=180, direction="left"),
            Arc(type="arc", radius=1.0, angle_deg=20, direction="left"),
            Straight(type="straight", length=length)])

    assert Track(leg(0.3)).length / 0.05 > track.PAIRWISE_POINTS  # accepted: 0.837 m from the first leg
    with pytest.raises(InputError, match=r"overlaps itself: the centerline at \d+\.\d\d m and at \d+\.\d\d m"):
        Track(leg(1.0), source="long.toml")  # 0.598 m from it at its end: refused
