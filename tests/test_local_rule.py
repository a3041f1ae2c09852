"""The state-dependent rule (``local``), explore-then-commit, greedy deployment, TOST and the place scenarios:
hand-worked numbers through the public functions, and the rule end to end through the store and `dwl check`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli import store
from dwl_cli.experiments import benchmark as bench
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.rollout import Batch, execute, execute_batches
from dwl_cli.core.rules import RULES, RuleInput, RunOutcome
from dwl_cli.core.rules import local
from dwl_cli.core.selection import SourceSelection
from dwl_cli.experiments.stats import tost
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track
from helpers import SHORT_TRACK, dwl, refused


def test_step_credits_blame_the_last_seconds_before_a_failure():
    speed = np.array([0.5, 1.0, 0.0, 1.0])
    # dt 1 s, blame 2 s: the last 2 steps of a failed run get 0; a safe step 1 - 0.1 (1 - v / v_max)
    assert local.step_credits(speed, True, 1.0, 1.0) == pytest.approx([0.95, 1.0, 0.0, 0.0])
    assert local.step_credits(speed, False, 1.0, 1.0) == pytest.approx([0.95, 1.0, 0.9, 1.0])
    assert local.step_credits(speed, True, 0.1, 1.0).tolist() == [0.0] * 4  # 20 steps blamed: all 4


def test_credit_sums_and_mean_credits_by_source():
    sums = local.credit_sums(np.array([0, 1, 0, 1]), np.array([0.95, 1.0, 0.0, 0.0]), ("a", "b", "c"))
    assert sums == (("a", 0.95, 2), ("b", 1.0, 2))
    # c never drove: the mean of all 4 steps, 1.95 / 4
    assert local.mean_credits(("a", "b", "c"), [sums]) == pytest.approx([0.475, 0.5, 0.4875])
    assert local.mean_credits(("a",), []) == pytest.approx([local.PRIOR])


def test_the_local_rule_stores_eta_times_the_mean_credit():
    rule = RULES["local"]
    run = RuleInput(np.array([0, 1]), np.full((2, 3), 1 / 3), 0.5, eta=30.0, names=("a", "b", "c"),
                    history=(RunOutcome(0.4, False, None, (("a", 1.0, 2),)),), credit=(("b", 0.5, 2),))
    lw = rule.update(np.array([0.0, 0.0, -np.inf]), run)
    # a: 1.0 / 2, b: 0.5 / 2; c has no data and stays -inf
    assert lw[:2] == pytest.approx([30 * 0.5, 30 * 0.25]) and lw[2] == -np.inf


def test_place_trust_is_the_kernel_mean_of_credits_shrunk_to_the_source_mean():
    z0 = np.zeros((1, 5))
    trust = local.place_trust(("a", "b"), [(z0, np.array([0]), np.array([1.0]))], eta=2.0, bandwidth=0.1, kappa=1.0)
    assert trust.mean == pytest.approx([1.0, 1.0])  # b never drove: the mean of all steps
    far = np.full((1, 5), 1.0)
    # at the point itself K = 1: (1 * 1 + 1 * 1) / 2 = 1; with a credit of 0 it would be (0 + 1 * 0) / 2
    np.testing.assert_allclose(trust.log_weights(z0), [[2.0, 2.0]])
    bad = local.place_trust(("a", "b"), [(np.zeros((2, 5)), np.array([0, 1]), np.array([0.0, 1.0]))], eta=2.0,
                            bandwidth=0.1, kappa=1.0)
    # a: kernel mean 0 at z0, its mean 0: 0; far away still its mean 0.  b: 1 everywhere
    np.testing.assert_allclose(bad.log_weights(np.vstack([z0, far])), [[0.0, 2.0], [0.0, 2.0]])
    half = local.place_trust(("a",), [(np.zeros((2, 5)), np.array([0, 0]), np.array([0.0, 1.0]))], eta=1.0,
                             bandwidth=0.1, kappa=1.0)
    np.testing.assert_allclose(half.log_weights(z0), [[(0.0 + 1.0 + 0.5) / 3]])  # (sum K c + kappa * 0.5) / (2 + 1)


def test_explore_commit_tries_each_source_then_keeps_the_best():
    rule = RULES["explore-commit"]
    sel = rule.selection
    names = ("a", "b")

    def after(history, chosen):
        run = RuleInput(np.array([chosen]), np.full((1, 2), 0.5), history[-1].reward, names=names,
                        history=tuple(history[:-1]), selection=sel)
        return rule.update(np.zeros(2), run)

    h = [RunOutcome(0.9, True, "a")]
    assert after(h, 0).tolist() == [-1e6, 0.0]  # b not tried yet
    h += [RunOutcome(0.2, False, "b"), RunOutcome(0.8, True, "a")]
    assert after(h, 0).tolist() == [-1e6, 0.0]  # b tried once, a twice
    h += [RunOutcome(0.3, False, "b")]
    assert after(h, 1).tolist() == [0.0, -1e6]  # both twice: a's mean u 1.85 beats b's 0.25


def test_tost_says_equivalent_only_inside_the_margin():
    assert tost([0.001, -0.002, 0.0, 0.001], [0] * 4, 0.005) < 0.05
    assert tost([0.1, 0.12, 0.09], [0] * 3, 0.005) > 0.5
    assert tost([0.0] * 5, [0.0] * 5, 0.005) == 0.0 and tost([0.01] * 5, [0.0] * 5, 0.005) == 1.0


@pytest.fixture(scope="module")
def place_sources():
    track, robot = Track(load_track("paper")), RobotConfig()
    profile = load_profile("expert")
    demo = bench.full_demonstration(profile, track, robot, 0)
    return track, robot, demo, bench.regional_sources(profile, track, robot, 0), bench.complement_sources(profile, track, robot, 0)


def test_scenario_sources_are_full_runs_that_differ_only_where_said(place_sources):
    _, _, demo, regional, complement = place_sources
    assert demo.outcome == "success"
    left, right = demo.obs[:, 4] == 1.0, demo.obs[:, 4] == 0.0
    x, s = regional["X"][1], regional["S"][1]
    assert np.array_equal(x[left, 1], -demo.act[left, 1]) and np.array_equal(x[~left], demo.act[~left])
    assert np.array_equal(s[:, 0], 0.75 * demo.act[:, 0]) and np.array_equal(s[:, 1], demo.act[:, 1])
    a, b = complement["A"][1], complement["B"][1]
    assert np.array_equal(a[right, 1], -demo.act[right, 1]) and np.array_equal(a[~right], demo.act[~right])
    assert np.array_equal(b[~right, 1], -demo.act[~right, 1]) and np.array_equal(b[right], demo.act[right])


class _ByFlag:
    """Trust source 1 where the flag (scaled) is 0, source 0 elsewhere."""

    def log_weights(self, z):
        right = z[:, 4] == 0.0
        return np.stack([np.where(right, -50.0, 0.0), np.where(right, 0.0, -50.0)], axis=1)


def test_a_state_dependent_trust_and_greedy_draws_decide_each_step(place_sources):
    track, robot, demo, _, complement = place_sources
    pol = KernelPolicy(PolicyConfig.for_robot(robot, 0.015), complement)
    # complement: A is clean where B is not.  The trust by place completes; equal weights do not
    by_place = execute_batches([Batch(pol, np.zeros(2), 0, [0], selection=SourceSelection(1, 0.0, True), trust=_ByFlag())],
                               RacetrackDomain(track, robot))[0][0]
    equal = execute(pol, np.zeros(2), RacetrackDomain(track, robot), 0, [0])[0]
    assert by_place.episode.outcome == "success" and equal.episode.outcome != "success"
    flags = by_place.episode.obs[:, 4]
    assert np.array_equal(by_place.chosen, np.where(flags == 0.0, 1, 0))  # B where A is corrupted, A elsewhere
    # greedy: the most probable source at every step (here p is e^-50 for the other)
    assert np.array_equal(by_place.chosen, np.argmax(by_place.p, axis=1))


@pytest.mark.slow  # its contract: test_contracts (faster, every rule / format)
def test_local_practice_is_recorded_recomputed_by_check_and_deployed(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT_TRACK)
    s = tmp_path / "s"
    assert dwl("demonstrate", "--store", str(s), "--track", str(tmp_path / "short.toml"), "--runs", "1").exit_code == 0
    r = dwl("practice", "--store", str(s), "--runs", "3", "--update", "local")
    assert r.exit_code == 0, r.output
    with store.snapshot(s) as snap:
        runs = [x for x in snap.summary().runs if x.kind == "practice"]
        trace = snap.run(runs[-1].run_id)
    assert trace.extra["rule"] == "local" and trace.extra["select"] == "step" and trace.extra["gamma"] == "0.1"
    credit = json.loads(trace.extra["credit"])
    assert sum(k for _, _, k in credit) == trace.episode.steps  # every step credited to the source that drove it
    assert "3 weight updates recomputed" in dwl("check", "--store", str(s)).output
    ev = dwl("evaluate", "--store", str(s), "--runs", "2", "--json")
    assert ev.exit_code == 0, ev.output


def test_evaluate_deploys_greedy_or_sampled_and_refuses_anything_else(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT_TRACK)
    s = tmp_path / "s"
    assert dwl("demonstrate", "--store", str(s), "--track", str(tmp_path / "short.toml"), "--runs", "1").exit_code == 0
    assert dwl("practice", "--store", str(s), "--runs", "1", "--advisor", "scripted").exit_code == 0
    greedy = dwl("evaluate", "--store", str(s), "--runs", "2", "--deploy", "greedy", "--json")
    assert greedy.exit_code == 0, greedy.output
    with store.snapshot(s) as snap:
        rec = snap.records("evaluation")[-1]
    assert rec["deploy"] == "greedy"
    refused(dwl("evaluate", "--store", str(s), "--deploy", "best"), "--deploy: expected one of sampled, greedy", "'best'")


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 30), st.integers(0, 2**31 - 1), st.floats(0.01, 1.0))
def test_trust_stays_between_the_least_and_the_most_credit(n, seed, h):
    rng = np.random.default_rng(seed)
    z, chosen, credit = rng.random((n, 5)), rng.integers(0, 2, n), rng.random(n)
    trust = local.place_trust(("a", "b"), [(z, chosen, credit)], eta=5.0, bandwidth=h)
    lw = trust.log_weights(rng.random((7, 5))) / 5.0
    assert np.all(lw >= credit.min() - 1e-12) and np.all(lw <= credit.max() + 1e-12)


def test_check_names_a_recorded_credit_that_is_not_one(tmp_path):
    from helpers import rewrite_log
    (tmp_path / "short.toml").write_text(SHORT_TRACK)
    s = tmp_path / "s"
    assert dwl("demonstrate", "--store", str(s), "--track", str(tmp_path / "short.toml"), "--runs", "1").exit_code == 0
    assert dwl("practice", "--store", str(s), "--runs", "1", "--update", "local").exit_code == 0
    with store.snapshot(s) as snap:
        version = snap.summary().version

    def edit(entry):
        for run in entry["runs"] if "runs" in entry else []:
            if run.get("extra", {}).get("credit"):
                run["extra"]["credit"] = "[[1, 2]"
    rewrite_log(s, version, edit)
    r = dwl("check", "--store", str(s))
    assert r.exit_code == 1 and "recorded credit" in r.output, r.output
