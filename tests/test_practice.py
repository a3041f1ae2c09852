"""The practice loop (Fig. 1), the human-in-the-loop advise path, and traces that explain themselves."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, json_lines, store_bytes

from dwl_cli import store
from dwl_cli.app.check import recomputed_log_weights
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.files.loaders import load_track

ROOT = Path(__file__).resolve().parents[1]




@pytest.fixture(scope="module")
def practised(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("p") / "store"
    assert dwl("demonstrate", "--store", path, "--seed", "4").exit_code == 0
    r = dwl("practice", "--store", path, "--runs", "4", "--seed", "4", "--json")
    assert r.exit_code == 0, r.stderr
    return path


@pytest.mark.slow
def test_practice_prints_one_json_line_per_run(practised: Path):
    s = store.read_summary(practised)
    practice = [r for r in s.runs if r.kind == "practice"]
    assert [r.run_id for r in practice] == [2, 3, 4, 5]
    assert {x.name for x in s.sources} >= {"T", "A"}
    for src in s.sources:
        if src.name != "T":
            assert src.introduced_run in (2, 3, 4, 5)


@pytest.mark.slow
def test_practice_continues_numbering_and_json_is_clean(tmp_path: Path):
    path = tmp_path / "s.h5"
    dwl("demonstrate", "--store", path, "--seed", "1")
    r1 = dwl("practice", "--store", path, "--runs", "2", "--seed", "1", "--json")
    r2 = dwl("practice", "--store", path, "--runs", "1", "--seed", "1", "--json")
    rows = json_lines(r1.stdout) + json_lines(r2.stdout)
    assert [row["run"] for row in rows] == [2, 3, 4]
    for row in rows:
        assert set(row) == {"run", "outcome", "steps", "distance", "mean_speed", "reward", "weights", "share", "new_points"}
        assert sum(row["weights"].values()) == pytest.approx(1.0)
        assert sum(row["share"].values()) == pytest.approx(1.0)


@pytest.mark.slow
def test_weight_update_recomputed_from_the_stored_trace(practised: Path):
    s = store.read_summary(practised)
    previous = []
    for run in (r for r in s.runs if r.kind == "practice"):
        t = store.read_run(practised, run.run_id)
        k = t.episode.steps
        assert t.chosen.shape == (k,) and t.p.shape == (k, len(t.source_names))
        assert np.allclose(t.p.sum(axis=1), 1.0)
        assert t.episode.pose.shape == (k, 3) and t.episode.speed.shape == (k,)
        again = recomputed_log_weights(t, previous)  # the update dwl check recomputes, from the trace alone
        np.testing.assert_allclose(again, t.log_weights_after, rtol=0, atol=1e-12)
        previous.append(run.history_entry())
    # the store's weights are the last run's, plus entry weights of sources introduced by it
    last = store.read_run(practised, s.runs[-1].run_id)
    for name, lw in zip(last.source_names, last.log_weights_after):
        assert s.log_weights[name] == pytest.approx(lw)


@pytest.mark.slow
def test_same_seed_same_practice(tmp_path: Path):
    out = []
    for name in ("a.h5", "b.h5"):
        dwl("demonstrate", "--store", tmp_path / name, "--seed", "2")
        out.append(dwl("practice", "--store", tmp_path / name, "--runs", "2", "--seed", "2", "--json").stdout)
    assert out[0] == out[1]


@pytest.mark.parametrize("rule", ["baseline", "normalized"])
@pytest.mark.slow
def test_other_rules_run_and_are_recorded(tmp_path: Path, rule: str):
    path = tmp_path / "s.h5"
    dwl("demonstrate", "--store", path)
    r = dwl("practice", "--store", path, "--runs", "2", "--update", rule, "--json")
    assert r.exit_code == 0, r.stderr
    assert store.read_run(path, 2).extra["rule"] == rule


def test_human_in_the_loop_advise_from_file(tmp_path: Path):
    path = tmp_path / "h.h5"
    dwl("demonstrate", "--store", path)
    r = dwl("practice", "--store", path, "--runs", "1", "--advisor", "none", "--json")
    assert r.exit_code == 0 and json_lines(r.stdout)[0]["new_points"] == {}
    assert [x.name for x in store.read_summary(path).sources] == ["T"]
    r = dwl("advise", "--store", path, "--run", "2", "--file", ROOT / "teachers/example-advice.json", "--json")
    assert r.exit_code == 0, r.stderr
    row = json.loads(r.stdout)
    advice = json.loads((ROOT / "teachers/example-advice.json").read_text())
    n_confirm = sum(e["end"] - e["start"] for e in advice if e.get("confirm"))
    n_advice = sum(e["end"] - e["start"] for e in advice if "operator" in e)
    assert row["new_points"] == {"C": n_confirm, "A": n_advice}
    s = store.read_summary(path)
    assert {x.name: x.n_points for x in s.sources if x.name != "T"} == {"C": n_confirm, "A": n_advice}
    # confirmed points are the executed (z, a) of the stretch
    trace = store.read_run(path, 2)
    obs_c, act_c = store.read_points(path, "C")
    first = next(e for e in advice if e.get("confirm"))
    np.testing.assert_array_equal(obs_c[: first["end"] - first["start"]], trace.episode.obs[first["start"]:first["end"]])
    # advising the same run twice would add its data twice: refused, store untouched
    before = store_bytes(path)
    r = dwl("advise", "--store", path, "--run", "2", "--advisor", "scripted")
    assert r.exit_code == 2 and "already has feedback" in r.stderr
    assert store_bytes(path) == before


def test_advise_with_scripted_advisor(unadvised: Path):
    path = unadvised
    r = dwl("advise", "--store", path, "--run", "2", "--advisor", "scripted", "--json")
    assert r.exit_code == 0, r.stderr
    assert sum(json.loads(r.stdout)["new_points"].values()) > 0


# ---------------------------------------------------------------- bad input
@pytest.fixture
def unadvised(unadvised: Path, copy_store) -> Path:
    """The session's ``unadvised`` store (run 2 awaits advice), copied for the test."""
    return copy_store(unadvised, "u")


