"""The paper's four claims (Section V), tested on one seed (paired over its shared test runs) and across seeds.

(a) best vs worst single source by reward (paired t, Bonferroni over the m(m-1)/2 pairs; sign test);
(b) learned - equal weights: held if the reward interval lies above 0;
(c) learned - best single source (the most successful, then by reward): held if the reward interval lies above
-MARGIN x the best's reward; (d) the relearned ranking's agreement beats its chance level (p < 0.05) and
every adjacent pair of weights is separated."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from dwl_cli.experiments.stats import (
    constant,
    describe,
    paired,
    ranking_agreement_p,
    ranking_chance_level,
    weight_spread,
    wilson,
)
from dwl_cli.core.values import BadValue

MEASURES = ("reward", "mean_speed", "distance", "success")
LABELS = {"reward": "reward", "mean_speed": "speed", "distance": "distance", "success": "success"}
DIGITS = {"reward": 3, "mean_speed": 4, "distance": 2, "success": 2}
ALPHA = 0.05
MARGIN = 0.05
"""Claim (c): learned may fall short of the best single source by at most this share of the best's reward."""
TEXT = {
    "a": "the sources are unequally reliable (best and worst single source differ in reward)",
    "b": "learned weights beat equal weights (reward, 95% CI of learned - equal above 0)",
    "c": f"learned weights perform close to the best single source (reward within {MARGIN:.0%}, 95% CI)",
    "d": "relearned weights rank the sources consistently (agreement above chance, adjacent weights separated)",
}


# ---------------------------------------------------------------- per-run values
def per_run(cond: dict, key: str) -> np.ndarray:
    """A condition's values of ``key`` (a :data:`MEASURES` name) in run order: (n,) float64."""
    runs = sorted(cond["per_run"], key=lambda r: r["run"])
    if key == "success":
        return np.array([r["outcome"] == "success" for r in runs], dtype=float)
    return np.array([r[key] for r in runs], dtype=float)


def mean_of(cond: dict, key: str) -> float:
    return float(per_run(cond, key).mean())


def bounds(length: float = math.inf, v_max: float = math.inf) -> dict[str, float]:
    """Each measure's upper bound: 1, the track's ``length`` (m) or ``v_max`` (m/s)."""
    return {"reward": 1.0, "success": 1.0, "distance": float(length), "mean_speed": float(v_max)}


def _pair_runs(a: dict, b: dict, key: str, bound: dict[str, float]):
    ra, rb = [r["run"] for r in a["per_run"]], [r["run"] for r in b["per_run"]]
    if sorted(ra) != sorted(rb):
        raise BadValue("evaluation", f"conditions '{a['name']}' and '{b['name']}' ran different run indices.")
    return paired(per_run(a, key), per_run(b, key), bound[key])


def best_single(single: Sequence[dict]) -> tuple[dict, bool]:
    """The best single source among those that complete at least once, and whether none does (then by reward)."""
    completing = [c for c in single if c["success_rate"] > 0]
    if completing:
        return max(completing, key=lambda c: (c["success_rate"], mean_of(c, "reward"))), False
    return max(single, key=lambda c: mean_of(c, "reward")), True


# ---------------------------------------------------------------- formatting
def _f(x: float | None, digits: int, sign: bool = True) -> str:
    return "n/a" if x is None else f"{x:+.{digits}f}" if sign else f"{x:.{digits}f}"


def _p(p: float | None) -> str:
    return "n/a" if p is None else f"{p:.2g}"


def fmt_paired(d: dict, key: str) -> str:
    """'+0.012 [-0.003, +0.027], t p 0.11, sign p 0.29' of a :func:`paired` dict."""
    k = DIGITS[key]
    if constant(d):  # no interval and no t test on differences that are all the same
        return f"{_f(d['mean'], k)} in all {d['n']} (sign p {_p(d['sign_p'])})"
    ci = "" if d["ci_low"] is None else f" [{_f(d['ci_low'], k)}, {_f(d['ci_high'], k)}]"
    return f"{_f(d['mean'], k)}{ci} (t p {_p(d['t_p'])}, sign p {_p(d['sign_p'])})"


def _bonferroni(p: float | None, pairs: int) -> float | None:
    return None if p is None else min(1.0, p * pairs)


# ---------------------------------------------------------------- one seed
def claims(evaluation: dict, relearn: dict, length: float, v_max: float = math.inf) -> list[dict]:
    """The four claims on one seed's evaluation and relearn records: claim, text, held, numbers, stats
    (``length`` m and ``v_max`` m/s bound the intervals)."""
    conds = {c["name"]: c for c in evaluation["conditions"]}
    single = [c for c in evaluation["conditions"] if len(c["sources"]) == 1]
    eq, le = conds["all-equal"], conds["all-learned"]
    b = bounds(length, v_max)
    return [_claim_a(single, b), _claim_b(le, eq, b), _claim_c(single, le, b), _claim_d(relearn)]


