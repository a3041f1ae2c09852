"""The weight update of Eq. 3-5 and 7, for each rule, on a hand-worked 4-step trace over 3 sources."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dwl_cli.core.weights import (
    RuleInput,
    credited_reward,
    entry_log_weight,
    execution_stats,
    normalized_weights,
    update_log_weights,
)
from dwl_cli.errors import InputError

# 4 steps choosing sources 0, 0, 1, 2 with these p(z_t)
CHOSEN = np.array([0, 0, 1, 2])
P = np.array([[0.5, 0.3, 0.2], [0.6, 0.2, 0.2], [0.4, 0.4, 0.2], [0.5, 0.25, 0.25]])
R = 0.8


def test_execution_stats():
    s = execution_stats(CHOSEN, P)
    assert s.k == 4 and s.k_i.tolist() == [2, 1, 1]
    assert s.P == pytest.approx([0.5, 0.2875, 0.2125])


def test_paper_rule_hand_worked():
    # r_i = 0.8 * (2, 1, 1) / 4 = (0.4, 0.2, 0.2); delta = r_i / P_i
    lw = update_log_weights(np.zeros(3), RuleInput(CHOSEN, P, R))
    assert lw == pytest.approx([0.4 / 0.5, 0.2 / 0.2875, 0.2 / 0.2125])
    assert lw == pytest.approx([0.8, 0.6956522, 0.9411765], abs=1e-7)


def test_baseline_rule_hand_worked():
    # r' = 0.8 - mean(0.6, 0.7) = 0.15
    lw = update_log_weights(np.ones(3), RuleInput(CHOSEN, P, R, [0.6, 0.7]), "baseline")
    assert lw == pytest.approx(1 + np.array([0.075 / 0.5, 0.0375 / 0.2875, 0.0375 / 0.2125]))
    assert update_log_weights(np.ones(3), RuleInput(CHOSEN, P, R), "baseline") == pytest.approx(np.ones(3))


def test_normalized_rule_hand_worked():
    # r' = (0.8 - 0.65) / std(0.6, 0.7) = 0.15 / 0.05 = 3
    lw = update_log_weights(np.zeros(3), RuleInput(CHOSEN, P, R, [0.6, 0.7]), "normalized")
    assert lw == pytest.approx([1.5 / 0.5, 0.75 / 0.2875, 0.75 / 0.2125])
    assert credited_reward(R, [0.6], "normalized") == 0.0
    assert credited_reward(0.7, [0.7, 0.7], "normalized") == 0.0


def test_unused_source_and_eta():
    chosen = np.array([0, 0, 1, 1])
    lw = update_log_weights(np.array([0.0, 0.0, -1.0]), RuleInput(chosen, P, 1.0, eta=0.5))
    assert lw[2] == -1.0
    assert lw[:2] == pytest.approx([0.5 * 0.5 / 0.5, 0.5 * 0.5 / 0.2875])
    with pytest.raises(InputError, match="^update rule: expected one of paper, baseline, normalized, softmax-mean, exp3-task, explore-commit, local, got 'bogus'"):
        credited_reward(1.0, [], "bogus")


def test_entry_weight_is_the_mean_weight_of_the_others():
    lw = np.array([0.0, math.log(3.0), -np.inf])
    assert entry_log_weight(lw, [True, True, False]) == pytest.approx(math.log(2.0))
    assert entry_log_weight(lw, [True, True, False], "one") == 0.0
    assert entry_log_weight(np.array([-np.inf]), [False]) == 0.0


@given(st.lists(st.floats(-50, 50), min_size=1, max_size=6), st.floats(-100, 100))
def test_normalized_weights_sum_to_one_and_ignore_shifts(lw, shift):
    w = normalized_weights(np.array(lw))
    assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
    assert normalized_weights(np.array(lw) + shift) == pytest.approx(w, abs=1e-9)


def test_the_rules_registry_names_each_rule_and_update_log_weights_applies_it():
    from dwl_cli.core.rules import RULES, RunOutcome

    assert list(RULES) == ["paper", "baseline", "normalized", "softmax-mean", "exp3-task", "explore-commit", "local"]
    names, history = ("a", "b", "c"), (RunOutcome(0.6, True, "a"), RunOutcome(0.7, False, "b"))
    for name, rule in RULES.items():
        assert rule.name == name and rule.summary and rule.eta > 0
        run = RuleInput(CHOSEN, P, R, (0.6, 0.7), 0.5, names=names, history=history, selection=rule.selection)
        ref = update_log_weights(np.ones(3), run, name)
        assert np.array_equal(rule.update(np.ones(3), run), ref)


def test_a_new_rule_is_one_object_in_the_registry(monkeypatch):
    """A rule sees the execution as a RuleInput (here its per-step progress) and returns new log-weights."""
    from dwl_cli.core import rules

    class Furthest:
        name, summary = "furthest", "credit the source chosen at the furthest step"

        def update(self, log_weights, run):
            lw = np.array(log_weights, dtype=float)
            lw[run.chosen[int(np.argmax(run.progress))]] += run.eta
            return lw

    monkeypatch.setitem(rules.RULES, "furthest", Furthest())
    lw = update_log_weights(np.zeros(3), RuleInput(CHOSEN, P, R, progress=np.array([0.1, 0.4, 0.3, 0.2])), "furthest")
    assert lw.tolist() == [1.0, 0.0, 0.0]


def test_the_papers_credit_factor_has_expectation_one_for_every_source():
    """Why the paper's rule cannot rank sources (docs/design.md): with per-step selection a step
    chooses source i with probability p_i(z_t), so E[k_i] = E[sum_t p_i(z_t)] and the credited factor
    (k_i/k)/P_i of Eq. 5 and 7 is 1 in expectation for every used source, good or bad.

    Three teachers of unequal skill (expert, novice, sloppy: one demonstration each, seed 0 of the paper
    track) at h = 0.016 and equal weights, 40 executions: for each source the mean of (k_i/k)/P_i is within
    its 99% t interval of 1, and so is the mean of the exact martingale (k_i - sum_t p_i(z_t)) / sqrt(k)
    of 0.  The factor does not follow the run's reward either (|correlation| < 0.5)."""
    from scipy import stats

    from dwl_cli.core.domain import RacetrackDomain
    from dwl_cli.core.models import PolicyConfig, RobotConfig
    from dwl_cli.core.policy import KernelPolicy
    from dwl_cli.core.rollout import execute
    from dwl_cli.core.teachers import demonstrate_scripted
    from dwl_cli.core.track import Track
    from dwl_cli.files.loaders import load_profile, load_track

    track, robot = Track(load_track("paper")), RobotConfig()
    points = {}
    for name in ("expert", "novice", "sloppy"):
        ep = demonstrate_scripted(load_profile(name), track, robot, 0, [0])[0].episode
        points[name] = (ep.obs, ep.act)
    policy = KernelPolicy(PolicyConfig.for_robot(robot, 0.016), points)
    runs = execute(policy, np.zeros(3), RacetrackDomain(track, robot), seed=0, run_indices=range(40), namespace=3)
    ratio = np.full((len(runs), 3), np.nan)
    mart = np.zeros((len(runs), 3))
    for r, ex in enumerate(runs):
        s = execution_stats(ex.chosen, ex.p)
        used = s.P > 0
        ratio[r, used] = (s.k_i[used] / s.k) / s.P[used]
        mart[r] = (s.k_i - ex.p.sum(axis=0)) / math.sqrt(s.k)
    rewards = np.array([ex.episode.reward for ex in runs])
    for i in range(3):
        x = ratio[~np.isnan(ratio[:, i]), i]
        assert len(x) >= 30
        assert stats.ttest_1samp(x, 1.0).pvalue > 0.01, (i, x.mean())
        assert stats.ttest_1samp(mart[:, i], 0.0).pvalue > 0.01, (i, mart[:, i].mean())
        assert abs(np.corrcoef(x, rewards[~np.isnan(ratio[:, i])])[0, 1]) < 0.5
