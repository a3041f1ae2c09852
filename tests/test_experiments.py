"""The paper's Section V experiments: evaluation conditions, relearning, and their commands.

Library functions are checked on hand-worked numbers; determinism across
batches (what shards rely on) and common random numbers across conditions on a
real store; the `evaluate`, `relearn-weights` and `plot` commands end to end on
tmp_path stores (exit code, stdout, stderr, the store on disk).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import SHORT_TRACK, dwl, json_lines, refused, store_bytes

from dwl_cli import store
from dwl_cli.app import parallel
from dwl_cli.experiments.evaluation import (
    Condition,
    EvaluationJob,
    RelearnJob,
    StoreWork,
    check_sources,
    evaluate,
    merge_work,
    paper_conditions,
    relearn,
    relearn_many,
    relearn_stats,
    relearn_tasks,
    summary_stats,
    with_stats,
    work_chunk,
    work_items,
    work_weights,
)
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.practice import Update
from dwl_cli.core.rollout import execute
from dwl_cli.core.sim import RELEARN_RUNS
from dwl_cli.core.track import Track
from dwl_cli.core.weights import normalized_weights
from dwl_cli.errors import InputError
from dwl_cli.files.loaders import load_track

PNG = b"\x89PNG\r\n\x1a\n"
EVAL_KEYS = {"condition", "sources", "weights", "n", "success_rate", "distance_mean", "distance_var", "distance_std",
             "speed_mean", "speed_var", "speed_std", "track", "record"}
RELEARN_KEYS = {"source", "mean", "var", "std", "runs", "repeats", "rule", "modal_ranking", "mean_ranking", "ranking_agreement", "saved", "record"}




def _copy(src: Path, dst_dir: Path, name: str = "store") -> Path:
    dst = dst_dir / name
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """demonstrate --seed 0, practice --runs 3 --seed 0: sources T, A (and C for some seeds). Never modified."""
    path = tmp_path_factory.mktemp("base") / "store"
    r = dwl("demonstrate", "--store", path, "--seed", "0", "--bandwidth", "0.15")
    assert r.exit_code == 0, r.stderr
    r = dwl("practice", "--store", path, "--runs", "3", "--seed", "0", "--json", "--quiet")
    assert r.exit_code == 0, r.stderr
    return path


@pytest.fixture(scope="module")
def names(base: Path) -> tuple[str, ...]:
    points = store.read_all_points(base)
    out = tuple(n for n, (o, _) in points.items() if len(o))
    assert out[:2] == ("T", "A")
    return out


@pytest.fixture(scope="module")
def inputs(base: Path):
    s = store.read_summary(base)
    return s, store.read_all_points(base), Track(s.track)


@pytest.fixture(scope="module")
def experimented(base: Path, tmp_path_factory) -> dict:
    """A copy of the base store after `evaluate --conditions paper --runs 4` and `relearn-weights --runs 4 --repeats 3`."""
    path = _copy(base, tmp_path_factory.mktemp("exp"))
    weights_before = store.read_summary(path).log_weights
    ev = dwl("evaluate", "--store", path, "--conditions", "paper", "--runs", "4", "--json")
    assert ev.exit_code == 0, ev.stderr
    records_after_eval = store.read_records(path, "evaluation")
    rl = dwl("relearn-weights", "--store", path, "--runs", "4", "--repeats", "3", "--json", "--quiet")
    assert rl.exit_code == 0, rl.stderr
    return {"path": path, "eval": ev, "relearn": rl, "weights_before": weights_before,
            "records_after_eval": records_after_eval}


# ---------------------------------------------------------------- library: pure helpers
def test_paper_conditions_in_order():
    conds = paper_conditions(["T", "A", "C"])
    assert [c.name for c in conds] == ["T", "A", "C", "all-equal", "all-learned"]
    assert [c.sources for c in conds] == [("T",), ("A",), ("C",), ("T", "A", "C"), ("T", "A", "C")]
    assert [c.weights for c in conds] == ["equal", "equal", "equal", "equal", "learned"]


def test_summary_stats_hand_worked():
    s = summary_stats([1.0, 2.0, 4.0])
    # mean 7/3; deviations -4/3, -1/3, 5/3 -> squares 16/9 + 1/9 + 25/9 = 42/9; / (n - 1) = 7/3
    assert s["mean"] == pytest.approx(7 / 3)
    assert s["var"] == pytest.approx(7 / 3)
    assert s["std"] == pytest.approx(math.sqrt(7 / 3))
    assert summary_stats([2.0, 2.0]) == {"mean": 2.0, "var": 0.0, "std": 0.0}
    assert summary_stats([5.5]) == {"mean": 5.5, "var": 0.0, "std": 0.0}


def test_with_stats_success_rate_and_sorted_runs():
    per_run = [
        {"run": 3, "outcome": "out_of_bounds", "distance": 4.0, "mean_speed": 0.5, "reward": 0.4},
        {"run": 0, "outcome": "success", "distance": 10.0, "mean_speed": 0.4, "reward": 0.7},
        {"run": 1, "outcome": "success", "distance": 10.0, "mean_speed": 0.6, "reward": 0.8},
        {"run": 2, "outcome": "time_limit", "distance": 8.0, "mean_speed": 0.1, "reward": 0.4},
    ]
    r = with_stats({"name": "x", "sources": ["T"], "weights": "equal", "per_run": per_run})
    assert r["n"] == 4 and r["success_rate"] == 0.5
    assert [x["run"] for x in r["per_run"]] == [0, 1, 2, 3]
    assert r["distance"]["mean"] == pytest.approx(8.0)
    assert r["distance"]["var"] == pytest.approx((4 + 4 + 0 + 16) / 3)  # deviations 2, 2, 0, -4
    assert r["mean_speed"]["mean"] == pytest.approx(0.4)
    assert r["mean_speed"]["var"] == pytest.approx((0.01 + 0.0 + 0.04 + 0.09) / 3)
    assert r["name"] == "x" and r["sources"] == ["T"]


def test_relearn_stats_ranking_and_agreement_hand_made():
    rec = relearn_stats({"sources": ["T", "A", "C"],
                         "final_weights": [[0.5, 0.3, 0.2], [0.5, 0.3, 0.2], [0.2, 0.3, 0.5]]})
    assert rec["n_repeats"] == 3
    assert rec["ranking"] == ["T", "A", "C"]
    assert rec["ranking_agreement"] == pytest.approx(2 / 3)
    np.testing.assert_allclose(rec["mean"], [0.4, 0.3, 0.3])
    # T: 0.5, 0.5, 0.2 -> deviations .1, .1, -.2 -> 0.06 / 2
    np.testing.assert_allclose(rec["var"], [0.03, 0.0, 0.03], atol=1e-15)
    np.testing.assert_allclose(rec["std"], np.sqrt([0.03, 0.0, 0.03]), atol=1e-15)
    one = relearn_stats({"sources": ["T", "A"], "final_weights": [[0.3, 0.7]]})
    assert one["ranking"] == ["A", "T"] and one["ranking_agreement"] == 1.0
    assert one["var"] == [0.0, 0.0] and one["mean"] == [0.3, 0.7]


def test_check_sources_refuses_unknown_and_empty():
    points = {"T": (np.zeros((3, 5)), np.zeros((3, 2))), "E": (np.zeros((0, 5)), np.zeros((0, 2)))}
    check_sources(points, ["T"])
    with pytest.raises(InputError, match=r"^sources: no source 'Z' in the store \(it has T, E\)"):
        check_sources(points, ["T", "Z"])
    with pytest.raises(InputError, match="^sources: source 'E' has no data points yet"):
        check_sources(points, ["E"])


def test_the_core_speaks_of_values_and_the_caller_names_its_option():
    from dwl_cli.core.practice import Update
    from dwl_cli.core.values import BadValue, naming

    for kw, message in (({"rule": "x"}, "update rule: expected one of paper, baseline, normalized, softmax-mean, exp3-task, explore-commit, local, got 'x'."),
                        ({"eta": 0.0}, "eta: expected a positive finite number, got 0.0."),
                        ({"entry": "x"}, "entry weight: expected mean or one, got 'x'.")):
        with pytest.raises(BadValue) as e:
            Update(**kw)
        assert str(e.value) == message
    options = {"update rule": "--update", "eta": "--eta", "entry weight": "--entry-weight"}
    with pytest.raises(InputError) as e, naming(options):
        Update(eta=float("nan"))
    assert str(e.value) == "--eta: expected a positive finite number, got nan."
    with pytest.raises(BadValue, match="^sources:"), naming(options):  # not one of the named values: as it was
        check_sources({}, ["T"])
    import pickle

    err = pickle.loads(pickle.dumps(BadValue("eta", "expected a positive finite number, got 0.")))
    assert (err.subject, str(err.named("--eta"))) == ("eta", "--eta: expected a positive finite number, got 0.")


# ---------------------------------------------------------------- library: determinism and common random numbers
def _same_runs(a: list[dict], b: list[dict], rel: float = 1e-12) -> None:
    """Same runs and outcomes, the same numbers to ``rel`` (BLAS rounding differs with the batch size)."""
    assert [(r["run"], r["outcome"]) for r in a] == [(r["run"], r["outcome"]) for r in b]
    for x, y in zip(a, b):
        for k in ("distance", "mean_speed", "reward"):
            assert x[k] == pytest.approx(y[k], rel=rel, abs=1e-15), (k, x, y)


@pytest.fixture(scope="module")
def batched_evaluations(inputs, names):
    s, points, track = inputs
    job = EvaluationJob(s.policy, points, s.log_weights, 0, paper_conditions(names))
    return [evaluate(job, RacetrackDomain(track, s.robot), run_indices=ix) for ix in ([0, 1, 2, 3], [0, 1], [2, 3])]


@pytest.mark.slow
def test_evaluate_is_independent_of_batching(batched_evaluations, inputs, names):
    whole, first, second = batched_evaluations
    assert [c["name"] for c in whole] == [*names, "all-equal", "all-learned"]
    for w, a, b in zip(whole, first, second):
        _same_runs(w["per_run"], a["per_run"] + b["per_run"])
        merged = with_stats({k: w[k] for k in ("name", "sources", "weights")} | {"per_run": b["per_run"] + a["per_run"]})
        assert merged["n"] == 4 and merged["success_rate"] == w["success_rate"]
        for key in ("distance", "mean_speed"):
            assert merged[key]["mean"] == pytest.approx(w[key]["mean"], rel=1e-12)
            assert merged[key]["var"] == pytest.approx(w[key]["var"], rel=1e-6, abs=1e-15)
    # a different seed meets different noise
    s, points, track = inputs
    other = evaluate(EvaluationJob(s.policy, points, s.log_weights, 1, paper_conditions(names)[:1]), RacetrackDomain(track, s.robot),
                     run_indices=[0, 1])
    assert [r["mean_speed"] for r in other[0]["per_run"]] != pytest.approx([r["mean_speed"] for r in first[0]["per_run"]])


def test_evaluate_is_bit_identical_across_batches(batched_evaluations):
    whole, first, second = batched_evaluations
    for w, a, b in zip(whole, first, second):
        assert w["per_run"] == a["per_run"] + b["per_run"]


def test_conditions_share_noise(inputs, names):
    s, points, track = inputs
    same = [Condition("x", names, "equal"), Condition("y", names, "equal"),
            Condition("T", ("T",), "equal"), Condition("T learned", ("T",), "learned")]
    res = evaluate(EvaluationJob(s.policy, points, s.log_weights, 0, same), RacetrackDomain(track, s.robot), run_indices=[0, 1, 2])
    _same_runs(res[0]["per_run"], res[1]["per_run"])
    assert res[0]["distance"]["mean"] == pytest.approx(res[1]["distance"]["mean"], rel=1e-12)
    assert res[0]["mean_speed"]["mean"] == pytest.approx(res[1]["mean_speed"]["mean"], rel=1e-12)
    # one source: its weight cannot matter
    _same_runs(res[2]["per_run"], res[3]["per_run"])
    # the runs differ from each other (there is noise) and T alone differs from the mixture
    assert len({r["mean_speed"] for r in res[0]["per_run"]}) == 3
    assert res[2]["per_run"] != res[0]["per_run"]


@pytest.fixture(scope="module")
def batched_relearns(inputs):
    s, points, track = inputs
    return [relearn(RelearnJob(s.policy, points, 0, rep), RacetrackDomain(track, s.robot), runs=3) for rep in ([0, 1, 2], [0], [1, 2])]


def test_relearn_is_independent_of_batching(batched_relearns, names):
    whole, a, b = batched_relearns
    assert whole["sources"] == list(names) and whole["repeats"] == [0, 1, 2]
    assert a["repeats"] == [0] and b["repeats"] == [1, 2]
    np.testing.assert_allclose(whole["final_weights"], a["final_weights"] + b["final_weights"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(whole["rewards"], a["rewards"] + b["rewards"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(whole["trajectory"], a["trajectory"] + b["trajectory"], rtol=1e-12, atol=0)
    # repeats are independent: not all the same
    assert len({tuple(np.round(w, 9)) for w in whole["final_weights"]}) == 3


def test_relearn_is_bit_identical_across_batches(batched_relearns):
    whole, a, b = batched_relearns
    assert whole["final_weights"] == a["final_weights"] + b["final_weights"]


@pytest.mark.slow
def test_rules_relearned_together_give_each_rules_own_numbers(inputs):
    """relearn_tasks steps several (store, rule) pairs together: each record is the one relearn gives alone, ==."""
    s, points, track = inputs
    rules = [Update("paper"), Update("softmax-mean"), Update("exp3-task")]
    job = RelearnJob(s.policy, points, 0, [0, 1])
    other = RelearnJob(s.policy, points, 5, [2])
    together = relearn_tasks([(job, u) for u in rules] + [(other, rules[1])], RacetrackDomain(track, s.robot), runs=3)
    alone = [relearn_many([j], RacetrackDomain(track, s.robot), runs=3, update=u)[0] for j, u in [(job, u) for u in rules] + [(other, rules[1])]]
    assert together == alone
    assert [r["rule"] for r in together] == ["paper", "softmax-mean", "exp3-task", "softmax-mean"]


@pytest.mark.slow
@pytest.mark.parametrize("chunks", [1, 2, 3, 7])
def test_a_stores_evaluation_and_relearnings_in_chunks_are_the_whole(inputs, names, chunks):
    """work_items split into any number of contiguous chunks, run apart and merged: the records one call of
    evaluate and relearn gives, == (what `dwl reproduce --workers` and the Dask scheduler rely on)."""
    s, points, track = inputs
    rules = (Update("paper"), Update("softmax-mean"))
    works = [StoreWork(EvaluationJob(s.policy, points, s.log_weights, seed, paper_conditions(names)), 3,
                       tuple((RelearnJob(s.policy, points, seed, range(3)), u) for u in rules)) for seed in (0, 4)]
    items = work_items(works)
    assert sorted(items) == sorted([(w, -1, i) for w in (0, 1) for i in range(3)]
                                   + [(w, t, r) for w in (0, 1) for t in (0, 1) for r in range(3)])
    weights = work_weights(works, items, 2)
    assert weights[:3] == [len(names) * 2 + len(names)] * 3  # an evaluation run: Fig. 5's conditions, once each
    assert set(weights[3:6]) == {2.0} and set(weights[6:9]) == {2.0 * len(names)}  # a held source; every source
    for split in (parallel.split(items, chunks), parallel.split(items, chunks, weights)):
        parts = [work_chunk(works, RacetrackDomain(track, s.robot), 2, c) for c in split]
        _whole(works, merge_work(works, parts), points, track, s, rules)


def _whole(works, got, points, track, s, rules):
    for work, (ev, records) in zip(works, got):
        job = work.evaluation
        assert ev == evaluate(job, RacetrackDomain(track, s.robot), run_indices=range(3))
        assert records == [relearn(RelearnJob(s.policy, points, job.seed, range(3)), RacetrackDomain(track, s.robot), runs=2, update=u)
                           for u in rules]


def test_relearn_paper_rule_from_equal_weights_first_update_by_hand(inputs, names):
    s, points, track = inputs
    runs, m = 3, len(names)
    rec = relearn(RelearnJob(s.policy, points, 0, [0, 1]), RacetrackDomain(track, s.robot), runs=runs, update=Update(rule="paper"))
    traj = np.asarray(rec["trajectory"])
    assert traj.shape == (2, runs + 1, m)
    np.testing.assert_allclose(traj[:, 0], 1 / m)  # from equal weights
    np.testing.assert_allclose(traj.sum(axis=2), 1.0)
    np.testing.assert_allclose(traj[:, -1], rec["final_weights"])
    assert rec["rule"] == "paper" and rec["eta"] == 1.0 and rec["runs"] == runs
    assert np.asarray(rec["rewards"]).shape == (2, runs)
    # repeat r's execution j is run r * runs + j of the relearn namespace; recompute each first update by hand
    policy = KernelPolicy(s.policy, {n: points[n] for n in names})
    for r in (0, 1):
        ex = execute(policy, np.zeros(m), RacetrackDomain(track, s.robot), 0, [r * runs], RELEARN_RUNS)[0]
        k = len(ex.chosen)
        k_i = np.bincount(ex.chosen, minlength=m)
        P = ex.p.mean(axis=0)
        lw = np.zeros(m)
        for i in range(m):
            if k_i[i]:
                lw[i] += ex.episode.reward * (k_i[i] / k) / P[i]  # Eq. 3-5, 7 with eta = 1
        np.testing.assert_allclose(traj[r, 1], normalized_weights(lw), rtol=0, atol=1e-12)
        assert rec["rewards"][r][0] == pytest.approx(ex.episode.reward, rel=1e-12)


# ---------------------------------------------------------------- CLI: evaluate
@pytest.mark.slow
def test_evaluate_paper_conditions_json(experimented: dict, names):
    r = experimented["eval"]
    rows = json_lines(r.stdout)  # every stdout line is JSON
    assert [row["condition"] for row in rows] == [*names, "all-equal", "all-learned"]
    assert [row["weights"] for row in rows] == ["equal"] * (len(names) + 1) + ["learned"]
    recs = experimented["records_after_eval"]
    assert len(recs) == 1
    rec = recs[0]
    assert rec["track"] == "paper" and rec["runs"] == 4 and rec["seed"] == 0
    assert rec["learned_log_weights"] == experimented["weights_before"]
    for row, cond in zip(rows, rec["conditions"]):
        assert set(row) >= EVAL_KEYS
        assert row["n"] == 4 and row["track"] == "paper" and row["record"] == 1
        assert [p["run"] for p in cond["per_run"]] == [0, 1, 2, 3]
        dist = [p["distance"] for p in cond["per_run"]]
        speed = [p["mean_speed"] for p in cond["per_run"]]
        assert row["success_rate"] == pytest.approx(np.mean([p["outcome"] == "success" for p in cond["per_run"]]))
        assert row["distance_mean"] == pytest.approx(np.mean(dist))
        assert row["distance_var"] == pytest.approx(np.var(dist, ddof=1), abs=1e-15)
        assert row["distance_std"] == pytest.approx(math.sqrt(row["distance_var"]), abs=1e-12)
        assert row["speed_mean"] == pytest.approx(np.mean(speed))
        assert row["speed_var"] == pytest.approx(np.var(speed, ddof=1), abs=1e-15)
        assert row["speed_std"] == pytest.approx(math.sqrt(row["speed_var"]))
        assert 0 < row["distance_mean"] <= 10.34 + 1e-6 and 0 < row["speed_mean"] <= 1.0
    # T's demonstrations complete the track; the all-source conditions use every source
    assert rows[0]["sources"] == "T" and rows[-1]["sources"] == ",".join(names)
    assert r.stderr == ""


def test_evaluate_single_condition_meets_the_same_noise(experimented: dict, base: Path, tmp_path: Path, names):
    path = _copy(base, tmp_path)
    paper = experimented["records_after_eval"][0]["conditions"]
    r = dwl("evaluate", "--store", path, "--sources", "T", "--weights", "equal", "--runs", "4", "--json")
    assert r.exit_code == 0, r.stderr
    (row,) = json_lines(r.stdout)
    assert row["condition"] == "T" and row["sources"] == "T" and row["weights"] == "equal" and row["n"] == 4
    (rec,) = store.read_records(path, "evaluation")
    _same_runs(rec["conditions"][0]["per_run"], paper[0]["per_run"])  # same run indices, same noise as Fig. 5's T
    # all sources with the learned weights (the default) is Fig. 5's all-learned
    r = dwl("evaluate", "--store", path, "--runs", "4", "--json")
    assert r.exit_code == 0, r.stderr
    (row,) = json_lines(r.stdout)
    assert row["condition"] == ",".join(names) + " (learned)" and row["record"] == 2
    _same_runs(store.read_records(path, "evaluation")[1]["conditions"][0]["per_run"], paper[-1]["per_run"])


def test_evaluate_on_the_held_out_track(base: Path, tmp_path: Path):
    path = _copy(base, tmp_path)
    r = dwl("evaluate", "--store", path, "--sources", "T", "--runs", "2", "--track", "chicane", "--json")
    assert r.exit_code == 0, r.stderr
    (row,) = json_lines(r.stdout)
    assert row["track"] == "chicane" and row["n"] == 2
    (rec,) = store.read_records(path, "evaluation")
    assert rec["track"] == "chicane"
    length = Track(load_track("chicane")).length
    assert all(0 < p["distance"] <= length + 1e-9 for p in rec["conditions"][0]["per_run"])
    assert store.read_summary(path).track.name == "paper"  # the store keeps its track


def _table(text: str) -> list[list[str]]:
    """The header and the rows of a rich table in ``text``, as lists of cells."""
    return [[c.strip() for c in line.strip()[1:-1].replace("┃", "│").split("│")]
            for line in text.splitlines() if line.startswith(("│", "┃"))]


def test_evaluate_table_output(base: Path, tmp_path: Path):
    """The table shows each mean with the standard deviation over the runs, to 4 decimals (not the variance,
    which for speeds is ~1e-5 and read 0.000)."""
    path = _copy(base, tmp_path)
    r = dwl("evaluate", "--store", path, "--sources", "T,A", "--runs", "3")
    assert r.exit_code == 0, r.stderr
    assert "evaluation 1 on paper (3 runs per condition, seed 0)" in r.stdout and r.stderr == ""
    head, row = _table(r.stdout)
    assert head == ["Condition", "Weights", "Runs", "Success", "Distance m", "± std", "Speed m/s", "± std"]
    (cond,) = store.read_records(path, "evaluation")[0]["conditions"]
    assert 0 < cond["mean_speed"]["std"] < 0.05
    assert row[4:] == [f"{cond['distance']['mean']:.3f}", f"{cond['distance']['std']:.4f}",
                       f"{cond['mean_speed']['mean']:.3f}", f"{cond['mean_speed']['std']:.4f}"]


def test_evaluate_no_record_leaves_the_store_byte_for_byte(base: Path, tmp_path: Path):
    """--no-record: the same numbers as a recorded evaluation, printed only; the store's files, their mtimes and
    its directory stay as they were (no record, no temporary file)."""
    path = _copy(base, tmp_path)
    before, listing = store_bytes(path), sorted(tmp_path.iterdir())
    stat = {p: p.stat().st_mtime_ns for p in path.rglob("*")}
    r = dwl("evaluate", "--store", path, "--sources", "T,A", "--runs", "2", "--no-record", "--json")
    assert r.exit_code == 0, r.stderr
    (row,) = json_lines(r.stdout)
    assert row["record"] is None and row["n"] == 2
    table = dwl("evaluate", "--store", path, "--sources", "T,A", "--runs", "2", "--no-record")
    assert table.exit_code == 0 and "evaluation (not recorded) on paper" in table.stdout
    assert store_bytes(path) == before and {p: p.stat().st_mtime_ns for p in path.rglob("*")} == stat
    assert sorted(tmp_path.iterdir()) == listing and store.read_records(path, "evaluation") == []
    recorded = dwl("evaluate", "--store", path, "--sources", "T,A", "--runs", "2", "--json")
    assert {**json_lines(recorded.stdout)[0], "record": None} == row  # the same numbers, kept this time
    assert len(store.read_records(path, "evaluation")) == 1 and store_bytes(path) != before


def test_relearn_table_shows_the_std(base: Path, tmp_path: Path):
    path = _copy(base, tmp_path)
    r = dwl("relearn-weights", "--store", path, "--runs", "2", "--repeats", "3")
    assert r.exit_code == 0, r.stderr
    head, *rows = _table(r.stdout)
    assert head == ["Source", "Mean weight", "± std"]
    rec = store.read_records(path, "relearn")[0]
    assert rows == [[n, f"{m:.3f}", f"{sd:.4f}"] for n, m, sd in zip(rec["sources"], rec["mean"], rec["std"])]


# ---------------------------------------------------------------- CLI: relearn-weights
def test_relearn_weights_json_and_store_unchanged_without_save(experimented: dict, names):
    r = experimented["relearn"]
    rows = json_lines(r.stdout)
    assert [row["source"] for row in rows] == list(names)
    assert sum(row["mean"] for row in rows) == pytest.approx(1.0)
    (rec,) = store.read_records(experimented["path"], "relearn")
    assert rec["runs"] == 4 and rec["n_repeats"] == 3 and rec["repeats"] == [0, 1, 2] and rec["saved"] is False
    w = np.asarray(rec["final_weights"])
    assert w.shape == (3, len(names))
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    ranking = ">".join(rec["ranking"])
    for i, row in enumerate(rows):
        assert set(row) >= RELEARN_KEYS
        assert row["runs"] == 4 and row["repeats"] == 3 and row["rule"] == "paper" and row["saved"] is False
        assert row["record"] == 2 and row["modal_ranking"] == ranking  # record 1 is the fixture's evaluation
        assert row["mean_ranking"] == ">".join(n for _, n in sorted(zip(rec["mean"], rec["sources"]), key=lambda x: -x[0]))
        assert row["mean"] == pytest.approx(w[:, i].mean())
        assert row["var"] == pytest.approx(w[:, i].var(ddof=1), abs=1e-15)
        assert row["std"] == pytest.approx(math.sqrt(row["var"]), abs=1e-12)
        assert row["ranking_agreement"] in (pytest.approx(1 / 3), pytest.approx(2 / 3), 1.0)
    assert sorted(rec["ranking"]) == sorted(names)
    assert store.read_summary(experimented["path"]).log_weights == experimented["weights_before"]


def test_relearn_weights_save_sets_the_store_weights(base: Path, tmp_path: Path, names):
    path = _copy(base, tmp_path)
    before = store.read_summary(path).log_weights
    r = dwl("relearn-weights", "--store", path, "--runs", "2", "--repeats", "2", "--save", "--json", "--quiet")
    assert r.exit_code == 0, r.stderr
    rows = json_lines(r.stdout)
    assert all(row["saved"] is True for row in rows)
    after = store.read_summary(path).log_weights
    assert after != before and list(after) == list(names)
    w = normalized_weights(np.array([after[n] for n in names]))
    np.testing.assert_allclose(w, [row["mean"] for row in rows], rtol=1e-12)
    assert store.read_records(path, "relearn")[0]["saved"] is True


def test_relearn_skips_a_source_without_data(base: Path, tmp_path: Path, names):
    path = _copy(base, tmp_path)
    store.transaction(path, lambda tx: tx.add_source("E", "advice"))
    r = dwl("relearn-weights", "--store", path, "--runs", "1", "--repeats", "1", "--json")
    assert r.exit_code == 0, r.stderr
    assert [row["source"] for row in json_lines(r.stdout)] == list(names)


# ---------------------------------------------------------------- CLI: plot
@pytest.mark.parametrize("figure, extra", [("weights", []), ("performance", []), ("evaluation", []),
                                           ("relearn", []), ("run", ["--run", "2"])])
@pytest.mark.slow
def test_plot_writes_a_png(experimented: dict, tmp_path: Path, figure: str, extra: list[str]):
    out = tmp_path / f"{figure}.png"
    r = dwl("plot", "--store", experimented["path"], "--figure", figure, "--out", out, *extra)
    assert r.exit_code == 0, r.stderr
    assert r.stdout.strip() == str(out) and r.stderr == ""
    data = out.read_bytes()
    assert data[:8] == PNG and len(data) > 5000


@pytest.fixture(scope="module")
def two_evaluations(base: Path, tmp_path_factory) -> Path:
    """The base store with evaluation record 1 (sources T, 3 runs) and record 2 (T,A equal, 2 runs)."""
    path = _copy(base, tmp_path_factory.mktemp("two"))
    for args in (["--sources", "T", "--runs", "3"], ["--sources", "T,A", "--weights", "equal", "--runs", "2"]):
        assert dwl("evaluate", "--store", path, *args, "-q").exit_code == 0
    return path


@pytest.mark.parametrize("number, runs, conditions", [(None, 2, ["T,A (equal)"]), (1, 3, ["T"]), (2, 2, ["T,A (equal)"])])
def test_plot_record_picks_the_evaluation(two_evaluations: Path, tmp_path: Path, monkeypatch, number, runs, conditions):
    """--record N draws evaluation record N (default: the newest); the title says which."""
    from matplotlib.figure import Figure

    drawn = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, *args, **kw: drawn.append(fig))
    extra = [] if number is None else ["--record", number]
    r = dwl("plot", "--store", two_evaluations, "--figure", "evaluation", "--out", tmp_path / "e.png", *extra, "--json")
    assert r.exit_code == 0, r.stderr
    assert json_lines(r.stdout)[0]["record"] == number
    speed, distance = drawn[0].axes
    title = speed.get_title().replace("\n", " ")
    assert title.startswith(f"Evaluation record {number or 2}: test set") and f"mean of {runs} runs" in title
    assert [t.get_text().split("\n")[0] for t in distance.get_xticklabels()] == conditions


@pytest.mark.parametrize("args, words", [
    (["--figure", "evaluation", "--record", "3"], ["--record", "evaluation records 1, 2, not 3", "dwl evaluate"]),
    (["--figure", "evaluation", "--record", "0"], ["--record", "not 0"]),
    (["--figure", "relearn", "--record", "1"], ["no relearn record yet", "dwl relearn-weights"]),
    (["--figure", "weights", "--record", "1"], ["--record", "only --figure evaluation or relearn", "'weights'"]),
])
def test_plot_record_refusals(two_evaluations: Path, tmp_path: Path, args: list[str], words: list[str]):
    before = store_bytes(two_evaluations)
    refused(dwl("plot", "--store", two_evaluations, *args, "--out", tmp_path / "f.png"), *words)
    assert store_bytes(two_evaluations) == before and not (tmp_path / "f.png").exists()


@pytest.fixture(scope="module")
def demo_only(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("demo") / "store"
    r = dwl("demonstrate", "--store", path, "--seed", "0", "--bandwidth", "0.15")
    assert r.exit_code == 0, r.stderr
    return path


@pytest.mark.parametrize(
    "args, words",
    [
        (["--figure", "bogus", "--out", "{d}/f.png"], ["--figure", "bogus", "weights"]),
        (["--figure", "weights", "--out", "{d}/f.txt"], ["f.txt", "unknown figure format '.txt'"]),
        (["--figure", "run", "--out", "{d}/f.png"], ["--figure run needs --run"]),
        (["--figure", "run", "--run", "99", "--out", "{d}/f.png"], ["no run 99"]),
        (["--figure", "weights", "--out", "{d}/f.png"], ["no practice runs yet", "dwl practice"]),
        (["--figure", "performance", "--out", "{d}/f.png"], ["no practice runs yet"]),
        (["--figure", "evaluation", "--out", "{d}/f.png"], ["no evaluation record yet", "dwl evaluate"]),
        (["--figure", "relearn", "--out", "{d}/f.png"], ["no relearn record yet", "dwl relearn-weights"]),
        (["--figure", "weights", "--out", "{d}/nosuchdir/f.png"], ["does not exist"]),
    ],
)
def test_plot_refusals(demo_only: Path, tmp_path: Path, args: list[str], words: list[str]):
    before = store_bytes(demo_only)
    r = dwl("plot", "--store", demo_only, *[a.format(d=tmp_path) for a in args])
    refused(r, *words)
    assert store_bytes(demo_only) == before
    assert not (tmp_path / "f.png").exists() and not (tmp_path / "f.txt").exists()


# ---------------------------------------------------------------- bad input for evaluate / relearn-weights
@pytest.fixture(scope="module")
def with_empty_source(base: Path, tmp_path_factory) -> Path:
    path = _copy(base, tmp_path_factory.mktemp("empty"))
    store.transaction(path, lambda tx: tx.add_source("E", "advice", "no points"))
    return path


@pytest.fixture(scope="module")
def no_data(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("nodata") / "store"
    store.transaction(path, lambda tx: tx.add_source("T", "teacher", "never demonstrated"),
                      create=(load_track("paper"), RobotConfig(), PolicyConfig(bandwidth=0.15)))
    return path


@pytest.mark.parametrize(
    "which, args, words",
    [
        ("empty", ["evaluate", "--sources", "Z"], ["--sources", "no source 'Z'", "T, A"]),
        ("empty", ["evaluate", "--sources", "T,Z", "--runs", "2"], ["no source 'Z'"]),
        ("empty", ["evaluate", "--sources", "E"], ["source 'E' has no data points yet"]),
        ("empty", ["evaluate", "--sources", " , "], ["--sources", "comma-separated"]),
        ("empty", ["evaluate", "--runs", "0"], ["--runs", "at least 1", "got 0"]),
        ("empty", ["evaluate", "--runs", "-3", "--conditions", "paper"], ["--runs", "got -3"]),
        ("empty", ["evaluate", "--conditions", "bogus"], ["--conditions", "'paper'", "bogus"]),
        ("empty", ["evaluate", "--track", "nosuch"], ["unknown track 'nosuch'"]),
        ("empty", ["relearn-weights", "--runs", "0"], ["--runs", "got 0"]),
        ("empty", ["relearn-weights", "--repeats", "0"], ["--repeats", "got 50 and 0"]),
        ("nodata", ["evaluate"], ["no data points to evaluate", "dwl demonstrate"]),
        ("nodata", ["evaluate", "--conditions", "paper"], ["no data points"]),
        ("nodata", ["relearn-weights", "--runs", "1", "--repeats", "1"], ["no data points"]),
        ("nodata", ["plot", "--figure", "weights", "--out", "{d}/f.png"], ["no practice runs yet"]),
    ],
)
def test_bad_input_exit_2_store_unchanged(with_empty_source: Path, no_data: Path, tmp_path: Path,
                                          which: str, args: list[str], words: list[str]):
    path = with_empty_source if which == "empty" else no_data
    before = store_bytes(path)
    r = dwl(args[0], "--store", path, *[a.format(d=tmp_path) for a in args[1:]])
    refused(r, *words)
    assert store_bytes(path) == before
    assert not [p.name for p in path.parent.iterdir() if p.name.startswith(".")]  # no temp copy left behind


def test_missing_store_is_refused(tmp_path: Path):
    for cmd in (["evaluate"], ["relearn-weights"], ["plot", "--figure", "weights", "--out", tmp_path / "f.png"]):
        refused(dwl(cmd[0], "--store", tmp_path / "none.h5", *cmd[1:]), "none.h5", "no such store")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("eta", ["-5", "0", "nan"])
def test_relearn_refuses_a_bad_eta(with_empty_source: Path, eta: str):
    before = store_bytes(with_empty_source)
    r = dwl("relearn-weights", "--store", with_empty_source, "--runs", "2", "--repeats", "1", "--eta", eta)
    assert store_bytes(with_empty_source) == before
    refused(r, "--eta")


# ---------------------------------------------------------------- one numbering of the records a user names
def test_records_share_one_numbering_across_kinds(tmp_path):
    """weights, evaluation and relearn records are numbered 1, 2, ... in one sequence; a number of another
    kind is refused with what it is; feedback and import records take no number."""
    path, track = tmp_path / "store", tmp_path / "short.toml"
    track.write_text(SHORT_TRACK)

    def ok(r):
        assert r.exit_code == 0, (r.stdout, r.stderr)
        return r

    ok(dwl("demonstrate", "--store", path, "--runs", "1", "--track", track, "-q"))
    ok(dwl("practice", "--store", path, "--runs", "1", "-q"))  # a feedback record: no number
    weigh = json_lines(ok(dwl("weigh", "--store", path, "--method", "uniform", "--json")).stdout)
    assert {r["record"] for r in weigh} == {1}
    ev = json_lines(ok(dwl("evaluate", "--store", path, "--runs", "2", "--json")).stdout)
    assert {r["record"] for r in ev} == {2}
    rel = json_lines(ok(dwl("relearn-weights", "--store", path, "--runs", "1", "--repeats", "2", "--json")).stdout)
    assert {r["record"] for r in rel} == {3}
    import json

    assert [w["record"] for w in json.loads(ok(dwl("info", "--store", path, "--json")).stdout)["weights_records"]] == [1]
    before = store_bytes(path)
    refused(dwl("evaluate", "--store", path, "--weights", "2", "--runs", "2"), "--weights 2", "weights record 1 (",
            "record 2 is an evaluation record")
    refused(dwl("plot", "--store", path, "--figure", "relearn", "--record", "1", "--out", tmp_path / "f.png"),
            "relearn record 3, not 1", "record 1 is a weights record")
    assert store_bytes(path) == before
    ok(dwl("plot", "--store", path, "--figure", "evaluation", "--record", "2", "--out", tmp_path / "e.png"))


def test_old_option_names_are_hidden_aliases(tmp_path):
    """--eval-runs and --scenario-eval-runs are still taken as --evaluate-runs and --scenario-evaluate-runs,
    with or without '=', and `--help` shows only the new names."""
    from dwl_cli.cli.common import renamed

    names = {"--evaluate-runs", "--scenario-evaluate-runs", "--runs"}
    assert renamed(["--eval-runs", "3", "--scenario-eval-runs=4", "--", "--eval-runs"], names) == [
        "--evaluate-runs", "3", "--scenario-evaluate-runs=4", "--", "--eval-runs"]
    assert renamed(["--eval-runs", "3"], {"--runs"}) == ["--eval-runs", "3"]  # a command without it: no change
    for old in (["--eval-runs", "1"], ["--eval-runs=1"]):
        refused(dwl("reproduce", "--out", tmp_path / "r", *old), "--evaluate-runs", code=2)
    assert not (tmp_path / "r").exists()
    text = dwl("reproduce", "--help", env={"COLUMNS": "200"}).stdout
    assert "--evaluate-runs" in text and "--scenario-evaluate-runs" in text and "eval-runs" not in text
