"""Statistics of the claims and tables (two-sided 95% intervals and p values; plain floats, None where undefined)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Mapping, Sequence

import numpy as np

from dwl_cli.core.values import BadValue
from dwl_cli.experiments.error_bars import ERROR_BARS

Z95 = 1.959963984540054  # the standard normal's 97.5% point
TIE = 1e-12  # a difference within this of 0 is a tie


def t975(df: int) -> float:
    """Student's t 97.5% point with ``df`` degrees of freedom (``scipy.stats.t.ppf(0.975, df)``)."""
    from scipy import special  # lazy: start-up time (not scipy.stats, which imports much more)

    return float(special.stdtrit(df, 0.975))


def t_sf(x: float, df: int) -> float:
    """P(T > x) of Student's t with ``df`` degrees of freedom (``scipy.stats.t.sf``)."""
    from scipy import special  # lazy: start-up time

    return float(special.stdtr(df, -x))


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact sign test p of ``wins`` against ``losses`` (ties left out): twice the smaller tail of
    Binomial(n, 1/2), at most 1 (``scipy.stats.binomtest(wins, n).pvalue``), in exact integers."""
    n = wins + losses
    k = min(wins, losses)
    if not n or 2 * k == n:
        return 1.0
    term = tail = 1  # C(n, 0); then C(n, i) = C(n, i - 1) (n - i + 1) / i
    for i in range(1, k + 1):
        term = term * (n - i + 1) // i
        tail += term
    return min(1.0, float(Fraction(2 * tail, 2**n)))


@dataclass(frozen=True)
class PairedComparison:
    """a - b over paired units: mean, 95% t interval, t and sign-test p, wins / ties / losses (None for n < 2)."""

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
    """Paired comparison of ``a`` and ``b`` ((n,) each): a - b, ties within :data:`TIE`, interval inside [-bound, bound]."""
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
    t_p = 2 * t_sf(abs(m) / se, n - 1)
    lo, hi = bounded_interval(m, h, -bound, bound)
    return PairedComparison(n, m, lo, hi, t_p, sign_p, wins, n - wins - losses, losses)


def mean_ci(x: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% t interval (0 for one value or equal values)."""
    a = np.asarray(x, dtype=float)
    if a.size < 2 or a.min() == a.max():  # (equal values: exactly 0, not the rounding of their mean)
        return float(a.mean()), 0.0
    return float(a.mean()), t975(a.size - 1) * float(a.std(ddof=1)) / math.sqrt(a.size)


def describe(x: Sequence[float], low: float = -math.inf, high: float = math.inf) -> dict:
    """n, mean, std and the mean's 95% t interval inside [low, high] (None for one value)."""
    a = np.asarray(x, dtype=float)
    m, h = mean_ci(a)
    sd = float(a.std(ddof=1)) if a.size > 1 and a.min() != a.max() else 0.0
    lo, hi = bounded_interval(m, h, low, high) if a.size > 1 else (None, None)
    return {"n": int(a.size), "mean": m, "std": sd, "ci_low": lo, "ci_high": hi}


def constant(d: Mapping) -> bool:
    """Whether a :func:`describe` / :func:`paired` dict is of two or more equal values."""
    return d.get("ci_low") is not None and d["ci_low"] == d["ci_high"] and d.get("n", 2) > 1


def with_interval(d: Mapping, digits: int = 3, signed: bool = False) -> str:
    """'mean [lo, hi]' of a :func:`describe` / :func:`paired` dict (the mean alone for one value)."""
    def f(x: float) -> str:
        return f"{x:+.{digits}f}" if signed else f"{x:.{digits}f}"
    if d.get("ci_low") is None:
        return f(d["mean"])
    if constant(d):
        return f"{f(d['mean'])} (all {d['n']} equal)"
    return f"{f(d['mean'])} [{f(d['ci_low'])}, {f(d['ci_high'])}]"


def bounded_interval(mean: float, half: float, low: float, high: float) -> tuple[float, float]:
    """mean ± half clipped to [low, high], always containing the mean."""
    return min(mean, max(low, mean - half)), max(mean, min(high, mean + half))


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score 95% interval of ``successes`` / ``n``."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    return (0.0 if successes == 0 else lo), (1.0 if successes == n else hi)  # exact at the ends


def count_text(k: int, n: int) -> str:
    """'k/n [lo, hi]' with the Wilson interval, with enough decimals that it is not a point."""
    lo, hi = wilson(k, n)
    digits = 2
    while digits < 6 and f"{lo:.{digits}f}" == f"{hi:.{digits}f}":
        digits += 1
    return f"{k}/{n} [{lo:.{digits}f}, {hi:.{digits}f}]"


# ---------------------------------------------------------------- error bars of the figures
ERROR_BAR_LABELS = {"std": "mean ± 1 standard deviation", "ci": "mean with its 95% confidence interval",
                    "var": "mean ± variance (the paper's bars)"}


def error_bar(mean: float, std: float, n: int, kind: str, low: float = -math.inf,
              high: float = math.inf) -> tuple[float, float]:
    """The ends of an error bar of ``kind`` (:data:`ERROR_BARS`) around ``mean``, ``std`` of ``n`` values, inside [low, high]."""
    if kind not in ERROR_BARS:
        raise BadValue("error_bars", f"expected one of {', '.join(ERROR_BARS)}, got '{kind}'.")
    half = {"std": std, "var": std * std, "ci": t975(n - 1) * std / math.sqrt(n) if n > 1 else 0.0}[kind]
    return bounded_interval(mean, half, low, high)


# ---------------------------------------------------------------- rankings
def _p_max_at_most(k: int, r: int, c: int) -> Fraction:
    """P(largest count <= c) for ``r`` uniform draws into ``k`` cells, exactly: r! / k^r [x^r] (sum_{j<=c} x^j / j!)^k."""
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
    """E[max count] / ``repeats`` of uniform random rankings of ``m`` sources, exact: in [1/m!, 1]."""
    _check_ranking(m, repeats)
    k = math.factorial(m)
    if k == 1:
        return 1.0
    e_max = sum((1 - _p_max_at_most(k, repeats, c) for c in range(repeats)), Fraction(0))
    return float(e_max / repeats)


@lru_cache(maxsize=1024)
def ranking_agreement_p(m: int, repeats: int, count: int) -> float:
    """Exact p that the most common of ``repeats`` uniform rankings of ``m`` sources occurs ``count`` times or more."""
    _check_ranking(m, repeats)
    k = math.factorial(m)
    if k == 1 or count <= 1:
        return 1.0
    return float(1 - _p_max_at_most(k, repeats, count - 1))


def weight_spread(final_weights: Sequence[Sequence[float]], names: Sequence[str]) -> dict:
    """Relearned weights (R, m): the means' range, and per adjacent pair its paired difference, standard
    error and whether it exceeds twice that."""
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
    """p of the paired two one-sided tests that a - b lies within (-margin, margin) (1.0 for n < 2)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    n = len(d)
    if n < 2:
        return 1.0
    se = float(np.std(d, ddof=1)) / math.sqrt(n)
    mean = float(np.mean(d))
    if se == 0:
        return 0.0 if abs(mean) < margin else 1.0
    t_low, t_high = (mean + margin) / se, (mean - margin) / se
    return max(t_sf(t_low, n - 1), t_sf(-t_high, n - 1))
