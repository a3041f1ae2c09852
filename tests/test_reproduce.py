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
from dwl_cli.core import stats as claim_stats
from dwl_cli.core.experiments import relearn_stats, with_stats
from dwl_cli.errors import InputError

PNG = b"\x89PNG\r\n\x1a\n"
FIGS = ("fig3-weights.png", "fig4-performance.png", "fig5-evaluation.png", "fig6-relearn.png")
SMALL = ["--practice-runs", "3", "--eval-runs", "3", "--relearn-runs", "2", "--relearn-repeats", "2", "--quiet",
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
    i = lines.index(heading) + 4  # heading, blank, header, ---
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


def test_reproduce_writes_store_figures_report_and_summary(single: dict):
    out, r = single["out"], single["r"]
    assert r.stderr == ""  # --quiet
    assert "claims" in r.stdout and str(out / "report.md") in r.stdout
    for name in ("dwl.h5", *FIGS, "report.md", "summary.json"):
        assert (out / name).is_file(), name
    for name in FIGS:
        assert (out / name).read_bytes()[:8] == PNG
    s = store.read_summary(out / "dwl.h5")
    assert [x.kind for x in s.runs] == ["demonstration"] + ["practice"] * 3
    assert len(store.read_records(out / "dwl.h5", "evaluation")) == 1
    assert len(store.read_records(out / "dwl.h5", "relearn")) == 1


def test_summary_json_holds_the_numbers_and_claims(single: dict):
    summary, out = single["summary"], single["out"]
    assert summary["seeds"] == [0]
    assert summary["settings"] == {"profile": "novice", "track": "paper", "practice_runs": 3, "eval_runs": 3,
                                   "relearn_runs": 2, "relearn_repeats": 2, "rule": "paper",
                                   "bandwidth": "0.15"}
    (res,) = summary["results"]
    assert res["seed"] == 0 and len(res["practice"]) == 3
    claims = res["claims"]
    assert [c["claim"] for c in claims] == ["a", "b", "c", "d"]
    assert all(isinstance(c["held"], bool) and c["text"] and c["numbers"] for c in claims)
    ev, rl = res["evaluation"], res["relearn"]
    names = [c["name"] for c in ev["conditions"]]
    assert names[-2:] == ["all-equal", "all-learned"] and names[0] == "T"
    assert all(c["n"] == 3 for c in ev["conditions"])
    assert rl["runs"] == 2 and rl["n_repeats"] == 2 and sum(rl["mean"]) == pytest.approx(1.0)
    # the numbers are the store's records, and the claims follow from them
    (stored_ev,) = store.read_records(out / "dwl.h5", "evaluation")
    (stored_rl,) = store.read_records(out / "dwl.h5", "relearn")
    assert stored_ev["conditions"] == ev["conditions"]
    assert stored_rl["final_weights"] == rl["final_weights"]
    length = store.read_summary(out / "dwl.h5").track.length
    assert claim_stats.claims(ev, rl, length) == claims
    # claim (d) is exactly the relearn record's agreement
    assert claims[3]["held"] == (rl["ranking_agreement"] >= 0.8)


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


def test_reproduce_again_into_the_same_dir_is_refused(single: dict):
    out = single["out"]
    before = snapshot(out)
    r = dwl("reproduce", "--out", out, *SMALL)
    refused(r, "dwl.h5", "exists already")
    assert snapshot(out) == before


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


def test_seeds_write_one_directory_each_and_count_claims(multi: dict, single: dict):
    out, summary, report = multi["out"], multi["summary"], multi["report"]
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "seed-0", "seed-1", "summary.json"]
    for seed in (0, 1):
        for name in ("dwl.h5", *FIGS):
            assert (out / f"seed-{seed}" / name).is_file()
    assert summary["seeds"] == [0, 1]
    assert [r["dir"] for r in summary["results"]] == [str(out / "seed-0"), str(out / "seed-1")]
    rows = claim_rows(report)
    assert len(rows) == 4
    for i, row in enumerate(rows):
        held = sum(r["claims"][i]["held"] for r in summary["results"])
        assert row[1] == f"{held} of 2 seeds"
    assert "seeds 0, 1." in report and "(mean ± 95% CI over seeds)" in report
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


def _ci(vals: list[float], digits: int) -> str:
    m, h = claim_stats.mean_ci(vals)
    return f"{m:.{digits}f} ± {h:.{digits}f}"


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
            assert success == _ci([c["success_rate"] for c in conds], 2)
            assert dist == _ci([c["distance"]["mean"] for c in conds], 2)
            assert speed == _ci([c["mean_speed"]["mean"] for c in conds], 3)
        else:
            assert success == f"{conds[0]['success_rate']:.2f}" and dist == f"{conds[0]['distance']['mean']:.2f}"
    relearned = table(multi["report"], "## Relearned weights (Fig. 6)")
    sources = list(dict.fromkeys(n for r in res for n in r["relearn"]["sources"]))
    assert len(relearned) == len(sources)
    for name in sources:
        ws = [r["relearn"]["mean"][r["relearn"]["sources"].index(name)] for r in res if name in r["relearn"]["sources"]]
        label = name if len(ws) == 2 else f"{name} (1 of 2 seeds)"
        assert relearned[label][0] == (_ci(ws, 3) if len(ws) == 2 else f"{ws[0]:.3f}")
    # all-equal and all-learned exist in every seed; after only 3 practice runs all-equal completes
    # 3 and 0 of its 3 test runs here (t with 1 degree of freedom: a wide interval)
    assert evaluation["all-equal"][0] == _ci([1.0, 0.0], 2) == "0.50 ± 6.35"


