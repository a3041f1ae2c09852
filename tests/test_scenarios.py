"""`dwl reproduce --scenario` and the rules' options from the command line (issue 14): what they write,
and the refusals that leave everything untouched."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import dwl, refused, store_bytes

from dwl_cli import store

EXPERT_FILE = Path(__file__).resolve().parents[1] / "teachers" / "expert.toml"
TINY = ["--practice-runs", "2", "--scenario-evaluate-runs", "2", "--evaluate-runs", "2", "--relearn-runs", "2",
        "--relearn-repeats", "2", "--bandwidth", "0.05", "--quiet"]


def ok(r) -> str:
    assert r.exit_code == 0, (r.stderr, r.exception)
    return r.stdout


@pytest.fixture(scope="module")
def benchmarked(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scenarios") / "all"
    ok(dwl("reproduce", "--out", out, "--scenario", "all", "--rules", "paper,softmax-mean", "--seeds", "2", *TINY))
    return out


@pytest.mark.slow
def test_all_scenarios_go_to_summary_rules_and_report(benchmarked: Path):
    s = json.loads((benchmarked / "summary.json").read_text())
    assert list(s["scenarios"]) == ["paper", "teachers", "corrupted", "regional", "complement"] and list(s["rules"]) == ["paper", "softmax-mean"]
    for by_scenario in s["rules"].values():
        assert list(by_scenario) == ["paper", "teachers", "corrupted", "regional", "complement"]
        for st in by_scenario.values():
            assert st["n_seeds"] == 2 and {"rho", "worst_lowest", "best_highest", "d_reward", "d_success", "gap"} <= set(st)
            assert st["d_reward"]["ci_low"] <= st["d_reward"]["mean"] <= st["d_reward"]["ci_high"]
            assert {"d_reward_step", "d_reward_vs_step_equal", "d_success_vs_step_equal"} <= set(st)
            for deployed in (st["deployed_sampled"], st["deployed_greedy"]):  # against the paper's policy, with a TOST
                assert 0 <= deployed["tost_p"] <= 1 and deployed["vs_step_equal"]["n"] == 2
            assert sum(st["rho_values"].values()) == 2  # rho as the seeds at each value
        assert 0 <= by_scenario["paper"]["chance"] <= 1 and "ranking_agreement" in by_scenario["paper"]
    assert s["rules"]["softmax-mean"]["teachers"]["select"] == "run" and s["rules"]["paper"]["teachers"]["select"] == "step"
    gt = s["scenarios"]["teachers"]["ground_truth"]
    assert {"expert", "novice", "sloppy", "equal (step)", "equal (run)"} == set(gt)
    assert sum(g["worst_in"] for n, g in gt.items() if n in ("expert", "novice", "sloppy")) == 2
    seed0 = s["results"][0]["scenarios"]["corrupted"]
    assert seed0["sources"] == ["G", "X"] and seed0["bandwidth"] == 0.05
    assert s["results"][0]["scenarios"]["regional"]["sources"] == ["X", "S"]
    assert s["results"][0]["scenarios"]["complement"]["sources"] == ["A", "B"]
    assert s["scenarios"]["regional"]["ground_truth"]["X"]["runs"] == 2 * 2  # 2 test runs on each of 2 seeds
    assert seed0["rules"]["softmax-mean"]["practice_drivers"][0] in ("G", "X")
    text = (benchmarked / "report.md").read_text()
    for fragment in ("## Which source to trust", "### Scenario `teachers`", "### Scenario `corrupted`",
                     "### Scenario `regional`", "### Scenario `complement`",
                     "| `softmax-mean` | run |", "ranking agreement (chance)", "(the primary baseline)", "TOST p"):
        assert fragment in text
    assert (benchmarked / "seed-0" / "store").is_dir()  # the paper scenario's stores


@pytest.fixture(scope="module")
def weighed(tmp_path_factory) -> Path:
    """``benchmarked`` again with every weighting method of issue 19 beside the rules."""
    out = tmp_path_factory.mktemp("scenarios") / "methods"
    ok(dwl("reproduce", "--out", out, "--scenario", "all", "--rules", "paper,softmax-mean", "--methods", "all",
           "--seeds", "2", *TINY))
    return out


def _without_cost(d):
    if isinstance(d, dict):
        return {k: _without_cost(v) for k, v in d.items() if k != "cost"}
    return [_without_cost(v) for v in d] if isinstance(d, list) else d


@pytest.mark.slow
def test_methods_sit_beside_the_rules_without_changing_a_rules_number(benchmarked: Path, weighed: Path):
    """The methods meet the same demonstrations and test runs: the rules' numbers are the same with or without them."""
    with_m = json.loads((weighed / "summary.json").read_text())
    without = json.loads((benchmarked / "summary.json").read_text())
    assert _without_cost(with_m["rules"]) == without["rules"] and with_m["scenarios"] == without["scenarios"]
    for a, b in zip(with_m["results"], without["results"]):
        for sc in ("paper", "teachers", "corrupted", "regional", "complement"):
            assert _without_cost(a["scenarios"][sc]["rules"]) == b["scenarios"][sc]["rules"]
            assert a["scenarios"][sc]["ground_truth"] == b["scenarios"][sc]["ground_truth"]
    methods = with_m["methods"]
    assert list(methods) == ["uniform", "proportional", "best-single", "leave-one-out", "shapley", "sirius", "noise-em", "dwbc"]
    for name, by_sc in methods.items():
        assert list(by_sc) == ["paper", "teachers", "corrupted", "regional", "complement"], name
        for sc, st in by_sc.items():
            if "skipped" in st:  # dwbc needs a trusted source; regional and complement have none
                assert name == "dwbc" and sc in ("regional", "complement"), (name, sc)
                continue
            assert st["n_seeds"] == 2 and st["select"] == "step" and {"rho", "worst_lowest", "d_reward", "gap"} <= set(st)
    corrupted = methods["best-single"]["corrupted"]
    assert corrupted["oracle"] and corrupted["best_highest"] == 2 and corrupted["cost"]["evaluation_runs"] == 2 * 2
    assert methods["shapley"]["corrupted"]["cost"]["evaluation_runs"] == 3 * 2  # 2^2 - 1 subsets x 2 runs
    assert methods["leave-one-out"]["teachers"]["cost"]["evaluation_runs"] == 4 * 2
    assert methods["noise-em"]["teachers"]["cost"]["evaluation_runs"] == 0
    assert with_m["rules"]["softmax-mean"]["teachers"]["cost"]["practice_runs"] == 2
    assert with_m["rules"]["paper"]["paper"]["cost"]["practice_runs"] == 2 * 2  # relearning: runs x repeats
    # sirius cannot tell teachers apart (one kind): it is proportional there
    seed0 = with_m["results"][0]["scenarios"]
    assert seed0["teachers"]["methods"]["sirius"]["weights"] == seed0["teachers"]["methods"]["proportional"]["weights"]
    assert seed0["corrupted"]["methods"]["dwbc"]["detail"]["trusted"] == "G"
    assert seed0["teachers"]["methods"]["dwbc"]["detail"]["trusted"] == "expert"
    assert seed0["paper"]["methods"]["dwbc"]["detail"]["trusted"] == "T"
    text = (weighed / "report.md").read_text()
    for fragment in ("| `best-single` (oracle) | step |", "| `shapley` | step |", "evaluation runs | seconds |",
                     "(+2 practice runs)", "(the test runs)"):
        assert fragment in text, fragment


