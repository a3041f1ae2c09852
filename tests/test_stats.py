"""The statistics of the claims (dwl_cli.experiments.stats): hand-worked numbers and the invariants of every interval."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.experiments import stats
from dwl_cli.core.values import BadValue

Z = stats.Z95
T975_3 = 3.182446305284263  # t(0.975, 3 degrees of freedom)


# ---------------------------------------------------------------- paired comparison
def test_paired_t_and_ci_on_four_numbers_by_hand():
    # differences 1, 2, 3, 6: mean 3, squared deviations 4 + 1 + 0 + 9 = 14, s = sqrt(14 / 3), se = s / 2
    c = stats.paired([2.0, 3.0, 4.0, 7.0], [1.0, 1.0, 1.0, 1.0])
    se = math.sqrt(14 / 3) / 2
    assert (c.n, c.mean) == (4, 3.0)
    assert c.ci_low == pytest.approx(3 - T975_3 * se, rel=1e-12) == pytest.approx(-0.437434882, rel=1e-8)
    assert c.ci_high == pytest.approx(3 + T975_3 * se, rel=1e-12) == pytest.approx(6.437434882, rel=1e-8)
    # Student's t with 3 degrees of freedom in closed form: P(|T| > t) = 1 - (2/pi)(theta + sin theta cos theta),
    # theta = atan(t / sqrt 3)
    theta = math.atan(3 / se / math.sqrt(3))
    assert c.t_p == pytest.approx(1 - 2 / math.pi * (theta + math.sin(theta) * math.cos(theta)), rel=1e-10)
    assert c.t_p == pytest.approx(0.0691368693, rel=1e-8)
    assert (c.wins, c.ties, c.losses) == (4, 0, 0)
    assert c.sign_p == 2 / 16  # all four larger: 2 * (1/2)^4


def test_sign_test_by_hand_and_ties_left_out():
    assert stats.sign_test(3, 1) == pytest.approx(10 / 16)  # P(X <= 1) + P(X >= 3) = (1 + 4 + 4 + 1) / 16
    assert stats.sign_test(5, 0) == pytest.approx(2 / 32)
    assert stats.sign_test(0, 0) == 1.0
    c = stats.paired([1.0, 1.0, 2.0], [1.0, 0.0, 0.0])
    assert (c.wins, c.ties, c.losses) == (2, 1, 0) and c.sign_p == pytest.approx(0.5)


def test_paired_degenerate_cases():
    one = stats.paired([1.0], [0.0])
    assert (one.n, one.mean, one.ci_low, one.ci_high, one.t_p) == (1, 1.0, None, None, None)
    same = stats.paired([1.0, 2.0], [1.0, 2.0])
    assert (same.ci_low, same.ci_high, same.t_p, same.ties) == (0.0, 0.0, 1.0, 2)
    shift = stats.paired([1.5, 2.5], [1.0, 2.0])
    assert (shift.ci_low, shift.ci_high, shift.t_p) == (0.5, 0.5, 0.0)
    with pytest.raises(BadValue, match="equally long"):
        stats.paired([1.0, 2.0], [1.0])


def test_paired_interval_is_kept_inside_its_bound():
    # success indicators: differences in [-1, 1]; the t interval of 0, 1, 1 would reach past 1
    c = stats.paired([1.0, 1.0, 1.0], [1.0, 0.0, 0.0], bound=1.0)
    free = stats.paired([1.0, 1.0, 1.0], [1.0, 0.0, 0.0])
    assert free.ci_high > 1.0 and c.ci_high == 1.0 and c.ci_low == free.ci_low


def test_mean_ci_and_describe_by_hand():
    m, h = stats.mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and h == pytest.approx(4.302652729749462 / math.sqrt(3), rel=1e-12)
    d = stats.describe([0.9, 1.0, 1.0], 0.0, 1.0)
    assert d["ci_high"] == 1.0 and d["ci_low"] == pytest.approx(d["mean"] - 4.302652729749462 * d["std"] / math.sqrt(3))
    assert stats.describe([5.0]) == {"n": 1, "mean": 5.0, "std": 0.0, "ci_low": None, "ci_high": None}


# ---------------------------------------------------------------- Wilson
def test_wilson_bounds_by_hand():
    z2 = Z * Z
    lo, hi = stats.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(z2 / (10 + z2), rel=1e-12) == pytest.approx(0.2775328, rel=1e-6)
    lo, hi = stats.wilson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(10 / (10 + z2), rel=1e-12)
    lo, hi = stats.wilson(5, 10)  # centre 1/2; half-width z sqrt(1/40 + z^2/400) / (1 + z^2/10)
    half = Z * math.sqrt(0.025 + z2 / 400) / (1 + z2 / 10)
    assert (lo, hi) == (pytest.approx(0.5 - half, rel=1e-12), pytest.approx(0.5 + half, rel=1e-12))
    assert (lo, hi) == (pytest.approx(0.2365931, rel=1e-6), pytest.approx(0.7634069, rel=1e-6))
    assert stats.wilson(0, 0) == (0.0, 1.0)


@given(st.integers(0, 500), st.integers(1, 500))
def test_wilson_is_inside_0_1_and_holds_the_rate(k, n):
    k = min(k, n)
    lo, hi = stats.wilson(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


# ---------------------------------------------------------------- error bars
def test_error_bars_of_each_kind_by_hand():
    assert stats.error_bar(0.5, 0.2, 4, "std") == pytest.approx((0.3, 0.7))
    assert stats.error_bar(0.5, 0.2, 4, "var") == pytest.approx((0.46, 0.54))
    assert stats.error_bar(0.5, 0.2, 4, "ci") == pytest.approx((0.5 - T975_3 * 0.1, 0.5 + T975_3 * 0.1))
    assert stats.error_bar(0.9, 0.2, 4, "std", 0.0, 1.0) == pytest.approx((0.7, 1.0))  # clipped at the bound
    assert stats.error_bar(0.5, 0.2, 1, "ci") == (0.5, 0.5)
    with pytest.raises(BadValue, match="std, ci, var"):
        stats.error_bar(0.5, 0.2, 4, "sem")


@settings(max_examples=200)
@given(st.floats(0, 1), st.floats(0, 5), st.integers(1, 50), st.sampled_from(stats.ERROR_BARS), st.floats(0.0, 20.0))
def test_error_bars_and_intervals_stay_inside_their_bounds(frac, sd, n, kind, high):
    mean = frac * high
    lo, hi = stats.error_bar(mean, sd, n, kind, 0.0, high)
    assert 0.0 <= lo <= mean <= hi <= high
    d = stats.describe([mean, mean * frac, high * frac * frac], 0.0, high)
    # the interval keeps the mean, which may round one ulp past the bound (three copies of `high`)
    assert 0.0 <= d["ci_low"] <= d["ci_high"] <= max(high, d["mean"])
    assert d["ci_high"] - high <= 4 * math.ulp(high)


# ---------------------------------------------------------------- chance level of a ranking
def test_chance_level_two_sources_ten_repeats_by_hand():
    # m = 2: two orders, the modal count is max(X, 10 - X) with X ~ Binomial(10, 1/2)
    e_max = sum(math.comb(10, x) * max(x, 10 - x) for x in range(11)) / 2**10
    assert e_max / 10 == 0.623046875
    assert stats.ranking_chance_level(2, 10) == 0.623046875


def test_chance_level_three_sources_ten_repeats_against_monte_carlo():
    exact = stats.ranking_chance_level(3, 10)
    assert exact == pytest.approx(0.34447, abs=5e-6)
    rng = np.random.default_rng(13)
    agree = rng.multinomial(10, [1 / 6] * 6, size=200_000).max(axis=1) / 10
    assert abs(agree.mean() - exact) < 3 * agree.std(ddof=1) / math.sqrt(agree.size)


def test_chance_level_small_cases_by_hand():
    assert stats.ranking_chance_level(1, 10) == 1.0  # one source: one order
    assert stats.ranking_chance_level(3, 1) == 1.0  # one repeat agrees with itself
    assert stats.ranking_chance_level(3, 2) == pytest.approx(7 / 12)  # both equal with 1/6: (5/6 * 1 + 1/6 * 2) / 2
    assert stats.ranking_agreement_p(3, 2, 2) == pytest.approx(1 / 6)
    assert stats.ranking_agreement_p(2, 10, 10) == pytest.approx(2 / 2**10)
    assert stats.ranking_agreement_p(2, 10, 1) == 1.0
    with pytest.raises(BadValue, match="at least 1"):
        stats.ranking_chance_level(0, 10)
    with pytest.raises(BadValue, match="repeats"):
        stats.ranking_chance_level(3, 0)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(1, 12))
def test_chance_level_lies_between_one_over_m_factorial_and_one(m, r):
    c = stats.ranking_chance_level(m, r)
    assert 1 / math.factorial(m) - 1e-12 <= c <= 1.0
    assert c >= 1 / r - 1e-12  # the modal ranking occurs at least once
    # the p value of the largest possible agreement is the chance that all repeats agree
    assert stats.ranking_agreement_p(m, r, r) == pytest.approx(1.0 if r == 1 or m == 1 else math.factorial(m) ** (1 - r))


# ---------------------------------------------------------------- spread of the weights
def test_weight_spread_by_hand():
    w = [[0.5, 0.3, 0.2], [0.6, 0.2, 0.2], [0.4, 0.4, 0.2]]  # means 0.5, 0.3, 0.2
    s = stats.weight_spread(w, ["T", "C", "A"])
    assert s["order"] == ["T", "C", "A"] and s["range"] == pytest.approx(0.3)
    tc, ca = s["adjacent"]
    # T - C: 0.2, 0.4, 0.0: mean 0.2, s 0.2, se 0.2 / sqrt 3 = 0.1155; 0.2 < 2 se: not separated
    assert (tc["higher"], tc["lower"]) == ("T", "C")
    assert tc["diff"] == pytest.approx(0.2) and tc["se"] == pytest.approx(0.2 / math.sqrt(3))
    assert tc["separated"] is False and ca["separated"] is False and s["separated"] is False
    clean = stats.weight_spread([[0.6, 0.4], [0.61, 0.39], [0.59, 0.41]], ["T", "A"])
    assert clean["separated"] is True and clean["adjacent"][0]["diff"] == pytest.approx(0.2)


@given(st.floats(-2.0, 12.0), st.floats(0.0, 5.0), st.floats(0.0, 10.34))
def test_a_bounded_interval_always_holds_its_mean(mean: float, half: float, high: float):
    """Even a mean a rounding past its bound (10.339999972538568 over a length of 10.339999972538564) gets
    a bar of length >= 0 on each side: the interval contains the mean and, where it can, stays in bounds."""
    lo, hi = stats.bounded_interval(mean, half, 0.0, high)
    assert lo <= mean <= hi
    assert lo >= min(0.0, mean) and hi <= max(high, mean)


def test_no_interval_is_printed_for_values_that_are_all_the_same():
    from dwl_cli.experiments.claims import fmt_paired

    same = stats.paired([1.0, 1.0, 1.0], [0.0, 0.0, 0.0]).as_dict()
    assert stats.constant(same) and stats.with_interval(same, 2, signed=True) == "+1.00 (all 3 equal)"
    assert fmt_paired(same, "reward") == "+1.000 in all 3 (sign p 0.25)"  # the count, no t test
    varied = stats.paired([1.0, 2.0, 1.5], [0.0, 0.0, 0.0]).as_dict()
    assert not stats.constant(varied) and stats.with_interval(varied, 2, signed=True) == "+1.50 [+0.26, +2.74]"
    assert stats.with_interval(stats.describe([0.5]), 3) == "0.500"  # one value: no interval
    assert stats.with_interval(stats.describe([0.5, 0.5]), 3) == "0.500 (all 2 equal)"
    assert not stats.constant(stats.describe([0.4, 0.6], 0.0, 1.0))  # clipped at both bounds, not zero width


@given(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=20))
@settings(max_examples=200, deadline=None)
def test_an_interval_is_zero_width_when_and_only_when_the_values_do_not_vary(xs):
    d = stats.describe(xs)
    if max(xs) == min(xs):
        assert stats.constant(d)
    if stats.constant(d):  # (or they vary by less than the mean's last digit)
        assert d["std"] <= 1e-12 * (abs(d["mean"]) + 1.0)


def test_a_count_over_seeds_carries_its_binomial_interval():
    assert stats.count_text(3, 10) == "3/10 [0.11, 0.60]"
    assert stats.count_text(0, 10) == "0/10 [0.00, 0.28]" and stats.count_text(10, 10) == "10/10 [0.72, 1.00]"


def test_the_t_and_sign_tests_are_scipys():
    """t975 and t_sf are scipy.stats.t's (the same scipy.special functions, bit for bit); the exact sign test
    agrees with scipy.stats.binomtest to 1e-12 (it sums exact integers; scipy sums floats)."""
    from scipy import stats as sp

    from dwl_cli.experiments.stats import sign_test, t975, t_sf

    for df in (1, 2, 5, 9, 19, 29, 99, 999):
        assert t975(df) == float(sp.t.ppf(0.975, df))
        for x in (-3.0, -0.5, 0.0, 0.7, 2.1, 8.0):
            assert t_sf(x, df) == float(sp.t.sf(x, df)) and t_sf(-x, df) == float(sp.t.cdf(x, df))
    for wins, losses in [(0, 0), (1, 0), (0, 3), (5, 5), (7, 3), (2, 18), (40, 60), (300, 200), (0, 1000), (4990, 5010)]:
        want = float(sp.binomtest(wins, wins + losses, 0.5).pvalue) if wins + losses else 1.0
        assert sign_test(wins, losses) == pytest.approx(want, rel=1e-12, abs=1e-300)
