"""The store records its domain: a schema 3 store of an older dwl reads as it did; a store of another domain
(schema 4, d = 8, q = 2) round-trips its points and runs without the racetrack's arrays; a newer schema and a bad
domain are refused with one line naming them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import copy_store, dwl, log_entries, refused, rewrite_log, store_bytes

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.errors import InputError
from dwl_cli.store import read_run, read_summary, snapshot, transaction, verify

sys.path.insert(0, str(Path(__file__).parent / "data"))
from store_v3 import READING, STORE, reading  # noqa: E402

D, Q = 8, 2
GYM = {"kind": "gym", "env_id": "LunarLanderContinuous-v3", "kwargs": {"gravity": -9.5},
       "versions": {"gymnasium": "1.4.0", "numpy": "2.4.6"},
       "observation": {"low": [-2.5, -2.5, -10.0, -10.0, -6.28, -10.0, 0.0, 0.0],
                       "high": [2.5, 2.5, 10.0, 10.0, 6.28, 10.0, 1.0, 1.0],
                       "names": ["x", "y", "vx", "vy", "angle", "omega", "left_leg", "right_leg"]},
       "action": {"low": [-1.0, -1.0], "high": [1.0, 1.0], "names": ["main", "lateral"]},
       "max_steps": 1000, "success": {"by": "return", "threshold": 200.0}, "reward_bounds": [-300.0, 300.0]}
POLICY = PolicyConfig(bandwidth=0.2)


def fixture_store(tmp_path: Path) -> Path:
    path = copy_store(STORE, tmp_path)
    (path / "tmp").mkdir(exist_ok=True)
    return path


def test_a_store_of_an_older_dwl_reads_as_it_did(tmp_path: Path) -> None:
    path = fixture_store(tmp_path)
    before = store_bytes(path)
    assert reading(path) == json.loads(READING.read_text())
    assert verify(path).problems == ()
    r = dwl("check", "--store", path)
    assert r.exit_code == 0, r.stderr
    assert dwl("info", "--store", path).exit_code == 0
    assert store_bytes(path) == before
    with snapshot(path) as s:
        assert s.domain()["kind"] == "racetrack" and s.layout.racetrack and (s.layout.d, s.layout.q) == (5, 2)
        assert s.domain()["observation"]["names"] == ["lr", "cr", "rr", "ratio", "flag"]


def test_a_commit_to_an_older_store_stays_schema_3_as_an_older_dwl_wrote_it(tmp_path: Path) -> None:
    path = fixture_store(tmp_path)
    old = json.loads(log_entries(path)[1].read_bytes().split(b"\n")[0])["runs"][0]
    r = dwl("practice", "--store", path, "--runs", 1, "--seed", 6, "-q")
    assert r.exit_code == 0, r.stderr
    new = json.loads(log_entries(path)[-1].read_bytes().split(b"\n")[0])
    assert new["schema_version"] == 3 and set(new["runs"][0]) == set(old)
    assert read_summary(path).schema_version == 3 and verify(path).problems == ()
    assert dwl("check", "--store", path).exit_code == 0


def test_a_new_racetrack_store_records_its_domain_and_is_schema_3(tmp_path: Path) -> None:
    track = TrackConfig.model_validate({"name": "t", "width": 1.0, "pieces": [{"type": "straight", "length": 5.0}]})
    transaction(tmp_path / "s", lambda tx: tx.add_source("a", "teacher"), create=(track, RobotConfig(), POLICY))
    e = json.loads(log_entries(tmp_path / "s")[0].read_bytes().split(b"\n")[0])
    assert e["schema_version"] == 3
    assert e["settings"]["domain"]["kind"] == "racetrack" and e["settings"]["domain"]["track"] == e["settings"]["track"]
    assert read_summary(tmp_path / "s").track == track


def gym_trace(rng: np.random.Generator, k: int, learner: bool) -> RunTrace:
    ep = Episode(obs=rng.normal(size=(k, D)), act=rng.uniform(-1, 1, (k, Q)), pose=np.zeros((k, 0)),
                 speed=np.zeros(k), progress=np.zeros(k), outcome="time_limit", distance=0.0, mean_speed=0.0,
                 reward=0.625, ret=75.0, metrics={"return": 75.0, "legs": 1.0})
    if not learner:
        return RunTrace(kind="demonstration", episode=ep, seed=1, run_index=0, track="gym:LunarLanderContinuous-v3",
                        source="expert", driver="policy:x")
    return RunTrace(kind="practice", episode=ep, seed=2, run_index=1, track="gym:LunarLanderContinuous-v3",
                    driver="learner", chosen=np.zeros(k, np.int16), p=np.full((k, 1), 1.0), source_names=("expert",),
                    log_weights_before=np.zeros(1), log_weights_after=np.zeros(1))


def test_a_store_of_another_domain_is_schema_4_and_round_trips(tmp_path: Path) -> None:
    path, rng = tmp_path / "gym", np.random.default_rng(5)
    obs, act = rng.normal(size=(7, D)), rng.uniform(-1, 1, (7, Q))
    runs = [gym_trace(rng, 6, False), gym_trace(rng, 4, True)]

    def change(tx) -> None:
        tx.add_source("expert", "teacher", "the heuristic")
        assert [tx.add_run(t) for t in runs] == [1, 2]
        tx.add_points("expert", obs[:5], act[:5], run_id=1, steps=np.arange(5))
        tx.add_points("expert", obs[5:], act[5:])
        assert [a.shape for a in tx.points()["expert"]] == [(7, D), (7, Q)]

    transaction(path, change, create=(GYM, POLICY))
    transaction(path, lambda tx: tx.add_run(runs[0]))
    s = read_summary(path)
    assert (s.schema_version, s.track, s.robot, s.policy, s.domain) == (4, None, None, POLICY, GYM)
    assert [(r.distance, r.mean_speed, r.reward, r.ret, r.metrics) for r in s.runs] == [
        (None, None, 0.625, 75.0, {"return": 75.0, "legs": 1.0})] * 3
    assert all(json.loads(p.read_bytes().split(b"\n")[0])["schema_version"] == 4 for p in log_entries(path))
    with snapshot(path) as snap:
        got_obs, got_act = snap.points("expert")
        np.testing.assert_array_equal(got_obs, obs)
        np.testing.assert_array_equal(got_act, act)
        np.testing.assert_array_equal(snap.point_origins()["expert"][1], [0, 1, 2, 3, 4, -1, -1])
        assert snap.domain() == GYM and (snap.layout.d, snap.layout.q, snap.layout.racetrack) == (D, Q, False)
    for i, want in ((1, runs[0]), (2, runs[1]), (3, runs[0])):
        got = read_run(path, i)
        for name in ("obs", "act", "pose", "speed", "progress"):
            np.testing.assert_array_equal(getattr(got.episode, name), getattr(want.episode, name))
        assert (got.episode.ret, got.episode.metrics, got.episode.reward) == (75.0, want.episode.metrics, 0.625)
        for name in ("chosen", "p", "log_weights_before", "log_weights_after"):
            assert (getattr(got, name) is None) == (getattr(want, name) is None)
    import h5py

    names = set()
    for f in (path / "data").iterdir():
        with h5py.File(f) as h:
            h.visit(names.add)
    assert "runs/000001/obs" in names and not {n for n in names if n.rsplit("/", 1)[-1] in ("pose", "speed", "progress")}
    assert verify(path).problems == ()
    assert "schema 4" in dwl("check", "--store", path).stdout


def test_a_store_of_another_domain_refuses_points_and_runs_of_other_dimensions(tmp_path: Path) -> None:
    path, rng = tmp_path / "gym", np.random.default_rng(1)
    transaction(path, lambda tx: tx.add_source("expert", "teacher"), create=(GYM, POLICY))
    refused(pytest.raises(InputError, transaction, path, lambda tx: tx.add_points("expert", np.zeros((3, 5)),
                                                                                    np.zeros((3, 2)))),
            "points of source 'expert': obs: expected an array of shape (n, 8), got shape (3, 5)")
    t = gym_trace(rng, 3, False)
    bad = RunTrace(**{**vars(t), "episode": Episode(**{**vars(t.episode), "act": np.zeros((3, 3))})})
    refused(pytest.raises(InputError, transaction, path, lambda tx: tx.add_run(bad)), "act: expected an array of shape (3, 2), got shape (3, 3)")


def test_a_newer_schema_is_refused_as_newer(tmp_path: Path) -> None:
    path = fixture_store(tmp_path)
    rewrite_log(path, 2, lambda e: e.update(schema_version=5))
    line = "made by a newer dwl (schema 5); upgrade dwl"
    refused(pytest.raises(InputError, read_summary, path), line)
    r = dwl("info", "--store", path)
    assert "damaged" not in refused(r, line)
    assert "damaged" not in refused(dwl("check", "--store", path), line)


@pytest.mark.parametrize(("edit", "words"), [
    (lambda d: d["observation"].update(low=[0.0] * 7), "domain.gym.observation: low, high and names must have one entry"),
    (lambda d: d["action"].update(low=[2.0, -1.0]), "domain.gym.action: low[0] = 2.0 is above high[0] = 1.0"),
    (lambda d: d.update(kind="atari"), "domain: Input tag 'atari' found using 'kind' does not match"),
    (lambda d: d.pop("env_id"), "domain.gym.env_id: Field required"),
    (lambda d: d.update(max_steps=0), "domain.gym.max_steps: Input should be greater than 0"),
    (lambda d: d["success"].update(by="return", threshold=None), "domain.gym.success: by 'return' needs a threshold"),
    (lambda d: d.update(reward_bounds=[1.0, 1.0]), "domain.gym.reward_bounds: expected [lo, hi] with lo < hi"),
    (lambda d: d["observation"].update(high=[float("inf")] * 8), "domain.gym.observation.high.0"),
])
def test_a_bad_domain_is_refused_naming_its_field(tmp_path: Path, edit, words: str) -> None:
    bad = json.loads(json.dumps(GYM))
    edit(bad)
    refused(pytest.raises(InputError, transaction, tmp_path / "s", lambda tx: None, create=(bad, POLICY)), words)
    assert not (tmp_path / "s").exists()


def test_a_bad_domain_read_is_damage_naming_its_field(tmp_path: Path) -> None:
    path = tmp_path / "gym"
    transaction(path, lambda tx: tx.add_source("expert", "teacher"), create=(GYM, POLICY))
    rewrite_log(path, 1, lambda e: e["settings"]["domain"].update(max_steps=-1))
    refused(pytest.raises(InputError, read_summary, path), "damaged dwl store", "domain.gym.max_steps")
    rewrite_log(path, 1, lambda e: (e["settings"]["domain"].update(max_steps=5), e.update(schema_version=3)))
    refused(pytest.raises(InputError, read_summary, path), "schema 3 with a gym domain")