@pytest.mark.slow
def test_a_method_without_what_it_needs_is_skipped_in_that_scenario(tmp_path: Path):
    out = tmp_path / "t"
    ok(dwl("reproduce", "--out", out, "--scenario", "teachers", "--teachers", "novice,sloppy", "--rules", "softmax-mean",
           "--methods", "dwbc,uniform", *TINY))
    s = json.loads((out / "summary.json").read_text())
    assert s["methods"]["dwbc"]["teachers"] == {"skipped": "needs a trusted source; this scenario has none", "n_seeds": 1}
    assert "| `dwbc` | skipped: needs a trusted source" in (out / "report.md").read_text()


def test_shapley_on_five_teachers_needs_force(tmp_path: Path):
    fifth = tmp_path / "fifth.toml"
    fifth.write_text(EXPERT_FILE.read_text().replace('name = "expert"', 'name = "fifth"'))
    five = ["--scenario", "teachers", "--teachers", f"expert,novice,sloppy,cautious,{fifth}", "--methods", "shapley"]
    refused(dwl("reproduce", "--out", tmp_path / "r", *five, *TINY), "--methods: shapley takes at most 4 sources",
            "has 5 (--teachers)", "--force-methods")
    assert not (tmp_path / "r").exists()


def test_the_default_rules_are_every_rule_except_for_the_paper_scenario_alone():
    from dwl_cli.app.reproduce import rules_of
    from dwl_cli.app.settings import ReproduceSettings as S
    from dwl_cli.core.rules import RULES

    assert rules_of(S()) == ("paper", "softmax-mean")
    assert rules_of(S(update="exp3-task")) == ("exp3-task", "softmax-mean")
    assert rules_of(S(update="softmax-mean")) == ("softmax-mean",)
    assert rules_of(S(scenario="all")) == rules_of(S(scenario="paper,corrupted")) == tuple(RULES)
    assert rules_of(S(rules="baseline")) == ("baseline",) == rules_of(S(rules=["baseline"]))
    assert rules_of(S(rules="all")) == tuple(RULES)


