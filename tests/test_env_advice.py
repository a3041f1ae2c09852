"""Advice on a store of a Gymnasium env (Pendulum-v1): `dwl practice --advisor relabel --teacher policy:...` adds
each run's states with the teacher's actions to A, `--advisor confirm` a successful run (or one of reward at least
``--confirm-reward``) to C; their refusals are one line, exit 2, the store untouched; the run lines and the
evaluate table show the return and reward, not the racetrack's distance and speed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import PENDULUM_EXPERT, copy_store, dwl, ok_rows, refused, store_bytes

pytest.importorskip("gymnasium")

from dwl_cli.envs.experts import pendulum  # noqa: E402
from dwl_cli.store import read_points, read_records, read_run  # noqa: E402

EXPERT = PENDULUM_EXPERT
PRACTICE = ("practice", "-q", "--update", "softmax-mean")
rows = ok_rows



def test_relabel_adds_the_runs_states_with_the_teachers_actions_to_a(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    got = rows(dwl(*PRACTICE, "--store", path, "--runs", 2, "--advisor", "relabel", "--teacher", EXPERT, "--json"))
    assert [(x["run"], x["new_points"]) for x in got] == [(3, {"A": 200}), (4, {"A": 200})]
    assert all("ret" in x and "distance" not in x and "mean_speed" not in x for x in got)
    obs = np.concatenate([read_run(path, r).episode.obs for r in (3, 4)])
    a_obs, a_act = read_points(path, "A")
    assert np.array_equal(a_obs, obs)
    assert np.array_equal(a_act, np.array([pendulum(o) for o in obs]))
    assert [(r["run"], r["teacher"], r["stretches"]) for r in read_records(path, "feedback")] == [
        (i, EXPERT, [{"start": 0, "end": 200, "relabel": EXPERT}]) for i in (3, 4)]
    r = dwl("check", "--store", path)
    assert r.exit_code == 0 and "ok: the store is sound" in r.stdout


def test_confirm_adds_a_successful_run_to_c_and_nothing_for_a_failed_one(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    got = rows(dwl(*PRACTICE, "--store", path, "--runs", 3, "--advisor", "confirm", "--json"))
    assert {x["outcome"] for x in got} == {"success", "time_limit"}
    for x in got:
        assert x["new_points"] == ({"C": 200} if x["outcome"] == "success" else {}), x
    won = [x["run"] for x in got if x["outcome"] == "success"]
    c_obs, c_act = read_points(path, "C")
    ep = [read_run(path, r).episode for r in won]
    assert np.array_equal(c_obs, np.concatenate([e.obs for e in ep]))
    assert np.array_equal(c_act, np.concatenate([e.act for e in ep]))
    assert [r["stretches"] for r in read_records(path, "feedback")] == [
        [{"start": 0, "end": 200, "confirm": True}] if x["outcome"] == "success" else [] for x in got]


def test_confirm_reward_confirms_a_failed_run_above_it(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    (x,) = rows(dwl(*PRACTICE, "--store", path, "--runs", 1, "--advisor", "confirm", "--confirm-reward", 0, "--json"))
    assert x["outcome"] == "time_limit" and x["new_points"] == {"C": 200}
    (rec,) = read_records(path, "feedback")
    assert rec["advisor"] == "confirm" and rec["confirm_reward"] == 0.0


def test_the_generic_advisors_refusals_are_one_line_and_leave_the_store(env_store: Path) -> None:
    before = store_bytes(env_store)
    for args, says in [
        (("--advisor", "relabel"), "--teacher: the relabel advisor needs a teacher"),
        (("--advisor", "relabel", "--teacher", "policy:no_such_module_k3:f"), "cannot import the module"),
        (("--advisor", "relabel", "--teacher", "policy:dwl_cli.envs.experts:nothing"), "has no callable 'nothing'"),
        (("--advisor", "relabel", "--teacher", "policy:dwl_cli.envs.experts:lunar_lander"), "raised IndexError"),
        (("--advisor", "confirm", "--teacher", EXPERT), "only the relabel advisor takes a teacher"),
        (("--advisor", "none", "--confirm-reward", 0.5), "only the confirm advisor takes it"),
        (("--advisor", "confirm", "--confirm-reward", 2), "expected a reward in [0, 1]"),
    ]:
        refused(dwl(*PRACTICE, "--store", env_store, "--runs", 1, *args), says)
        assert store_bytes(env_store) == before, args


def test_practice_lines_and_the_evaluate_table_show_the_return(env_store: Path, tmp_path: Path) -> None:
    path = copy_store(env_store, tmp_path)
    r = dwl(*PRACTICE, "--store", path, "--runs", 1, "--advisor", "none")
    assert r.exit_code == 0, r.stderr
    head, line = r.stdout.splitlines()
    assert head.split()[:4] == ["run", "outcome", "return", "reward"] and "dist" not in head
    assert float(line.split()[2]) == pytest.approx(read_run(path, 3).episode.ret, abs=0.01)
    table = dwl("evaluate", "--store", path, "-q", "--runs", 2, "--weights", "equal", "--no-record")
    assert table.exit_code == 0, table.stderr
    assert "Return" in table.stdout and "Reward" in table.stdout and "Distance" not in table.stdout
    (got,) = rows(dwl("evaluate", "--store", path, "-q", "--runs", 2, "--weights", "equal", "--json"))
    assert "distance_mean" not in got and got["return_std"] >= 0 and 0 <= got["reward_mean"] <= 1
    (rec,) = read_records(path, "evaluation")
    per_run = rec["conditions"][0]["per_run"]
    assert got["return_mean"] == pytest.approx(np.mean([x["ret"] for x in per_run]))
    assert got["reward_mean"] == pytest.approx(np.mean([x["reward"] for x in per_run]))


def practised(env_store: Path, tmp_path: Path) -> Path:
    path = copy_store(env_store, tmp_path)
    rows(dwl(*PRACTICE, "--store", path, "--runs", 1, "--advisor", "none", "--json"))
    return path


def test_an_advice_files_relabel_and_confirm_entries_apply_to_an_env_run(env_store: Path, tmp_path: Path) -> None:
    path = practised(env_store, tmp_path)
    file = tmp_path / "a.json"
    file.write_text(json.dumps([{"run": 3, "start": 10, "end": 50, "relabel": EXPERT},
                                {"run": 3, "start": 60, "end": 80, "confirm": True}]))
    got = rows(dwl("advise", "--store", path, "--run", 3, "--file", file, "--json"))
    assert got[0]["new_points"] == {"C": 20, "A": 40} and "ret" in got[0]
    ep = read_run(path, 3).episode
    a_obs, a_act = read_points(path, "A")
    assert np.array_equal(a_obs, ep.obs[10:50]) and np.array_equal(a_act, np.array([pendulum(o) for o in ep.obs[10:50]]))
    c_obs, c_act = read_points(path, "C")
    assert np.array_equal(c_obs, ep.obs[60:80]) and np.array_equal(c_act, ep.act[60:80])
    none, rec = read_records(path, "feedback")
    assert none["stretches"] == [] and rec["advisor"] == "file" and rec["stretches"] == [{"start": 10, "end": 50, "relabel": EXPERT},
                                                             {"start": 60, "end": 80, "confirm": True}]
    r = dwl("check", "--store", path)
    assert r.exit_code == 0 and "ok: the store is sound" in r.stdout


def test_an_advice_file_that_cannot_apply_to_an_env_run_is_refused(env_store: Path, tmp_path: Path) -> None:
    path = practised(env_store, tmp_path)
    before = store_bytes(path)
    for i, (entry, says) in enumerate([
        ({"operator": "turn", "direction": "more"}, "the turn operator is the racetrack's"),
        ({"relabel": "policy:no_such_module_k3:f"}, "field 'relabel' policy:no_such_module_k3:f: cannot import"),
        ({"relabel": EXPERT, "confirm": True}, "field 'relabel': expected it alone"),
        ({"relabel": EXPERT, "end": 201}, "end 201 is past the end of run 3"),
    ]):
        file = tmp_path / f"bad{i}.json"
        file.write_text(json.dumps([{"run": 3, "start": 0, "end": 50, **entry}]))
        assert str(file) in refused(dwl("advise", "--store", path, "--run", 3, "--file", file), "entry 1", says)
        assert store_bytes(path) == before, entry
    refused(dwl("advise", "--store", path, "--run", 3, "--advisor", "scripted"), "racetrack store only")
    assert store_bytes(path) == before


def steady(obs: np.ndarray) -> np.ndarray:
    """A racetrack teacher for the test: 0.3 m/s straight on, whatever it sees."""
    return np.array([0.3, 0.0])


def test_the_generic_advisors_work_on_a_racetrack_store_too(tmp_path: Path) -> None:
    path = tmp_path / "r"
    assert dwl("demonstrate", "--store", path, "-q", "--profile", "expert", "--runs", 1, "--track", "paper",
               "--source", "T").exit_code == 0
    (c,) = rows(dwl(*PRACTICE, "--store", path, "--runs", 1, "--advisor", "confirm", "--json"))
    assert c["outcome"] != "success" or c["new_points"] == {"C": c["steps"]}
    assert "distance" in c and "ret" not in c
    (a,) = rows(dwl(*PRACTICE, "--store", path, "--runs", 1, "--advisor", "relabel", "--teacher",
                    "policy:test_env_advice:steady", "--json"))
    _, act = read_points(path, "A")
    assert a["new_points"] == {"A": a["steps"]} and np.array_equal(act, np.tile([0.3, 0.0], (a["steps"], 1)))
