"""The weighting methods of the literature (dwl_cli/experiments/weighing, issue 19) against numbers worked by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.values import BadValue
from dwl_cli.experiments.weighing import METHODS, SourceData, WeighInput, get_method
from dwl_cli.experiments.weighing.base import all_subsets, values_to_weights, without_each
from dwl_cli.experiments.weighing.discriminator import (
    discriminate,
    dwbc,
    logistic_regression,
    sample_weights,
)
from dwl_cli.experiments.weighing.kernel import KernelSums, loo_kernel_sums
from dwl_cli.experiments.weighing.labels import class_shares, sirius
from dwl_cli.experiments.weighing.marginal import leave_one_out, shapley, shapley_values
from dwl_cli.experiments.weighing.noise import inverse_variance_em
from dwl_cli.experiments.weighing.oracle import best_single

UNIT = PolicyConfig(obs_low=(0.0,) * 5, obs_high=(1.0,) * 5, bandwidth=0.1)


def _sources(counts: dict[str, int], kinds: dict[str, str] | None = None) -> dict[str, SourceData]:
    rng = np.random.default_rng(0)
    return {n: SourceData(rng.random((k, 5)), rng.random((k, 2)), (kinds or {}).get(n, "teacher")) for n, k in counts.items()}


def _inp(counts: dict[str, int], **kw) -> WeighInput:
    return WeighInput(tuple(counts), _sources(counts, kw.pop("kinds", None)), UNIT, **kw)


def test_the_registry_names_every_method_once_and_refuses_others():
    assert list(METHODS) == ["uniform", "proportional", "best-single", "leave-one-out", "shapley", "sirius", "noise-em", "dwbc"]
    assert [m.name for m in METHODS.values() if m.oracle] == ["best-single"]
    with pytest.raises(BadValue, match="weighting method: expected one of uniform"):
        get_method("bogus")


def test_uniform_and_proportional_on_known_counts():
    inp = _inp({"A": 10, "B": 30, "C": 60})
    assert METHODS["uniform"].fn(inp).weights.tolist() == pytest.approx([1 / 3] * 3)
    assert METHODS["proportional"].fn(inp).weights.tolist() == pytest.approx([0.1, 0.3, 0.6])


def test_best_single_ranks_success_first_then_reward_and_is_one_hot():
    singles = {"A": {"success_rate": 1.0, "reward": 0.5}, "B": {"success_rate": 1.0, "reward": 0.7},
               "C": {"success_rate": 0.9, "reward": 0.9}}
    out = best_single(_inp({"A": 3, "B": 3, "C": 3}, singles=singles))
    assert out.weights.tolist() == [0.0, 1.0, 0.0] and out.detail["best"] == "B"
    tie = {n: {"success_rate": 1.0, "reward": 0.5} for n in "AB"}
    assert best_single(_inp({"A": 3, "B": 3}, singles=tie)).weights.tolist() == [1.0, 0.0]  # a tie: store order


def test_leave_one_out_by_hand():
    u = {frozenset("ABC"): 2.0, frozenset("BC"): 1.5, frozenset("AC"): 2.2, frozenset("AB"): 1.9}
    out = leave_one_out(_inp({"A": 3, "B": 3, "C": 3}, values=u))
    assert out.detail["phi"] == pytest.approx({"A": 0.5, "B": -0.2, "C": 0.1})
    assert out.weights.tolist() == pytest.approx([0.5 / 0.6, 0.0, 0.1 / 0.6])  # B hurts: weight 0


def test_values_to_weights_keeps_the_least_harmful_when_every_source_hurts():
    assert values_to_weights([-0.07, -1.03]).tolist() == [1.0, 0.0]
    assert values_to_weights([-0.5, -0.5, -1.0]).tolist() == [0.5, 0.5, 0.0]
    assert values_to_weights([0.0, 0.0]).tolist() == [0.5, 0.5]


def test_exact_shapley_of_a_three_source_additive_game_is_each_sources_own_value():
    c = {"A": 0.2, "B": 0.5, "C": 0.3}
    u = {s: sum(c[n] for n in s) for s in all_subsets("ABC")}
    out = shapley(_inp({"A": 3, "B": 3, "C": 3}, values=u))
    assert out.detail["phi"] == pytest.approx(c)
    assert out.weights.tolist() == pytest.approx([0.2, 0.5, 0.3])


def test_shapley_of_a_game_worked_by_hand():
    # u(A) = 1, u(B) = u(C) = 0, u(AB) = u(AC) = 2, u(BC) = 0, u(ABC) = 3:
    # phi_A = 1/3 (u(A) - 0) + 1/6 (u(AB) - u(B)) + 1/6 (u(AC) - u(C)) + 1/3 (u(ABC) - u(BC)) = 1/3 + 1/3 + 1/3 + 1 = 2
    # phi_B = 1/3 (0 - 0) + 1/6 (u(AB) - u(A)) + 1/6 (u(BC) - u(C)) + 1/3 (u(ABC) - u(AC)) = 1/6 + 0 + 1/3 = 1/2 = phi_C
    u = {frozenset("A"): 1, frozenset("B"): 0, frozenset("C"): 0, frozenset("AB"): 2, frozenset("AC"): 2,
         frozenset("BC"): 0, frozenset("ABC"): 3}
    phi = shapley_values(("A", "B", "C"), lambda s: 0.0 if not s else u[s])
    assert phi == pytest.approx([2.0, 0.5, 0.5])


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 4).flatmap(lambda m: st.tuples(st.just(m), st.lists(st.floats(-2, 2), min_size=2 ** m - 1,
                                                                               max_size=2 ** m - 1))))
def test_shapley_is_efficient_and_symmetric(game):
    """Sum of phi = u(N) - u({}); two sources with the same marginal contributions have the same value."""
    m, vals = game
    names = tuple("ABCD"[:m])
    u = dict(zip(all_subsets(names), vals))
    phi = shapley_values(names, lambda s: 0.0 if not s else u[s])
    assert sum(phi) == pytest.approx(u[frozenset(names)], abs=1e-9)
    if m >= 2:  # make A and B interchangeable, then their values agree
        sym = {s: u[frozenset(sorted("B" if n == "A" else "A" if n == "B" else n for n in s))] for s in u}
        both = {s: (u[s] + sym[s]) / 2 for s in u}
        phi2 = shapley_values(names, lambda s: 0.0 if not s else both[s])
        assert phi2[0] == pytest.approx(phi2[1], abs=1e-9)


def test_the_subsets_and_the_runs_each_method_costs():
    assert len(all_subsets("ABCD")) == 15 and without_each("ABC") == [frozenset("ABC"), frozenset("BC"),
                                                                       frozenset("AC"), frozenset("AB")]
    assert METHODS["shapley"].evaluation_runs(3, 20) == 7 * 20
    assert METHODS["leave-one-out"].evaluation_runs(3, 20) == 4 * 20
    assert METHODS["best-single"].evaluation_runs(3, 20) == 3 * 20
    assert METHODS["noise-em"].evaluation_runs(3, 20) == 0 and METHODS["shapley"].max_sources == 4


def test_sirius_class_shares_and_sample_weights_by_hand():
    # T 100 demo, C 300 rollout, A 100 intervention: r_demo = 0.2; rho: intervention 0.5, demo 0.2, rollout 0.3
    out = sirius(_inp({"T": 100, "C": 300, "A": 100}, kinds={"T": "teacher", "C": "confirmation", "A": "advice"}))
    assert out.weights.tolist() == pytest.approx([0.2, 0.3, 0.5])
    assert out.detail["sample_weight"] == pytest.approx({"demo": 1.0, "rollout": 0.5, "intervention": 2.5})
    # two rollout sources share their class by their points
    two = sirius(_inp({"T": 100, "C1": 100, "C2": 200, "A": 100},
                      kinds={"T": "teacher", "C1": "confirmation", "C2": "confirmation", "A": "advice"}))
    assert two.weights.tolist() == pytest.approx([0.2, 0.1, 0.2, 0.5])


def test_sirius_without_room_for_rollouts_or_without_interventions():
    # demonstrations 60% of the data: 1 - 0.5 - 0.6 < 0 leaves the rollouts nothing; demo and intervention renormalised
    assert class_shares({"demo": 600, "rollout": 300, "intervention": 100}) == pytest.approx(
        {"demo": 0.6 / 1.1, "rollout": 0.0, "intervention": 0.5 / 1.1})
    # no interventions: plain BC, each class its share of the points; one class only: proportional
    assert class_shares({"demo": 200, "rollout": 300}) == pytest.approx({"demo": 0.4, "rollout": 0.6})
    inp = _inp({"a": 10, "b": 30})
    assert sirius(inp).weights.tolist() == pytest.approx(METHODS["proportional"].fn(inp).weights.tolist())


def _location_sums(actions: list[list[np.ndarray]]) -> KernelSums:
    """Kernel sums of points at separate locations: kernel 1 between two points of one location, 0 across
    (actions[L][i]: (n, 2) the actions of source i at location L), each point left out of its own prediction."""
    owner, act, top, mass, asum = [], [], [], [], []
    m = len(actions[0])
    for loc in actions:
        tot_n = [len(a) for a in loc]
        tot_s = [a.sum(axis=0) for a in loc]
        for i, a in enumerate(loc):
            for row in a:
                n = np.array(tot_n, float)
                s = np.array(tot_s)
                n[i] -= 1
                s[i] = s[i] - row
                owner.append(i), act.append(row), mass.append(n), asum.append(s)
                top.append(np.where(n > 0, 0.0, -np.inf))
    return KernelSums(np.array(owner), np.zeros((len(owner), 5)), np.array(act), np.array(top), np.array(mass),
                      np.array(asum).reshape(len(owner), m, 2))


def test_noise_em_converges_to_the_known_inverse_variances():
    sigma = np.array([0.05, 0.1, 0.2])
    rng = np.random.default_rng(3)
    means = (0.1, 0.4, -0.3, 0.7)
    acts = [[rng.normal(mu, s, size=(300, 2)) for s in sigma] for mu in means]
    out = inverse_variance_em(_location_sums(acts), 3)
    # the noise drawn, about the true means: what the EM should recover (up to the pooled estimate's own error)
    drawn = np.array([np.mean([np.mean((acts[k][i] - mu) ** 2) for k, mu in enumerate(means)]) for i in range(3)])
    assert out["converged"] and out["sigma2"] == pytest.approx(drawn, rel=0.01)
    assert out["weights"] == pytest.approx((1 / drawn) / np.sum(1 / drawn), rel=0.01)
    assert out["weights"] == pytest.approx((1 / sigma ** 2) / np.sum(1 / sigma ** 2), rel=0.06)


def test_noise_em_fixed_point_worked_by_hand():
    """One location; A's two points at +-d, B's at +-e (first action dimension).  A point of A is predicted by
    the other of A and both of B: residual d (2 wA + 2 wB) / (wA + 2 wB), so sigma_A^2 = 2 d^2 (wA + wB)^2 /
    (wA + 2 wB)^2 and likewise B; the EM's fixed point x = wA / wB solves x = (e/d)^2 ((x + 2) / (2x + 1))^2."""
    d, e = 0.1, 0.2
    acts = [[np.array([[d, 0.0], [-d, 0.0]]), np.array([[e, 0.0], [-e, 0.0]])]]
    out = inverse_variance_em(_location_sums(acts), 2)
    x = brentq(lambda x: x - (e / d) ** 2 * ((x + 2) / (2 * x + 1)) ** 2, 0.1, 100)
    assert out["converged"] and out["weights"][0] / out["weights"][1] == pytest.approx(x, rel=1e-6)
    wa, wb = out["weights"]
    assert out["sigma2"][0] == pytest.approx(2 * d ** 2 * (wa + wb) ** 2 / (wa + 2 * wb) ** 2, rel=1e-9)