@pytest.mark.slow
def test_a_scenario_without_paper_writes_no_store(tmp_path: Path):
    out = tmp_path / "c"
    printed = ok(dwl("reproduce", "--out", out, "--scenario", "corrupted", "--rules", "softmax-mean", *TINY, "--json"))
    rows = [json.loads(line) for line in printed.splitlines()]
    assert [(r["scenario"], r["rule"]) for r in rows] == [("corrupted", "softmax-mean")]
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "summary.json"]
    assert "# dwl reproduce: which source to trust" in (out / "report.md").read_text()


@pytest.mark.parametrize("args, words", [
    (["--scenario", "nope"], ["--scenario: expected one of paper, teachers, corrupted, regional, complement, all", "got 'nope'"]),
    (["--rules", "paper,nope"], ["--rules: expected rules among", "got 'nope'"]),
    (["--rules", "paper,paper"], ["--rules: a rule is named twice"]),
    (["--scenario", "teachers", "--teachers", "expert"], ["--teachers:", "at least 2 teacher profiles", "got 1"]),
    (["--scenario", "teachers", "--teachers", "expert,nobody"], ["nobody"]),
    (["--update", "softmax-mean", "--select", "step"], ["--select: the softmax-mean rule credits the source that "
                                                         "drove a whole run", "got step"]),
    (["--select", "segment:0"], ["--select:", "segment:N with 1 <= N <= 2147483647", "segment:0"]),
    (["--gamma", "1.5"], ["--gamma: expected a number in [0, 1)"]),
    (["--scenario", "all", "--teachers", f"expert,{EXPERT_FILE}"], ["--teachers:", "both be source 'expert'"]),
    (["--profile", "nobody"], ["nobody"]),
    (["--methods", "uniform,bogus"], ["--methods: expected methods among uniform", "got 'bogus'"]),
    (["--methods", "uniform,uniform"], ["--methods: a method is named twice"]),
    (["--track", "nowhere"], ["nowhere"]),
])
def test_reproduce_refuses_bad_scenario_input_and_writes_nothing(tmp_path: Path, args: list[str], words: list[str]):
    refused(dwl("reproduce", "--out", tmp_path / "r", *args, *TINY), *words)
    assert not (tmp_path / "r").exists()


def _snapshot(path: Path) -> dict:
    return store_bytes(path)


@pytest.mark.parametrize("cmd, args, words", [
    ("practice", ["--select", "segment:0"], ["--select:", "segment:N with 1 <= N <= 2147483647"]),
    ("practice", ["--update", "nope"], ["--update", "nope"]),
    ("practice", ["--update", "exp3-task", "--select", "segment:30"], ["--select: the exp3-task rule", "got segment:30"]),
    ("relearn-weights", ["--select", "walk"], ["--select: expected step, segment:N (N >= 1 steps) or run, got 'walk'"]),
    ("relearn-weights", ["--update", "softmax-mean", "--gamma", "-1"], ["--gamma:"]),
    ("evaluate", ["--select", "segment:0"], ["--select:", "segment:N with 1 <= N <= 2147483647"]),
])
def test_store_commands_refuse_a_bad_selection_and_leave_the_store(practiced: Path, copy_store, cmd, args, words):
    path = copy_store(practiced)
    before = _snapshot(path)
    refused(dwl(cmd, "--store", path, *args), *words)
    assert _snapshot(path) == before


