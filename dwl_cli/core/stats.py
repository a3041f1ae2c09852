"""The statistics of the paper's claims: per-seed checks, tests and confidence intervals (pure functions)."""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats


def claims(evaluation: dict, relearn: dict, length: float) -> list[dict]:
    """The paper's four claims checked on one seed's evaluation and relearn records."""
    conds = {c["name"]: c for c in evaluation["conditions"]}
    single = [c for c in evaluation["conditions"] if len(c["sources"]) == 1]
    eq, le = conds["all-equal"], conds["all-learned"]

    def values(c: dict, key: str) -> np.ndarray:
        return np.array([r[key] for r in c["per_run"]])

    pvals = {}
    for key in ("mean_speed", "distance"):
        ordered = sorted(single, key=lambda c: c[key]["mean"])
        lo, hi = values(ordered[0], key), values(ordered[-1], key)
        pvals[key] = _welch_p(lo, hi)
    best_speed = max(single, key=lambda c: c["mean_speed"]["mean"])
    best_dist = max(single, key=lambda c: c["distance"]["mean"])
    d_speed = le["mean_speed"]["mean"] - eq["mean_speed"]["mean"]
    d_dist = le["distance"]["mean"] - eq["distance"]["mean"]
    gap_speed = le["mean_speed"]["mean"] - best_speed["mean_speed"]["mean"]
    gap_dist = le["distance"]["mean"] - best_dist["distance"]["mean"]
    spread = ", ".join(f"{c['name']} {c['mean_speed']['mean']:.3f} m/s / {c['distance']['mean']:.2f} m" for c in single)
    return [
        {"claim": "a", "text": "the sources are unequally reliable (single-source conditions differ)",
         "held": bool(min(pvals.values()) < 0.05),
         "numbers": f"{spread}; Welch p (best vs worst): speed {pvals['mean_speed']:.2g}, distance {pvals['distance']:.2g}"},
        {"claim": "b", "text": "learned weights give a mean speed at least that of equal weights, with similar distance",
         "held": bool(d_speed >= 0 and abs(d_dist) <= 0.05 * length),
         "numbers": f"speed learned - equal = {d_speed:+.4f} m/s; distance learned - equal = {d_dist:+.2f} m"},
        {"claim": "c", "text": "learned weights perform close to the best single source (within 5%)",
         "held": bool(gap_speed >= -0.05 * best_speed["mean_speed"]["mean"] and gap_dist >= -0.05 * length),
         "numbers": f"speed learned - best ({best_speed['name']}) = {gap_speed:+.4f} m/s; "
                    f"distance learned - best ({best_dist['name']}) = {gap_dist:+.2f} m"},
        {"claim": "d", "text": "relearned weights are consistent across repeats (same ranking in >= 80%)",
         "held": bool(relearn["ranking_agreement"] >= 0.8),
         "numbers": f"ranking {'>'.join(relearn['ranking'])} in {relearn['ranking_agreement']:.0%} of "
                    f"{relearn['n_repeats']} repeats; weights " + ", ".join(
                        f"{n} {m:.3f}±{s:.3f}" for n, m, s in zip(relearn["sources"], relearn["mean"], relearn["std"]))},
    ]


def _welch_p(a: np.ndarray, b: np.ndarray) -> float:
    """Welch's t-test p-value; for two (near-)constant samples, 0 if they differ and 1 if not."""
    if a.std() < 1e-9 and b.std() < 1e-9:
        return 0.0 if not math.isclose(a.mean(), b.mean(), abs_tol=1e-9) else 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # one near-constant sample: the test still applies
        return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def mean_ci(x: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% t confidence interval (0 for one value)."""
    a = np.asarray(x, dtype=float)
    if a.size < 2:
        return float(a.mean()), 0.0
    return float(a.mean()), float(stats.t.ppf(0.975, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))