def _advice(tmp_path: Path, entries) -> Path:
    p = tmp_path / "advice.json"
    p.write_text(json.dumps(entries))
    return p


@pytest.mark.parametrize(
    "make_args, words",
    [
        (lambda d: ["--run", "2", "--file", _advice(d, [{"run": 2, "start": 10, "end": 99999, "operator": "turn", "direction": "more"}])], ["advice.json", "past the end of run 2"]),
        (lambda d: ["--run", "2", "--file", _advice(d, [{"run": 2, "start": 0, "end": 5, "operator": "warp", "direction": "more"}])], ["advice.json", "warp"]),
        (lambda d: ["--run", "99", "--advisor", "scripted"], ["no run 99"]),
        (lambda d: ["--run", "1", "--advisor", "scripted"], ["run 1 is a demonstration run"]),
        (lambda d: ["--run", "2"], ["exactly one of --file"]),
    ],
)
@pytest.mark.slow
def test_advise_bad_input(unadvised: Path, tmp_path: Path, make_args, words):
    before = store_bytes(unadvised)
    r = dwl("advise", "--store", unadvised, *make_args(tmp_path))
    assert r.exit_code == 2, (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    for w in words:
        assert w in r.stderr
    assert store_bytes(unadvised) == before


def test_practice_on_a_store_without_data(tmp_path: Path):
    path = tmp_path / "empty"
    store.transaction(path, lambda tx: None, create=(load_track("paper"), RobotConfig(), PolicyConfig(bandwidth=0.15)))
    before = store_bytes(path)
    r = dwl("practice", "--store", path, "--runs", "1")
    assert r.exit_code == 2 and "no demonstration data" in r.stderr
    assert store_bytes(path) == before


def test_practice_bad_options(unadvised: Path):
    before = store_bytes(unadvised)
    for args in (["--runs", "0"], ["--eta", "-1"], ["--judge", "nosuch"], ["--confirm-source", "T"]):
        r = dwl("practice", "--store", unadvised, *args)
        assert r.exit_code == 2, (args, r.stderr)
    assert store_bytes(unadvised) == before


@pytest.mark.slow
def test_paper_practice_behaviour_pinned_for_one_seed(tmp_path: Path):
    """README 'Practice': from one novice demonstration, 23 practice runs with the scripted advisor,
    at the default bandwidth (cross-validated on the demonstration: h = 0.0158 for seed 3).

    Seed 3 (a tuning seed, pinned as a regression test, not a claim): the T-only policy reproduces
    its teacher (20 of 20 test runs complete, at about the novice's own speed), every practice run
    completes, A and C data both enter with the first practice run, and the last 5 runs are a little
    faster than the first 5 (0.468 -> 0.475 m/s): the practice story of the paper shrinks to a small
    speed gain once the learner is not crippled (issue 13; README "Practice").
    """
    path = tmp_path / "pin.h5"
    assert dwl("demonstrate", "--store", path, "--seed", "3", "--retry-failed", "10").exit_code == 0
    r = dwl("practice", "--store", path, "--runs", "23", "--seed", "3", "--json")
    assert r.exit_code == 0, r.stderr
    rows = json_lines(r.stdout)
    first_data = {}
    for row in rows:
        for name in row["new_points"]:
            first_data.setdefault(name, row["run"])
    assert first_data == {"A": 2, "C": 2}
    assert all(row["outcome"] == "success" for row in rows)
    dist = [row["distance"] for row in rows]
    speed = [row["mean_speed"] for row in rows]
    assert np.mean(dist[:5]) == pytest.approx(10.34, abs=0.005) and np.mean(dist[-5:]) == pytest.approx(10.34, abs=0.005)
    assert np.mean(speed[:5]) == pytest.approx(0.4685, abs=0.0005) and np.mean(speed[-5:]) == pytest.approx(0.4754, abs=0.0005)
    # the T-only policy alone reproduces the teacher: every test run completes
    r = dwl("evaluate", "--store", path, "--sources", "T", "--runs", "20", "--seed", "3", "--json")
    assert r.exit_code == 0, r.stderr
    assert json_lines(r.stdout)[0]["success_rate"] == pytest.approx(1.0)


def test_practice_run_takes_an_advisor_and_none_by_default():
    from dwl_cli.core.advisors import NoAdvisor, ScriptedAdvisor
    from dwl_cli.core.practice import Learner, Teaching, practice_run
    from dwl_cli.core.teachers import demonstrate_scripted
    from dwl_cli.core.domain import RacetrackDomain
    from dwl_cli.core.track import Track
    from dwl_cli.files.loaders import load_profile

    track, robot, expert = Track(load_track("paper")), RobotConfig(), load_profile("expert")
    ep = demonstrate_scripted(load_profile("novice"), track, robot, 0, [1])[0].episode
    points, lw = {"T": (ep.obs, ep.act)}, {"T": 0.0}

    def run(**kw):
        return practice_run(Learner(PolicyConfig(bandwidth=0.15), points, lw), RacetrackDomain(track, robot), seed=3, run_index=2, **kw)

    advised = run(teaching=Teaching(ScriptedAdvisor(expert)))
    assert advised.feedback.stretches and {n for n, _ in advised.new_sources} <= {"C", "A"}
    assert run(teaching=Teaching(NoAdvisor())).feedback.stretches == () == run().feedback.stretches


def test_feedback_is_refused_for_a_source_another_process_gave_another_kind(tmp_path: Path):
    """The feedback source's kind is checked again in the transaction: a source named as
    --advice-source that another process added as teacher data after practice's first look (here: inside
    the transaction) refuses the commit, which writes nothing."""
    import numpy as np

    from dwl_cli.app.practice import commit_feedback
    from dwl_cli.errors import InputError

    path = tmp_path / "store"
    assert dwl("demonstrate", "--store", path, "--seed", "4", "-q").exit_code == 0
    assert dwl("demonstrate", "--store", path, "--seed", "5", "--source", "A", "-q").exit_code == 0  # teacher data
    before = store_bytes(path)
    obs, act = np.zeros((2, 5)), np.zeros((2, 2))
    with pytest.raises(InputError, match="--advice-source: source 'A' is of kind 'teacher' in the store, not 'advice'"):
        store.transaction(path, lambda tx: commit_feedback(tx, 9, {"A": (obs, act, np.array([0, 1]))}, {"A": "advice"},
                                                           {"T": 0.0, "A": 0.0}))
    assert store_bytes(path) == before


@pytest.mark.slow
@pytest.mark.filterwarnings("error")  # the overflow is said once, not also as numpy's RuntimeWarning
def test_an_update_that_overflows_is_refused_naming_eta_and_the_runs_before_it_stay(tmp_path: Path):
    path = tmp_path / "s"
    assert dwl("demonstrate", "--store", path, "-q").exit_code == 0
    r = dwl("practice", "--store", path, "--runs", 3, "--update", "exp3-task", "--eta", "1e308", "-q")
    assert r.exit_code == 2 and len(r.stdout.strip().splitlines()) == 1 + 2  # the header and the two runs before it
    assert r.stderr.strip() == ("dwl: error: --eta: the exp3-task update with eta 1e+308 overflows (a log-weight "
                                "becomes -inf): expected a smaller eta.")
    assert [x.kind for x in store.read_summary(path).runs] == ["demonstration", "practice", "practice"]
    assert dwl("check", "--store", path).exit_code == 0


@pytest.mark.slow
def test_one_practice_of_several_runs_is_several_practices_of_one_even_with_another_writer(tmp_path: Path, monkeypatch):
    """The policy held across runs (grown by each run's points) drives as the policy built from the store's
    points; points another writer adds between two runs are seen (the policy is built again)."""
    from dwl_cli.app.demonstrate import demonstrate
    from dwl_cli.app.practice import practice
    from dwl_cli.core.policy import KernelPolicy

    extended = []
    original = KernelPolicy.extended
    monkeypatch.setattr(KernelPolicy, "extended", lambda self, new: extended.append(1) or original(self, new))

    def other_writer(path: Path, run: int) -> None:
        if run == 2:
            o, a = store.read_points(path, "T")
            store.transaction(path, lambda tx: tx.add_points("T", o[:7] * 0.999, a[:7]))

    rows = {}
    for name, runs in (("one", [4]), ("each", [1, 1, 1, 1])):
        path = tmp_path / name
        demonstrate(path, seed=4)
        rows[name] = []
        for n in runs:
            def on_run(row, path=path):
                rows[name].append(row)
                other_writer(path, row.run)
            practice(path, runs=n, seed=4, advisor="scripted", on_run=on_run)
        if name == "one":
            assert len(extended) == 2  # runs 2 and 4; run 3 follows the other writer's points
    assert rows["one"] == rows["each"] and any(r.new_points for r in rows["one"])
    assert store.read_all_points(tmp_path / "one").keys() == store.read_all_points(tmp_path / "each").keys()
    for (o, a), (o2, a2) in zip(store.read_all_points(tmp_path / "one").values(),
                                store.read_all_points(tmp_path / "each").values()):
        assert o.tobytes() == o2.tobytes() and a.tobytes() == a2.tobytes()