def test_loo_kernel_sums_are_dwls_kernel_without_the_left_out_points():
    rng = np.random.default_rng(1)
    src = {"A": SourceData(rng.random((6, 5)), rng.random((6, 2))), "B": SourceData(rng.random((4, 5)), rng.random((4, 2)))}
    sums = loo_kernel_sums(("A", "B"), src, UNIT, (1.0, 0.5))
    x = np.concatenate([src["A"].obs, src["B"].obs])
    a = np.concatenate([src["A"].act, src["B"].act]) / [1.0, 0.5]
    owner = np.array([0] * 6 + [1] * 4)
    step = np.array(list(range(6)) + list(range(4)))
    w = np.array([0.3, 0.7])
    pred, ok = sums.pooled(w)
    for j in range(10):
        keep = ~((owner == owner[j]) & (np.abs(step - step[j]) <= 1))  # one run each: +-1 step left out
        k = np.exp(-np.sum((x[keep] - x[j]) ** 2, axis=1) / (2 * 0.1 ** 2)) * w[owner[keep]]
        assert ok[j] and pred[j] == pytest.approx(k @ a[keep] / k.sum(), rel=1e-9)
    pa, oka = sums.of_source(0)
    j = 7  # a point of B, predicted by all of A's points
    k = np.exp(-np.sum((x[:6] - x[j]) ** 2, axis=1) / (2 * 0.1 ** 2))
    assert oka[j] and pa[j] == pytest.approx(k @ a[:6] / k.sum(), rel=1e-9)


