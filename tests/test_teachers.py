"""Teachers: the scripted teleoperator, its profiles, teleop logs, recorded pairs and the registry of `dwl demonstrate`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dwl_cli.formats as formats
from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.app.teachers import CHOICES, FILE, TEACHERS, pick
from dwl_cli.core.models import Arc, PolicyConfig, RobotConfig, Straight, TrackConfig
from dwl_cli.core.sim import run_generators, simulate
from dwl_cli.core.teachers import (
    KEYS,
    ReplayTeleop,
    ScriptedTeacher,
    TeleopLog,
    demonstrate_scripted,
    drive_teleop,
    replay_teleop,
)
from dwl_cli.core.track import Location, Track
from dwl_cli.errors import InputError
from dwl_cli.files.loaders import load_profile, load_track, shipped_names
from dwl_cli.files.teleop import load_pairs, load_teleop_log, teleop_log_text, write_teleop_log

ROOT = Path(__file__).resolve().parents[1]
ROBOT = RobotConfig()
POLICY = PolicyConfig.for_robot(ROBOT, 0.15)
PAPER = Track(load_track("paper"))
PROFILES = ("expert", "cautious", "sloppy", "novice")


@pytest.fixture(scope="module")
def paper_demos():
    """Seed 0, runs 0-9 of every shipped profile on the paper track."""
    return {name: demonstrate_scripted(load_profile(name), PAPER, ROBOT, 0, range(10)) for name in PROFILES}


def summary(demos):
    ok = sum(d.episode.outcome == "success" for d in demos) / len(demos)
    return ok, float(np.mean([d.episode.mean_speed for d in demos]))


# ---------------------------------------------------------------- profiles on tracks
@pytest.mark.parametrize("track", shipped_names("tracks"))
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_expert_completes_every_run(track, seed, paper_demos):
    tr = Track(load_track(track))
    demos = paper_demos["expert"] if (track, seed) == ("paper", 0) else demonstrate_scripted(
        load_profile("expert"), tr, ROBOT, seed, range(10))
    assert [d.run_index for d in demos] == list(range(10))
    for d in demos:
        ep = d.episode
        assert ep.outcome == "success", (track, seed, d.run_index)
        assert ep.distance == tr.length
        assert ep.progress[-1] >= tr.length
        assert ep.mean_speed > 0.45
        assert ep.reward > 0.7


def test_cautious_completes_but_slower_than_expert(paper_demos):
    ok_c, v_c = summary(paper_demos["cautious"])
    ok_e, v_e = summary(paper_demos["expert"])
    assert ok_c == ok_e == 1.0
    assert v_c < v_e - 0.05
    # it never asks for more than 60% of top speed
    assert max(d.episode.act[:, 0].max() for d in paper_demos["cautious"]) <= 0.6 + 1e-9


@pytest.mark.parametrize("name", ["sloppy", "novice"])
def test_sloppy_and_novice_are_worse_than_expert(name, paper_demos):
    ok, v = summary(paper_demos[name])
    ok_e, v_e = summary(paper_demos["expert"])
    assert ok < ok_e or v < v_e - 0.02, (name, ok, v, ok_e, v_e)
    # each is worse in its own way: sloppy crashes, novice is timid
    if name == "sloppy":
        assert ok <= 0.9
    else:
        assert v < v_e - 0.05


def test_mirrored_track_gives_the_mirrored_drive():
    # the expert (no perception noise) on the mirrored track: y, heading and omega flip, speeds equal
    prof = load_profile("expert")
    a = demonstrate_scripted(prof, PAPER, ROBOT, 4, [0, 1])
    b = demonstrate_scripted(prof, Track(load_track("paper-mirrored")), ROBOT, 4, [0, 1])
    flip = {"left": "right", "right": "left", "up": "up", "down": "down"}
    for da, db in zip(a, b):
        ea, eb = da.episode, db.episode
        assert ea.steps == eb.steps
        np.testing.assert_allclose(eb.pose[:, 0], ea.pose[:, 0], atol=1e-9)
        np.testing.assert_allclose(eb.pose[:, 1:], -ea.pose[:, 1:], atol=1e-9)
        np.testing.assert_allclose(eb.act * [1, -1], ea.act, atol=1e-12)
        np.testing.assert_allclose(eb.speed, ea.speed, atol=1e-12)
        assert db.keys == tuple("+".join(flip[k] for k in ks.split("+") if k) for ks in da.keys)


# ---------------------------------------------------------------- the recorded action is the set-point
@pytest.mark.parametrize("name", PROFILES)
def test_action_is_the_keyed_set_point(name, paper_demos):
    prof = load_profile(name)
    interval = max(1, round(1.0 / (prof.press_rate * ROBOT.dt)))
    step = np.array([prof.speed_step, prof.turn_step])
    for d in paper_demos[name][:3]:
        ep = d.episode
        assert len(d.keys) == ep.steps
        sp = np.zeros(2)
        for t, ks in enumerate(d.keys):
            pressed = ks.split("+") if ks else []
            assert set(pressed) <= {"up", "down", "left", "right"}
            assert not ({"up", "down"} <= set(pressed) or {"left", "right"} <= set(pressed))
            if t % interval:
                assert ks == ""  # presses only at the press rate
            sp = sp + step * [("up" in pressed) - ("down" in pressed), ("left" in pressed) - ("right" in pressed)]
            sp = np.clip(sp, [0.0, -ROBOT.omega_max], [ROBOT.v_max, ROBOT.omega_max])
            np.testing.assert_allclose(ep.act[t], sp, atol=1e-12)
        # every change of the set-point is one press step (or a clip at a bound)
        diff = np.diff(np.vstack([[0.0, 0.0], ep.act]), axis=0) / step
        at_bound = (np.abs(ep.act[:, 1:]) >= ROBOT.omega_max - 1e-12) | (ep.act[:, :1] >= ROBOT.v_max - 1e-12)
        on_grid = np.isclose(diff, np.round(diff), atol=1e-9) & (np.abs(np.round(diff)) <= 1)
        assert (on_grid | at_bound).all()


def test_scripted_teacher_desired_by_hand():
    t = ScriptedTeacher(load_profile("expert"), PAPER, ROBOT, [np.random.default_rng(0)])
    # at the start, centred and aligned at 1 m/s: braking for the first arc (R 1.2) can wait: (1, 0)
    z = np.zeros(1)
    np.testing.assert_allclose(t.desired(z, z, z, np.ones(1)), [[1.0, 0.0]], atol=1e-12)
    # 0.1 m left of the centerline steers right by lateral gain 2: -0.2 rad/s; so does 0.1 rad of heading
    np.testing.assert_allclose(t.desired(z, z + 0.1, z, np.ones(1))[0, 1], -0.2, atol=1e-12)
    np.testing.assert_allclose(t.desired(z, z, z + 0.1, np.ones(1))[0, 1], -0.2, atol=1e-12)
    np.testing.assert_allclose(t.desired(z, z + 0.3, z, np.ones(1))[0, 1], -0.52, atol=1e-12)  # clipped
    # at the hairpin apex (R 0.75, right): 90% of the turn-rate limit is a speed of 0.9*0.52*0.75 = 0.351
    # m/s, and the feed-forward turn rate at that speed is -0.351/0.75 = -0.468 rad/s
    s_apex = 2.0 + 1.35 * math.pi - 0.75 * math.pi / 2
    v = 0.9 * 0.52 * 0.75
    np.testing.assert_allclose(t.desired(z + s_apex, z, z, z + v), [[v, -v / 0.75]], atol=1e-12)


# ---------------------------------------------------------------- the turn feed-forward (issue 13)
# 2 m straight, a 90 deg left arc of R 1 (w_req = +v), then a 90 deg right arc of R 1 (w_req = -v)
BEND = Track(TrackConfig(name="bend-s", width=0.6, pieces=[
    Straight(type="straight", length=2.0),
    Arc(type="arc", radius=1.0, angle_deg=90, direction="left"),
    Arc(type="arc", radius=1.0, angle_deg=90, direction="right"),
]))
REVERSAL = 2.0 + math.pi / 2


def _bend_teacher(lookahead: float = 0.0, delay: float = 0.0) -> ScriptedTeacher:
    # 10 presses/s (every 3rd step) of 0.05 rad/s: slew 0.5 rad/s^2, T = 0.52 / 0.5 = 1.04 s, so the points
    # ahead are t_k = 0.052 k s (k = 1..20), each allowed |omega - w_req| <= 2 x 0.5 x t_k = 0.052 k rad/s;
    # at v = 0.4 m/s they lie s_k = 0.0208 k m ahead
    prof = load_profile("expert").model_copy(update={
        "press_rate": 10.0, "turn_step": 0.05, "lookahead": lookahead, "reaction_delay": delay})
    return ScriptedTeacher(prof, BEND, ROBOT, [np.random.default_rng(0)])


def _omega(teacher: ScriptedTeacher, progress: float, v: float = 0.4) -> float:
    z = np.zeros(1)
    return float(teacher.desired(z + progress, z, z, z + v)[0, 1])


@pytest.mark.parametrize("before,want", [
    (0.5, 0.0),      # the arc is beyond one slew (0.416 m): straight on
    (0.155, 0.0),    # first point in the arc k = 8: lower bound 0.4 - 0.416 < 0
    (0.135, 0.036),  # k = 7: lower bound 0.4 - 0.364 = 0.036, upper 0 + 0.052 from k = 1: turn 0.036 already
    (0.11, 0.070),   # k = 6: lower 0.4 - 0.312 = 0.088 > upper 0.052: the middle, 0.070
    (0.01, 0.348),   # every point in the arc: within 0.052 of 0.4
])
def test_feed_forward_starts_turning_before_a_curve(before, want):
    # the old controller (curvature where the robot is, lookahead 0) kept 0 until the arc began
    assert _omega(_bend_teacher(), 2.0 - before) == pytest.approx(want, abs=1e-12)
    assert _omega(_bend_teacher(), 2.5) == pytest.approx(0.4, abs=1e-12)  # in the arc, away from its ends


def test_lookahead_is_the_wish_within_the_bounds():
    # 0.135 m before the arc the bounds are [0.036, 0.052]: a wish of 0 (lookahead 0) gives 0.036; a lookahead
    # of 0.5 s (0.2 m, in the arc: wish 0.4) gives 0.052; where the bounds contradict, the wish does not count
    assert _omega(_bend_teacher(0.5), 2.0 - 0.135) == pytest.approx(0.052, abs=1e-12)
    assert _omega(_bend_teacher(0.5), 2.0 - 0.11) == pytest.approx(0.070, abs=1e-12)
    assert _omega(_bend_teacher(0.5), 2.0 - 0.6) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("before,want", [
    (0.5, 0.4),     # the reversal beyond one slew: the left arc's 0.4
    (0.2, 0.234),   # first right point k = 10: upper -0.4 + 0.52 = 0.12 < lower 0.4 - 0.052: the middle
    (0.03, 0.026),  # k = 2: upper -0.4 + 0.104, lower 0.348: the middle, about zero
    (0.01, -0.348),  # every point past the reversal: within 0.052 of -0.4
])
def test_feed_forward_anticipates_a_curvature_reversal(before, want):
    assert _omega(_bend_teacher(), REVERSAL - before) == pytest.approx(want, abs=1e-12)
    # mirrored: after the reversal the right arc's -0.4
    assert _omega(_bend_teacher(), REVERSAL + 0.5) == pytest.approx(-0.4, abs=1e-12)


def test_a_late_teacher_looks_ahead_from_where_the_robot_is_now():
    # a reaction delay of 0.3 s at 0.4 m/s: the robot is 0.12 m past what it perceives
    late, prompt = _bend_teacher(delay=0.3), _bend_teacher()
    for s in (1.5, 1.8, 1.88, 1.95, 2.3, REVERSAL - 0.3, REVERSAL - 0.1):
        assert _omega(late, s) == pytest.approx(_omega(prompt, s + 0.12), abs=1e-12), s
    np.testing.assert_allclose(late.desired(np.array([1.0]), *np.zeros((2, 1)), np.array([0.4]))[0, 0],
                               prompt.desired(np.array([1.12]), *np.zeros((2, 1)), np.array([0.4]))[0, 0])


HELD_OUT = range(110, 120)  # the defaults were chosen on seeds 0-9 of the paper track


@pytest.fixture(scope="module")
def held_out():
    """Run 1 (as `dwl demonstrate --seed S` records it) of seeds 110-119, novice and expert, every track."""
    return {(name, t): [demonstrate_scripted(load_profile(name), Track(load_track(t)), ROBOT, s, [1])[0]
                        for s in HELD_OUT]
            for name in ("novice", "expert") for t in shipped_names("tracks")}


@pytest.mark.parametrize("track", shipped_names("tracks"))
@pytest.mark.slow
def test_novice_completes_every_track_slower_and_coarser_than_the_expert(track, held_out):
    novice, expert = held_out["novice", track], held_out["expert", track]
    assert sum(d.episode.outcome == "success" for d in novice) >= 9
    assert all(d.episode.outcome == "success" for d in expert)
    assert np.mean([d.episode.mean_speed for d in novice]) < np.mean([d.episode.mean_speed for d in expert]) - 0.05

    def presses_per_second(d):
        return sum(len(k.split("+")) for k in d.keys if k) / (d.episode.steps * ROBOT.dt)
    assert max(map(presses_per_second, novice)) < min(map(presses_per_second, expert))


def _loc(lat: float) -> Location:
    return Location(np.array([0.5]), np.array([lat]), np.array([abs(lat)]), np.zeros(1), np.zeros(1, dtype=int))


@pytest.mark.parametrize("delay,first", [(0.0, 5), (0.1, 8), (0.3, 14)])
def test_reaction_delay(delay, first):
    # the robot is put 0.2 m left of the centerline at step 5; a teacher with a delay of D steps
    # presses "right" first at step 5 + D
    prof = load_profile("expert").model_copy(update={"reaction_delay": delay})
    t = ScriptedTeacher(prof, PAPER, ROBOT, [np.random.default_rng(0)])
    rows, state = np.array([0]), np.array([[0.5, 0.0, 0.0, 0.0]])
    omegas = [t.act(rows, k, np.zeros((1, 5)), state, _loc(0.2 if k >= 5 else 0.0))[0, 1] for k in range(20)]
    assert omegas[first - 1] == 0.0 and omegas[first] == pytest.approx(-0.02, abs=1e-15)
    assert "right" in t.keys[0][first] and all("right" not in k for k in t.keys[0][:first])


# ---------------------------------------------------------------- teleop logs
def write_log(path, lines, header=None):
    rows = ([json.dumps(header)] if header else []) + [json.dumps(x) if not isinstance(x, str) else x for x in lines]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_teleop_log_parses(tmp_path):
    p = write_log(tmp_path / "log.jsonl", [{"keys": ["up"]}, {"keys": []}, "", {"keys": ["up", "left"], "t": 2}],
                  header={"format": "dwl-teleop", "speed_step": 0.1, "turn_step": 0.04})
    log = load_teleop_log(p)
    assert log.keys == (("up",), (), ("up", "left"))
    assert (log.speed_step, log.turn_step) == (0.1, 0.04)
    # without a header the steps default to 0.05
    log = load_teleop_log(write_log(tmp_path / "b.jsonl", [{"keys": ["down"]}]))
    assert (log.keys, log.speed_step, log.turn_step) == ((("down",),), 0.05, 0.05)


@pytest.mark.parametrize("text,where", [
    ('{"keys": ["up"]}\n{"keys": ["jump"]}\n', "line 2"),
    ('{"keys": ["up"]}\n{"keys": "up"}\n', "line 2"),
    ('{"keys": ["up"]}\n{"keys": ["up"], "speed": 1}\n', "line 2"),
    ('{"keys": ["up"]}\n{"keys": ["up"\n', "line 2"),
    ('{"keys": ["up"]}\n["up"]\n', "line 2"),
    ('{"format": "dwl-teleop", "speed_step": NaN}\n{"keys": []}\n', "line 1"),
    ('{"format": "dwl-teleop", "turn_step": Infinity}\n{"keys": []}\n', "line 1"),
    ('{"format": "dwl-teleop", "speed_step": -0.1}\n{"keys": []}\n', "line 1"),
    ('{"format": "dwl-teleop", "speed_step": true}\n{"keys": []}\n', "line 1"),
    ('{"format": "other"}\n{"keys": []}\n', "line 1"),
    ('{"keys": []}\n{"format": "dwl-teleop"}\n', "line 2"),
    ('{"format": "dwl-teleop"}\n{"format": "dwl-teleop", "speed_step": 0.1}\n{"keys": []}\n', "line 2"),  # found by fuzzing
    ('{"format": "dwl-teleop"}\n', "no step lines"),
    ("", "empty"),
    ("\n  \n", "empty"),
])
def test_bad_teleop_log(tmp_path, text, where):
    p = tmp_path / "log.jsonl"
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        load_teleop_log(p)
    assert str(p) in str(ei.value) and where in str(ei.value), str(ei.value)
    assert ei.value.exit_code == 2


def test_teleop_log_missing_or_directory(tmp_path):
    for p in (tmp_path / "absent.jsonl", tmp_path):
        with pytest.raises(InputError, match="no such file|directory"):
            load_teleop_log(p)


def test_replay_holds_the_set_points_after_the_log(tmp_path):
    keys = [["up"], ["up"], [], ["left"], ["up", "left"], ["down"]] + [["right"]] * 12 + [["down"]] * 5
    drv = ReplayTeleop(keys, 0.05, 0.1, ROBOT)
    ep = simulate(PAPER, ROBOT, drv, [run_generators(0, 0)[0]], max_steps=30)[0]
    want = [[0.05, 0], [0.1, 0], [0.1, 0], [0.1, 0.1], [0.15, 0.2], [0.1, 0.2]]
    w = 0.2
    for _ in range(12):  # twelve "right" presses of 0.1 from 0.2, clipped at -0.52
        w = max(w - 0.1, -0.52)
        want.append([0.1, w])
    want += [[0.05, -0.52], [0.0, -0.52], [0.0, -0.52], [0.0, -0.52], [0.0, -0.52]]  # clipped at 0
    want += [[0.0, -0.52]] * 7  # held after the log ends
    np.testing.assert_allclose(ep.act, want, atol=1e-12)


def test_stop_sets_both_set_points_to_zero_in_its_place_among_the_step_keys():
    keys = [["up", "up", "left"], ["stop", "up"], ["left", "stop"], ["right"]]
    ep = simulate(PAPER, ROBOT, ReplayTeleop(keys, 0.1, 0.08, ROBOT), [run_generators(0, 0)[0]], max_steps=5)[0]
    np.testing.assert_array_equal(ep.act, [[0.2, 0.08], [0.1, 0.0], [0.0, 0.0], [0.0, -0.08], [0.0, -0.08]])


_STEP_KEYS = st.lists(st.sampled_from(KEYS), max_size=3).map(tuple)


@settings(max_examples=15, deadline=None)
@given(script=st.dictionaries(st.integers(0, 59), _STEP_KEYS, max_size=25), seed=st.integers(0, 50),
       run=st.integers(1, 5), steps=st.sampled_from([(0.1, 0.08), (0.05, 0.05), (0.3, 0.2)]))
def test_a_live_drive_replays_bit_for_bit_from_its_key_log(tmp_path_factory, script, seed, run, steps):
    """Keys that come step by step (LiveTeleop), written as a teleop log and read back, replay as the same run."""
    robot = RobotConfig(time_limit=2.0)
    seen = []

    def keys_at(t, obs, state, progress, setpoint):
        seen.append((t, obs.copy(), state.copy(), progress, setpoint.copy()))
        return script.get(t, ())

    demo, log = drive_teleop(keys_at, *steps, PAPER, robot, seed, run)
    assert [t for t, *_ in seen] == list(range(demo.episode.steps))
    np.testing.assert_array_equal(np.array([o for _, o, *_ in seen]), demo.episode.obs)  # it sees z_t before step t
    np.testing.assert_array_equal(np.array([s[:3] for _, _, s, *_ in seen]), demo.episode.pose)
    np.testing.assert_array_equal(np.array([sp for *_, sp in seen[1:]]), demo.episode.act[:-1])  # the set-points so far
    assert log.keys == tuple(script.get(t, ()) for t in range(demo.episode.steps))
    path = tmp_path_factory.mktemp("log") / "drive.jsonl"
    write_teleop_log(path, log)
    again = replay_teleop(load_teleop_log(path), PAPER, robot, seed, run)
    assert again.keys == demo.keys and again.run_index == run
    for f in ("obs", "act", "pose", "speed", "progress"):
        np.testing.assert_array_equal(getattr(again.episode, f), getattr(demo.episode, f))
    assert (again.episode.outcome, again.episode.reward) == (demo.episode.outcome, demo.episode.reward)


def test_a_written_teleop_log_has_a_header_and_one_numbered_line_a_step(tmp_path):
    log = TeleopLog((("up", "up"), (), ("stop",), ("left", "right")), 0.1, 1 / 3)
    lines = [json.loads(x) for x in teleop_log_text(log).splitlines()]
    assert lines[0] == {"format": "dwl-teleop", "speed_step": 0.1, "turn_step": 1 / 3}
    assert lines[1:] == [{"keys": ["up", "up"], "step": 0}, {"keys": [], "step": 1}, {"keys": ["stop"], "step": 2},
                         {"keys": ["left", "right"], "step": 3}]
    write_teleop_log(tmp_path / "k.jsonl", log)
    assert load_teleop_log(tmp_path / "k.jsonl") == log  # 1/3 round-trips exactly


def test_replaying_the_experts_key_log_reproduces_its_actions(tmp_path):
    prof = load_profile("expert")
    demo = demonstrate_scripted(prof, PAPER, ROBOT, 5, [2])[0]
    header = {"format": "dwl-teleop", "speed_step": prof.speed_step, "turn_step": prof.turn_step}
    p = write_log(tmp_path / "expert.jsonl", [{"keys": k.split("+") if k else []} for k in demo.keys], header)
    log = load_teleop_log(p)
    assert len(log.keys) == demo.episode.steps
    again = replay_teleop(log, PAPER, ROBOT, 5, 2)
    assert again.run_index == 2
    assert again.keys == demo.keys
    np.testing.assert_array_equal(again.episode.act, demo.episode.act)
    np.testing.assert_array_equal(again.episode.pose, demo.episode.pose)
    np.testing.assert_array_equal(again.episode.obs, demo.episode.obs)
    assert (again.episode.outcome, again.episode.distance) == ("success", PAPER.length)
    # another run index has other noise: the same keys drive differently
    other = replay_teleop(log, PAPER, ROBOT, 5, 3)
    assert not np.array_equal(other.episode.speed[:100], demo.episode.speed[:100])


# ---------------------------------------------------------------- recorded pairs
PAIRS = [
    ([0.5, 1.5, 0.25, 2.0, 1.0], [0.4, -0.1]),
    ([3.0, 3.0, 3.0, 10.0, 0.5], [1.0, 0.52]),
    ([0.0, 0.0, 0.0, 0.0, 0.0], [0.0, -0.52]),
]


def test_pairs_from_json_lines(tmp_path):
    p = tmp_path / "pairs.jsonl"
    p.write_text("\n".join(json.dumps({"z": z, "a": a}) for z, a in PAIRS) + "\n\n")
    obs, act = load_pairs(p, POLICY, ROBOT)
    assert obs.shape == (3, 5) and act.shape == (3, 2)
    assert obs.dtype == act.dtype == np.float64
    np.testing.assert_array_equal(obs, [z for z, _ in PAIRS])
    np.testing.assert_array_equal(act, [a for _, a in PAIRS])


def test_pairs_from_csv(tmp_path):
    p = tmp_path / "pairs.csv"
    p.write_text("lr,cr,rr,ratio,flag,v_target,omega\n" + "\n".join(",".join(map(str, z + a)) for z, a in PAIRS))
    obs, act = load_pairs(p, POLICY, ROBOT)
    assert obs.shape == (3, 5) and act.shape == (3, 2)
    np.testing.assert_array_equal(obs, [z for z, _ in PAIRS])
    np.testing.assert_array_equal(act, [a for _, a in PAIRS])


HEADER = "lr,cr,rr,ratio,flag,v_target,omega\n"


@pytest.mark.parametrize("name,text,where", [
    ("p.csv", HEADER + "0.5,1,1,1,1,0.5,0\n3.5,1,1,1,1,0.5,0\n", "line 3: field 'lr'"),
    ("p.csv", HEADER + "0.5,1,1,11,1,0.5,0\n", "line 2: field 'ratio'"),
    ("p.csv", HEADER + "0.5,1,1,1,1.5,0.5,0\n", "line 2: field 'flag'"),
    ("p.csv", HEADER + "0.5,1,1,1,1,1.2,0\n", "line 2: field 'v_target'"),
    ("p.csv", HEADER + "0.5,1,1,1,1,0.5,-0.6\n", "line 2: field 'omega'"),
    ("p.csv", HEADER + "0.5,1,1,1,1,nan,0\n", "line 2: field 'v_target'"),
    ("p.csv", HEADER + "0.5,1,1,1,1,0.5,inf\n", "line 2: field 'omega'"),
    ("p.csv", HEADER + "0.5,1,1,1,1,0.5\n", "line 2: expected 7 values"),
    ("p.csv", HEADER + "0.5,1,1,1,1,0.5,x\n", "line 2"),
    ("p.csv", "lr,cr,rr,flag,ratio,v_target,omega\n0.5,1,1,1,1,0.5,0\n", "line 1"),
    ("p.csv", HEADER, "no data lines"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, 1], "a": [0.5, 0]}\n{"z": [1, 1, 1, 1], "a": [0.5, 0]}\n', "line 2"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, 1], "a": [0.5, 0, 0]}\n', "line 1"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, 1], "a": [0.5, NaN]}\n', "line 1"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, 1], "a": [0.5, 1e400]}\n', "line 1: field 'omega'"),
    ("p.jsonl", '{"z": [1, 1, -1, 1, 1], "a": [0.5, 0]}\n', "line 1: field 'rr'"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, true], "a": [0.5, 0]}\n', "line 1: field 'flag'"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, "1"], "a": [0.5, 0]}\n', "line 1: field 'flag'"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, 1], "a": [0.5, 0], "w": 1}\n', "line 1"),
    ("p.jsonl", '{"z": [1, 1, 1, 1, 1], "a": [0.5, 0]\n', "line 1"),
    ("p.jsonl", "", "empty"),
])
def test_bad_pairs(tmp_path, name, text, where):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        load_pairs(p, POLICY, ROBOT)
    assert str(p) in str(ei.value) and where in str(ei.value), str(ei.value)


def _load_pairs_whole(path, policy, robot):
    """load_pairs as it was before it read a block at a time (every line a Python list): the reference."""
    import csv
    import io

    from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES, action_bounds, obs_bounds
    from dwl_cli.files.loaders import parser_limit, read_text

    def json_line(n: int, line: str) -> object:
        def refuse(c: str) -> float:
            raise InputError(f"{path}: line {n}: {c} is not allowed, expected finite numbers.")

        try:
            return json.loads(line, parse_constant=refuse)
        except json.JSONDecodeError as e:
            raise InputError(f"{path}: line {n}: not valid JSON ({e.msg}).") from None
        except (RecursionError, ValueError) as e:
            if (why := parser_limit(e)) is None:
                raise
            raise InputError(f"{path}: line {n}: {why}.") from None

    text = read_text(path, "a JSON Lines or CSV file")
    if not text or text.isspace():
        raise InputError(f"{path}: is empty, expected at least one line.")
    lines = text.splitlines()
    rows = []
    if path.suffix.lower() == ".csv":
        reader = csv.reader(io.StringIO("\n".join(lines).lstrip("\ufeff")))
        header = [h.strip() for h in next(reader, [])]
        want = list(OBS_NAMES + ACT_NAMES)
        if header != want:
            raise InputError(f"{path}: line 1: expected the CSV header {','.join(want)}, got {','.join(header)}.")
        for n, rec in enumerate(reader, start=2):
            if not any(c.strip() for c in rec):
                continue
            if len(rec) != 7:
                raise InputError(f"{path}: line {n}: expected 7 values, got {len(rec)}.")
            try:
                rows.append((n, [float(v) for v in rec]))
            except ValueError:
                raise InputError(f"{path}: line {n}: expected 7 numbers, got {','.join(rec)[:60]}.") from None
    else:
        for n, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            obj = json_line(n, line)
            if not isinstance(obj, dict) or set(obj) != {"z", "a"}:
                raise InputError(f"{path}: line {n}: expected an object {{\"z\": [5 numbers], \"a\": [2 numbers]}}.")
            z, a = obj["z"], obj["a"]
            if not (isinstance(z, list) and len(z) == 5 and isinstance(a, list) and len(a) == 2):
                raise InputError(f"{path}: line {n}: fields 'z' and 'a': expected 5 and 2 numbers.")
            rows.append((n, list(z) + list(a)))
    if not rows:
        raise InputError(f"{path}: has no data lines.")
    low = np.concatenate([obs_bounds(policy)[0], action_bounds(robot)[0]])
    high = np.concatenate([obs_bounds(policy)[1], action_bounds(robot)[1]])
    for n, vals in rows:
        for name, v, lo, hi in zip(OBS_NAMES + ACT_NAMES, vals, low, high):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(f"{path}: line {n}: field '{name}': expected a number, got {v!r}.")
            if not math.isfinite(v):
                raise InputError(f"{path}: line {n}: field '{name}': {v} is not allowed, expected a finite number.")
            if not lo <= v <= hi:
                raise InputError(f"{path}: line {n}: field '{name}': {v} is outside [{lo:g}, {hi:g}].")
    data = np.array([vals for _, vals in rows], dtype=float)
    return data[:, :5].copy(), data[:, 5:].copy()


def _outcome(load, path):
    try:
        obs, act = load(path, POLICY, ROBOT)
    except Exception as e:  # noqa: BLE001 - the reference's crashes too must be the same
        return type(e).__name__, str(e)
    return obs.tobytes(), act.tobytes(), obs.shape, act.shape, obs.flags.c_contiguous, act.flags.c_contiguous


_CELLS = ["0.5", "1", "3", "3.0000001", "-0", "nan", "inf", "1e400", "x", "", " 0.25 ", '"0.5"', '"1\n2"', "true",
          "0x1p3", "1_0", "\ufeff1"]
_ENDS = ["\n", "\r\n", "\r", "\x0b", "\u2028", "\x85"]
_JSON = [
    '{"z": [1, 1, 1, 1, 1], "a": [0.5, 0]}', '{"z": [1, 1, 1, 1, 0.5], "a": [1, -0.52]}',
    '{"z": [3, 3, 3, 10, 1], "a": [0.5, 0.6]}', '{"z": [1, 1, 1, 1, true], "a": [0.5, 0]}',
    '{"z": [1, 1, 1, 1, "1"], "a": [0.5, 0]}', '{"z": [1, 1, 1, 1, 1], "a": [0.5, 1e400]}',
    '{"z": [1, 1, 1, 1, 1], "a": [0.5, ' + "9" * 400 + "]}", '{"z": [1, 1, 1, 1], "a": [0.5, 0]}',
    '{"z": [1, 1, 1, 1, 1], "a": [0.5, NaN]}', "{broken", "", "  ", "[1]", '{"z": [1, 1, 1, 1, 1], "a": [0.5, -1]}',
    '{"z": [0, 0, 0, 0, 0], "a": [0, 0]}',
]


@settings(max_examples=300, deadline=None)
@given(data=st.data())
@pytest.mark.slow
def test_pairs_read_a_block_at_a_time_as_they_were_read_whole(tmp_path_factory, data):
    """The same arrays, or the same refusal (message and all), as the whole-file reader, on fuzzed CSV and
    JSON Lines files: line ends of every kind, byte-order marks, quoted cells, blocks of 1 to 4 pairs
    and of 1 to 40 characters of text."""
    from dwl_cli.files import teleop

    csv_file = data.draw(st.booleans())
    if csv_file:
        header = data.draw(st.sampled_from([HEADER.strip(), "\ufeff" + HEADER.strip(), "lr,cr,rr,ratio,flag,v_target",
                                            "", "\ufeff"]))
        cells = st.lists(st.sampled_from(_CELLS), min_size=6, max_size=8).map(",".join)
        body = data.draw(st.lists(st.one_of(cells, st.just("0.5,1,1,1,1,0.5,0"), st.just("")), max_size=10))
        lines = [header, *body]
    else:
        lines = data.draw(st.lists(st.sampled_from(_JSON), max_size=10))
    text = "".join(line + data.draw(st.sampled_from(_ENDS)) for line in lines)
    if lines and data.draw(st.booleans()):
        text = text.rstrip("\n\r\x0b\u2028\x85")
    p = tmp_path_factory.mktemp("pairs") / ("p.csv" if csv_file else "p.jsonl")
    p.write_text(text, encoding="utf-8", newline="")
    blocks = (teleop._BLOCK, teleop._TEXT_BLOCK)
    teleop._BLOCK, teleop._TEXT_BLOCK = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 40))
    try:
        assert _outcome(load_pairs, p) == _outcome(_load_pairs_whole, p)
    finally:
        teleop._BLOCK, teleop._TEXT_BLOCK = blocks


@pytest.mark.parametrize("size", [1, 2, 3, 5, 8, 13, 1 << 20])
def test_pairs_files_are_split_into_lines_a_block_at_a_time_as_splitlines_does(monkeypatch, size):
    from dwl_cli.files import teleop

    monkeypatch.setattr(teleop, "_TEXT_BLOCK", size)
    for text in ("a\r\nb\rc\n\nd\u2028e\x85" * 5 + "f\r" + "\n" * 3 + "g", "\n", "x", "\r\n\r\n", "ab\r"):
        assert list(teleop._split_lines(text)) == text.splitlines()


# ---------------------------------------------------------------- press rate
def presses_in_one_second(rate: float) -> int:
    # tiny speed steps: the set-point trails the wanted speed, so every chance to press "up" is taken
    prof = load_profile("expert").model_copy(update={"press_rate": rate, "speed_step": 0.001})
    t = ScriptedTeacher(prof, PAPER, ROBOT, [np.random.default_rng(0)])
    state = np.array([[0.5, 0.0, 0.0, 0.0]])
    for k in range(30):  # 1 s at 30 Hz
        t.act(np.array([0]), k, np.zeros((1, 5)), state, _loc(0.0))
    return sum("up" in k for k in t.keys[0])


@pytest.mark.parametrize("rate", [30.0, 15.0, 10.0, 6.0])
def test_shipped_press_rates_are_exact(rate):
    assert presses_in_one_second(rate) == rate


@pytest.mark.parametrize("rate", [7.0, 12.0, 25.0])
def test_press_rate_is_an_upper_bound(rate):
    assert presses_in_one_second(rate) <= rate


def test_teleop_header_with_an_unknown_field_is_refused(tmp_path):
    p = write_log(tmp_path / "log.jsonl", [{"keys": ["left"]}],
                  header={"format": "dwl-teleop", "speed_step": 0.1, "turn_stpe": 0.1})
    with pytest.raises(InputError, match="turn_stpe"):
        load_teleop_log(p)


# ---------------------------------------------------------------- the registry of `dwl demonstrate`
def test_the_teacher_registry_gives_the_teacher_choices_and_a_teacher_per_format():
    assert CHOICES == ("scripted", "keyboard", "file")
    assert all(t.name == name for name, t in TEACHERS.items())
    readers = [name for name, t in TEACHERS.items() if t.named == FILE]
    assert [n for n in readers if n in formats.REGISTRY] == list(formats.FORMATS)  # in detect's order
    assert readers[-1] == "teleop"  # sniffs every file: asked last


@pytest.mark.parametrize("options,name", [
    ({}, "scripted"),
    ({"teacher": "keyboard"}, "keyboard"),
    ({"teacher_file": "teachers/example-teleop.jsonl"}, "teleop"),
    ({"teacher_file": "teachers/example-pairs.jsonl"}, "pairs"),
    ({"teacher": "file", "teacher_file": "teachers/example-pairs.csv"}, "pairs"),
    ({"teacher": "scripted", "teacher_file": "teachers/example-pairs.csv"}, "pairs"),  # a file is read as a file
])
def test_the_teacher_is_the_one_named_or_the_first_that_sniffs_the_file(options, name):
    if "teacher_file" in options:
        options = {**options, "teacher_file": ROOT / options["teacher_file"]}
    assert pick(DemonstrateSettings(**options)).name == name


def test_a_file_teacher_without_a_file_is_refused():
    with pytest.raises(InputError, match=r"--teacher file needs --teacher-file PATH\."):
        pick(DemonstrateSettings(teacher="file"))
