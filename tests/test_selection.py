"""Source selection (issue 14): step / segment:N / run, Exp3's gamma-mixing, and the driver that holds a source."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import raised, refused

from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.rollout import execute
from dwl_cli.core.selection import STEP, SourceSelection, parse_hold, parse_selection
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.core.values import BadValue
from dwl_cli.files.loaders import load_profile, load_track


def test_the_three_forms_parse_to_a_hold_and_print_back():
    assert parse_hold("step") == 1 and parse_hold("run") == 0 and parse_hold("segment:30") == 30
    assert parse_hold(" Segment:1 ") == 1
    assert parse_hold("segment:2147483647") == 2**31 - 1
    for text in ("step", "run", "segment:7"):
        assert parse_selection(text).label == text
    assert parse_selection("run", 0.3) == SourceSelection(0, 0.3)
    assert STEP == SourceSelection(1, 0.0) and not STEP.per_run and SourceSelection(0).per_run
    assert SourceSelection(0, 0.3).deployed() == SourceSelection(0, 0.0)


@pytest.mark.parametrize("text, fragment", [("segment:0", "1 <= N <= 2147483647"), ("segment:-2", "1 <= N <= 2147483647"),
                                            ("segment:x", "1 <= N <= 2147483647"), ("segment:2147483648", "1 to 2147483647 steps"),
                                            ("segment:99999999999999999999", "1 to 2147483647 steps"),
                                            ("episode", "step, segment:N"), ("", "step, segment:N")])
def test_a_bad_selection_is_refused_as_a_value(text, fragment):
    e = raised(BadValue, parse_hold, text)
    refused(e, "source selection:", fragment)


@pytest.mark.parametrize("gamma", [-0.1, 1.0, float("nan"), float("inf")])
def test_gamma_is_in_zero_one(gamma):
    refused(raised(BadValue, SourceSelection, 0, gamma), "gamma: expected a number in [0, 1)")


@pytest.fixture(scope="module")
def two_teachers():
    track, robot = Track(load_track("paper")), RobotConfig()
    pts = {}
    for name in ("expert", "novice"):
        ep = demonstrate_scripted(load_profile(name), track, robot, 0, [0])[0].episode
        pts[name] = (ep.obs, ep.act)
    return KernelPolicy(PolicyConfig.for_robot(robot, 0.05), pts), track, robot


def test_step_selection_draws_what_the_paper_driver_always_drew(two_teachers):
    """The default selection is the paper's: q = p at every step, and the same choices as before issue 14."""
    policy, track, robot = two_teachers
    a = execute(policy, np.zeros(2), RacetrackDomain(track, robot), 4, [0, 1])
    b = execute(policy, np.zeros(2), RacetrackDomain(track, robot), 4, [0, 1], selection=SourceSelection(1, 0.0))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.chosen, y.chosen)
        np.testing.assert_array_equal(x.q, x.p)
        assert len(set(x.chosen.tolist())) == 2  # per step, both sources act in a run


def test_run_selection_holds_one_source_and_records_the_mixed_draw(two_teachers):
    policy, track, robot = two_teachers
    runs = execute(policy, np.zeros(2), RacetrackDomain(track, robot), 4, range(6), selection=SourceSelection(0, 0.3))
    for ex in runs:
        assert (ex.chosen == ex.chosen[0]).all() and ex.driver == ex.chosen[0]
        want = 0.7 * ex.p[0] + 0.3 / 2
        np.testing.assert_allclose(ex.q, np.broadcast_to(want, ex.q.shape), rtol=0, atol=1e-15)
    assert len({ex.driver for ex in runs}) == 2  # over runs both sources drive


def test_segment_selection_redraws_every_n_steps(two_teachers):
    policy, track, robot = two_teachers
    ex = execute(policy, np.zeros(2), RacetrackDomain(track, robot), 4, [0], selection=SourceSelection(25, 0.0))[0]
    blocks = [ex.chosen[i : i + 25] for i in range(0, len(ex.chosen), 25)]
    assert all((b == b[0]).all() for b in blocks)
    assert len({int(b[0]) for b in blocks}) == 2
    for i in range(0, len(ex.chosen), 25):
        np.testing.assert_array_equal(ex.q[i : i + 25], np.broadcast_to(ex.p[i], ex.q[i : i + 25].shape))


def test_a_run_gives_the_same_numbers_whatever_its_batch(two_teachers):
    policy, track, robot = two_teachers
    sel = SourceSelection(0, 0.3)
    alone = execute(policy, np.zeros(2), RacetrackDomain(track, robot), 9, [3], selection=sel)[0]
    batch = execute(policy, np.zeros(2), RacetrackDomain(track, robot), 9, [0, 1, 2, 3], selection=sel)[3]
    np.testing.assert_array_equal(alone.chosen, batch.chosen)
    np.testing.assert_array_equal(alone.episode.progress, batch.episode.progress)


def test_lean_execution_does_the_same_runs_and_skips_p_between_draws(two_teachers):
    """Lean (evaluation, run rules): only the held source is computed between draws; the runs are bit-identical."""
    from dwl_cli.core.rollout import Batch, execute_batches

    policy, track, robot = two_teachers
    for sel in (SourceSelection(0, 0.3), SourceSelection(20, 0.0), STEP):
        full, lean = (execute_batches([Batch(policy, np.zeros(2), 5, range(3), 1, sel, lean=x)], RacetrackDomain(track, robot))[0]
                      for x in (False, True))
        for a, b in zip(full, lean):
            np.testing.assert_array_equal(a.chosen, b.chosen)
            np.testing.assert_array_equal(a.episode.progress, b.episode.progress)
            np.testing.assert_array_equal(a.q, b.q)
            t = np.arange(len(a.chosen))
            draws = t == 0 if sel.hold == 0 else t % sel.hold == 0
            np.testing.assert_array_equal(a.p[draws], b.p[draws])
            assert (b.p[~draws, a.chosen[~draws]] == 1).all() and draws.sum() < len(t) or sel.hold == 1