def test_dwbc_sample_weights_by_hand():
    d = np.array([0.5, 0.9, 0.75, 0.4, 0.95, 0.5])
    expert = np.array([True, True, False, False, False, False])
    # trusted: alpha - eta / (d (1 - d)) - 1 = 10 - 2 - 1 = 7 and 10 - 0.5 / 0.09 - 1; others d / (1 - d), 0 below 0.5
    assert sample_weights(d, expert).tolist() == pytest.approx([7.0, 9 - 0.5 / 0.09, 3.0, 0.0, 9.0, 1.0])


def test_logistic_regression_recovers_a_logistic_model():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(4000, 2))
    p = 1 / (1 + np.exp(-(1.5 * X[:, 0] - 1.0 * X[:, 1] + 0.3)))
    y = (rng.random(4000) < p).astype(float)
    theta = logistic_regression(X, y, np.full(4000, 1 / 4000))
    assert np.abs(discriminate(X, theta) - p).max() < 0.06


def test_dwbc_gives_a_source_unlike_the_trusted_one_no_weight():
    rng = np.random.default_rng(4)
    obs = rng.random((200, 5))
    good = np.c_[obs[:, 0], obs[:, 1] - 0.5]
    bad = good + [0.0, 0.5]  # every turn command far off the trusted source's
    src = {"T": SourceData(obs, good), "X": SourceData(obs.copy(), bad)}
    out = dwbc(WeighInput(("T", "X"), src, UNIT, (1.0, 0.52), trusted="T"))
    assert out.weights.tolist() == pytest.approx([1.0, 0.0])
    assert out.detail["mean_d"]["T"] > 0.85 and out.detail["mean_d"]["X"] < 0.15
