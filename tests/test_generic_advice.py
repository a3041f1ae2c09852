"""Advice on any domain: confirmation of a whole successful run, correction by relabelling a run's states with a
teacher's actions (DAgger), through the same Feedback data the racetrack's advice uses, and the advisor."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.core.advice import RELABEL, Feedback, Stretch, confirm_run, relabel
from dwl_cli.core.advisors import RelabelAdvisor
from dwl_cli.core.practice import feedback_data
from dwl_cli.core.types import Episode
from dwl_cli.errors import InputError

D, Q = 3, 2


def episode(k: int = 20, outcome: str = "time_limit", reward: float = 0.3, seed: int = 0) -> Episode:
    """A generic domain's episode of k steps: obs (k, 3), act (k, 2), no racetrack arrays."""
    g = np.random.default_rng(seed)
    return Episode(obs=g.normal(size=(k, D)), act=g.uniform(-1, 1, size=(k, Q)), pose=np.zeros((k, 0)),
                   speed=np.zeros(k), progress=np.zeros(k), outcome=outcome, distance=0.0, mean_speed=0.0,
                   reward=reward)


def teacher(obs: np.ndarray) -> np.ndarray:
    """A deterministic teacher obs (3,) -> action (2,)."""
    return np.array([np.tanh(obs[0] - 0.5 * obs[2]), 0.25 * obs[1] ** 2])


def data(fb: Feedback, ep: Episode):
    return fb.data(ep.obs, ep.act, ep.speed, None)


def test_relabel_gives_the_teachers_actions_on_every_step_by_default():
    ep = episode()
    (oc, ac, sc), (oa, aa, sa) = data(relabel(ep, teacher), ep)
    assert len(oc) == len(ac) == len(sc) == 0 and ac.shape == (0, Q)
    np.testing.assert_array_equal(sa, np.arange(ep.steps))
    np.testing.assert_array_equal(oa, ep.obs)
    np.testing.assert_array_equal(aa, np.array([teacher(o) for o in ep.obs]))


def test_relabel_on_chosen_stretches_only():
    ep = episode(30)
    fb = relabel(ep, teacher, [(20, 25), (2, 6)])
    assert [(s.start, s.end, s.kind, s.operator, s.direction) for s in fb.stretches] == [
        (2, 6, "advice", RELABEL, None), (20, 25, "advice", RELABEL, None)]
    _, (oa, aa, sa) = data(fb, ep)
    steps = np.r_[2:6, 20:25]
    np.testing.assert_array_equal(sa, steps)
    np.testing.assert_array_equal(oa, ep.obs[steps])
    np.testing.assert_array_equal(aa, np.array([teacher(o) for o in ep.obs[steps]]))


@pytest.mark.parametrize("outcome", ["out_of_bounds", "time_limit"])
def test_no_confirmation_of_a_failed_run(outcome):
    ep = episode(outcome=outcome, reward=0.9)
    assert confirm_run(ep).stretches == ()
    assert confirm_run(ep, min_reward=0.95).stretches == ()
    (oc, ac, sc), (oa, _, _) = data(confirm_run(ep), ep)
    assert len(oc) == len(sc) == len(oa) == 0 and ac.shape == (0, Q)


def test_confirmation_is_the_runs_own_points():
    ep = episode(outcome="success")
    fb = confirm_run(ep)
    assert fb.stretches == (Stretch(0, ep.steps, "confirm"),)
    (oc, ac, sc), (oa, _, _) = data(fb, ep)
    np.testing.assert_array_equal(oc, ep.obs)
    np.testing.assert_array_equal(ac, ep.act)
    np.testing.assert_array_equal(sc, np.arange(ep.steps))
    assert len(oa) == 0


def test_a_reward_criterion_confirms_a_run_without_success():
    ep = episode(outcome="time_limit", reward=0.8)
    assert confirm_run(ep, min_reward=0.8).stretches == (Stretch(0, ep.steps, "confirm"),)
    assert confirm_run(ep, min_reward=0.81).stretches == ()
    assert confirm_run(episode(0, outcome="success")).stretches == ()


