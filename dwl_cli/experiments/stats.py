"""Statistics a reviewer accepts (pure functions): paired comparisons with 95% t intervals and sign tests,
the chance level of a ranking's agreement, intervals kept inside a quantity's bounds, error bars.

The paper's claims built from these live in :mod:`dwl_cli.experiments.claims`.  Every interval is a two-sided
95% interval and every p value two-sided.  Results are plain floats (or None where a statistic does not
exist, e.g. the interval of one value), so that they go into summary.json as they are.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Mapping, Sequence

import numpy as np
from scipy import stats

from dwl_cli.core.values import BadValue

Z95 = 1.959963984540054  # the standard normal's 97.5% point
TIE = 1e-12  # a difference within this of 0 is a tie


def t975(df: int) -> float:
    """The 97.5% point of Student's t with ``df`` degrees of freedom."""
    return float(stats.t.ppf(0.975, df))


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact sign test of ``wins`` against ``losses`` (ties left out): binomial(n, 1/2) p value."""
    n = wins + losses
    return float(stats.binomtest(wins, n, 0.5).pvalue) if n else 1.0


@dataclass(frozen=True)
class PairedComparison:
    """a - b over paired units (seeds, or runs that share their noise): n, mean difference, its 95% t
    interval, paired-t p, sign-test p and wins / ties / losses of a.  ci_low / ci_high / t_p are None for n < 2."""

    n: int
    mean: float
    ci_low: float | None
    ci_high: float | None
    t_p: float | None
    sign_p: float
    wins: int
    ties: int
    losses: int

    def as_dict(self) -> dict:
        return asdict(self)


def paired(a: Sequence[float], b: Sequence[float], bound: float = math.inf) -> PairedComparison:
    """Paired comparison of ``a`` and ``b`` ((n,) each, one value per unit): t interval, t test and sign test of a - b.

    A difference within :data:`TIE` of 0 is a tie (left out of the sign test).  With all differences
    equal the interval is the point and the t test's p is 1 if they are 0, else 0.  The interval is kept
    inside [-bound, bound] (a difference of two values in [0, bound] lies there).
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if d.shape != np.shape(b) or d.ndim != 1 or not d.size:
        raise BadValue("paired", f"expected two equally long, non-empty lists of numbers, got {np.shape(a)} and {np.shape(b)}.")
    n = int(d.size)
    wins, losses = int((d > TIE).sum()), int((d < -TIE).sum())
    sign_p, m = sign_test(wins, losses), float(d.mean())
    if n < 2:
        return PairedComparison(n, m, None, None, None, sign_p, wins, n - wins - losses, losses)
    sd = float(d.std(ddof=1))
    if sd <= TIE:
        return PairedComparison(n, m, m, m, 1.0 if abs(m) <= TIE else 0.0, sign_p, wins, n - wins - losses, losses)
    se = sd / math.sqrt(n)
    h = t975(n - 1) * se
    t_p = float(2 * stats.t.sf(abs(m) / se, n - 1))
    lo, hi = bounded_interval(m, h, -bound, bound)
    return PairedComparison(n, m, lo, hi, t_p, sign_p, wins, n - wins - losses, losses)


