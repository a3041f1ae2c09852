"""`dwl reproduce`: the whole Section V in one command (store, figures, report.md, summary.json) and its claims."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest
from helpers import dwl, refused

from dwl_cli import store
from dwl_cli.app import reproduce as rp
from dwl_cli.app.settings import ReproduceSettings
from dwl_cli.app.plot import practice_history
from dwl_cli.experiments import claims as claim_mod
from dwl_cli.experiments import stats as claim_stats
from dwl_cli.experiments.evaluation import relearn_stats, with_stats
from dwl_cli.errors import InputError

PNG = b"\x89PNG\r\n\x1a\n"
FIGS = ("fig3-weights.png", "fig4-performance.png", "fig5-evaluation.png", "fig6-relearn.png")
SMALL = ["--practice-runs", "3", "--evaluate-runs", "3", "--relearn-runs", "2", "--relearn-repeats", "2", "--quiet",
         "--bandwidth", "0.15"]  # the numbers pinned below are at h = 0.15 (test_parallel reproduces at auto)
T975_2 = 4.302652729749462  # t(0.975, 2 degrees of freedom)




def snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def claim_rows(report: str) -> list[list[str]]:
    rows = [line for line in report.splitlines() if re.match(r"\| \([abcd]\) ", line)]
    return [[c.strip() for c in line.strip("|").split("|")] for line in rows]


def table(report: str, heading: str) -> dict[str, list[str]]:
    """The rows of the table after ``heading``, keyed by their first cell."""
    lines = report.splitlines()
    i = lines.index(heading)
    while not lines[i].startswith("|"):  # heading, blank, "From seed ...", blank
        i += 1
    i += 2  # header, ---
    out = {}
    while i < len(lines) and lines[i].startswith("|"):
        cells = [c.strip() for c in lines[i].strip("|").split("|")]
        out[cells[0]] = cells[1:]
        i += 1
    return out


# ---------------------------------------------------------------- one seed
@pytest.fixture(scope="module")
def single(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("rep") / "results"
    r = dwl("reproduce", "--out", out, *SMALL)
    assert r.exit_code == 0, (r.stderr, r.exception)
    return {"out": out, "r": r, "summary": json.loads((out / "summary.json").read_text()),
            "report": (out / "report.md").read_text()}


@pytest.mark.slow
def test_reproduce_writes_store_figures_report_and_summary(single: dict):
    out, r = single["out"], single["r"]
    assert r.stderr == ""  # --quiet
    assert "claims" in r.stdout and str(out / "report.md") in r.stdout
    assert (out / "store").is_dir()
    for name in (*FIGS, "report.md", "summary.json"):
        assert (out / name).is_file(), name
    for name in FIGS:
        assert (out / name).read_bytes()[:8] == PNG
    s = store.read_summary(out / "store")
    assert [x.kind for x in s.runs] == ["demonstration"] + ["practice"] * 3
    assert len(store.read_records(out / "store", "evaluation")) == 1
    assert len(store.read_records(out / "store", "relearn")) == 1


@pytest.mark.slow
def test_summary_json_holds_the_numbers_and_claims(single: dict):
    summary, out = single["summary"], single["out"]
    assert summary["seeds"] == [0]
    assert summary["settings"] == {"profile": "novice", "track": "paper", "practice_runs": 3, "eval_runs": 3,
                                   "relearn_runs": 2, "relearn_repeats": 2, "rule": "paper", "error_bars": "std",
                                   "bandwidth": "0.15", "scenario": "paper",
                                   "rules": ["paper", "softmax-mean"],
                                   "teachers": ["expert", "novice", "sloppy"], "good_teacher": "expert",
                                   "scenario_eval_runs": 50, "select": None, "gamma": None, "methods": [], "force_methods": False}
    (res,) = summary["results"]
    assert res["seed"] == 0 and len(res["practice"]) == 3
    claims = res["claims"]
    assert [c["claim"] for c in claims] == ["a", "b", "c", "d"]
    assert all(isinstance(c["held"], bool) and c["text"] and c["numbers"] and c["stats"] for c in claims)
    ev, rl = res["evaluation"], res["relearn"]
    names = [c["name"] for c in ev["conditions"]]
    assert names[-2:] == ["all-equal", "all-learned"] and names[0] == "T"
    assert all(c["n"] == 3 for c in ev["conditions"])
    assert rl["runs"] == 2 and rl["n_repeats"] == 2 and sum(rl["mean"]) == pytest.approx(1.0)
    # the numbers are the store's records, and the claims follow from them
    (stored_ev,) = store.read_records(out / "store", "evaluation")
    (stored_rl,) = store.read_records(out / "store", "relearn")
    assert stored_ev["conditions"] == ev["conditions"]
    assert stored_rl["final_weights"] == rl["final_weights"]
    s = store.read_summary(out / "store")
    assert (res["track_length"], res["v_max"]) == (s.track.length, s.robot.v_max)
    assert claim_mod.claims(ev, rl, s.track.length, s.robot.v_max) == claims
    # claim (d) is the relearn record's agreement against its chance level (m = 3 sources, R = 2 repeats: 7/12)
    d = claims[3]["stats"]
    assert d["agreement"] == rl["ranking_agreement"] and (d["m"], d["repeats"]) == (len(rl["sources"]), 2)
    assert d["chance"] == pytest.approx(claim_stats.ranking_chance_level(d["m"], 2))
    assert claims[3]["held"] == (d["p"] < 0.05 and d["spread"]["separated"])


@pytest.mark.slow
def test_report_has_the_claims_and_tables(single: dict):
    report, res = single["report"], single["summary"]["results"][0]
    assert report.startswith("# dwl reproduce: Argall, Browning & Veloso (ICRA 2009), Section V")
    rows = claim_rows(report)
    assert [row[0][:3] for row in rows] == ["(a)", "(b)", "(c)", "(d)"]
    for row, c in zip(rows, res["claims"]):
        assert row[1] == ("yes" if c["held"] else "no")
        assert row[2] == c["numbers"]
    evaluation = table(report, "## Evaluation (Fig. 5)")
    assert list(evaluation) == [c["name"] for c in res["evaluation"]["conditions"]]
    for c in res["evaluation"]["conditions"]:
        success, dist, _, speed, _ = evaluation[c["name"]]
        assert success == f"{c['success_rate']:.2f}"
        assert dist == f"{c['distance']['mean']:.2f}" and speed == f"{c['mean_speed']['mean']:.3f}"
    relearned = table(report, "## Relearned weights (Fig. 6)")
    assert list(relearned) == res["relearn"]["sources"]
    for name, m in zip(res["relearn"]["sources"], res["relearn"]["mean"]):
        assert relearned[name][0] == f"{m:.3f}"
    assert "## Practice (Figs. 3 and 4)" in report
    for name in FIGS:
        assert f"]({name})" in report


@pytest.mark.slow
def test_summary_and_report_carry_the_statistics(single: dict):
    """Per seed (paired over the shared runs) and across seeds: n, mean, ci_low, ci_high, p values, chance, spread."""
    summary, report = single["summary"], single["report"]
    (res,) = summary["results"]
    a, b, c, d = (x["stats"] for x in res["claims"])
    assert a["unit"] == b["unit"] == c["unit"] == "runs" and d["unit"] == "repeats"
    for diff in (*b["learned_minus_equal"].values(), *c["learned_minus_best"].values(), a["best_minus_worst"]):
        assert set(diff) >= {"n", "mean", "ci_low", "ci_high", "t_p", "sign_p"} and diff["n"] == 3
        assert diff["ci_low"] <= diff["mean"] <= diff["ci_high"]
    assert set(b["learned_minus_equal"]) == {"reward", "mean_speed", "distance", "success"}
    for k, hi in (("reward", 1.0), ("success", 1.0), ("distance", res["track_length"]), ("mean_speed", res["v_max"])):
        assert -hi <= b["learned_minus_equal"][k]["ci_low"] and b["learned_minus_equal"][k]["ci_high"] <= hi
    assert a["pairs"] == math.comb(len(a["per_source"]), 2) and a["false_alarm"] == 0.05
    for src in a["per_source"].values():
        assert 0.0 <= src["success_ci"][0] <= src["success_rate"] <= src["success_ci"][1] <= 1.0
    # the best single source completes at least once, or the comparison is flagged
    ev = {x["name"]: x for x in res["evaluation"]["conditions"]}
    assert ev[c["best"]]["success_rate"] > 0 or c["flagged"]
    assert 1 / math.factorial(d["m"]) <= d["chance"] <= 1.0 and 0.0 <= d["p"] <= 1.0
    assert {"range", "adjacent", "separated"} <= set(d["spread"])
    stats = summary["statistics"]
    assert stats["seeds"] == [0] and stats["n"] == 1
    for name in "abcd":
        assert stats[name]["held"] is None  # no test across one seed
        assert stats[name]["held_per_seed"] == int(res["claims"]["abcd".index(name)]["held"])
    # report.md says which seed each table comes from, and what the tests and the bars are
    assert report.count("From seed 0") >= 7
    for fragment in ("paired over its test runs", "95% CI", "Bonferroni", "chance (m, R)", "adjacent separated",
                     "property of the scripted advisor, not a finding", "confirm_min",
                     "Error bars: mean ± 1 standard deviation."):
        assert fragment in report, fragment


def test_practice_axis_counts_practice_runs_not_store_ids(single: dict):
    history = practice_history(single["out"] / "store")
    assert [h["run"] for h in history] == [1, 2, 3]  # store run 1 is the demonstration
    assert [h["run_id"] for h in history] == [2, 3, 4]
    assert "at practice run" in single["report"]


@pytest.mark.slow
def test_error_bars_option_reaches_the_settings_and_report(tmp_path: Path):
    out = tmp_path / "var"
    r = dwl("reproduce", "--out", out, "--error-bars", "var", "--practice-runs", "1", "--evaluate-runs", "2",
            "--relearn-runs", "1", "--relearn-repeats", "1", "--quiet")
    assert r.exit_code == 0, (r.stderr, r.exception)
    assert json.loads((out / "summary.json").read_text())["settings"]["error_bars"] == "var"
    assert "Error bars: mean ± variance (the paper's bars)." in (out / "report.md").read_text()
    refused(dwl("reproduce", "--out", tmp_path / "bad", "--error-bars", "sem", *SMALL), "--error-bars", "sem")
    assert not (tmp_path / "bad").exists()
    with pytest.raises(InputError, match="--error-bars: expected one of std, ci, var"):
        rp.reproduce(tmp_path / "bad2", ReproduceSettings(error_bars="sem"))
    assert not (tmp_path / "bad2").exists()


def test_reproduce_again_into_the_same_dir_is_refused(single: dict):
    out = single["out"]
    before = snapshot(out)
    r = dwl("reproduce", "--out", out, *SMALL)
    refused(r, str(out / "store"), "exists already")
    assert snapshot(out) == before


@pytest.mark.slow
def test_reproduce_force_replaces_the_experiment_and_nothing_but_a_dwl_store(single: dict, tmp_path: Path):
    out = tmp_path / "again"
    shutil.copytree(single["out"], out)
    (out / "fig3-weights.png").write_bytes(b"an old figure")
    (out / "store" / "tmp" / "left-by-the-old-store").write_text("x")
    r = dwl("reproduce", "--out", out, *SMALL, "--force")
    assert r.exit_code == 0, (r.stderr, r.exception)
    def numbers(d: Path) -> dict:
        summary = json.loads((d / "summary.json").read_text())
        return {**summary, "results": [{**r, "dir": None} for r in summary["results"]]}

    assert numbers(out) == numbers(single["out"])  # the same seed, anew
    assert (out / "report.md").read_text() == single["report"]
    assert (out / "fig3-weights.png").read_bytes().startswith(b"\x89PNG")
    assert not (out / "store" / "tmp" / "left-by-the-old-store").exists()  # the old store went, whole
    assert store.read_summary(out / "store").runs == store.read_summary(single["out"] / "store").runs
    # --force deletes only a dwl store: another file under the store's name is refused, and kept
    for mine in ("a file", "a directory"):
        other = tmp_path / f"other {mine}"
        other.mkdir()
        notes = other / "store" if mine == "a file" else other / "store" / "notes.txt"
        notes.parent.mkdir(exist_ok=True)
        notes.write_text("my notes, not a store")
        (other / "report.md").write_text("my report")
        refused(dwl("reproduce", "--out", other, *SMALL, "--force"), str(other / "store"), "not a dwl store")
        assert notes.read_text() == "my notes, not a store"
        assert (other / "report.md").read_text() == "my report"


def test_reproduce_refuses_a_file_and_zero_seeds(tmp_path: Path):
    f = tmp_path / "results"
    f.write_text("not a directory")
    refused(dwl("reproduce", "--out", f, *SMALL), "--out", "is a file")
    assert f.read_text() == "not a directory"
    refused(dwl("reproduce", "--out", tmp_path / "new", "--seeds", "0", *SMALL), "--seeds", "got 0")
    assert not (tmp_path / "new").exists()


# ---------------------------------------------------------------- several seeds
@pytest.fixture(scope="module")
def multi(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("rep2") / "results"
    r = dwl("reproduce", "--out", out, "--seeds", "2", *SMALL)
    assert r.exit_code == 0, (r.stderr, r.exception)
    return {"out": out, "r": r, "summary": json.loads((out / "summary.json").read_text()),
            "report": (out / "report.md").read_text()}


def _reproduce_alone(out: Path, seed: str) -> Path:
    r = dwl("reproduce", "--out", out, "--seed", seed, *SMALL)
    assert r.exit_code == 0, (r.stderr, r.exception)
    return out / "summary.json"


@pytest.mark.slow
def test_seeds_write_one_directory_each_and_count_claims(multi: dict, single: dict):
    out, summary, report = multi["out"], multi["summary"], multi["report"]
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "seed-0", "seed-1", "summary.json"]
    for seed in (0, 1):
        assert (out / f"seed-{seed}" / "store").is_dir()
        for name in FIGS:
            assert (out / f"seed-{seed}" / name).is_file()
    assert summary["seeds"] == [0, 1]
    assert [r["dir"] for r in summary["results"]] == [str(out / "seed-0"), str(out / "seed-1")]
    rows = claim_rows(report)
    assert len(rows) == 4
    for i, row in enumerate(rows):
        held = sum(r["claims"][i]["held"] for r in summary["results"])
        across = summary["statistics"]["abcd"[i]]
        assert row[1] == ("yes" if across["held"] else "no") and row[2] == f"{held} of 2 seeds"
        assert across["held_per_seed"] == held
    assert "seeds 0, 1 (2 seeds)." in report and "(mean [95% CI] over seeds)" in report
    assert "From seeds 0, 1 (2 seeds), paired over seeds." in report
    # across seeds: paired over the two seeds' means
    st = summary["statistics"]
    assert st["seeds"] == [0, 1] and st["n"] == 2
    diff = st["b"]["learned_minus_equal"]["reward"]
    per_seed = [claim_mod.mean_of({c["name"]: c for c in r["evaluation"]["conditions"]}["all-learned"], "reward")
                - claim_mod.mean_of({c["name"]: c for c in r["evaluation"]["conditions"]}["all-equal"], "reward")
                for r in summary["results"]]
    assert diff["n"] == 2 and diff["mean"] == pytest.approx(sum(per_seed) / 2)
    assert -1.0 <= diff["ci_low"] <= diff["ci_high"] <= 1.0
    assert st["d"]["beats_chance"] == sum(r["claims"][3]["stats"]["agreement"] > r["claims"][3]["stats"]["chance"]
                                          for r in summary["results"])
    assert "](seed-0/fig3-weights.png)" in report
    # seed 0 of several seeds is the one-seed reproduction, number for number; seed 1 is another experiment
    one, first, second = single["summary"]["results"][0], summary["results"][0], summary["results"][1]
    assert first["evaluation"]["conditions"] == one["evaluation"]["conditions"]
    assert first["relearn"]["final_weights"] == one["relearn"]["final_weights"]
    assert first["claims"] == one["claims"]
    assert second["practice"] != first["practice"]
    # seeds 0 and 1 stepped together: seed 1 too is its one-seed reproduction (a shared batch changes nothing)
    alone = json.loads(_reproduce_alone(out.parent / "seed1-alone", "1").read_text())["results"][0]
    assert second["evaluation"]["conditions"] == alone["evaluation"]["conditions"]
    assert second["relearn"]["final_weights"] == alone["relearn"]["final_weights"]
    assert second["relearn"]["rewards"] == alone["relearn"]["rewards"]
    # the CLI's table counts the same
    assert f"{sum(r['claims'][0]['held'] for r in summary['results'])}/2" in multi["r"].stdout


def _ci(vals: list[float], digits: int, low: float = -math.inf, high: float = math.inf) -> str:
    return claim_stats.with_interval(claim_stats.describe(vals, low, high), digits)  # its interval, or its count


@pytest.mark.slow
def test_multi_seed_tables_match_conditions_and_sources_by_name(multi: dict):
    """Seeds can end with different sources: rows pair conditions and sources by name.

    (Since issue 13's teacher fix both seeds here end with T,A, so the "1 of 2 seeds" rows are not exercised.)
    """
    res = multi["summary"]["results"]
    evaluation = table(multi["report"], "## Evaluation (Fig. 5)")
    names = list(dict.fromkeys(c["name"] for r in res for c in r["evaluation"]["conditions"]))
    assert len(evaluation) == len(names)
    for name in names:
        conds = [c for r in res for c in r["evaluation"]["conditions"] if c["name"] == name]
        label = name if len(conds) == 2 else f"{name} (1 of 2 seeds)"
        success, dist, dist_var, speed, _ = evaluation[label]
        if len(conds) == 2:
            assert success == _ci([c["success_rate"] for c in conds], 2, 0, 1)
            assert dist == _ci([c["distance"]["mean"] for c in conds], 2, 0, 10.34)
            assert speed == _ci([c["mean_speed"]["mean"] for c in conds], 3, 0, 1.0)
        else:
            assert success == f"{conds[0]['success_rate']:.2f}" and dist == f"{conds[0]['distance']['mean']:.2f}"
    relearned = table(multi["report"], "## Relearned weights (Fig. 6)")
    sources = list(dict.fromkeys(n for r in res for n in r["relearn"]["sources"]))
    assert len(relearned) == len(sources)
    for name in sources:
        ws = [r["relearn"]["mean"][r["relearn"]["sources"].index(name)] for r in res if name in r["relearn"]["sources"]]
        label = name if len(ws) == 2 else f"{name} (1 of 2 seeds)"
        assert relearned[label][0] == (_ci(ws, 3, 0, 1) if len(ws) == 2 else f"{ws[0]:.3f}")
    # all-equal and all-learned exist in every seed; after only 3 practice runs all-equal completes
    # 3 and 0 of its 3 test runs here (t with 1 degree of freedom: 0.50 ± 6.35, kept inside [0, 1])
    assert evaluation["all-equal"][0] == _ci([1.0, 0.0], 2, 0, 1) == "0.50 [0.00, 1.00]"


def test_reproduce_never_overwrites_a_previous_report(single: dict, tmp_path: Path):
    out = tmp_path / "results"
    shutil.copytree(single["out"], out)
    before = snapshot(out)
    r = dwl("reproduce", "--out", out, "--seeds", "2", "--practice-runs", "1", "--evaluate-runs", "2",
            "--relearn-runs", "1", "--relearn-repeats", "1", "--quiet")
    assert r.exit_code == 2
    assert snapshot(out) == before


# ---------------------------------------------------------------- the claims on hand-made records
LENGTH = 10.34
V_MAX = 1.0


def cond(name: str, sources: list[str], rewards: list[float], success: list[bool] | None = None,
         weights: str = "equal") -> dict:
    """A condition whose runs have the given rewards (distance and speed made to match: r = 0.5 d/L + 0.5 v)."""
    success = success if success is not None else [True] * len(rewards)
    per_run = []
    for i, (r, ok) in enumerate(zip(rewards, success)):
        d = LENGTH if ok else 0.5 * LENGTH
        v = 2 * r - d / LENGTH
        per_run.append({"run": i, "outcome": "success" if ok else "out_of_bounds", "distance": d, "mean_speed": v,
                        "reward": r})
    return with_stats({"name": name, "sources": sources, "weights": weights, "per_run": per_run})


def evaluation(t=(0.90, 0.91, 0.95), a=(0.50, 0.50, 0.52), equal=(0.80, 0.80, 0.80), learned=(0.81, 0.82, 0.83),
               t_ok=None, a_ok=None, c=None) -> dict:
    conds = [cond("T", ["T"], list(t), t_ok), cond("A", ["A"], list(a), a_ok)]
    if c is not None:
        conds.append(cond("C", ["C"], list(c)))
    return {"conditions": conds + [cond("all-equal", ["T", "A"], list(equal)),
                                   cond("all-learned", ["T", "A"], list(learned), weights="learned")]}


def relearned(agree: int, of: int) -> dict:
    rows = [[0.6, 0.4]] * agree + [[0.3, 0.7]] * (of - agree)
    return relearn_stats({"sources": ["T", "A"], "final_weights": rows})


def by_claim(ev: dict, rl: dict) -> dict[str, dict]:
    return {c["claim"]: c for c in claim_mod.claims(ev, rl, LENGTH, V_MAX)}


def _t_ci(d: list[float], df_t: float) -> tuple[float, float, float]:
    """Mean and the ends of the 95% t interval of ``d``, by hand (df_t: the t quantile)."""
    n, m = len(d), sum(d) / len(d)
    s = math.sqrt(sum((x - m) ** 2 for x in d) / (n - 1))
    return m, m - df_t * s / math.sqrt(n), m + df_t * s / math.sqrt(n)


def test_claim_a_best_minus_worst_paired_over_runs_with_bonferroni():
    a = by_claim(evaluation(), relearned(5, 5))["a"]
    st = a["stats"]
    assert (st["best"], st["worst"], st["pairs"]) == ("T", "A", 1)
    m, lo, hi = _t_ci([0.40, 0.41, 0.43], T975_2)  # T - A run by run
    d = st["best_minus_worst"]
    assert (d["mean"], d["ci_low"], d["ci_high"]) == (pytest.approx(m), pytest.approx(lo), pytest.approx(hi))
    assert a["held"] is True and st["t_p_adjusted"] == d["t_p"] < 0.05
    # three sources: three pairs, p multiplied by 3 (the worst pair is picked by the data)
    three = by_claim(evaluation(c=(0.7, 0.7, 0.71)), relearned(5, 5))["a"]["stats"]
    assert three["pairs"] == 3 and three["t_p_adjusted"] == pytest.approx(min(1.0, 3 * three["best_minus_worst"]["t_p"]))
    same = by_claim(evaluation(t=(0.5, 0.6, 0.7), a=(0.5, 0.6, 0.7)), relearned(5, 5))["a"]
    assert same["held"] is False and same["stats"]["best_minus_worst"]["t_p"] == 1.0


def test_claim_b_learned_minus_equal_paired_over_the_shared_runs():
    b = by_claim(evaluation(), relearned(5, 5))["b"]
    d = b["stats"]["learned_minus_equal"]["reward"]
    m, lo, hi = _t_ci([0.01, 0.02, 0.03], T975_2)  # 0.02 ± 4.303 * 0.01 / sqrt 3: the interval holds 0
    assert (d["mean"], d["ci_low"], d["ci_high"]) == (pytest.approx(m), pytest.approx(lo), pytest.approx(hi))
    assert lo < 0 < hi and b["held"] is False
    assert (d["wins"], d["ties"], d["losses"], d["sign_p"]) == (3, 0, 0, 0.25)
    better = by_claim(evaluation(learned=(0.82, 0.82, 0.83)), relearned(5, 5))["b"]
    assert better["stats"]["learned_minus_equal"]["reward"]["ci_low"] == pytest.approx(_t_ci([0.02, 0.02, 0.03], T975_2)[1])
    assert better["held"] is True
    assert better["numbers"].startswith("learned - equal over 3 shared runs: reward +0.023 [+0.009, +0.038]")
    # same success in every run: the success difference is exactly 0, an interval of one point
    s = better["stats"]["learned_minus_equal"]["success"]
    assert (s["mean"], s["ci_low"], s["ci_high"], s["t_p"], s["ties"]) == (0.0, 0.0, 0.0, 1.0, 3)


def test_claim_c_best_single_source_completes_first():
    # A has the higher reward but never completes; T completes 1 of 3: T is the best single source
    ev = evaluation(t=(0.6, 0.6, 0.62), t_ok=[False, False, True], a=(0.7, 0.7, 0.7), a_ok=[False] * 3,
                    learned=(0.85, 0.86, 0.87))
    c = by_claim(ev, relearned(5, 5))["c"]
    assert (c["stats"]["best"], c["stats"]["flagged"]) == ("T", False)
    assert c["stats"]["margin"] == pytest.approx(0.05 * 1.82 / 3)  # 5% of T's mean reward
    assert c["held"] is True  # learned - T: 0.25, 0.26, 0.25
    # no single source completes: the best by reward (A), flagged, and never "close to the best"
    none = by_claim(evaluation(t=(0.6,) * 3, t_ok=[False] * 3, a=(0.7,) * 3, a_ok=[False] * 3, learned=(0.9,) * 3),
                    relearned(5, 5))["c"]
    assert (none["stats"]["best"], none["stats"]["flagged"], none["held"]) == ("A", True, False)
    assert none["numbers"].startswith("no single source completes: compared with the best by reward, A (flagged)")
    # both complete every run: T (reward 0.92) is best; learned 0.82 is 0.10 below, more than 5% of 0.92
    c = by_claim(evaluation(), relearned(5, 5))["c"]
    assert c["stats"]["best"] == "T" and c["held"] is False
    close = by_claim(evaluation(learned=(0.89, 0.90, 0.94)), relearned(5, 5))["c"]
    assert close["held"] is True  # learned - T: -0.01, -0.01, -0.01 > -0.046


def test_claim_d_agreement_against_its_chance_level_and_the_spread():
    d = by_claim(evaluation(), relearned(10, 10))["d"]
    st = d["stats"]
    assert (st["m"], st["repeats"], st["count"]) == (2, 10, 10)
    assert st["chance"] == 0.623046875 and st["p"] == pytest.approx(2 / 2**10)
    assert st["spread"]["range"] == pytest.approx(0.2) and st["spread"]["separated"] is True
    assert d["held"] is True and "chance 62%" in d["numbers"]
    # 8 of 10 with m = 2 is no evidence: P(max >= 8) = 2 (45 + 10 + 1) / 1024 = 0.109
    eight = by_claim(evaluation(), relearned(8, 10))["d"]
    assert eight["stats"]["p"] == pytest.approx(112 / 1024) and eight["held"] is False
    # weights that differ by 0.001 in every repeat are separated (no spread at all), but one that swaps is not
    tiny = relearn_stats({"sources": ["T", "A"], "final_weights": [[0.5005, 0.4995], [0.4995, 0.5005]] * 5})
    t = by_claim(evaluation(), tiny)["d"]["stats"]
    assert t["spread"]["separated"] is False and t["spread"]["range"] == pytest.approx(0.0)


def _seed(seed: int, learned_gain: float) -> dict:
    ev = evaluation(learned=tuple(0.80 + learned_gain for _ in range(3)))
    rl = relearned(10, 10)
    return {"seed": seed, "evaluation": ev, "relearn": rl, "claims": claim_mod.claims(ev, rl, LENGTH, V_MAX),
            "track_length": LENGTH, "v_max": V_MAX}


def test_across_seeds_pairs_the_seeds_means():
    """Four seeds whose learned - equal reward is 0.01, 0.02, 0.03, 0.06: the 4-number paired t by hand."""
    res = [_seed(s, g) for s, g in zip((100, 101, 102, 103), (0.01, 0.02, 0.03, 0.06))]
    st = claim_mod.across_seeds(res)
    assert st["seeds"] == [100, 101, 102, 103] and st["n"] == 4
    b = st["b"]["learned_minus_equal"]["reward"]
    se = math.sqrt(14 / 3) / 2 / 100  # the differences 1, 2, 3, 6 of test_stats, scaled by 1/100
    assert b["mean"] == pytest.approx(0.03) and b["ci_low"] == pytest.approx(0.03 - 3.182446305284263 * se)
    assert b["ci_low"] < 0 and st["b"]["held"] is False  # per seed each gain is a constant: held in every seed
    assert st["b"]["held_per_seed"] == 4
    assert st["a"]["best"] == "T" and st["a"]["pairs"] == 1 and st["a"]["held"] is True
    assert st["c"]["best_per_seed"] == ["T"] * 4 and st["c"]["seeds_used"] == 4
    d = st["d"]
    assert d["beats_chance"] == 4 and d["significant"] == 4 and d["separated"] == 4 and d["held"] is True
    assert d["agreement_minus_chance"]["mean"] == pytest.approx(1 - 0.623046875)
    one = claim_mod.across_seeds(res[:1])
    assert all(one[k]["held"] is None for k in "abcd")  # no test across one seed


def test_mean_ci_hand_worked():
    m, h = claim_stats.mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0
    assert h == pytest.approx(T975_2 * 1.0 / math.sqrt(3), rel=1e-12)  # sample std 1
    assert h == pytest.approx(2.48413771, rel=1e-8)
    assert claim_stats.mean_ci([5.0]) == (5.0, 0.0)
    m, h = claim_stats.mean_ci([0.0, 0.0, 0.0, 0.0])
    assert (m, h) == (0.0, 0.0)


def test_library_reproduce_refuses_zero_seeds(tmp_path: Path):
    with pytest.raises(InputError, match="--seeds"):
        rp.reproduce(tmp_path / "r", seeds=0)
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_dwl_plot_error_bars_option(single: dict, tmp_path: Path):
    path = single["out"] / "store"
    before = snapshot(single["out"])
    r = dwl("plot", "--store", path, "--figure", "evaluation", "--error-bars", "ci", "--out", tmp_path / "e.png", "--json")
    assert r.exit_code == 0, (r.stderr, r.exception)
    assert json.loads(r.stdout) == {"figure": "evaluation", "run": None, "record": None, "error_bars": "ci",
                                    "out": str(tmp_path / "e.png")}
    assert (tmp_path / "e.png").read_bytes()[:8] == PNG
    refused(dwl("plot", "--store", path, "--figure", "relearn", "--error-bars", "sem", "--out", tmp_path / "r.png"),
            "--error-bars", "sem")
    assert not (tmp_path / "r.png").exists() and snapshot(single["out"]) == before


@pytest.mark.slow
@pytest.mark.parametrize("track", ["paper-mirrored", "chicane"])
def test_reproduce_runs_on_every_shipped_track_with_the_same_defaults(track: str, tmp_path: Path):
    """`dwl reproduce --track NAME` on the other shipped tracks, at the default (cross-validated) bandwidth:
    the novice's demonstration completes, every claim is checked and the report names the track."""
    out = tmp_path / track
    r = dwl("reproduce", "--track", track, "--seed", "100", "--out", out, "--practice-runs", "2", "--evaluate-runs", "2",
            "--relearn-runs", "2", "--relearn-repeats", "2", "--quiet", "--json")
    assert r.exit_code == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    (res,) = summary["results"]
    assert summary["settings"]["track"] == track and summary["settings"]["bandwidth"] == "auto"
    assert res["demo"]["outcome"] == "success" and [c["claim"] for c in res["claims"]] == ["a", "b", "c", "d"]
    assert store.read_summary(out / "store").track.name == track
    assert store.read_summary(out / "store").policy.selection.method == "cv"


@pytest.mark.slow
def test_every_phase_reports_its_progress_and_changes_no_number(single: dict, tmp_path: Path):
    """progress(message) announces each phase and its callback runs monotonically to the phase's total; the
    summary is the one `dwl reproduce` without a watcher wrote (the same settings: SMALL)."""
    phases: list[tuple[str, list[tuple[float, float]]]] = []

    def phase(message: str):
        phases.append((message, []))
        return lambda done, total: phases[-1][1].append((done, total))

    settings = ReproduceSettings(practice_runs=3, evaluate_runs=3, relearn_runs=2, relearn_repeats=2, bandwidth="0.15")
    summary = rp.reproduce(tmp_path / "r", settings, progress=phase)
    assert [m for m, _ in phases] == [
        "seed 0: demonstration (novice)", "seed 0: 3 practice runs",
        "seed 0: evaluation, 5 conditions x 3 runs; relearning, 2 runs x 2 repeats, with each of 2 rules",
        "seed 0: records and figures", "seeds 0: paper scenario, scoring each of 2 rules"]
    for message, calls in phases:
        done = [d for d, _ in calls]
        assert calls and len({t for _, t in calls}) == 1, message
        assert all(a <= b + 1e-12 for a, b in zip(done, done[1:])) and done[-1] == pytest.approx(calls[-1][1]), message

    def numbers(s: dict) -> str:
        return json.dumps([{k: v for k, v in r.items() if k != "dir"} for r in s["results"]], sort_keys=True)

    assert numbers(summary) == numbers(single["summary"])