@settings(max_examples=60, deadline=None)
@given(k=st.integers(1, 60), cuts=st.lists(st.integers(0, 60), max_size=8, unique=True), data_=st.data())
def test_relabel_stretch_arithmetic(k, cuts, data_):
    """Disjoint spans from sorted cut points: one stretch each, as many A points as their steps, in order."""
    edges = sorted(c for c in cuts if c <= k)
    pairs = [(a, b) for a, b in zip(edges[::2], edges[1::2]) if a < b]
    spans = data_.draw(st.permutations(pairs))
    ep = episode(k, seed=k)
    fb = relabel(ep, teacher, spans)
    assert [(s.start, s.end) for s in fb.stretches] == sorted(pairs)
    (oc, _, _), (oa, aa, sa) = data(fb, ep)
    steps = np.concatenate([np.arange(a, b) for a, b in sorted(pairs)] or [np.zeros(0, dtype=np.int64)])
    assert len(oc) == 0 and len(sa) == sum(b - a for a, b in pairs)
    np.testing.assert_array_equal(sa, steps)
    np.testing.assert_array_equal(oa, ep.obs[steps])
    np.testing.assert_array_equal(aa, np.array([teacher(o) for o in ep.obs[steps]]).reshape(-1, Q))


def test_relabel_refusals():
    ep = episode(10)
    with pytest.raises(InputError, match="relabel span 5-11 is past the end of the execution \\(10 steps\\)"):
        relabel(ep, teacher, [(5, 11)])
    with pytest.raises(InputError, match="overlap"):
        relabel(ep, teacher, [(0, 5), (4, 8)])
    with pytest.raises(InputError, match="shape \\(3,\\); expected \\(2,\\)"):
        relabel(ep, lambda o: o)
    with pytest.raises(InputError, match="expected its actions"):
        Stretch(0, 3, "advice", RELABEL)
    with pytest.raises(InputError, match="expected finite actions \\(3, q\\), got shape \\(2, 2\\)"):
        Stretch(0, 3, "advice", RELABEL, actions=np.zeros((2, 2)))
    with pytest.raises(InputError, match="only a relabel stretch carries actions"):
        Stretch(0, 3, "confirm", actions=np.zeros((3, 2)))
    with pytest.raises(InputError, match="its actions have 1 dimensions, the execution's 2"):
        data(Feedback((Stretch(0, 3, "advice", RELABEL, actions=np.zeros((3, 1))),)), ep)
    with pytest.raises(InputError, match="the turn operator is the racetrack's"):
        data(Feedback((Stretch(0, 3, "advice", "turn", "more"),)), ep)


def test_a_relabel_stretchs_actions_are_read_only():
    s = relabel(episode(5), teacher).stretches[0]
    with pytest.raises(ValueError):
        s.actions[0, 0] = 1.0


def test_the_advisor_confirms_a_success_and_relabels_the_rest():
    good, bad = episode(outcome="success", seed=1), episode(outcome="out_of_bounds", seed=2)
    adv = RelabelAdvisor(teacher)
    assert adv.feedback(good).stretches == (Stretch(0, good.steps, "confirm"),)
    new = feedback_data(adv.feedback(bad, None), bad, None, "C", "A")
    assert list(new) == ["A"]
    np.testing.assert_array_equal(new["A"][1], np.array([teacher(o) for o in bad.obs]))
    dagger = RelabelAdvisor(teacher, confirm=False).feedback(good)
    assert [(s.start, s.end, s.operator) for s in dagger.stretches] == [(0, good.steps, RELABEL)]
    graded = RelabelAdvisor(teacher, min_reward=0.5)
    assert graded.feedback(episode(reward=0.6)).stretches[0].kind == "confirm"
    assert graded.feedback(episode(reward=0.4)).stretches[0].kind == "advice"


def test_pendulum_noisy_run_relabelled_by_the_expert():
    pytest.importorskip("gymnasium")
    # lazy: start-up time (gymnasium is an extra)
    from dwl_cli.envs.experts import graded, graded_runs, pendulum
    from dwl_cli.envs.gym_domain import GymDomain

    dom = GymDomain("Pendulum-v1", threshold=-400.0, reward_bounds=(-1500.0, 0.0))
    (ep,), _ = graded_runs(dom, graded(dom, pendulum, noise=1.0, corrupt=0.3), 0, [0])
    assert ep.outcome != "success" and ep.act.shape == (dom.max_steps, 1)
    new = feedback_data(RelabelAdvisor(pendulum).feedback(ep), ep, None, "C", "A")
    assert list(new) == ["A"]
    obs, act, steps = new["A"]
    np.testing.assert_array_equal(steps, np.arange(ep.steps))
    np.testing.assert_array_equal(obs, ep.obs)
    np.testing.assert_array_equal(act, np.array([pendulum(o) for o in ep.obs]))
    assert np.abs(act - ep.act).max() > 0.5  # the driver's own actions were not the expert's
    (good,), _ = graded_runs(dom, graded(dom, pendulum), 0, [0])
    assert good.outcome == "success"
    new = feedback_data(RelabelAdvisor(pendulum).feedback(good), good, None, "C", "A")
    assert list(new) == ["C"]
    np.testing.assert_array_equal(new["C"][1], good.act)
