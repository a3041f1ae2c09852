"""`dwl demonstrate --teacher-file` of a Gymnasium env other than the racetrack: a Minari dataset (written by
minari itself), a robomimic file or a LeRobot dataset (with --env) of Pendulum-v1 makes a store of that env,
or extends one; into a racetrack or another env's store, with the wrong --env, or as pairs or a teleop log with
--env it is refused in one line, the store untouched."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import dwl, refused, store_bytes

gym = pytest.importorskip("gymnasium")

from dwl_cli.store import read_points, read_summary  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BOUNDS = "--return-bounds=-1500,0"


def _episodes(n: int = 2, steps: int = 25) -> list[tuple[np.ndarray, np.ndarray, list, list, list]]:
    """n Pendulum-v1 episodes of random actions: obs (steps + 1, 3), act (steps, 1), rewards, terms, truncs."""
    env = gym.make("Pendulum-v1")
    env.action_space.seed(0)
    out = []
    for seed in range(n):
        o, _ = env.reset(seed=seed)
        obs, act, rew, term, trunc = [o], [], [], [], []
        for t in range(steps):
            a = env.action_space.sample()
            o, r, te, tr, _ = env.step(a)
            obs.append(o), act.append(a), rew.append(r), term.append(te), trunc.append(tr or t == steps - 1)
        out.append((np.array(obs), np.array(act), rew, term, trunc))
    return out


@pytest.fixture(scope="module")
def pendulum_minari(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    """A Pendulum-v1 dataset written by minari's create_dataset_from_buffers (DataCollector's writer)."""
    minari = pytest.importorskip("minari")
    from minari.data_collector.episode_buffer import EpisodeBuffer

    root = tmp_path_factory.mktemp("minari")
    eps = _episodes()
    buffers = [EpisodeBuffer(id=i, seed=i, observations=o, actions=a, rewards=r, terminations=te, truncations=tr,
                             infos={}) for i, (o, a, r, te, tr) in enumerate(eps)]
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = minari.create_dataset_from_buffers("tests/pendulum-v0", buffers, env=gym.make("Pendulum-v1"),
                                                algorithm_name="random", author="t", author_email="t@example.org",
                                                code_permalink="https://example.org", description="random actions")
    mp.undo()
    return Path(ds.spec.data_path), eps


def test_a_pendulum_minari_dataset_makes_a_store_of_that_env(pendulum_minari, tmp_path: Path) -> None:
    data, eps = pendulum_minari
    path = tmp_path / "p"
    r = dwl("demonstrate", "--teacher-file", data, "--store", path, BOUNDS, "--success-return=-400", "--json")
    assert r.exit_code == 0, r.stderr
    row = json.loads(r.stdout)
    assert (row["source"], row["episodes"], row["points"]) == ("T", 2, 50)
    info = json.loads(dwl("info", "--store", path, "--json").stdout)
    assert "Pendulum-v1" in json.dumps(info)
    d = read_summary(path).domain
    assert (d["kind"], d["env_id"], d["kwargs"], d["max_steps"]) == ("gym", "Pendulum-v1", {}, 200)
    assert (d["reward_bounds"], d["success"]) == ([-1500.0, 0.0], {"by": "return", "threshold": -400.0})
    obs, act = read_points(path, "T")
    np.testing.assert_array_equal(obs, np.concatenate([e[0][:-1] for e in eps]).astype(float))
    np.testing.assert_array_equal(act, np.concatenate([e[1] for e in eps]).astype(float))
    p = read_summary(path).policy
    assert p.method == "standardize" and p.dim == 3 and p.selection.method == "cv"
    again = dwl("demonstrate", "--teacher-file", data, "--store", path, "--env", "Pendulum-v1", "--source", "U")
    assert again.exit_code == 0, again.stderr  # extends a store of the same env; the bounds are the store's
    assert {s.name: s.n_points for s in read_summary(path).sources} == {"T": 50, "U": 50}


def test_another_env_store_the_racetrack_or_a_wrong_env_is_refused(pendulum_minari, tmp_path: Path) -> None:
    data, _ = pendulum_minari
    track = tmp_path / "t.h5"
    assert dwl("demonstrate", "--store", track, "--runs", 1, "-q").exit_code == 0
    before = store_bytes(track)
    refused(dwl("demonstrate", "--teacher-file", data, "--store", track, BOUNDS), "racetrack", "Pendulum-v1")
    assert store_bytes(track) == before
    refused(dwl("demonstrate", "--teacher-file", data, "--store", tmp_path / "n", BOUNDS, "--env", "CartPole-v1"),
            "metadata.json", "'Pendulum-v1'", "--env")
    refused(dwl("demonstrate", "--teacher-file", data, "--store", tmp_path / "n"), "--return-bounds", "Pendulum-v1")
    assert not (tmp_path / "n").exists()
    other = tmp_path / "g"  # a store of Pendulum-v1 with other kwargs: another env
    assert dwl("demonstrate", "--store", other, "--env", "Pendulum-v1", "--env-kwargs", '{"g": 9.81}', "--teacher",
               "policy:dwl_cli.envs.experts:pendulum", BOUNDS, "--success-return=-400", "--runs", 1, "-q").exit_code == 0
    before = store_bytes(other)
    refused(dwl("demonstrate", "--teacher-file", data, "--store", other), "9.81", "Pendulum-v1", "another --store")
    assert store_bytes(other) == before


def test_a_pendulum_robomimic_file_makes_a_store_of_that_env(tmp_path: Path) -> None:
    src = tmp_path / "pend.hdf5"
    eps = _episodes(3, 10)
    with h5py.File(src, "w") as f:
        g = f.create_group("data")
        g.attrs["env_args"] = json.dumps({"env_name": "Pendulum-v1", "type": 2, "env_kwargs": {}})
        for i, (o, a, r, _, _) in enumerate(eps):
            d = g.create_group(f"demo_{i}")
            d.create_dataset("obs/flat", data=o[:-1])
            d.create_dataset("actions", data=a)
            d.create_dataset("rewards", data=r)
    path = tmp_path / "p"
    r = dwl("demonstrate", "--teacher-file", src, "--store", path, BOUNDS, "--success-return=-400", "--json")
    assert r.exit_code == 0, r.stderr
    assert read_summary(path).domain["env_id"] == "Pendulum-v1"
    obs, _ = read_points(path, "T")
    np.testing.assert_array_equal(obs, np.concatenate([e[0][:-1] for e in eps]).astype(float))


def test_pairs_and_teleop_logs_are_the_racetracks_only(tmp_path: Path) -> None:
    pairs = ROOT / "teachers" / "example-pairs.jsonl"
    for f in (pairs, ROOT / "teachers" / "example-teleop.jsonl"):
        refused(dwl("demonstrate", "--teacher-file", f, "--store", tmp_path / "s", "--env", "Pendulum-v1", BOUNDS),
                "--env", "racetrack")
    assert not (tmp_path / "s").exists()


def test_a_lerobot_dataset_names_no_env_so_it_takes_env(tmp_path: Path) -> None:
    """LeRobot v3's info.json names no env: a Pendulum-v1 dataset imports with --env, is refused without."""
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    eps = _episodes(2, 10)
    root = tmp_path / "lr"
    (root / "meta").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    feats = {"observation.state": {"dtype": "float32", "shape": [3]}, "action": {"dtype": "float32", "shape": [1]},
             "episode_index": {"dtype": "int64", "shape": [1]}}
    (root / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0", "features": feats}))
    obs = np.concatenate([e[0][:-1] for e in eps]).astype(np.float32)
    act = np.concatenate([e[1] for e in eps]).astype(np.float32)
    table = pa.table({"observation.state": pa.array(list(obs), pa.list_(pa.float32(), 3)),
                      "action": pa.array(list(act), pa.list_(pa.float32(), 1)),
                      "episode_index": pa.array(np.repeat([0, 1], 10), pa.int64())})
    pq.write_table(table, root / "data" / "chunk-000" / "file-000.parquet")
    refused(dwl("demonstrate", "--teacher-file", root, "--store", tmp_path / "n"), "info.json", "--env")
    path = tmp_path / "p"
    r = dwl("demonstrate", "--teacher-file", root, "--store", path, "--env", "Pendulum-v1", BOUNDS,
            "--success-return=-400")
    assert r.exit_code == 0, r.stderr
    assert read_summary(path).domain["env_id"] == "Pendulum-v1"
    np.testing.assert_array_equal(read_points(path, "T")[0], obs.astype(float))
