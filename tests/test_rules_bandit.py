"""The run-level bandit rules (issue 14), against numbers worked by hand from their equations."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import raised, refused

from dwl_cli.core.practice import Update
from dwl_cli.core.rules import RECOMMENDED, RULES, RuleInput, RunOutcome
from dwl_cli.core.rules.bandit import RUN, decision_probabilities
from dwl_cli.core.selection import STEP, SourceSelection
from dwl_cli.core.values import BadValue

NAMES = ("A", "B", "C")
HISTORY = (RunOutcome(0.5, True, "A"), RunOutcome(0.3, False, "B"))  # u = 1.5 and 0.3


def run_input(chosen: int, reward: float, success: bool, eta: float, history=HISTORY, p0=(0.5, 0.3, 0.2)) -> RuleInput:
    p = np.tile(np.asarray(p0, dtype=float), (4, 1))
    return RuleInput(np.full(4, chosen), p, reward, [o.reward for o in history], eta, None, success, NAMES,
                     history, SourceSelection(0, 0.3))


def test_utility_puts_completion_first():
    assert RunOutcome(0.2, True).utility == 1.2 and RunOutcome(0.9, False).utility == 0.9


def test_softmax_mean_is_eta_times_each_sources_mean_utility():
    """A drove u = 1.5 and now 1.7 (mean 1.6); B drove 0.3; C never drove: the mean of all, 3.5 / 3."""
    lw = RULES["softmax-mean"].update(np.zeros(3), run_input(0, 0.7, True, 2.0))
    np.testing.assert_allclose(lw, [2 * 1.6, 2 * 0.3, 2 * 3.5 / 3], rtol=1e-15)


def test_softmax_mean_ignores_a_source_without_data_and_the_order_of_runs():
    rule = RULES["softmax-mean"]
    lw = rule.update(np.array([0.0, 0.0, -np.inf]), run_input(1, 0.4, False, 1.0))
    np.testing.assert_allclose(lw[:2], [1.5, (0.3 + 0.4) / 2]) and np.testing.assert_equal(lw[2], -np.inf)
    swapped = rule.update(np.zeros(3), run_input(0, 0.7, True, 2.0, history=HISTORY[::-1]))
    np.testing.assert_allclose(swapped, rule.update(np.zeros(3), run_input(0, 0.7, True, 2.0)))


def test_exp3_task_is_the_importance_weighted_advantage_of_the_driver():
    """q = 0.7 p(z_0) + 0.3 / 3 = (0.45, 0.31, 0.24); B drove u = 0.4 against the mean 0.9:
    log w_B += 2 (0.4 - 0.9) / 0.31."""
    np.testing.assert_allclose(decision_probabilities([0.5, 0.3, 0.2], np.zeros(3), 0.3), [0.45, 0.31, 0.24])
    lw = RULES["exp3-task"].update(np.zeros(3), run_input(1, 0.4, False, 2.0))
    np.testing.assert_allclose(lw, [0.0, 2 * (0.4 - 0.9) / 0.31, 0.0], rtol=1e-14)
    first = RULES["exp3-task"].update(np.zeros(3), run_input(1, 0.4, False, 2.0, history=()))
    np.testing.assert_array_equal(first, np.zeros(3))  # no baseline yet: no change


def test_exp3_task_uses_the_recorded_draw_when_there_is_one():
    run = run_input(1, 0.4, False, 2.0)
    q = np.tile([0.2, 0.5, 0.3], (4, 1))
    lw = RULES["exp3-task"].update(np.zeros(3), RuleInput(**{**run.__dict__, "q": q}))
    np.testing.assert_allclose(lw, [0.0, 2 * (0.4 - 0.9) / 0.5, 0.0], rtol=1e-14)


def test_the_mixing_spreads_over_the_sources_with_data_only():
    np.testing.assert_allclose(decision_probabilities([0.6, 0.4, 0.0], [0.0, 1.0, -np.inf], 0.5), [0.55, 0.45, 0.0])


@pytest.mark.parametrize("rule", ["softmax-mean", "exp3-task"])
def test_the_run_rules_need_run_selection(rule):
    assert RULES[rule].per_run and RULES[rule].selection == RUN
    refused(raised(BadValue, Update, rule, selection=STEP), "source selection:", f"the {rule} rule", "got step")
    refused(raised(BadValue, Update, rule, selection=SourceSelection(30)), "got segment:30")
    with pytest.raises(ValueError, match="needs run selection"):
        RULES[rule].update(np.zeros(3), RuleInput(np.zeros(3, int), np.full((3, 3), 1 / 3), 0.5,
                                                  history=HISTORY, names=NAMES, selection=STEP))


def test_an_update_takes_the_rules_own_eta_and_selection_unless_told():
    u = Update("softmax-mean")
    assert (u.eta, u.selection) == (30.0, SourceSelection(0, 0.3)) and RECOMMENDED == "softmax-mean"
    assert Update("paper").eta == 1.0 and Update("paper").selection == STEP
    assert Update("paper", eta=0.5, selection=SourceSelection(0)).record == {
        "rule": "paper", "eta": "0.5", "entry": "mean", "select": "run", "gamma": "0.0"}
