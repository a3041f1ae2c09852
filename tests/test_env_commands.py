"""practice, evaluate, relearn-weights and weigh on a store of a Gymnasium env (Pendulum-v1, two sources made by
`dwl demonstrate --env`): they run in the env the store records; the commands that need the racetrack refuse
the store in one line, exit 2, the store untouched; `dwl check` still checks it."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import copy_store, dwl, ok_rows, refused, store_bytes

pytest.importorskip("gymnasium")

from dwl_cli.store import read_records, read_summary  # noqa: E402

rows = ok_rows



def test_practice_with_no_advisor_stores_its_runs_and_moves_the_weights(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    before = read_summary(path).log_weights
    got = rows(dwl("practice", "--store", path, "-q", "--runs", 2, "--advisor", "none", "--update", "softmax-mean",
                   "--json"))
    assert [(x["run"], x["steps"], x["new_points"]) for x in got] == [(3, 200, {}), (4, 200, {})]
    assert all(0 <= x["reward"] <= 1 for x in got) and {x["outcome"] for x in got} <= {"success", "time_limit"}
    s = read_summary(path)
    assert [(r.run_id, r.kind) for r in s.runs][-2:] == [(3, "practice"), (4, "practice")]
    assert s.log_weights != before and set(got[-1]["weights"]) == {"E", "N"}
    assert dwl("check", "--store", path).exit_code == 0


def test_evaluate_runs_in_the_env_and_records_it(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    got = rows(dwl("evaluate", "--store", path, "-q", "--runs", 2, "--weights", "equal", "--json"))
    assert [(x["sources"], x["n"], x["track"], x["record"]) for x in got] == [("E,N", 2, None, 1)]
    assert 0 <= got[0]["success_rate"] <= 1
    (rec,) = read_records(path, "evaluation")
    assert rec["env"] == "Pendulum-v1" and rec["track"] is None
    text = dwl("evaluate", "--store", path, "-q", "--runs", 1)
    assert text.exit_code == 0 and "evaluation 2 on env Pendulum-v1 (1 runs per condition" in text.stdout


def test_relearn_weights_runs_in_the_env(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    got = rows(dwl("relearn-weights", "--store", path, "-q", "--runs", 2, "--repeats", 1, "--json"))
    assert [(x["source"], x["runs"], x["repeats"], x["record"]) for x in got] == [("E", 2, 1, 1), ("N", 2, 1, 1)]
    assert sum(x["mean"] for x in got) == pytest.approx(1.0)


def test_weigh_uniform_and_leave_one_out_which_executes_in_the_env(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    uniform = rows(dwl("weigh", "--store", path, "--method", "uniform", "--json"))
    assert [(x["source"], x["weight"], x["evaluation_runs"]) for x in uniform] == [("E", 0.5, 0), ("N", 0.5, 0)]
    loo = rows(dwl("weigh", "--store", path, "--method", "leave-one-out", "--runs", 2, "--json"))
    assert [x["source"] for x in loo] == ["E", "N"] and loo[0]["evaluation_runs"] == 6
    assert sum(x["weight"] for x in loo) == pytest.approx(1.0)
    assert [r["method"] for r in read_records(path, "weights")] == ["uniform", "leave-one-out"]


def test_what_needs_the_racetrack_refuses_an_env_store_in_one_line(env_store: Path, tmp_path: Path) -> None:
    before = store_bytes(env_store)
    env_only = "racetrack store only; on this store use"
    for args, says in [
        (("practice", "--advisor", "scripted"), "the scripted advisor needs the racetrack"),
        (("practice", "--advisor", "none", "--update", "local"), "Pendulum-v1 has no step credits"),
        (("advise", "--run", 1, "--advisor", "scripted"), env_only),
        (("export", "--format", "minari", tmp_path / "m"), env_only),
        (("export", "--format", "lerobot", tmp_path / "l"), env_only),
        (("plot", "--figure", "run", "--run", 1, "--out", tmp_path / "r.png"), env_only),
        (("plot", "--figure", "evaluation", "--out", tmp_path / "e.png"), env_only),
        (("evaluate", "--track", "oval"), "which has no track"),
        (("evaluate", "--shard", "1/2"), "no shards"),
        (("relearn-weights", "--shard", "1/2"), "no shards"),
    ]:
        message = refused(dwl(*args, "--store", env_store), says)
        assert "Pendulum-v1" in message, message
        assert store_bytes(env_store) == before, args
    assert not list(tmp_path.iterdir())
    r = dwl("check", "--store", env_store)
    assert r.exit_code == 0 and "ok: the store is sound" in r.stdout