def test_reproduce_never_overwrites_a_previous_report(single: dict, tmp_path: Path):
    out = tmp_path / "results"
    shutil.copytree(single["out"], out)
    before = snapshot(out)
    r = dwl("reproduce", "--out", out, "--seeds", "2", "--practice-runs", "1", "--eval-runs", "2",
            "--relearn-runs", "1", "--relearn-repeats", "1", "--quiet")
    assert r.exit_code == 2
    assert snapshot(out) == before


# ---------------------------------------------------------------- the claims on hand-made records
LENGTH = 10.34


def cond(name: str, sources: list[str], dist: list[float], speed: list[float], weights: str = "equal") -> dict:
    per_run = [{"run": i, "outcome": "success" if d >= LENGTH else "out_of_bounds", "distance": d, "mean_speed": v,
                "reward": 0.0} for i, (d, v) in enumerate(zip(dist, speed))]
    return with_stats({"name": name, "sources": sources, "weights": weights, "per_run": per_run})


def evaluation(learned_dist=(10.34, 10.34, 10.34), learned_speed=(0.46, 0.47, 0.48),
               t=((10.34,) * 3, (0.40, 0.41, 0.42)), a=((5.0, 5.1, 4.9), (0.50, 0.51, 0.52))) -> dict:
    return {"conditions": [
        cond("T", ["T"], *t), cond("A", ["A"], *a),
        cond("all-equal", ["T", "A"], [10.34] * 3, [0.45, 0.46, 0.47]),
        cond("all-learned", ["T", "A"], list(learned_dist), list(learned_speed), "learned"),
    ]}


def relearned(agree: int, of: int) -> dict:
    rows = [[0.6, 0.4]] * agree + [[0.3, 0.7]] * (of - agree)
    return relearn_stats({"sources": ["T", "A"], "final_weights": rows})


def by_claim(ev: dict, rl: dict) -> dict[str, dict]:
    return {c["claim"]: c for c in claim_stats.claims(ev, rl, LENGTH)}


def test_claim_a_sources_unequal():
    c = by_claim(evaluation(), relearned(5, 5))["a"]
    assert c["held"] is True
    assert c["numbers"].startswith("T 0.410 m/s / 10.34 m, A 0.510 m/s / 5.00 m; Welch p")
    same = ((10.34,) * 3, (0.45,) * 3)
    assert by_claim(evaluation(t=same, a=same), relearned(5, 5))["a"]["held"] is False  # constant and equal: p = 1


def test_claim_b_learned_at_least_equal_speed_with_similar_distance():
    b = by_claim(evaluation(), relearned(5, 5))["b"]
    assert b["held"] is True
    assert b["numbers"] == "speed learned - equal = +0.0100 m/s; distance learned - equal = +0.00 m"
    assert by_claim(evaluation(learned_speed=(0.45, 0.46, 0.47)), relearned(5, 5))["b"]["held"] is True  # same speed
    assert by_claim(evaluation(learned_speed=(0.44, 0.45, 0.46)), relearned(5, 5))["b"]["held"] is False  # slower
    # faster but going 0.84 m less far (more than 5% of 10.34 m): not similar distance
    assert by_claim(evaluation(learned_dist=(9.5,) * 3), relearned(5, 5))["b"]["held"] is False
    assert by_claim(evaluation(learned_dist=(9.84,) * 3), relearned(5, 5))["b"]["held"] is True  # 0.50 m < 0.517 m


def test_claim_c_close_to_the_best_single_source():
    # best speed A 0.51: learned 0.47 is 0.04 below, more than 5% (0.0255)
    c = by_claim(evaluation(), relearned(5, 5))["c"]
    assert c["held"] is False
    assert "learned - best (A) = -0.0400 m/s" in c["numbers"] and "learned - best (T) = +0.00 m" in c["numbers"]
    assert by_claim(evaluation(learned_speed=(0.49, 0.50, 0.51)), relearned(5, 5))["c"]["held"] is True


def test_claim_d_ranking_agreement_at_least_80_percent():
    d = by_claim(evaluation(), relearned(4, 5))["d"]
    assert d["held"] is True
    assert d["numbers"].startswith("ranking T>A in 80% of 5 repeats; weights T 0.540±")
    assert by_claim(evaluation(), relearned(7, 10))["d"]["held"] is False
    assert by_claim(evaluation(), relearned(8, 10))["d"]["held"] is True
    assert by_claim(evaluation(), relearned(1, 1))["d"]["held"] is True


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