def _claim(name: str, held: bool, numbers: str, stats: dict) -> dict:
    return {"claim": name, "text": TEXT[name], "held": bool(held), "numbers": numbers, "stats": stats}


def _claim_a(single: list[dict], bound: dict[str, float]) -> dict:
    per_source = {c["name"]: {"n": c["n"], "success_rate": c["success_rate"],
                              "success_ci": list(wilson(round(c["success_rate"] * c["n"]), c["n"])),
                              "reward": describe(per_run(c, "reward"), 0.0, 1.0)} for c in single}
    if len(single) < 2:
        return _claim("a", False, "fewer than two single sources: nothing to compare",
                      {"unit": "runs", "testable": False, "per_source": per_source})
    best = max(single, key=lambda c: mean_of(c, "reward"))
    worst = min(single, key=lambda c: mean_of(c, "reward"))
    d = _pair_runs(best, worst, "reward", bound).as_dict()
    pairs = math.comb(len(single), 2)
    p_adj = _bonferroni(d["t_p"], pairs)
    spread = ", ".join(f"{c['name']} {mean_of(c, 'reward'):.3f} ({c['success_rate']:.0%} success)" for c in single)
    numbers = (f"reward {spread}; best - worst ({best['name']} - {worst['name']}) over {d['n']} shared runs "
               f"{fmt_paired(d, 'reward')}; x{pairs} pairs: p {_p(p_adj)}")
    return _claim("a", p_adj is not None and p_adj < ALPHA, numbers, {
        "unit": "runs", "testable": True, "measure": "reward", "best": best["name"], "worst": worst["name"],
        "best_minus_worst": d, "pairs": pairs, "t_p_adjusted": p_adj,
        "sign_p_adjusted": _bonferroni(d["sign_p"], pairs), "false_alarm": ALPHA, "per_source": per_source})


def _claim_b(le: dict, eq: dict, bound: dict[str, float]) -> dict:
    diff = {k: _pair_runs(le, eq, k, bound).as_dict() for k in MEASURES}
    lo = diff["reward"]["ci_low"]
    numbers = f"learned - equal over {diff['reward']['n']} shared runs: " + "; ".join(
        f"{LABELS[k]} {fmt_paired(diff[k], k)}" for k in MEASURES)
    return _claim("b", lo is not None and lo > 0, numbers, {"unit": "runs", "learned_minus_equal": diff})


def _claim_c(single: list[dict], le: dict, bound: dict[str, float]) -> dict:
    if not single:
        return _claim("c", False, "no single source: nothing to compare", {"unit": "runs", "testable": False})
    best, flagged = best_single(single)
    diff = {k: _pair_runs(le, best, k, bound).as_dict() for k in MEASURES}
    margin = MARGIN * mean_of(best, "reward")
    lo = diff["reward"]["ci_low"]
    held = not flagged and lo is not None and lo >= -margin
    which = (f"no single source completes: compared with the best by reward, {best['name']} (flagged)" if flagged
             else f"best single source {best['name']} ({best['success_rate']:.0%} success, reward {mean_of(best, 'reward'):.3f})")
    numbers = f"{which}; learned - {best['name']}: " + "; ".join(
        f"{LABELS[k]} {fmt_paired(diff[k], k)}" for k in MEASURES) + f"; margin -{margin:.3f}"
    return _claim("c", held, numbers, {"unit": "runs", "testable": True, "best": best["name"], "flagged": flagged,
                                       "margin": margin, "learned_minus_best": diff})


def _claim_d(relearn: dict) -> dict:
    names, w = relearn["sources"], relearn["final_weights"]
    m, r = len(names), int(relearn["n_repeats"])
    count = int(round(relearn["ranking_agreement"] * r))
    chance, p = ranking_chance_level(m, r), ranking_agreement_p(m, r, count)
    spread = weight_spread(w, names)
    adj = ", ".join(f"{a['higher']}-{a['lower']} {a['diff']:+.3f} (SE {_f(a['se'], 3, False)}"
                    f"{'' if a['separated'] else ', not separated'})" for a in spread["adjacent"])
    numbers = (f"ranking {'>'.join(relearn['ranking'])} in {count} of {r} repeats ({relearn['ranking_agreement']:.0%};"
               f" chance {chance:.0%}, p {_p(p)}); weights " + ", ".join(
                   f"{n} {mu:.3f}±{s:.3f} std" for n, mu, s in zip(names, relearn["mean"], relearn["std"]))
               + f"; range {spread['range']:.3f}" + (f"; adjacent {adj}" if adj else ""))
    return _claim("d", p < ALPHA and spread["separated"], numbers, {
        "unit": "repeats", "m": m, "repeats": r, "agreement": relearn["ranking_agreement"], "count": count,
        "chance": chance, "p": p, "spread": spread})