@pytest.mark.slow  # its contract: test_contracts (faster, every rule / format)
def test_practice_with_the_recommended_rule_holds_a_source_per_run_and_checks(demonstrated: Path, copy_store):
    path = copy_store(demonstrated)
    out = ok(dwl("practice", "--store", path, "--runs", "3", "--advisor", "none", "--update", "softmax-mean", "--json"))
    assert len(out.splitlines()) == 3
    s = store.read_summary(path)
    runs = [r for r in s.runs if r.kind == "practice"]
    assert [r.extra["select"] for r in runs] == ["run"] * 3 and all(r.extra["driver"] == "T" for r in runs)
    assert runs[0].extra["rule"] == "softmax-mean" and runs[0].extra["eta"] == "30.0" and runs[0].extra["gamma"] == "0.3"
    trace = store.read_run(path, runs[-1].run_id)
    assert (trace.chosen == trace.chosen[0]).all()
    ok(dwl("check", "--store", path))  # the updates, recomputed from the stored traces, agree
    assert "weights last adapted: rule softmax-mean, eta 30.0, select run, gamma 0.3" in ok(dwl("info", "--store", path))
    learned = json.loads(ok(dwl("info", "--store", path, "--json")))["learning"]
    assert (learned["rule"], learned["select"], learned["from"]) == ("softmax-mean", "run", f"practice run {runs[-1].run_id}")
    ok(dwl("evaluate", "--store", path, "--runs", "2", "--json"))
    assert store.read_records(path, "evaluation")[-1]["select"] == "run"  # deployed as learned


def test_relearn_with_a_run_rule_records_its_selection(practiced: Path, copy_store):
    path = copy_store(practiced)
    ok(dwl("relearn-weights", "--store", path, "--runs", "3", "--repeats", "2", "--update", "exp3-task", "--json"))
    rec = store.read_records(path, "relearn")[-1]
    assert (rec["rule"], rec["select"], rec["gamma"], rec["eta"]) == ("exp3-task", "run", 0.3, 2.0)
    ok(dwl("evaluate", "--store", path, "--runs", "2", "--json"))
    assert store.read_records(path, "evaluation")[-1]["select"] == "step"  # not saved: the practice's selection
    ok(dwl("relearn-weights", "--store", path, "--runs", "3", "--repeats", "2", "--update", "softmax-mean", "--save",
           "--json"))
    ok(dwl("evaluate", "--store", path, "--runs", "2", "--json"))
    assert store.read_records(path, "evaluation")[-1]["select"] == "run"  # saved: deployed as relearned
    assert "softmax-mean" in json.loads(ok(dwl("info", "--store", path, "--json")))["learning"]["text"]


@pytest.mark.slow  # its contract: test_contracts (faster, every rule / format)
def test_exp3_task_practice_records_its_draw_and_checks(demonstrated: Path, copy_store):
    path = copy_store(demonstrated)
    ok(dwl("practice", "--store", path, "--runs", "3", "--advisor", "scripted", "--update", "exp3-task", "-q"))
    runs = [r for r in store.read_summary(path).runs if r.kind == "practice"]
    q = json.loads(runs[-1].extra["q"])
    assert len(q) == len(store.read_run(path, runs[-1].run_id).source_names) and abs(sum(q) - 1) < 1e-12
    ok(dwl("check", "--store", path))


def test_the_help_says_each_rules_own_defaults():
    text = " ".join(ok(dwl("practice", "--help")).replace("│", " ").split())
    assert "30 for softmax-mean" in text and "run for softmax-mean" in text and "0.3 for softmax-mean" in text
    text = " ".join(ok(dwl("reproduce", "--help")).replace("│", " ").split())
    assert "the --update rule and the recommended softmax-mean" in text
