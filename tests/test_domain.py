"""Domains (dwl_cli.core.domain): the racetrack's is the simulator itself; a domain stepped in Python runs the
learner's batches with the numbers each run has alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dwl_cli.core.domain import BoxSpace, RacetrackDomain, SteppedDomain, Transition
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.policy import DwlDriver, KernelPolicy
from dwl_cli.core.practice import episode_credits
from dwl_cli.core.rules.local import step_credits
from dwl_cli.core.rollout import Batch, execute_batches
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.sim import run_generators, simulate
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES
from dwl_cli.core.teachers import ScriptedTeacher, demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track


def _episode_arrays(ep):
    return (ep.obs, ep.act, ep.pose, ep.speed, ep.progress), (ep.outcome, ep.distance, ep.mean_speed, ep.reward)


def _assert_same(a, b):
    (xa, sa), (xb, sb) = _episode_arrays(a), _episode_arrays(b)
    assert sa == sb
    for u, v in zip(xa, xb):
        np.testing.assert_array_equal(u, v)


@pytest.fixture(scope="module")
def racetrack():
    track, robot = Track(load_track("paper")), RobotConfig(time_limit=15.0)
    demos = demonstrate_scripted(load_profile("novice"), track, robot, 3, range(2))
    src = {"T": (demos[0].episode.obs, demos[0].episode.act),
           "A": (demos[1].episode.obs[::2], 0.9 * demos[1].episode.act[::2])}
    return track, robot, KernelPolicy(PolicyConfig.for_robot(robot, 0.05), src)


def test_the_racetrack_domain_runs_the_simulator(racetrack):
    track, robot, policy = racetrack
    domain = RacetrackDomain(track, robot)
    profile = load_profile("novice")
    for make in (lambda gens: ScriptedTeacher(profile, track, robot, [g[1] for g in gens]),
                 lambda gens: DwlDriver(policy, np.array([0.0, -0.5]), [g[1] for g in gens], SourceSelection(5, 0.1))):
        gens = [run_generators(11, i, 1) for i in range(3)]
        mine = domain.run(make(gens), [g[0] for g in gens])
        gens = [run_generators(11, i, 1) for i in range(3)]
        theirs = simulate(track, robot, make(gens), [g[0] for g in gens])
        assert len(mine) == len(theirs) == 3
        for a, b in zip(mine, theirs):
            _assert_same(a, b)
        short = domain.run(make([run_generators(11, 0, 1)]), [run_generators(11, 0, 1)[0]], max_steps=7)
        assert short[0].steps == 7


def test_the_racetrack_domain_describes_itself(racetrack):
    track, robot, _ = racetrack
    domain = RacetrackDomain(track, robot)
    assert domain.observation.names == OBS_NAMES and domain.action.names == ACT_NAMES
    np.testing.assert_array_equal(domain.observation.high, [robot.max_range] * 3 + [robot.ratio_max, 1.0])
    np.testing.assert_array_equal(domain.action.low, [0.0, -robot.omega_max])
    np.testing.assert_array_equal(domain.act_scale, [robot.v_max, robot.omega_max])
    assert domain.max_steps == robot.max_steps == 450
    rec = json.loads(json.dumps(domain.record()))
    assert rec["kind"] == "racetrack" and rec["action"]["names"] == list(ACT_NAMES)
    assert TrackConfig.model_validate_json(json.dumps(rec["track"])) == track.config
    assert RobotConfig.model_validate_json(json.dumps(rec["robot"])) == robot
    ep = demonstrate_scripted(load_profile("novice"), track, robot, 5, [0])[0].episode
    credits = step_credits(ep.speed, ep.outcome == "out_of_bounds", robot.dt, robot.v_max)
    np.testing.assert_array_equal(domain.step_credits(ep), credits)
    np.testing.assert_array_equal(episode_credits(ep, domain), credits)


def test_a_box_space_needs_a_name_per_dimension():
    with pytest.raises(ValueError, match="3 names"):
        BoxSpace(np.zeros(2), np.ones(2), ("a", "b", "c"))
    assert BoxSpace(np.array([0.0]), np.array([np.inf]), ("x",)).record() == {"low": [0.0], "high": [None], "names": ["x"]}


class PointMass(SteppedDomain):
    """A point on a line pushed by a (1,) force in [-1, 1] against a wind drawn per run: obs (x, v, wind);
    success at x >= 1, failure at x <= -1; reward the distance gained."""

    observation = BoxSpace(np.array([-1.0, -2.0, -0.3]), np.array([1.0, 2.0, 0.3]), ("x", "v", "wind"))
    action = BoxSpace(np.array([-1.0]), np.array([1.0]), ("force",))
    act_scale = np.array([1.0])
    max_steps = 80
    dt = 0.1

    def reset(self, rngs):
        state = np.array([[0.2 * r.uniform(-1, 1), 0.0, 0.3 * r.uniform(-1, 1)] for r in rngs])
        return state, state.copy()

    def step(self, state, rows, act, rngs):
        x, v, wind = state[rows].T
        noise = np.array([rngs[b].standard_normal() for b in rows])
        v = v + (act[:, 0] + wind + 0.2 * noise) * self.dt
        x2 = x + v * self.dt
        state[rows, 0], state[rows, 1] = x2, v
        return Transition(state[rows].copy(), x2 - x, (x2 >= 1.0) | (x2 <= -1.0), x2 >= 1.0)

    def episode_reward(self, ret):
        return float(np.clip(ret, 0.0, 1.0))

    def record(self):
        return {"kind": "point-mass"}


@pytest.fixture(scope="module")
def point_mass():
    rng = np.random.default_rng(0)
    dom = PointMass()
    obs = rng.uniform(dom.observation.low, dom.observation.high, (300, 3))
    good = np.clip(2.0 * (1.0 - obs[:, :1]) - 1.5 * obs[:, 1:2] - obs[:, 2:], -1, 1)
    config = PolicyConfig(obs_low=(-1.0, -2.0, -0.3), obs_high=(1.0, 2.0, 0.3), bandwidth=0.1)
    policy = KernelPolicy(config, {"good": (obs, good), "bad": (obs[::2], -good[::2])})
    return dom, policy


@pytest.mark.parametrize("selection", [SourceSelection(1, 0.0), SourceSelection(0, 0.2)])
def test_a_stepped_domain_runs_batches_with_the_numbers_of_each_run_alone(point_mass, selection):
    dom, policy = point_mass
    lw = np.array([0.0, -1.0])
    together = execute_batches([Batch(policy, lw, 4, range(4), 1, selection)], dom)[0]
    grouped = [runs[0] for runs in execute_batches([Batch(policy, lw, 4, [i], 1, selection) for i in range(4)], dom)]
    alone = [execute_batches([Batch(policy, lw, 4, [i], 1, selection)], dom)[0][0] for i in range(4)]
    for runs in (grouped, alone):
        for a, b in zip(together, runs):
            assert a.run_index == b.run_index
            _assert_same(a.episode, b.episode)
            np.testing.assert_array_equal(a.chosen, b.chosen)
            np.testing.assert_array_equal(a.p, b.p)
    ep = together[0].episode
    assert ep.obs.shape == (ep.steps, 3) and ep.act.shape == (ep.steps, 1) and ep.steps > 1
    assert np.all(np.abs(ep.act) <= 1.0)
    assert len({ex.episode.obs[0, 0] for ex in together}) == 4  # each run its own start
    assert {ex.episode.outcome for ex in together} <= {"success", "out_of_bounds", "time_limit"}


def test_the_better_source_drives_the_point_mass_home(point_mass):
    dom, policy = point_mass
    good = execute_batches([Batch(policy, np.array([0.0, -np.inf]), 2, range(6))], dom)[0]
    bad = execute_batches([Batch(policy, np.array([-np.inf, 0.0]), 2, range(6))], dom)[0]
    assert all(ex.episode.outcome == "success" and ex.episode.reward > 0.5 for ex in good)
    assert all(ex.episode.outcome != "success" for ex in bad)
    assert all((ex.chosen == 0).all() for ex in good)