# ---------------------------------------------------------------- across seeds
def across_seeds(results: Sequence[dict]) -> dict:
    """The four claims over per-seed results (units: seeds): text, held (None with one seed), held_per_seed, stats."""
    seeds = [r["seed"] for r in results]
    evs = [{c["name"]: c for c in r["evaluation"]["conditions"]} for r in results]
    b = bounds(min(r.get("track_length", math.inf) for r in results), min(r.get("v_max", math.inf) for r in results))
    out = {"seeds": seeds, "n": len(seeds), "alpha": ALPHA}
    for i, (name, block) in enumerate(zip("abcd", (_across_a(evs), _across_b(evs, b), _across_c(evs, b),
                                                   _across_d([r["claims"][3]["stats"] for r in results])))):
        held_per_seed = sum(bool(r["claims"][i]["held"]) for r in results)
        out[name] = {"text": TEXT[name], **block, "held_per_seed": held_per_seed,
                     "held": block["held"] if len(seeds) > 1 else None}
    return out


def _single(ev: dict) -> list[dict]:
    return [c for c in ev.values() if len(c["sources"]) == 1]


def _across_a(evs: list[dict]) -> dict:
    common = [n for n in (c["name"] for c in _single(evs[0])) if all(n in ev for ev in evs)]
    per = {n: {"reward": describe([mean_of(ev[n], "reward") for ev in evs], 0.0, 1.0),
               "success_rate": describe([ev[n]["success_rate"] for ev in evs], 0.0, 1.0)} for n in common}
    if len(common) < 2:
        return {"testable": False, "held": False, "sources": common, "per_source": per}
    best = max(common, key=lambda n: per[n]["reward"]["mean"])
    worst = min(common, key=lambda n: per[n]["reward"]["mean"])
    d = paired([mean_of(ev[best], "reward") for ev in evs], [mean_of(ev[worst], "reward") for ev in evs], 1.0).as_dict()
    pairs = math.comb(len(common), 2)
    p_adj = _bonferroni(d["t_p"], pairs)
    return {"testable": True, "held": p_adj is not None and p_adj < ALPHA, "sources": common, "per_source": per,
            "measure": "reward", "best": best, "worst": worst, "best_minus_worst": d, "pairs": pairs,
            "t_p_adjusted": p_adj, "sign_p_adjusted": _bonferroni(d["sign_p"], pairs), "false_alarm": ALPHA}


def _across_b(evs: list[dict], bound: dict[str, float]) -> dict:
    diff = {k: paired([mean_of(ev["all-learned"], k) for ev in evs],
                      [mean_of(ev["all-equal"], k) for ev in evs], bound[k]).as_dict() for k in MEASURES}
    lo = diff["reward"]["ci_low"]
    return {"held": lo is not None and lo > 0, "learned_minus_equal": diff}


def _across_c(evs: list[dict], bound: dict[str, float]) -> dict:
    picks = [best_single(_single(ev)) if _single(ev) else (None, True) for ev in evs]
    best = [None if c is None else c["name"] for c, _ in picks]
    flagged = [f for _, f in picks]
    keep = [i for i, f in enumerate(flagged) if not f]
    if not keep:
        return {"testable": False, "held": False, "best_per_seed": best, "flagged_per_seed": flagged,
                "seeds_used": 0}
    diff = {k: paired([mean_of(evs[i]["all-learned"], k) for i in keep],
                      [mean_of(picks[i][0], k) for i in keep], bound[k]).as_dict() for k in MEASURES}
    margin = MARGIN * float(np.mean([mean_of(picks[i][0], "reward") for i in keep]))
    lo = diff["reward"]["ci_low"]
    return {"testable": True, "held": lo is not None and lo >= -margin, "best_per_seed": best,
            "flagged_per_seed": flagged, "seeds_used": len(keep), "margin": margin, "learned_minus_best": diff}


def _across_d(per_seed: list[dict]) -> dict:
    agree, chance = [s["agreement"] for s in per_seed], [s["chance"] for s in per_seed]
    d = paired(agree, chance, 1.0).as_dict()
    return {"held": d["ci_low"] is not None and d["ci_low"] > 0
                    and 2 * sum(s["spread"]["separated"] for s in per_seed) > len(per_seed),
            "agreement": describe(agree, 0.0, 1.0), "chance": describe(chance, 0.0, 1.0),
            "agreement_minus_chance": d, "beats_chance": sum(a > c for a, c in zip(agree, chance)),
            "significant": sum(s["p"] < ALPHA for s in per_seed),
            "separated": sum(s["spread"]["separated"] for s in per_seed),
            "weight_range": describe([s["spread"]["range"] for s in per_seed], 0.0, 1.0)}
