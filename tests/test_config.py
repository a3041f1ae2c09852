"""Config files: shipped names, users' own files, and every way a file can be wrong.

Every refusal must be one InputError line naming the file and the field.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from helpers import raised, refused
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.core.models import Arc, RobotConfig, Straight, TeacherProfile, TrackConfig
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.files.loaders import load_profile, load_robot, load_track, shipped_names

GOOD_TRACK = """\
name = "mine"
width = 0.8

[start]
x = 1.0
y = 2.0
heading_deg = 90.0

[[pieces]]
type = "straight"
length = 1.0

[[pieces]]
type = "arc"
radius = 1.5
angle_deg = 90
direction = "left"

[[pieces]]
type = "straight"
length = 0.5
"""

GOOD_PROFILE = """\
name = "mine"
press_rate = 20.0
speed_step = 0.04
turn_step = 0.03
speed_factor = 0.8
"""


def write(tmp_path: Path, text: str, name: str = "t.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def load_refused(loader, path: Path) -> str:
    """``loader(path)`` refused with a one-line InputError (exit code 2); its message."""
    return refused(raised(InputError, loader, str(path)))


# ---------------------------------------------------------------- shipped files
def test_shipped_names_are_listed():
    assert {"paper", "paper-mirrored", "chicane"} <= set(shipped_names("tracks"))
    assert {"expert", "cautious", "sloppy", "novice"} <= set(shipped_names("teachers"))


def test_shipped_track_by_name():
    cfg = load_track("paper")
    assert isinstance(cfg, TrackConfig)
    assert cfg.name == "paper"
    assert cfg.width == 0.6
    assert (cfg.start.x, cfg.start.y, cfg.start.heading_deg) == (0.0, 0.0, 0.0)
    assert [p.type for p in cfg.pieces] == ["straight", "arc", "straight", "arc", "straight", "arc", "straight"]
    assert cfg.pieces[3] == Arc(type="arc", radius=0.75, angle_deg=180, direction="right")


def test_shipped_profile_by_name():
    p = load_profile("expert")
    assert isinstance(p, TeacherProfile)
    assert p.name == "expert"
    assert (p.press_rate, p.speed_step, p.turn_step, p.speed_factor) == (30.0, 0.02, 0.02, 1.0)
    assert (p.reaction_delay, p.noise) == (0.0, 0.0)


@pytest.mark.parametrize("name", shipped_names("tracks"))
def test_every_shipped_track_loads(name):
    cfg = load_track(name)
    assert cfg.name == name
    Track(cfg)


@pytest.mark.parametrize("name", shipped_names("teachers"))
def test_every_shipped_profile_loads(name):
    assert load_profile(name).name == name


# ---------------------------------------------------------------- users' files
def test_users_track_file_by_path(tmp_path):
    cfg = load_track(str(write(tmp_path, GOOD_TRACK)))
    assert cfg.name == "mine"
    assert (cfg.start.x, cfg.start.y, cfg.start.heading_deg) == (1.0, 2.0, 90.0)
    assert cfg.pieces == [
        Straight(type="straight", length=1.0),
        Arc(type="arc", radius=1.5, angle_deg=90, direction="left"),
        Straight(type="straight", length=0.5),
    ]
    assert cfg.length == pytest.approx(1.5 + 1.5 * math.pi / 2, abs=1e-12)


def test_users_track_name_defaults_to_file_stem(tmp_path):
    text = GOOD_TRACK.replace('name = "mine"\n', "")
    assert load_track(str(write(tmp_path, text, "my-oval.toml"))).name == "my-oval"


def test_users_profile_file_by_path(tmp_path):
    p = load_profile(str(write(tmp_path, GOOD_PROFILE)))
    assert (p.press_rate, p.speed_step, p.turn_step, p.speed_factor) == (20.0, 0.04, 0.03, 0.8)
    # defaults fill the rest
    assert (p.corner_factor, p.reaction_delay, p.noise) == (0.9, 0.0, 0.0)


def test_robot_defaults_and_file(tmp_path):
    r = load_robot(None)
    assert r == RobotConfig()
    assert (r.dt, r.v_max, r.omega_max, r.accel, r.max_range, r.ratio_max) == (1 / 30, 1.0, 0.52, 0.6, 3.0, 10.0)
    assert r.max_steps == 3600  # 120 s at 30 Hz
    r2 = load_robot(str(write(tmp_path, "time_limit = 2.0\nsensor_noise = 0.0\n", "robot.toml")))
    assert (r2.time_limit, r2.sensor_noise, r2.max_steps) == (2.0, 0.0, 60)


# ---------------------------------------------------------------- refusals
@pytest.mark.parametrize("loader,kind,names", [
    (load_track, "track", ("chicane", "paper", "paper-mirrored")),
    (load_profile, "teacher", ("cautious", "expert", "novice", "sloppy")),
])
def test_unknown_name_lists_shipped_names(loader, kind, names):
    with pytest.raises(InputError) as ei:
        loader("no-such-thing")
    msg = str(ei.value)
    assert "no-such-thing" in msg and kind in msg
    for n in names:
        assert n in msg


def test_missing_path_is_refused(tmp_path):
    msg = load_refused(load_track, tmp_path / "absent.toml")
    assert str(tmp_path / "absent.toml") in msg and "no such file" in msg


def test_directory_instead_of_file(tmp_path):
    d = tmp_path / "tracks.toml"
    d.mkdir()
    msg = load_refused(load_track, d)
    assert str(d) in msg and "directory" in msg
    msg = load_refused(load_profile, d)
    assert str(d) in msg and "directory" in msg


def test_malformed_toml(tmp_path):
    p = write(tmp_path, 'name = "x"\nwidth = [0.8\n')
    msg = load_refused(load_track, p)
    assert str(p) in msg and "TOML" in msg


def test_non_utf8_file(tmp_path):
    p = tmp_path / "t.toml"
    p.write_bytes(b'name = "\xff\xfe"\n')
    msg = load_refused(load_track, p)
    assert str(p) in msg and "UTF-8" in msg


ONE_ARC = """\
width = {width}
[[pieces]]
type = "straight"
length = 1.0
[[pieces]]
type = "{type}"
radius = {radius}
angle_deg = 90
direction = "{direction}"
"""


def arc_file(**kw) -> str:
    d = dict(width="0.8", type="arc", radius="1.5", direction="left")
    d.update(kw)
    return ONE_ARC.format(**d)


@pytest.mark.parametrize("text,field", [
    (arc_file(radius="-1.0"), "pieces[1].radius"),
    (arc_file(radius="0.0"), "pieces[1].radius"),
    (arc_file(radius="nan"), "pieces[1].radius"),
    (arc_file(radius="inf"), "pieces[1].radius"),
    (arc_file(radius="-inf"), "pieces[1].radius"),
    (arc_file(radius='"big"'), "pieces[1].radius"),
    (arc_file(width="nan"), "width"),
    (arc_file(width="inf"), "width"),
    (arc_file(width="-0.8"), "width"),
    (arc_file(direction="up"), "pieces[1].direction"),
    (arc_file(type="spiral"), "pieces[1]"),
    (arc_file().replace("width = 0.8\n", ""), "width"),
    (arc_file().replace("angle_deg = 90\n", ""), "pieces[1].angle_deg"),
    (arc_file().replace("angle_deg = 90", "angle_deg = 360"), "pieces[1].angle_deg"),
    (arc_file().replace("length = 1.0", "length = 1.0\nlenght = 2.0"), "pieces[0].lenght"),
    (arc_file() + "[start]\nheading_deg = nan\n", "start.heading_deg"),
    ("width = 0.8\n", "pieces"),
    ("width = 0.8\npieces = []\n", "pieces"),
])
def test_bad_track_field_names_file_and_field(tmp_path, text, field):
    p = write(tmp_path, text)
    msg = load_refused(load_track, p)
    assert str(p) in msg
    assert f"'{field}'" in msg, msg


@pytest.mark.parametrize("text,field", [
    (GOOD_PROFILE.replace("press_rate = 20.0", "press_rate = nan"), "press_rate"),
    (GOOD_PROFILE.replace("speed_step = 0.04", "speed_step = -0.04"), "speed_step"),
    (GOOD_PROFILE.replace("speed_factor = 0.8", "speed_factor = 1.5"), "speed_factor"),
    (GOOD_PROFILE.replace("turn_step = 0.03\n", ""), "turn_step"),
    (GOOD_PROFILE + "reaction_delay = inf\n", "reaction_delay"),
    (GOOD_PROFILE + "colour = 'red'\n", "colour"),
])
def test_bad_profile_field_names_file_and_field(tmp_path, text, field):
    p = write(tmp_path, text)
    msg = load_refused(load_profile, p)
    assert str(p) in msg and f"'{field}'" in msg, msg


def test_bad_robot_field_names_file_and_field(tmp_path):
    p = write(tmp_path, "dt = nan\n", "robot.toml")
    msg = load_refused(load_robot, p)
    assert str(p) in msg and "'dt'" in msg
    p = write(tmp_path, "sensor_angles_deg = [45.0, 0.0, 400.0]\n", "robot.toml")
    msg = load_refused(load_robot, p)
    assert str(p) in msg and "sensor_angles_deg" in msg


@pytest.mark.parametrize("loader,text,field", [
    (load_track, arc_file(width="true"), "width"),
    (load_track, arc_file(radius='"1.5"'), "pieces[1].radius"),
    (load_profile, GOOD_PROFILE.replace("speed_factor = 0.8", "speed_factor = true"), "speed_factor"),
    (load_robot, "speed_noise = true\n", "speed_noise"),
], ids=["track-width-bool", "track-radius-string", "profile-bool", "robot-bool"])
def test_wrong_type_bool_or_numeric_string_is_refused(tmp_path, loader, text, field):
    p = write(tmp_path, text)
    msg = load_refused(loader, p)
    assert f"'{field}'" in msg


# ---------------------------------------------------------------- geometry refusals
def test_arc_radius_at_half_width_is_refused(tmp_path):
    p = write(tmp_path, arc_file(radius="0.4"))  # half of 0.8
    msg = load_refused(load_track, p)
    assert str(p) in msg and "'pieces[1].radius'" in msg and "half the width" in msg


def test_arc_radius_just_over_half_width_is_accepted(tmp_path):
    load_track(str(write(tmp_path, arc_file(radius="0.41"))))


LOOP = "width = 0.8\n" + "".join(
    '[[pieces]]\ntype = "arc"\nradius = 1.0\nangle_deg = 90\ndirection = "left"\n' for _ in range(4)
) + '[[pieces]]\ntype = "straight"\nlength = 1.0\n'


def test_self_overlapping_corridor_is_refused(tmp_path):
    # four left quarter circles of radius 1 close a circle; the straight then runs back over the start
    p = write(tmp_path, LOOP)
    msg = load_refused(load_track, p)
    assert str(p) in msg and "'pieces'" in msg and "overlaps itself" in msg


def test_return_leg_closer_than_width_is_refused(tmp_path):
    # 3 m out along y = 0, a left hairpin (R = 0.5) back along y = 1.0, then a 20-degree left arc of
    # radius 1 (centre (3, 0)) ends at (3 - sin 20deg, cos 20deg) = (2.658, 0.940) heading 200 deg and a
    # straight descends towards the first leg: 0.3 m of it ends at y = 0.837 (more than the width 0.8
    # from y = 0: accepted), 1.0 m ends at y = 0.598 (closer than the width: refused).
    text = ('width = 0.8\n[[pieces]]\ntype = "straight"\nlength = 3.0\n'
            '[[pieces]]\ntype = "arc"\nradius = 0.5\nangle_deg = 180\ndirection = "left"\n'
            '[[pieces]]\ntype = "arc"\nradius = 1.0\nangle_deg = 20\ndirection = "left"\n'
            '[[pieces]]\ntype = "straight"\nlength = {L}\n')
    cfg = load_track(str(write(tmp_path, text.format(L=0.3))))
    end_y = Track(cfg).end[1]
    assert end_y == pytest.approx(math.cos(math.radians(20)) - 0.3 * math.sin(math.radians(20)), abs=1e-9)
    p = write(tmp_path, text.format(L=1.0), "b.toml")
    msg = load_refused(load_track, p)
    assert str(p) in msg and "overlaps itself" in msg


@settings(max_examples=60, deadline=None)
@given(width=st.floats(0.1, 2.0), radius=st.floats(0.03, 3.0))
def test_quarter_arc_refused_exactly_when_radius_at_most_half_width(width, radius):
    # a straight then a 90-degree arc never overlaps itself, so only the radius rule applies
    cfg = TrackConfig(name="q", width=width, pieces=[
        Straight(type="straight", length=1.0),
        Arc(type="arc", radius=radius, angle_deg=90, direction="right"),
    ])
    if radius <= width / 2:
        with pytest.raises(InputError, match=r"pieces\[1\]\.radius"):
            Track(cfg, source="q.toml")
    else:
        assert Track(cfg).length == pytest.approx(1.0 + radius * math.pi / 2, rel=1e-12)


def test_directory_in_cwd_does_not_shadow_a_shipped_name(tmp_path, monkeypatch):
    (tmp_path / "paper").mkdir()
    (tmp_path / "expert").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_track("paper").name == "paper"
    assert load_profile("expert").name == "expert"


def test_file_in_cwd_without_suffix_is_a_path(tmp_path, monkeypatch):
    (tmp_path / "mytrack").write_text(GOOD_TRACK)
    monkeypatch.chdir(tmp_path)
    assert load_track("mytrack").name == "mine"


# ---------------------------------------------------------------- the policy settings

def test_the_policy_has_no_default_bandwidth_and_its_selection_round_trips():
    import json

    from pydantic import ValidationError

    from dwl_cli.core.models import BandwidthSelection, PolicyConfig, SourceCurve, to_json

    with pytest.raises(ValidationError, match="bandwidth"):
        PolicyConfig()
    for bad in (0.0, -1.0, math.inf, math.nan, 101.0):
        with pytest.raises(ValidationError):
            PolicyConfig(bandwidth=bad)
    sel = BandwidthSelection(method="cv", grid=(0.01, 0.02), curve=(0.3, 0.1 + 1e-17), points=7,
                             sources={"T": SourceCurve(curve=(0.3, 0.1), argmin=0.02, window=1, points=5),
                                      "C": SourceCurve(curve=(0.2, 0.4), argmin=0.01, window="run", points=2)})
    cfg = PolicyConfig.for_robot(RobotConfig(), 0.02, sel)
    assert PolicyConfig.model_validate(json.loads(to_json(cfg))) == cfg
    assert PolicyConfig.model_validate(json.loads(to_json(PolicyConfig(bandwidth=0.15)))).selection is None
    with pytest.raises(ValidationError):
        BandwidthSelection(method="guess")
