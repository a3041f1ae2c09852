"""`dwl weigh` and `dwl evaluate --weights RECORD` (issue 19): the weights record's round trip, what evaluate
executes, and the refusals that leave the store as it was."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, json_lines, refused, store_bytes

from dwl_cli import store

PAIRS = Path(__file__).resolve().parents[1] / "teachers" / "example-pairs.csv"


def ok(r) -> str:
    assert r.exit_code == 0, (r.stderr, r.exception)
    return r.stdout


def digest(path: Path) -> str:
    """The SHA-256 of every file of the store (a directory) ``path``, with their names."""
    h = hashlib.sha256()
    for name, data in store_bytes(path).items():
        h.update(name.encode() + b"\0" + (b"dir" if data is None else hashlib.sha256(data).digest()))
    return h.hexdigest()


@pytest.fixture(scope="module")
def five_sources(tmp_path_factory) -> Path:
    """Five teacher-kind sources P1..P5, each the 40 recorded pairs of teachers/example-pairs.csv."""
    path = tmp_path_factory.mktemp("five") / "store"
    for i in range(1, 6):
        ok(dwl("demonstrate", "--store", path, "--teacher", "file", "--teacher-file", PAIRS, "--source", f"P{i}",
               *(["--bandwidth", "0.05"] if i == 1 else []), "-q"))
    return path


def test_weigh_keeps_a_weights_record_and_changes_no_weight(practiced: Path, copy_store):
    path = copy_store(practiced)
    before = store.read_summary(path)
    rows = json_lines(ok(dwl("weigh", "--store", path, "--method", "proportional", "--json")))
    counts = {s.name: s.n_points for s in before.sources if s.n_points}
    total = sum(counts.values())
    assert {r["source"]: r["weight"] for r in rows} == pytest.approx({n: c / total for n, c in counts.items()})
    assert {r["record"] for r in rows} == {1} and not any(r["oracle"] for r in rows)
    (rec,) = store.read_records(path, "weights")
    assert rec["method"] == "proportional" and rec["sources"] == list(counts) and rec["cost"]["evaluation_runs"] == 0
    assert rec["weights"] == pytest.approx({n: c / total for n, c in counts.items()})
    assert rec["detail"]["points"] == counts and rec["after_run"] == max(r.run_id for r in before.runs)
    assert store.read_summary(path).log_weights == before.log_weights  # the store's own weights are untouched
    info = json.loads(ok(dwl("info", "--store", path, "--json")))
    assert info["weights_records"] == [{"record": 1, "method": "proportional", "oracle": False,
                                        "weights": rec["weights"], "after_run": rec["after_run"]}]
    assert ok(dwl("check", "--store", path))


@pytest.mark.slow
def test_evaluate_executes_a_weights_record(practiced: Path, copy_store):
    path = copy_store(practiced)
    ok(dwl("weigh", "--store", path, "--method", "uniform", "-q"))
    args = ("evaluate", "--store", path, "--runs", "3", "--seed", "4", "--select", "step", "--json")
    (by_number,) = json_lines(ok(dwl(*args, "--weights", "1")))
    (by_name,) = json_lines(ok(dwl(*args, "--weights", "uniform")))
    (equal,) = json_lines(ok(dwl(*args, "--weights", "equal")))
    assert by_number["weights"] == "record" and by_number["condition"] == "T,C,A (weights 1: uniform)"
    same = ("success_rate", "distance_mean", "speed_mean")
    # w = 1/3 each selects exactly as equal weights (w = 1): the same runs, the same numbers
    assert [by_number[k] for k in same] == [by_name[k] for k in same] == pytest.approx([equal[k] for k in same], abs=1e-12)
    ev = store.read_records(path, "evaluation")[0]
    assert ev["weights_record"] == {"record": 1, "method": "uniform", "oracle": False,
                                    "weights": {"T": 1 / 3, "C": 1 / 3, "A": 1 / 3}}
    assert ev["select"] == "step" and ev["conditions"][0]["weights"] == "record"


def test_the_oracle_reads_the_test_runs_and_a_zero_weight_is_never_selected(practiced: Path, copy_store):
    path = copy_store(practiced)
    rows = json_lines(ok(dwl("weigh", "--store", path, "--method", "best-single", "--runs", "2", "--seed", "5", "--json")))
    rec = store.read_records(path, "weights")[0]
    assert rec["oracle"] and all(r["oracle"] for r in rows) and rec["cost"]["evaluation_runs"] == 3 * 2
    best = rec["detail"]["best"]
    assert sorted(r["weight"] for r in rows) == [0.0, 0.0, 1.0]
    # its singles are `dwl evaluate --sources X --weights equal` on the same seed's test runs, number for number
    for name, single in rec["detail"]["singles"].items():
        (alone,) = json_lines(ok(dwl("evaluate", "--store", path, "--sources", name, "--weights", "equal", "--runs", "2",
                                     "--seed", "5", "--json")))
        assert alone["success_rate"] == single["success_rate"]
    # the record's weights put everything on the best source: as that source alone
    (rec_run,) = json_lines(ok(dwl("evaluate", "--store", path, "--weights", "1", "--runs", "2", "--seed", "5", "--json")))
    (alone,) = json_lines(ok(dwl("evaluate", "--store", path, "--sources", best, "--weights", "equal", "--runs", "2",
                                 "--seed", "5", "--json")))
    assert rec_run["distance_mean"] == pytest.approx(alone["distance_mean"])
    refused(dwl("evaluate", "--store", path, "--weights", "1", "--sources",
                ",".join(n for n in rec["sources"] if n != best)), "--weights 1", "no weight")


def test_marginal_methods_record_their_subsets_and_runs(practiced: Path, copy_store):
    path = copy_store(practiced)
    ok(dwl("weigh", "--store", path, "--method", "leave-one-out", "--runs", "2", "-q"))
    ok(dwl("weigh", "--store", path, "--method", "shapley", "--runs", "2", "-q"))
    loo, sh = store.read_records(path, "weights")
    assert loo["cost"]["evaluation_runs"] == 4 * 2 and sh["cost"]["evaluation_runs"] == 7 * 2
    assert sorted(loo["detail"]["subset_values"]) == sorted(["T,C,A", "C,A", "T,A", "T,C"])
    # the subsets both measure are the same runs: the same values
    for k, v in loo["detail"]["subset_values"].items():
        assert sh["detail"]["subset_values"][k] == v
    u = {k: v["u"] for k, v in sh["detail"]["subset_values"].items()}
    assert sum(sh["detail"]["phi"].values()) == pytest.approx(u["T,C,A"])  # Shapley values are efficient
    assert loo["detail"]["phi"]["T"] == pytest.approx(u["T,C,A"] - u["C,A"])


@pytest.mark.parametrize("method", ["sirius", "noise-em", "dwbc"])
def test_the_methods_without_runs_weigh_the_store(practiced: Path, copy_store, method):
    path = copy_store(practiced)
    rows = json_lines(ok(dwl("weigh", "--store", path, "--method", method, "--json")))
    w = np.array([r["weight"] for r in rows])
    assert w.sum() == pytest.approx(1.0) and (w >= 0).all() and rows[0]["evaluation_runs"] == 0
    rec = store.read_records(path, "weights")[0]
    if method == "sirius":
        assert rec["detail"]["class"] == {"T": "demo", "C": "rollout", "A": "intervention"}
    if method == "dwbc":
        assert rec["trusted"] == "T"  # the store's only teacher-kind source


@pytest.mark.parametrize("args, words", [
    (["--method", "bogus"], ["--method", "'bogus' is not one of"]),
    (["--method", "dwbc"], ["--method dwbc: needs a trusted source", "5 teacher-kind sources", "--trusted"]),
    (["--method", "dwbc", "--trusted", "Q"], ["--trusted: no source 'Q'"]),
    (["--method", "shapley"], ["--method shapley", "at most 4 sources without --force", "31 x --runs"]),
    (["--method", "best-single", "--runs", "0"], ["--runs: expected at least 1"]),
])
def test_weigh_refuses_bad_input_in_one_line_and_leaves_the_store(five_sources: Path, copy_store, args, words):
    path = copy_store(five_sources)
    before = digest(path)
    refused(dwl("weigh", "--store", path, *args), *words)
    assert digest(path) == before


def test_shapley_on_five_sources_runs_with_force(five_sources: Path, copy_store):
    path = copy_store(five_sources)
    rows = json_lines(ok(dwl("weigh", "--store", path, "--method", "shapley", "--force", "--runs", "1", "--json")))
    assert len(rows) == 5 and rows[0]["evaluation_runs"] == 31
    assert sum(r["weight"] for r in rows) == pytest.approx(1.0)


def test_dwbc_takes_the_trusted_source_it_is_given(five_sources: Path, copy_store):
    path = copy_store(five_sources)
    ok(dwl("weigh", "--store", path, "--method", "dwbc", "--trusted", "P3", "-q"))
    assert store.read_records(path, "weights")[0]["trusted"] == "P3"


@pytest.mark.parametrize("weights, words", [
    ("7", ["--weights 7", "no weights record", "dwl weigh"]),
    ("noise-em", ["--weights noise-em", "no weights record of method noise-em"]),
    ("bogus", ["--weights: expected learned, equal, a weights record's number or a method", "got 'bogus'"]),
])
def test_evaluate_refuses_a_missing_or_bad_weights_record(practiced: Path, copy_store, weights, words):
    path = copy_store(practiced)
    before = digest(path)
    refused(dwl("evaluate", "--store", path, "--weights", weights, "--runs", "2"), *words)
    assert digest(path) == before


def test_evaluate_refuses_a_record_that_did_not_weigh_a_source(five_sources: Path, copy_store):
    path = copy_store(five_sources)
    ok(dwl("weigh", "--store", path, "--method", "uniform", "-q"))
    ok(dwl("demonstrate", "--store", path, "--teacher", "file", "--teacher-file", PAIRS, "--source", "P6", "-q"))
    before = digest(path)
    refused(dwl("evaluate", "--store", path, "--weights", "1", "--runs", "2"), "--weights 1", "not P6", "--sources")
    assert digest(path) == before
