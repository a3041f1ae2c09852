"""The simulator: dynamics, observation, episode end, reward and reproducibility, by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.core.models import RobotConfig, Straight, TrackConfig
from dwl_cli.core.sim import (
    observe,
    reward,
    run_generators,
    simulate,
    start_state,
    step,
)
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track

PI = math.pi
R2 = math.sqrt(2.0)
DT = 1 / 30
ROBOT = RobotConfig()
QUIET = RobotConfig(speed_noise=0.0, turn_noise=0.0, sensor_noise=0.0)
# The hand-worked numbers below are for the paper's geometry in a 0.8 m corridor.
PAPER = Track(TrackConfig.model_validate({**load_track("paper").model_dump(), "width": 0.8}))


class Const:
    """Drives every robot with one fixed action, and remembers what it was shown."""

    def __init__(self, v: float, w: float):
        self.a = np.array([v, w])
        self.seen_t: list[int] = []

    def act(self, rows, t, obs, state, loc):
        self.seen_t.append(t)
        return np.tile(self.a, (len(rows), 1))


def st_(x=0.0, y=0.0, h=0.0, v=0.0):
    return np.array([[x, y, h, v]], dtype=float)


# ---------------------------------------------------------------- dynamics
def dynamics(state, action, noise, robot):
    """The next states and executed speeds of sim.step (on the paper track, whose location is not needed)."""
    res = step(PAPER, robot, state, action, noise)
    return res.state, res.v_exec


def test_dynamics_from_rest_by_hand():
    s2, v_exec = dynamics(st_(), np.array([[1.0, 0.3]]), np.zeros((1, 2)), ROBOT)
    # speed moves by accel*dt = 0.6/30 = 0.02; heading by omega*dt = 0.01; position along the mid heading
    assert s2[0, 3] == pytest.approx(0.02, abs=1e-15)
    assert v_exec[0] == pytest.approx(0.02, abs=1e-15)
    assert s2[0, 2] == pytest.approx(0.01, abs=1e-15)
    assert s2[0, 0] == pytest.approx(0.02 * DT * math.cos(0.005), abs=1e-15)
    assert s2[0, 1] == pytest.approx(0.02 * DT * math.sin(0.005), abs=1e-15)


def test_dynamics_speed_change_is_bounded_and_exact_when_small():
    s = np.array([[1.0, 2.0, PI / 2, 0.5], [0.0, 0.0, 0.0, 0.5], [0.0, 0.0, 0.0, 0.5]])
    a = np.array([[0.49, -0.3], [0.0, 0.0], [0.9, 0.0]])
    s2, v = dynamics(s, a, np.zeros((3, 2)), ROBOT)
    np.testing.assert_allclose(s2[:, 3], [0.49, 0.48, 0.52], atol=1e-15)  # within 0.02: reached; else +-0.02
    np.testing.assert_allclose(v, s2[:, 3], atol=0)
    assert s2[0, 2] == pytest.approx(PI / 2 - 0.01, abs=1e-15)
    assert s2[0, 0] == pytest.approx(1.0 + 0.49 * DT * math.cos(PI / 2 - 0.005), abs=1e-15)
    assert s2[0, 1] == pytest.approx(2.0 + 0.49 * DT * math.sin(PI / 2 - 0.005), abs=1e-15)


def test_dynamics_clips_actions_to_bounds():
    s = np.vstack([st_(v=0.99), st_(v=0.01), st_(v=0.5)])
    a = np.array([[5.0, 3.0], [-2.0, -3.0], [0.5, np.float64(1e9)]])
    s2, v = dynamics(s, a, np.zeros((3, 2)), ROBOT)
    np.testing.assert_allclose(s2[:, 3], [1.0, 0.0, 0.5], atol=1e-15)  # v_target clipped to [0, 1]
    np.testing.assert_allclose(s2[:, 2], [0.52 * DT, -0.52 * DT, 0.52 * DT], atol=1e-15)  # omega to +-0.52
    assert (v >= 0).all()


def test_dynamics_multiplicative_noise():
    s = np.vstack([st_(v=0.5)] * 4)
    a = np.tile([0.5, 0.3], (4, 1))
    n = np.array([[1.0, 0.0], [0.0, 2.0], [-1.0, -1.0], [-30.0, 0.0]])
    s2, v = dynamics(s, a, n, ROBOT)
    np.testing.assert_allclose(v, [0.5 * 1.05, 0.5, 0.5 * 0.95, 0.0], atol=1e-15)  # 5% per unit, never < 0
    np.testing.assert_allclose(s2[:, 3], 0.5, atol=0)  # the state keeps the noiseless speed
    np.testing.assert_allclose(s2[:, 2], 0.3 * DT * np.array([1.0, 1.1, 0.95, 1.0]), atol=1e-15)
    # the robot moves at the executed speed along the mid heading
    np.testing.assert_allclose(np.hypot(s2[:, 0], s2[:, 1]), v * DT, atol=1e-15)
    np.testing.assert_allclose(np.arctan2(s2[:3, 1], s2[:3, 0]), s2[:3, 2] / 2, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    v=st.floats(0.0, 1.0), h=st.floats(-PI, PI), vt=st.floats(-2.0, 2.0), w=st.floats(-2.0, 2.0),
    n1=st.floats(-3, 3), n2=st.floats(-3, 3),
)
def test_dynamics_invariants(v, h, vt, w, n1, n2):
    s2, ve = dynamics(st_(0.0, 0.0, h, v), np.array([[vt, w]]), np.array([[n1, n2]]), ROBOT)
    assert abs(s2[0, 3] - v) <= 0.02 + 1e-12
    assert 0.0 <= s2[0, 3] <= 1.0
    assert abs(s2[0, 3] - v) == pytest.approx(min(0.02, abs(min(max(vt, 0.0), 1.0) - v)), abs=1e-12)
    assert ve[0] == pytest.approx(max(s2[0, 3] * (1 + 0.05 * n1), 0.0), abs=1e-15)
    assert s2[0, 2] - h == pytest.approx(min(max(w, -0.52), 0.52) * DT * (1 + 0.05 * n2), abs=1e-14)
    assert math.hypot(s2[0, 0], s2[0, 1]) == pytest.approx(ve[0] * DT, abs=1e-14)


def test_dynamics_rows_are_independent():
    rng = np.random.default_rng(5)
    s = np.column_stack([rng.normal(size=(6, 3)), rng.uniform(0, 1, 6)])
    a, n = rng.normal(size=(6, 2)), rng.normal(size=(6, 2))
    s2, v = dynamics(s, a, n, ROBOT)
    for b in range(6):
        one, vb = dynamics(s[b:b + 1], a[b:b + 1], n[b:b + 1], ROBOT)
        np.testing.assert_array_equal(one[0], s2[b])
        assert vb[0] == v[b]


# ---------------------------------------------------------------- observe
def test_observe_by_hand():
    s = np.vstack([st_(0.5, 0.0, 0.0), st_(0.5, 0.0, PI / 4), st_(0.5, 0.0, PI)])
    z = observe(PAPER, ROBOT, s, np.zeros((3, 3)))
    cr = 0.7 + math.sqrt(1.6**2 - 1.2**2)
    np.testing.assert_allclose(z[0], [0.4 * R2, cr, 0.4 * R2, 1.0, 0.0], atol=1e-12)
    # heading +45 deg: the left ray (90 deg) crosses 0.4 m, the centre ray hits the left border
    assert z[1, 0] == pytest.approx(0.4, abs=1e-12)
    assert z[1, 1] == pytest.approx(0.4 * R2, abs=1e-12)
    assert z[1, 4] == 1.0
    # facing backwards out of the open start: the centre ray sees nothing
    assert z[2, 1] == 3.0 and z[2, 4] == 0.5


def test_observe_noise_and_ratio():
    s = np.vstack([st_(0.5, 0.0, 0.0)] * 2)
    n = np.array([[1.0, -2.0, -1.0], [2.0, 0.0, 0.0]])
    z = observe(PAPER, ROBOT, s, n)
    d = 0.4 * R2
    cr = 0.7 + math.sqrt(1.12)
    np.testing.assert_allclose(z[0, :3], [d * 1.05, cr * 0.9, d * 0.95], atol=1e-12)
    assert z[0, 3] == pytest.approx(1.05 / 0.95, abs=1e-12)
    assert z[1, 3] == pytest.approx(1.1, abs=1e-12)


def test_observe_ratio_clipped_and_ranges_clipped():
    s = np.vstack([
        st_(0.2, -0.39, 0.0),  # 0.01 m from the right border: lr/rr = 0.79/0.01 = 79 -> 10
        st_(0.2, 0.0, PI),  # facing out of the start: every ray at max range (the side rays pass x = 0 inside)
        st_(0.5, 0.0, 0.0),
    ])
    n = np.array([[0.0, 0.0, 0.0], [10.0, 10.0, 10.0], [-30.0, 0.0, 0.0]])
    z = observe(PAPER, ROBOT, s, n)
    assert z[0, 2] == pytest.approx(0.01 * R2, abs=1e-12)
    assert z[0, 0] == pytest.approx(0.79 * R2, abs=1e-12)
    assert z[0, 3] == 10.0
    assert z[0, 4] == 0.0
    np.testing.assert_array_equal(z[1, :3], [3.0, 3.0, 3.0])  # noise clipped at max range
    assert z[2, 0] == 0.0 and z[2, 3] == 0.0  # noise clipped at 0, so is the ratio


# ---------------------------------------------------------------- episodes
def test_straight_ahead_at_full_speed_leaves_at_the_first_bend():
    ep = simulate(PAPER, ROBOT, Const(1.0, 0.0), [run_generators(0, 0)[0]])[0]
    assert ep.outcome == "out_of_bounds"
    # omega = 0: turn noise is multiplicative, so the robot runs exactly along y = 0
    np.testing.assert_array_equal(ep.pose[:, 1:], 0.0)
    # it leaves the corridor where y = 0 meets the outer border of the first arc (radius 1.6 about
    # (1.2, 1.2)): x = 1.2 + sqrt(1.12) = 2.2583, that is progress 1.2 + 1.2 * atan2(sqrt(1.12), 1.2)
    x_out = 1.2 + math.sqrt(1.12)
    s_out = 1.2 + 1.2 * math.atan2(math.sqrt(1.12), 1.2)
    x_before, x_after = ep.pose[-1, 0], ep.pose[-1, 0] + ep.speed[-1] * DT
    assert x_before <= x_out < x_after
    assert ep.distance == pytest.approx(PAPER.locate(np.array([x_after]), np.array([0.0])).progress[0], abs=1e-12)
    assert ep.distance == pytest.approx(s_out, abs=0.04)
    assert ep.mean_speed == pytest.approx(ep.speed.mean(), abs=1e-15)
    assert ep.reward == pytest.approx(0.5 * ep.distance / PAPER.length + 0.5 * ep.mean_speed, abs=1e-15)
    # ~1.67 s accelerating over 0.83 m, then ~1.4 s at 1 m/s: about 92 steps
    assert 85 <= ep.steps <= 100
    np.testing.assert_array_equal(ep.act, np.tile([1.0, 0.0], (ep.steps, 1)))


def test_doing_nothing_ends_at_the_time_limit():
    d = Const(0.0, 0.0)
    ep = simulate(PAPER, ROBOT, d, [run_generators(0, 0)[0]], max_steps=12)[0]
    assert ep.outcome == "time_limit"
    assert ep.steps == 12 and d.seen_t == list(range(12))
    assert (ep.distance, ep.mean_speed, ep.reward) == (0.0, 0.0, 0.0)
    np.testing.assert_array_equal(ep.pose, np.zeros((12, 3)))
    assert ep.obs.shape == (12, 5) and ep.act.shape == (12, 2)
    assert ep.speed.shape == ep.progress.shape == (12,)


def test_time_limit_comes_from_the_robot_config():
    robot = RobotConfig(time_limit=0.5)  # 15 steps
    ep = simulate(PAPER, robot, Const(0.0, 0.0), [run_generators(0, 0)[0]])[0]
    assert (ep.outcome, ep.steps) == ("time_limit", 15)


def test_creeping_distance_and_reward():
    ep = simulate(PAPER, ROBOT, Const(0.3, 0.0), [run_generators(1, 2)[0]], max_steps=40)[0]
    assert ep.outcome == "time_limit" and ep.steps == 40
    # along y = 0 the progress is x, the sum of the executed steps
    assert ep.distance == pytest.approx(ep.speed.sum() * DT, abs=1e-12)
    np.testing.assert_allclose(ep.progress, np.cumsum(ep.speed) * DT, atol=1e-12)
    assert ep.reward == pytest.approx(0.5 * ep.distance / PAPER.length + 0.5 * ep.speed.mean(), abs=1e-15)
    assert not np.array_equal(ep.speed[20:], np.full(20, 0.3))  # noisy executed speed


def test_success_on_a_short_straight_by_hand():
    track = Track(TrackConfig(name="line", width=0.8, pieces=[Straight(type="straight", length=1.0)]))
    ep = simulate(track, QUIET, Const(1.0, 0.0), [run_generators(0, 0)[0]])[0]
    # speed after step k is min(0.02 k, 1): 1 m/s after 50 steps, having run 0.02 * (1 + ... + 50) / 30
    # = 25.5/30 m; after n > 50 steps x = (25.5 + n - 50)/30 >= 1 first at n = 55 (x = 30.5/30)
    assert ep.outcome == "success"
    assert ep.steps == 55
    assert ep.distance == 1.0  # progress capped at the length
    assert ep.progress[-1] == pytest.approx(30.5 / 30, abs=1e-12)
    assert ep.progress[-2] == pytest.approx(29.5 / 30, abs=1e-12)
    assert ep.mean_speed == pytest.approx(30.5 / 55, abs=1e-12)
    assert ep.reward == pytest.approx(0.5 + 0.5 * 30.5 / 55, abs=1e-12)


def test_reward_formula():
    assert reward(10.34, 0.5, 10.34, 1.0) == pytest.approx(0.75)
    assert reward(5.17, 0.2, 10.34, 1.0) == pytest.approx(0.35)
    assert reward(0.0, 0.0, 10.34, 1.0) == 0.0
    assert reward(2.0, 0.4, 4.0, 0.8) == pytest.approx(0.5)
    assert reward(11.0, 0.5, 10.34, 1.0) == pytest.approx(0.75)  # distance counts at most the length


@settings(max_examples=50, deadline=None)
@given(d=st.floats(0, 20), v=st.floats(0, 2))
def test_reward_in_unit_interval(d, v):
    assert 0.0 <= reward(d, v, 10.34, 1.0) <= 1.0


def test_start_state():
    ch = Track(load_track("chicane"))
    np.testing.assert_allclose(start_state(ch, 2), [[0, 0, PI / 2, 0]] * 2)


# ---------------------------------------------------------------- randomness
def test_run_generators_depend_on_seed_and_index_only():
    a = [g.standard_normal(4) for g in run_generators(3, 7)]
    b = [g.standard_normal(4) for g in run_generators(3, 7)]
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], a[1])  # simulator and driver streams differ
    assert not np.array_equal(a[0], run_generators(3, 8)[0].standard_normal(4))
    assert not np.array_equal(a[0], run_generators(4, 7)[0].standard_normal(4))


def episode_arrays(ep):
    return (ep.obs, ep.act, ep.pose, ep.speed, ep.progress)


def assert_same_episode(a, b):
    for x, y in zip(episode_arrays(a), episode_arrays(b)):
        np.testing.assert_array_equal(x, y)
    assert (a.outcome, a.distance, a.mean_speed, a.reward) == (b.outcome, b.distance, b.mean_speed, b.reward)


def test_constant_driver_batch_equals_single_runs():
    rngs = lambda: [run_generators(9, i)[0] for i in range(3)]  # noqa: E731
    batch = simulate(PAPER, ROBOT, Const(0.6, 0.1), rngs(), max_steps=300)
    for i in range(3):
        one = simulate(PAPER, ROBOT, Const(0.6, 0.1), [run_generators(9, i)[0]], max_steps=300)[0]
        assert_same_episode(batch[i], one)


def test_progress_counts_ended_robots_and_the_track_covered_and_changes_nothing():
    """``progress(done, B)`` every PROGRESS_STEPS steps, never backwards, ending at (B, B); the episodes are
    those of a run without it."""
    from dwl_cli.core.sim import PROGRESS_STEPS

    rngs = lambda: [run_generators(9, i)[0] for i in range(3)]  # noqa: E731
    calls = []
    watched = simulate(PAPER, ROBOT, Const(0.6, 0.1), rngs(), max_steps=300, progress=lambda d, t: calls.append((d, t)))
    for a, b in zip(watched, simulate(PAPER, ROBOT, Const(0.6, 0.1), rngs(), max_steps=300)):
        assert_same_episode(a, b)
    longest = max(ep.steps for ep in watched)
    assert len(calls) == longest // PROGRESS_STEPS + 1 and calls[-1] == (3, 3)
    done = [d for d, _ in calls]
    assert all(0 < a <= b <= 3 for a, b in zip(done, done[1:])) and {t for _, t in calls} == {3}


@pytest.fixture(scope="module")
def sloppy_batch():
    # sloppy: perception noise and delay; some runs fail early, so the batch shrinks as it goes,
    # and runs last longer than one 256-step noise chunk
    return demonstrate_scripted(load_profile("sloppy"), PAPER, ROBOT, 11, list(range(6)))


@pytest.mark.slow
def test_batch_equals_each_run_alone(sloppy_batch):
    prof = load_profile("sloppy")
    assert len({d.episode.steps for d in sloppy_batch}) > 1
    assert max(d.episode.steps for d in sloppy_batch) > 256
    for d in sloppy_batch:
        one = demonstrate_scripted(prof, PAPER, ROBOT, 11, [d.run_index])[0]
        assert one.run_index == d.run_index
        assert_same_episode(one.episode, d.episode)
        assert one.keys == d.keys


def test_same_seed_and_index_repeat_and_other_index_differs(sloppy_batch):
    prof = load_profile("sloppy")
    again = demonstrate_scripted(prof, PAPER, ROBOT, 11, [3, 0])
    assert_same_episode(again[0].episode, sloppy_batch[3].episode)
    assert_same_episode(again[1].episode, sloppy_batch[0].episode)
    a, b = sloppy_batch[0].episode, sloppy_batch[1].episode
    k = min(a.steps, b.steps)
    assert not np.array_equal(a.speed[:k], b.speed[:k])
    other_seed = demonstrate_scripted(prof, PAPER, ROBOT, 12, [0])[0].episode
    k = min(a.steps, other_seed.steps)
    assert not np.array_equal(a.speed[:k], other_seed.speed[:k])


def test_the_recording_holds_the_steps_taken_each_episode_contiguous(sloppy_batch, monkeypatch):
    """The time-major recording (blocks of CHUNK steps of the robots still running) gives each robot exactly
    its k steps, as C-contiguous float64 arrays, the same as the robot alone, with blocks of any size."""
    from dwl_cli.core import sim

    prof = load_profile("sloppy")
    steps = sorted(d.episode.steps for d in sloppy_batch)
    assert len(set(steps)) > 1 and steps[-1] > 256  # robots end at different steps, inside blocks
    for d in sloppy_batch:
        ep = d.episode
        for arr, width in zip(episode_arrays(ep), (5, 2, 3, None, None)):
            assert arr.dtype == np.float64 and arr.flags.c_contiguous
            assert arr.shape == ((ep.steps, width) if width else (ep.steps,))
    assert not any(np.shares_memory(a.episode.obs, b.episode.obs) for a in sloppy_batch for b in sloppy_batch if a is not b)
    # the recording's own blocks (noise is drawn a CHUNK at a time too: its numbers do not depend on the chunk)
    monkeypatch.setattr(sim, "CHUNK", 37)
    again = demonstrate_scripted(prof, PAPER, ROBOT, 11, list(range(6)))
    for a, b in zip(again, sloppy_batch):
        assert_same_episode(a.episode, b.episode)


def test_a_time_limit_of_zero_steps_records_empty_episodes():
    eps = simulate(PAPER, ROBOT, Const(0.5, 0.0), [run_generators(1, i)[0] for i in range(2)], max_steps=0)
    assert [(e.steps, e.outcome, e.distance, e.mean_speed) for e in eps] == [(0, "time_limit", 0.0, 0.0)] * 2
    assert eps[0].obs.shape == (0, 5) and eps[0].speed.shape == (0,)
