"""The compiled episode (jit.episode through simulate) against the same drivers asked for each step's actions."""

from __future__ import annotations

import numpy as np
import pytest

from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import DwlDriver, GroupedDriver, KernelPolicy
from dwl_cli.core.rules import local
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.sim import run_generators, simulate
from dwl_cli.core.teachers import ScriptedTeacher, demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track

ROBOT = RobotConfig()
PAPER = Track(load_track("paper"))
SELECTIONS = {"step": SourceSelection(), "segment": SourceSelection(4, 0.2), "run": SourceSelection(0, 0.1),
              "greedy": SourceSelection(3, greedy=True)}


class StepByStep:
    """A driver's act alone: simulate asks it for every step's actions."""

    def __init__(self, driver):
        self.driver = driver

    def act(self, rows, t, obs, state, loc):
        return self.driver.act(rows, t, obs, state, loc)


@pytest.fixture(scope="module")
def sources() -> dict:
    def pairs(name: str, seed: int, k: int):
        demos = demonstrate_scripted(load_profile(name), PAPER, ROBOT, seed, range(k))
        return np.concatenate([d.episode.obs for d in demos]), np.concatenate([d.episode.act for d in demos])

    return {"T": pairs("expert", 0, 2), "A": pairs("novice", 1, 2), "C": (np.zeros((0, 5)), np.zeros((0, 2)))}


def _drivers(sources, selection, lean, n, seed, trust=None):
    pol = KernelPolicy(PolicyConfig(bandwidth=0.05), sources)
    lw = np.array([[0.0, -0.4, 0.0], [0.0, -np.inf, 0.0], [-np.inf, 0.1, 0.0], [0.2, 0.0, 0.0]])[np.arange(n) % 4]
    gens = [run_generators(seed, i) for i in range(n)]
    return pol, lw, gens, lambda: DwlDriver(pol, lw, [g[1] for g in gens], selection, lean, trust)


def _same(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.outcome == y.outcome and x.reward == y.reward
        for f in ("obs", "act", "pose", "speed", "progress"):
            assert np.array_equal(getattr(x, f), getattr(y, f)), f


@pytest.mark.parametrize("lean", [False, True])
@pytest.mark.parametrize("name", SELECTIONS)
def test_the_compiled_episode_is_the_same_bits_as_step_by_step(sources, name, lean):
    _, _, gens, make = _drivers(sources, SELECTIONS[name], lean, 6, 3)
    fast = make()
    calls: list = []
    a = simulate(PAPER, ROBOT, fast, [g[0] for g in gens], max_steps=600, progress=lambda d, t: calls.append((d, t)))
    _, _, gens2, make = _drivers(sources, SELECTIONS[name], lean, 6, 3)
    slow = make()
    slow_calls: list = []
    b = simulate(PAPER, ROBOT, StepByStep(slow), [g[0] for g in gens2], max_steps=600,
                 progress=lambda d, t: slow_calls.append((d, t)))
    _same(a, b)
    assert calls == slow_calls
    for u, v in zip(fast.chosen + fast.probs + fast.decision_probs, slow.chosen + slow.probs + slow.decision_probs):
        assert np.array_equal(u, v)


def test_grouped_drivers_and_state_dependent_trust_match_step_by_step(sources):
    z = np.random.default_rng(0).uniform(0, 1, (40, 5))
    trust = local.place_trust(("T", "A", "C"), [(z, np.arange(40) % 2, np.linspace(0, 1, 40))], eta=5.0)
    runs = []
    for wrap in (lambda d: d, StepByStep):
        parts = [_drivers(sources, SourceSelection(5, 0.1), False, 3, 1, [trust] * 3),
                 _drivers(sources, SourceSelection(), True, 4, 2)]
        drivers = [p[3]() for p in parts]
        rngs = [g[0] for p in parts for g in p[2]]
        runs.append((simulate(PAPER, ROBOT, wrap(GroupedDriver(drivers)), rngs, max_steps=400), drivers))
    (a, da), (b, db) = runs
    _same(a, b)
    for x, y in zip(da, db):
        assert all(np.array_equal(u, v) for u, v in zip(x.chosen + x.probs, y.chosen + y.probs))


def test_a_robot_without_a_source_is_refused(sources):
    pol = KernelPolicy(PolicyConfig(bandwidth=0.05), sources)
    drv = DwlDriver(pol, np.array([-np.inf, -np.inf, 0.0]), [np.random.default_rng(0)])
    with pytest.raises(ValueError, match="no source"):
        simulate(PAPER, ROBOT, drv, [run_generators(0, 0)[0]], max_steps=5)


def test_a_long_episode_spans_chunks_and_zero_steps_give_empty_runs(sources):
    _, _, gens, make = _drivers(sources, SourceSelection(), False, 2, 5)
    a = simulate(PAPER, ROBOT, make(), [g[0] for g in gens], max_steps=700)
    _, _, gens, make = _drivers(sources, SourceSelection(), False, 2, 5)
    b = simulate(PAPER, ROBOT, StepByStep(make()), [g[0] for g in gens], max_steps=700)
    _same(a, b)
    assert max(e.steps for e in a) > 256
    _, _, gens, make = _drivers(sources, SourceSelection(), False, 2, 5)
    empty = simulate(PAPER, ROBOT, make(), [g[0] for g in gens], max_steps=0)
    assert [e.steps for e in empty] == [0, 0]


@pytest.mark.parametrize("track", ["paper", "paper-mirrored", "chicane"])
@pytest.mark.parametrize("profile", ["expert", "cautious", "sloppy", "novice"])
def test_the_scripted_teacher_in_the_compiled_loop_is_the_same_bits(track, profile):
    """Runs, keys and outcomes of the compiled teacher equal those of its act() step by step."""
    tr, prof = Track(load_track(track)), load_profile(profile)
    out = []
    for wrap in (lambda d: d, StepByStep):
        gens = [run_generators(7, i) for i in range(5)]
        teacher = ScriptedTeacher(prof, tr, ROBOT, [g[1] for g in gens])
        out.append((simulate(tr, ROBOT, wrap(teacher), [g[0] for g in gens]), teacher.keys))
    (a, ka), (b, kb) = out
    _same(a, b)
    assert ka == kb and [len(k) for k in ka] == [e.steps for e in a]
