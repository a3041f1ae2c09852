"""Advice operators, feedback data, the scripted advisor and advice files.

Operator numbers are worked by hand for the default robot: v_max = 1.0,
omega_max = 0.52, so with ADVICE_STEP = 0.25 c_v = 0.25 and c_w = 0.13.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import raised, refused
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dwl_cli.core.advice import (
    ADVICE_STEP,
    OPERATORS,
    Feedback,
    Stretch,
    Tolerances,
    apply_operator,
    judge_actions,
    scripted_advice,
)
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.files.advice import check_against_run, load_advice
from dwl_cli.files.loaders import load_profile, load_track

ROBOT = RobotConfig()
C_V, C_W = 0.25, 0.13
EXAMPLE = Path(__file__).resolve().parent.parent / "teachers" / "example-advice.json"


def stretch_act(v, w) -> np.ndarray:
    return np.column_stack([np.asarray(v, float), np.asarray(w, float)])


# ---------------------------------------------------------------- operators
V3, W3 = [0.5, 0.5, 0.5], [0.2, -0.1, 0.0]  # mean omega > 0, so omega 0 turns left under "more"
TURN_MORE = [0.33, -0.23, 0.13]
TURN_LESS = [0.07, 0.0, 0.0]

HAND_WORKED = [
    ("turn", "more", V3, TURN_MORE),
    ("turn", "less", V3, TURN_LESS),
    ("turn", "none", V3, [0.0, 0.0, 0.0]),
    ("speed", "more", [0.75] * 3, W3),
    ("speed", "less", [0.25] * 3, W3),
    ("curve", "more", [0.375] * 3, TURN_MORE),
    ("curve", "less", [0.625] * 3, TURN_LESS),
]


@pytest.mark.parametrize("op, direction, v_want, w_want", HAND_WORKED)
def test_operator_on_a_three_step_stretch(op, direction, v_want, w_want):
    out = apply_operator(op, direction, stretch_act(V3, W3), np.array([0.5, 0.5, 0.5]), ROBOT)
    np.testing.assert_allclose(out, stretch_act(v_want, w_want), atol=1e-12)


def test_turn_none_moves_omega_toward_zero_by_at_most_two_c():
    out = apply_operator("turn", "none", stretch_act(V3, [0.5, -0.52, 0.1]), np.zeros(3), ROBOT)
    np.testing.assert_allclose(out[:, 1], [0.5 - 0.26, -0.52 + 0.26, 0.0], atol=1e-12)


def test_speed_none_holds_the_executed_speed_within_c():
    out = apply_operator("speed", "none", stretch_act(V3, W3), np.array([0.3, 0.5, 0.9]), ROBOT)
    np.testing.assert_allclose(out[:, 0], [0.3, 0.5, 0.75], atol=1e-12)


def test_turn_more_keeps_zero_when_the_stretch_does_not_turn():
    out = apply_operator("turn", "more", stretch_act(V3, [0.0, 0.0, 0.0]), np.zeros(3), ROBOT)
    np.testing.assert_array_equal(out[:, 1], 0.0)
    out = apply_operator("turn", "more", stretch_act(V3, [0.0, -0.1, 0.0]), np.zeros(3), ROBOT)
    np.testing.assert_allclose(out[:, 1], [-0.13, -0.23, -0.13], atol=1e-12)


def test_corrections_are_clipped_to_the_action_bounds():
    out = apply_operator("speed", "more", stretch_act([0.9, 0.1], [0.5, -0.5]), np.zeros(2), ROBOT)
    np.testing.assert_allclose(out, [[1.0, 0.5], [0.35, -0.5]])
    out = apply_operator("curve", "more", stretch_act([0.1, 0.5], [0.5, -0.45]), np.zeros(2), ROBOT)
    np.testing.assert_allclose(out, [[0.0, 0.52], [0.375, -0.52]])
    assert apply_operator("speed", "less", stretch_act([0.1], [0.0]), np.zeros(1), ROBOT)[0, 0] == 0.0


def test_the_step_is_a_parameter():
    out = apply_operator("speed", "more", stretch_act([0.5], [0.0]), np.zeros(1), ROBOT, step=0.1)
    assert out[0, 0] == pytest.approx(0.6)
    assert ADVICE_STEP == 0.25


@pytest.mark.parametrize("op, direction", [("curve", "none"), ("wiggle", "more"), ("turn", "sideways")])
def test_an_unknown_operator_is_refused_listing_the_valid_ones(op, direction):
    with pytest.raises(InputError) as ei:
        apply_operator(op, direction, stretch_act(V3, W3), np.zeros(3), ROBOT)
    msg = str(ei.value)
    assert op in msg and direction in msg and "curve: less, more" in msg and "turn: less, more, none" in msg


ALL_OPS = [(op, d) for op, dirs in OPERATORS.items() for d in dirs]


@settings(max_examples=150, deadline=None)
@given(
    op=st.sampled_from(ALL_OPS),
    v=hnp.arrays(float, st.integers(1, 8), elements=st.floats(0.0, 1.0)),
    data=st.data(),
)
@pytest.mark.slow
def test_corrections_are_bounded_and_within_the_action_bounds(op, v, data):
    k = v.shape[0]
    w = data.draw(hnp.arrays(float, k, elements=st.floats(-0.52, 0.52)))
    speed = data.draw(hnp.arrays(float, k, elements=st.floats(0.0, 1.2)))
    act = stretch_act(v, w)
    out = apply_operator(*op, act, speed, ROBOT)
    assert out.shape == (k, 2)
    assert np.all(np.abs(out - act) <= np.array([2 * C_V, 2 * C_W]) + 1e-12)
    assert np.all(np.abs(out[:, 0] - v) <= C_V + 1e-12)  # only turn none moves by 2 c
    assert np.all((out[:, 0] >= 0) & (out[:, 0] <= 1.0) & (np.abs(out[:, 1]) <= 0.52))


# ---------------------------------------------------------------- feedback
def test_feedback_data_picks_the_rows_and_applies_the_operators():
    k = 8
    obs = np.arange(k * 5, dtype=float).reshape(k, 5)
    act = stretch_act(np.full(k, 0.5), np.full(k, 0.2))
    speed = np.full(k, 0.4)
    fb = Feedback((Stretch(5, 7, "advice", "speed", "more"), Stretch(0, 2, "confirm"), Stretch(3, 4, "confirm")))
    assert [s.start for s in fb.stretches] == [0, 3, 5], "kept sorted"
    (obs_c, act_c, t_c), (obs_a, act_a, t_a) = fb.data(obs, act, speed, ROBOT)
    np.testing.assert_array_equal(t_c, [0, 1, 3])
    np.testing.assert_array_equal(obs_c, obs[[0, 1, 3]])
    np.testing.assert_array_equal(act_c, act[[0, 1, 3]])
    np.testing.assert_array_equal(t_a, [5, 6])
    np.testing.assert_array_equal(obs_a, obs[[5, 6]])
    np.testing.assert_allclose(act_a, [[0.75, 0.2], [0.75, 0.2]])
    assert t_c.dtype == np.int64


def test_empty_feedback_gives_empty_arrays():
    obs, act = np.zeros((4, 5)), np.zeros((4, 2))
    (oc, ac, tc), (oa, aa, ta) = Feedback(()).data(obs, act, np.zeros(4), ROBOT)
    assert oc.shape == (0, 5) and ac.shape == (0, 2) and tc.shape == (0,)
    assert oa.shape == (0, 5) and aa.shape == (0, 2) and ta.shape == (0,)


def test_overlapping_or_malformed_stretches_are_refused():
    with pytest.raises(InputError, match="overlap"):
        Feedback((Stretch(0, 10, "confirm"), Stretch(9, 12, "advice", "turn", "less")))
    Feedback((Stretch(0, 10, "confirm"), Stretch(10, 12, "confirm")))  # touching is fine
    for bad in [dict(start=5, end=5), dict(start=-1, end=3)]:
        with pytest.raises(InputError):
            Stretch(kind="confirm", **bad)
    with pytest.raises(InputError):
        Stretch(0, 3, "advice", "curve", "none")
    with pytest.raises(InputError):
        Stretch(0, 3, "confirm", "turn", "more")
    with pytest.raises(InputError, match="past the end"):
        Feedback((Stretch(0, 9, "confirm"),)).data(np.zeros((8, 5)), np.zeros((8, 2)), np.zeros(8), ROBOT)


# ---------------------------------------------------------------- scripted advisor
@pytest.fixture(scope="module")
def paper() -> Track:
    return Track(load_track("paper"))


@pytest.fixture(scope="module")
def expert():
    return load_profile("expert")


def advise(ep, track, judge):
    return scripted_advice(ep, track, ROBOT, judge)


def check_shape(fb: Feedback, k: int) -> None:
    s = fb.stretches
    assert all(0 <= x.start < x.end <= k for x in s)
    assert all(a.end <= b.start for a, b in zip(s, s[1:])), "sorted and disjoint"


@pytest.mark.slow
def test_the_expert_judged_by_itself_gets_nothing_to_correct(paper, expert):
    ep = demonstrate_scripted(expert, paper, ROBOT, 0, [1])[0].episode
    assert ep.outcome == "success"
    fb = advise(ep, paper, expert)
    check_shape(fb, ep.steps)
    assert all(s.kind == "confirm" for s in fb.stretches)


@pytest.mark.slow
def test_the_judge_holds_its_own_set_points_along_its_own_run(paper, expert):
    ep = demonstrate_scripted(expert, paper, ROBOT, 0, [1])[0].episode
    target = judge_actions(ep.pose, ep.speed, paper, ROBOT, expert)
    e = np.max(np.abs(ep.act - target) / [1.0, 0.52], axis=1)
    assert np.mean(e <= 0.08) >= 0.95


def test_a_slow_run_is_told_to_go_faster(paper, expert):
    ep = demonstrate_scripted(load_profile("cautious"), paper, ROBOT, 0, [1])[0].episode
    fb = advise(ep, paper, expert)
    check_shape(fb, ep.steps)
    advice = {(s.operator, s.direction) for s in fb.stretches if s.kind == "advice"}
    assert advice & {("speed", "more"), ("curve", "less")}
    (_, _, t_c), (_, act_a, t_a) = fb.data(ep.obs, ep.act, ep.speed, ROBOT)
    assert len(t_a) > 0.2 * ep.steps
    assert act_a[:, 0].mean() > ep.act[t_a, 0].mean(), "advice speeds the slow stretches up"


def test_a_failing_run_gets_corrections_before_the_failure_and_no_confirmation(paper, expert):
    demos = demonstrate_scripted(load_profile("sloppy"), paper, ROBOT, 0, list(range(10)))
    ep = next(d.episode for d in demos if d.episode.outcome == "out_of_bounds")
    fb = advise(ep, paper, expert)
    check_shape(fb, ep.steps)
    assert all(s.kind == "advice" for s in fb.stretches)
    last = fb.stretches[-1]
    assert last.start <= ep.steps - 45 and last.end == ep.steps


def test_advisor_tolerances_are_checked(paper, expert):
    ep = demonstrate_scripted(expert, paper, ROBOT, 0, [1])[0].episode
    with pytest.raises(InputError, match="good_tol"):
        scripted_advice(ep, paper, ROBOT, expert, Tolerances(good_tol=0.2, bad_tol=0.1))


# ---------------------------------------------------------------- advice files
def test_the_shipped_example_loads():
    runs = load_advice(EXAMPLE)
    assert list(runs) == [2]
    kinds = [(s.kind, s.operator, s.direction) for s in runs[2]]
    assert kinds[0] == ("confirm", None, None)
    assert sum(k == "advice" for k, _, _ in kinds) == 2
    assert load_advice(EXAMPLE, run_id=2) == runs
    Feedback(tuple(runs[2]))


GOOD = {"run": 3, "start": 0, "end": 20, "confirm": True}
MALFORMED = [
    ({"run": 3, "start": 30, "end": 40, "confirm": True, "note": "x"}, "note"),
    ({"run": 3, "start": 30, "confirm": True}, "end"),
    ({"start": 30, "end": 40, "confirm": True}, "run"),
    ({"run": 3, "start": 30.5, "end": 40, "confirm": True}, "start"),
    ({"run": 3, "start": 30.0, "end": 40, "confirm": True}, "start"),
    ({"run": 3, "start": -1, "end": 40, "confirm": True}, "start"),
    ({"run": 3, "start": True, "end": 40, "confirm": True}, "start"),
    ({"run": -2, "start": 30, "end": 40, "confirm": True}, "run"),
    ({"run": 3, "start": 40, "end": 40, "confirm": True}, "end"),
    ({"run": 3, "start": 30, "end": float("nan"), "confirm": True}, "end"),
    ({"run": 3, "start": 30, "end": float("inf"), "confirm": True}, "end"),
    ({"run": 3, "start": 30, "end": 40, "operator": "wiggle", "direction": "more"}, "operator"),
    ({"run": 3, "start": 30, "end": 40, "operator": "turn", "direction": "sideways"}, "direction"),
    ({"run": 3, "start": 30, "end": 40, "operator": "curve", "direction": "none"}, "direction"),
    ({"run": 3, "start": 30, "end": 40, "operator": "turn"}, "direction"),
    ({"run": 3, "start": 30, "end": 40}, "operator"),
    ({"run": 3, "start": 30, "end": 40, "confirm": False}, "confirm"),
    ({"run": 3, "start": 30, "end": 40, "confirm": 1}, "confirm"),
    ({"run": 3, "start": 30, "end": 40, "confirm": True, "operator": "turn", "direction": "more"}, "not both"),
    ({"run": 3, "start": 10, "end": 40, "operator": "turn", "direction": "more"}, "overlap"),
    ([3, 30, 40], "expected an object"),
]


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "advice.json"
    p.write_text(text)
    return p


def load_refused(path: Path, **kw) -> str:
    """``load_advice(path, **kw)`` refused with a one-line InputError naming the file; its message."""
    return refused(raised(InputError, load_advice, path, **kw), str(path))


@pytest.mark.parametrize("entry, what", MALFORMED)
def test_a_malformed_entry_is_refused_naming_file_entry_and_field(tmp_path, entry, what):
    msg = load_refused(write(tmp_path, json.dumps([GOOD, entry])))
    assert "entry 2" in msg and what in msg


@pytest.mark.parametrize(
    "text, what",
    [("[{\"run\": 3,", "not valid JSON"), ("{\"run\": 3}", "expected a JSON list"), ("", "not valid JSON")],
)
def test_a_file_that_is_not_a_list_of_entries_is_refused(tmp_path, text, what):
    assert what in load_refused(write(tmp_path, text))


def test_a_missing_file_is_refused(tmp_path):
    assert "no such file" in load_refused(tmp_path / "nope.json")


def test_entries_of_other_runs_may_overlap_and_run_id_selects(tmp_path):
    other = {"run": 4, "start": 5, "end": 30, "operator": "turn", "direction": "more"}
    path = write(tmp_path, json.dumps([GOOD, other]))
    runs = load_advice(path)
    assert sorted(runs) == [3, 4]
    assert load_advice(path, run_id=4) == {4: [Stretch(5, 30, "advice", "turn", "more")]}
    assert "run 7" in load_refused(path, run_id=7)


def test_check_against_run_refuses_a_stretch_past_the_end(tmp_path):
    path = write(tmp_path, json.dumps([GOOD, {"run": 3, "start": 100, "end": 900, "operator": "speed", "direction": "less"}]))
    stretches = load_advice(path, run_id=3)[3]
    check_against_run(stretches, 3, 900, path)
    with pytest.raises(InputError) as ei:
        check_against_run(stretches, 3, 612, path)
    msg = str(ei.value)
    assert str(path) in msg and "entry 2" in msg and "900" in msg and "run 3 (612 steps)" in msg


# ---------------------------------------------------------------- advisors
def test_advisors_registry_scripted_wraps_the_scripted_advice_and_none_gives_nothing(paper, expert):
    from dwl_cli.core.advisors import ADVISORS, make_advisor, needs_judge

    assert list(ADVISORS) == ["scripted", "none"]
    assert needs_judge("scripted") and not needs_judge("none")
    ep = demonstrate_scripted(load_profile("cautious"), paper, ROBOT, 0, [1])[0].episode
    assert make_advisor("scripted", expert).feedback(ep, RacetrackDomain(paper, ROBOT)).stretches
    assert make_advisor("scripted", expert).feedback(ep, RacetrackDomain(paper, ROBOT)) == advise(ep, paper, expert)
    assert make_advisor("none").feedback(ep, RacetrackDomain(paper, ROBOT)) == Feedback(())
    with pytest.raises(InputError, match="^advisor: expected one of scripted, none, got 'oracle'"):
        make_advisor("oracle")
    with pytest.raises(InputError, match="^judge: the scripted advisor needs a judge profile"):
        make_advisor("scripted")