def mean_ci(x: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% t confidence interval (0 for one value)."""
    a = np.asarray(x, dtype=float)
    if a.size < 2 or a.min() == a.max():  # (equal values: exactly 0, not the rounding of their mean)
        return float(a.mean()), 0.0
    return float(a.mean()), t975(a.size - 1) * float(a.std(ddof=1)) / math.sqrt(a.size)


def describe(x: Sequence[float], low: float = -math.inf, high: float = math.inf) -> dict:
    """n, mean, std and the 95% t interval of the mean of ``x`` kept inside [low, high] (None for one value)."""
    a = np.asarray(x, dtype=float)
    m, h = mean_ci(a)
    sd = float(a.std(ddof=1)) if a.size > 1 and a.min() != a.max() else 0.0
    lo, hi = bounded_interval(m, h, low, high) if a.size > 1 else (None, None)
    return {"n": int(a.size), "mean": m, "std": sd, "ci_low": lo, "ci_high": hi}


def constant(d: Mapping) -> bool:
    """Whether a :func:`describe` or :func:`paired` dict is of two or more values that are all the same (its
    interval has zero width: no interval is printed for it, only the count)."""
    return d.get("ci_low") is not None and d["ci_low"] == d["ci_high"] and d.get("n", 2) > 1


def with_interval(d: Mapping, digits: int = 3, signed: bool = False) -> str:
    """'mean [lo, hi]' of a :func:`describe` or :func:`paired` dict; the mean alone for one value, and
    'mean (all n equal)' where the values are constant (:func:`constant`)."""
    def f(x: float) -> str:
        return f"{x:+.{digits}f}" if signed else f"{x:.{digits}f}"
    if d.get("ci_low") is None:
        return f(d["mean"])
    if constant(d):
        return f"{f(d['mean'])} (all {d['n']} equal)"
    return f"{f(d['mean'])} [{f(d['ci_low'])}, {f(d['ci_high'])}]"


def bounded_interval(mean: float, half: float, low: float, high: float) -> tuple[float, float]:
    """The interval mean ± half clipped to a quantity's bounds [low, high]; it always contains the mean
    (a mean a rounding past its bound, e.g. a distance 1e-9 m over a track length computed another
    way, keeps a bar of length 0 on that side, never a negative one)."""
    return min(mean, max(low, mean - half)), max(mean, min(high, mean + half))


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score 95% interval of a success rate ``successes`` / ``n`` (inside [0, 1] by construction)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    return (0.0 if successes == 0 else lo), (1.0 if successes == n else hi)  # exact at the ends


def count_text(k: int, n: int) -> str:
    """'k/n [lo, hi]': a count over ``n`` seeds (or runs) with the Wilson 95% interval of its rate, with as many
    decimals (2 or more) as it takes for the interval not to print as a point."""
    lo, hi = wilson(k, n)
    digits = 2
    while digits < 6 and f"{lo:.{digits}f}" == f"{hi:.{digits}f}":
        digits += 1
    return f"{k}/{n} [{lo:.{digits}f}, {hi:.{digits}f}]"


# ---------------------------------------------------------------- error bars of the figures
ERROR_BARS = ("std", "ci", "var")
"""``--error-bars``: one standard deviation (default), the 95% t interval of the mean, or the variance (the paper's)."""

ERROR_BAR_LABELS = {"std": "mean ± 1 standard deviation", "ci": "mean with its 95% confidence interval",
                    "var": "mean ± variance (the paper's bars)"}


def error_bar(mean: float, std: float, n: int, kind: str, low: float = -math.inf,
              high: float = math.inf) -> tuple[float, float]:
    """The ends of an error bar of ``kind`` (:data:`ERROR_BARS`) around ``mean``, inside [low, high].

    ``std`` is the sample standard deviation of the ``n`` values the mean is of.
    """
    if kind not in ERROR_BARS:
        raise BadValue("error_bars", f"expected one of {', '.join(ERROR_BARS)}, got '{kind}'.")
    half = {"std": std, "var": std * std, "ci": t975(n - 1) * std / math.sqrt(n) if n > 1 else 0.0}[kind]
    return bounded_interval(mean, half, low, high)


# ---------------------------------------------------------------- rankings
def _p_max_at_most(k: int, r: int, c: int) -> Fraction:
    """P(the largest count <= c) when ``r`` draws fall uniformly into ``k`` cells:
    r! / k^r [x^r] (sum_{j<=c} x^j / j!)^k, exactly."""
    if c >= r:
        return Fraction(1)
    base = [Fraction(1, math.factorial(j)) for j in range(c + 1)]
    result, power, e = [Fraction(1)], base, k
    while e:  # exponentiation by squaring, truncated at degree r
        if e & 1:
            result = _mul(result, power, r)
        power = _mul(power, power, r)
        e >>= 1
    coef = result[r] if len(result) > r else Fraction(0)
    return coef * math.factorial(r) / Fraction(k) ** r


def _mul(a: list[Fraction], b: list[Fraction], deg: int) -> list[Fraction]:
    out = [Fraction(0)] * min(len(a) + len(b) - 1, deg + 1)
    for i, x in enumerate(a[: deg + 1]):
        if x:
            for j, y in enumerate(b[: deg - i + 1]):
                out[i + j] += x * y
    return out


def _check_ranking(m: int, repeats: int) -> None:
    if m < 1:
        raise BadValue("sources", f"a ranking needs at least 1 source, got {m}.")
    if repeats < 1:
        raise BadValue("repeats", f"expected at least 1, got {repeats}.")


@lru_cache(maxsize=256)
def ranking_chance_level(m: int, repeats: int) -> float:
    """The ranking agreement (share of ``repeats`` that give the most common ranking) expected when each
    repeat ranks ``m`` sources by an independent uniform draw from the m! orders: E[max count] / repeats.

    Exact: E[max] = sum_{c=0}^{R-1} (1 - P(max <= c)) (see :func:`_p_max_at_most`).  It lies in
    [1/m!, 1] (at least one repeat agrees with itself).  m = 2, R = 10: 0.623046875; m = 3, R = 10: 0.3445.
    """
    _check_ranking(m, repeats)
    k = math.factorial(m)
    if k == 1:
        return 1.0
    e_max = sum((1 - _p_max_at_most(k, repeats, c) for c in range(repeats)), Fraction(0))
    return float(e_max / repeats)


@lru_cache(maxsize=1024)
def ranking_agreement_p(m: int, repeats: int, count: int) -> float:
    """P(the most common of ``repeats`` uniform rankings of ``m`` sources occurs ``count`` times or more):
    the exact p value of an observed agreement against chance (1 for one source)."""
    _check_ranking(m, repeats)
    k = math.factorial(m)
    if k == 1 or count <= 1:
        return 1.0
    return float(1 - _p_max_at_most(k, repeats, count - 1))


def weight_spread(final_weights: Sequence[Sequence[float]], names: Sequence[str]) -> dict:
    """How far apart the relearned weights are: ``final_weights`` (R, m), one row of weights per repeat.

    The mean weights' range, and for each pair of adjacent ranks (by mean weight) their difference and its
    standard error over the repeats (paired: both weights come from the same repeat); a pair is separated if
    the difference is more than twice its standard error (about a 95% interval that excludes 0).  A ranking
    whose adjacent weights are not separated is not a ranking.
    """
    w = np.asarray(final_weights, dtype=float)
    mean = w.mean(axis=0)
    order = np.argsort(-mean, kind="stable")
    adjacent = []
    for hi, lo in zip(order[:-1], order[1:]):
        d = w[:, hi] - w[:, lo]
        se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else None
        diff = float(d.mean())
        adjacent.append({"higher": names[hi], "lower": names[lo], "diff": diff, "se": se,
                         "separated": bool(se is not None and diff > 2 * se)})
    return {"order": [names[i] for i in order], "range": float(mean.max() - mean.min()) if mean.size else 0.0,
            "adjacent": adjacent, "separated": bool(adjacent) and all(a["separated"] for a in adjacent)}


def tost(a: Sequence[float], b: Sequence[float], margin: float) -> float:
    """p of the paired two one-sided tests (Schuirmann 1987) that a - b lies within (-margin, +margin):
    the larger of the two one-sided t tests' p.  Below 0.05 the two are equivalent at that margin; a
    failure to reject a difference is not evidence of none.  n < 2: 1.0."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    n = len(d)
    if n < 2:
        return 1.0
    se = float(np.std(d, ddof=1)) / math.sqrt(n)
    mean = float(np.mean(d))
    if se == 0:
        return 0.0 if abs(mean) < margin else 1.0
    t_low, t_high = (mean + margin) / se, (mean - margin) / se
    return float(max(stats.t.sf(t_low, n - 1), stats.t.cdf(t_high, n - 1)))
