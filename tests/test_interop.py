"""dwl_cli.io.formats (registry, robomimic, minari) and `dwl export`: files written, read back by their tools, imported."""

from __future__ import annotations

import json
import shutil
import types
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import dist_info, dwl, json_lines, refused

from dwl_cli import __version__, store
from dwl_cli.app.export import export
from dwl_cli.errors import InputError
from dwl_cli.io import formats
from dwl_cli.io.formats import detect, stretches
from dwl_cli.io.formats.common import box_json
from dwl_cli.io.formats.minari import MINARI_VERSION

ROOT = Path(__file__).resolve().parents[1]




@pytest.fixture(scope="module")
def tcap(tmp_path_factory) -> Path:
    """A store with T (a demonstration), C and A (advice on a practice run) and P (pairs without a run)."""
    path = tmp_path_factory.mktemp("interop") / "dwl.h5"
    for args in (("demonstrate", "--runs", "1", "--seed", "0"),
                 ("practice", "--runs", "1", "--advisor", "none", "--seed", "0"),
                 ("advise", "--run", "2", "--file", ROOT / "teachers" / "example-advice.json"),
                 ("demonstrate", "--teacher-file", ROOT / "teachers" / "example-pairs.jsonl", "--source", "P")):
        r = dwl(*args, "--store", path)
        assert r.exit_code == 0, (args, r.stderr)
    assert [s.name for s in store.read_summary(path).sources] == ["T", "C", "A", "P"]
    return path


@pytest.fixture(scope="module")
def exported(tcap: Path) -> dict[str, Path]:
    out = {"robomimic": tcap.parent / "demos.hdf5", "minari": tcap.parent / "minari-ds"}
    for fmt, target in out.items():
        r = dwl("export", "--format", fmt, target, "--store", tcap, "--json")
        assert r.exit_code == 0, r.stderr
        rows = json_lines(r.stdout)
        assert [row["source"] for row in rows] == ["T", "C", "A", "P"]
        assert rows[0]["episodes"] == 1 and rows[1]["episodes"] == 1 and rows[2]["episodes"] == 2
    return out


# ---------------------------------------------------------------- robomimic
def robomimic_read(path: Path) -> tuple[dict, dict[str, list[dict]], int]:
    """Read a file the way robomimic does: FileUtils.get_env_metadata_from_dataset (data.attrs
    env_args), SequenceDataset.load_demo_info (mask/<key> byte strings, decoded, sorted by
    int(name[5:]), num_samples) and load_dataset_in_memory (obs/<k>, next_obs/<k>, actions, rewards, dones)."""
    with h5py.File(path, "r") as f:
        env_meta = json.loads(f["data"].attrs["env_args"])
        by_key = {}
        for key in f["mask"]:
            demos = [elem.decode("utf-8") for elem in np.array(f[f"mask/{key}"][:])]
            demos = [demos[i] for i in np.argsort([int(elem[5:]) for elem in demos])]
            by_key[key] = [{"name": ep, "num_samples": f[f"data/{ep}"].attrs["num_samples"],
                            "obs": {k: f[f"data/{ep}/obs/{k}"][()] for k in f[f"data/{ep}/obs"]},
                            "next_obs": {k: f[f"data/{ep}/next_obs/{k}"][()] for k in f[f"data/{ep}/next_obs"]},
                            **{k: f[f"data/{ep}/{k}"][()].astype("float32") for k in ("actions", "rewards", "dones")},
                            "actions64": f[f"data/{ep}/actions"][()], "attrs": dict(f[f"data/{ep}"].attrs)}
                           for ep in demos]
        return env_meta, by_key, int(f["data"].attrs["total"])


def test_robomimic_layout_reads_back_as_robomimic_reads_it(tcap: Path, exported):
    env_meta, by_key, total = robomimic_read(exported["robomimic"])
    assert env_meta["env_name"] == "dwl/Racetrack-v0" and env_meta["type"] == 2  # EnvType.GYM_TYPE
    assert env_meta["env_kwargs"]["track"]["name"] == "paper"
    points = store.read_all_points(tcap)
    assert set(by_key) == set(points)
    names = [d["name"] for demos in by_key.values() for d in demos]
    assert len(names) == len(set(names))  # filter keys are disjoint ...
    with h5py.File(exported["robomimic"], "r") as f:
        assert sorted(names) == sorted(f["data"])  # ... and cover every demo
    assert total == sum(len(o) for o, _ in points.values())
    for source, demos in by_key.items():
        obs = np.concatenate([d["obs"]["z"] for d in demos])
        act = np.concatenate([d["actions64"] for d in demos])
        np.testing.assert_array_equal(obs, points[source][0])
        np.testing.assert_array_equal(act, points[source][1])
        for d in demos:
            n = d["num_samples"]
            assert d["obs"]["z"].shape == (n, 5) and d["actions"].shape == (n, 2)
            assert d["rewards"].shape == (n,) and d["dones"].shape == (n,) and d["dones"][-1] == 1
            np.testing.assert_array_equal(d["next_obs"]["z"][:-1], d["obs"]["z"][1:])
            assert d["attrs"]["source"] == source
    demo = by_key["T"][0]
    run = store.read_run(tcap, int(demo["attrs"]["run"]))
    assert demo["attrs"]["start_step"] == 0 and demo["num_samples"] == run.episode.steps
    assert float(np.sum(np.array(demo["rewards"], dtype=np.float64))) == pytest.approx(run.episode.reward, abs=1e-6)
    # a C stretch of run 2: its next observation is the run's next one
    c = by_key["C"][0]
    practice = store.read_run(tcap, 2)
    s, n = int(c["attrs"]["start_step"]), c["num_samples"]
    np.testing.assert_array_equal(c["next_obs"]["z"][-1], practice.episode.obs[s + n])


def test_robomimic_env_args_make_the_env(exported):
    gym = pytest.importorskip("gymnasium")
    import dwl_cli.gym  # noqa: F401

    env_meta, _, _ = robomimic_read(exported["robomimic"])
    env = gym.make(env_meta["env_name"], **env_meta["env_kwargs"])  # what robomimic's EnvGym does
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


# ---------------------------------------------------------------- minari
def test_minari_loads_the_export(tcap: Path, exported, monkeypatch):
    minari = pytest.importorskip("minari")
    root = exported["minari"].parent / "minari-root"
    target = root / "dwl" / "paper-v0"
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(exported["minari"], target, dirs_exist_ok=True)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    points = store.read_all_points(tcap)
    for ds in (minari.MinariDataset(exported["minari"] / "data"), minari.load_dataset("dwl/paper-v0")):
        assert ds.spec.dataset_id == "dwl/paper-v0"
        assert ds.total_steps == sum(len(o) for o, _ in points.values())
        assert ds.observation_space.shape == (5,) and ds.action_space.shape == (2,)
        meta = list(ds.storage.get_episode_metadata(range(ds.total_episodes)))
        got: dict[str, list] = {}
        for ep, m in zip(ds.iterate_episodes(), meta):
            assert ep.observations.shape == (len(ep.actions) + 1, 5)
            assert ep.terminations[-1] != ep.truncations[-1] and not ep.terminations[:-1].any()
            got.setdefault(m["source"], []).append(ep)
        assert list(got) == ["T", "C", "A", "P"]
        for source, eps in got.items():
            np.testing.assert_array_equal(np.concatenate([e.observations[:-1] for e in eps]), points[source][0])
            np.testing.assert_array_equal(np.concatenate([e.actions for e in eps]), points[source][1])
        assert got["T"][0].terminations[-1] and got["C"][0].truncations[-1]
    env = ds.recover_environment()
    assert env.observation_space.contains(env.reset(seed=1)[0])


def test_minari_requirements_name_dwl_lfd_and_minari_finds_it_installed(exported, tmp_path, monkeypatch):
    """The export's `requirements` name the distribution dwl-lfd (not the index's unrelated `dwl`), and
    minari's recover_environment, which looks each one up with importlib.metadata.version, finds it."""
    minari = pytest.importorskip("minari")
    import warnings

    meta = json.loads((exported["minari"] / "data" / "metadata.json").read_text())
    assert meta["requirements"] == [f"dwl-lfd[gym]=={__version__}"]
    monkeypatch.syspath_prepend(str(tmp_path))  # the metadata a wheel of this tree installs
    dist_info(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # minari warns "Package ... is not installed" or a version mismatch
        env = minari.MinariDataset(exported["minari"] / "data").recover_environment()
    assert env.observation_space.contains(env.reset(seed=1)[0])
    assert env.spec.max_episode_steps == 3600  # the exported robot's time limit in steps


@pytest.mark.filterwarnings("ignore::UserWarning")  # minari's: no env_spec / eval_env for its reference dataset
def test_minari_export_matches_what_minari_itself_writes(exported, tmp_path, monkeypatch):
    """The same metadata keys, episode datasets, attributes and dtypes as minari's own writer."""
    minari = pytest.importorskip("minari")
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    buf = EpisodeBuffer(observations=np.zeros((4, 5)), actions=np.zeros((3, 2)), rewards=np.zeros(3),
                        terminations=np.array([False, False, True]), truncations=np.zeros(3, bool), infos={})
    ref = minari.create_dataset_from_buffers(
        "ref/tiny-v0", [buf], observation_space=spaces.Box(0.0, 3.0, (5,), np.float64),
        action_space=spaces.Box(-1.0, 1.0, (2,), np.float64), algorithm_name="x", author="x",
        author_email="x@example.org", code_permalink="https://example.org", description="x")
    ref_dir = Path(ref.spec.data_path)
    theirs = json.loads((ref_dir / "metadata.json").read_text())
    ours = json.loads((exported["minari"] / "data" / "metadata.json").read_text())
    assert set(theirs) <= set(ours)
    assert ours["minari_version"] == minari.__version__ == MINARI_VERSION
    with h5py.File(ref_dir / "main_data.hdf5", "r") as a, h5py.File(exported["minari"] / "data" / "main_data.hdf5", "r") as b:
        ra, rb = a["episode_0"], b["episode_0"]
        assert set(ra.attrs) <= set(rb.attrs)
        for key in ("observations", "actions", "rewards", "terminations", "truncations"):
            assert ra[key].dtype == rb[key].dtype and ra[key].ndim == rb[key].ndim, key


# ---------------------------------------------------------------- import and round trips
@pytest.mark.parametrize("fmt", ["robomimic", "minari"])
def test_export_then_import_gives_the_same_points_per_source(tcap: Path, exported, tmp_path, fmt):
    back = tmp_path / "back.h5"
    r = dwl("demonstrate", "--teacher-file", exported[fmt], "--store", back, "--json")
    assert r.exit_code == 0, r.stderr
    assert [row["source"] for row in json_lines(r.stdout)] == ["T", "C", "A", "P"]
    before, after = store.read_all_points(tcap), store.read_all_points(back)
    assert list(before) == list(after)
    for name in before:
        np.testing.assert_array_equal(before[name][0], after[name][0])
        np.testing.assert_array_equal(before[name][1], after[name][1])
    kinds = {s.name: s.kind for s in store.read_summary(back).sources}
    assert kinds == {"T": "teacher", "C": "confirmation", "A": "advice", "P": "teacher"}


def _robomimic_file(path: Path, masks: dict[str, list[str]], n_demos: int = 3, split_obs: bool = True) -> Path:
    """A robomimic file as another tool writes it: obs/lr ... obs/flag, no dwl attributes."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        g = f.create_group("data")
        g.attrs["env_args"] = json.dumps({"env_name": "x", "type": 2, "env_kwargs": {}})
        for i in range(n_demos):
            d = g.create_group(f"demo_{i}")
            d.attrs["num_samples"] = 4
            z = np.column_stack([rng.uniform(0, 3, (4, 3)), rng.uniform(0, 10, 4), np.full(4, 0.5)])
            if split_obs:
                for j, k in enumerate(("lr", "cr", "rr", "ratio", "flag")):
                    d.create_dataset(f"obs/{k}", data=z[:, j:j + 1])
            else:
                d.create_dataset("obs/z", data=z)
            d.create_dataset("actions", data=np.column_stack([rng.uniform(0, 1, 4), rng.uniform(-0.5, 0.5, 4)]))
        g.attrs["total"] = 4 * n_demos
        for key, demos in masks.items():
            f.create_dataset(f"mask/{key}", data=np.array(demos, dtype="S"))
    return path


@pytest.mark.parametrize("fmt", ["robomimic", "minari"])
def test_a_new_store_takes_the_track_the_file_records(tmp_path: Path, fmt: str):
    made = tmp_path / "chicane.h5"
    assert dwl("demonstrate", "--track", "chicane", "--profile", "expert", "--store", made).exit_code == 0
    out = tmp_path / ("x.hdf5" if fmt == "robomimic" else "x")
    assert dwl("export", "--format", fmt, out, "--store", made).exit_code == 0
    assert dwl("demonstrate", "--teacher-file", out, "--store", tmp_path / "a.h5").exit_code == 0
    assert store.read_summary(tmp_path / "a.h5").track == store.read_summary(made).track  # not the default paper
    assert dwl("demonstrate", "--teacher-file", out, "--store", tmp_path / "b.h5", "--track", "paper").exit_code == 0
    assert store.read_summary(tmp_path / "b.h5").track.name == "paper"  # --track still decides


def test_a_recorded_track_that_is_not_valid_is_refused(tmp_path: Path):
    src = _robomimic_file(tmp_path / "odd.hdf5", {})
    with h5py.File(src, "r+") as f:
        f["data"].attrs["env_args"] = json.dumps({"env_name": "dwl/Racetrack-v0", "type": 2,
                                                  "env_kwargs": {"track": {"name": "t", "width": -1, "pieces": []}}})
    refused(dwl("demonstrate", "--teacher-file", src, "--store", tmp_path / "s.h5"),
                   "odd.hdf5", "env_args", "--track")
    assert not (tmp_path / "s.h5").exists()


def test_import_takes_sources_from_filter_keys(tmp_path: Path):
    src = _robomimic_file(tmp_path / "other.hdf5", {"expert": ["demo_0", "demo_2"], "novice": ["demo_1"]}, n_demos=4)
    path = tmp_path / "s.h5"
    r = dwl("demonstrate", "--teacher-file", src, "--store", path, "--source", "rest", "--json")
    assert r.exit_code == 0, r.stderr
    rows = {row["source"]: row["points"] for row in json_lines(r.stdout)}
    assert rows == {"expert": 8, "novice": 4, "rest": 4}  # demo_3 has no filter key: --source
    s = store.read_summary(path)
    assert {x.name: x.kind for x in s.sources} == {"expert": "teacher", "novice": "teacher", "rest": "teacher"}
    with h5py.File(src, "r") as f:
        want = np.concatenate([np.column_stack([f[f"data/demo_{i}/obs/{k}"][()] for k in ("lr", "cr", "rr", "ratio", "flag")])
                               for i in (0, 2)])
    np.testing.assert_array_equal(store.read_points(path, "expert")[0], want)


def test_import_refusals_leave_the_store_untouched(tcap: Path, tmp_path: Path):
    path = tmp_path / "s.h5"
    shutil.copyfile(tcap, path)
    before = path.read_bytes()
    overlap = _robomimic_file(tmp_path / "overlap.hdf5", {"train": ["demo_0", "demo_1"], "half": ["demo_1"]})
    refused(dwl("demonstrate", "--teacher-file", overlap, "--store", path), "overlap.hdf5", "mask/train", "demo_1", "disjoint")
    far = _robomimic_file(tmp_path / "far.hdf5", {}, split_obs=False)
    with h5py.File(far, "r+") as f:
        f["data/demo_1/obs/z"][2, 1] = 7.5
    refused(dwl("demonstrate", "--teacher-file", far, "--store", path), "far.hdf5", "point 6", "'cr'", "outside [0, 3]")
    bad_space = _minari_copy(tcap, tmp_path)
    meta_file = bad_space / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta["observation_space"] = box_json(np.zeros(3), np.ones(3))
    meta_file.write_text(json.dumps(meta))
    refused(dwl("demonstrate", "--teacher-file", bad_space, "--store", path), "metadata.json", "observation_space", "(5,)")
    fake = tmp_path / "fake.hdf5"
    fake.write_text("not hdf5")
    refused(dwl("demonstrate", "--teacher-file", fake, "--store", path), "fake.hdf5", "not an HDF5 file", "robomimic")
    assert path.read_bytes() == before


def _minari_copy(tcap: Path, tmp_path: Path) -> Path:
    out = tmp_path / "m"
    assert dwl("export", "--format", "minari", out, "--store", tcap).exit_code == 0
    return out


# ---------------------------------------------------------------- the command
def test_export_refuses_an_existing_output_unless_forced(tcap: Path, tmp_path: Path):
    out = tmp_path / "x.hdf5"
    out.write_text("keep me")
    refused(dwl("export", "--format", "robomimic", out, "--store", tcap), "x.hdf5", "already exists", "--force")
    assert out.read_text() == "keep me"
    r = dwl("export", "--format", "robomimic", out, "--store", tcap, "--force")
    assert r.exit_code == 0, r.stderr
    assert detect(out) == "robomimic"
    assert [p.name for p in tmp_path.iterdir()] == ["x.hdf5"]  # no temporary left beside it


@pytest.mark.parametrize("args, words", [
    (("--format", "minari", "--dataset-id", "bad id!"), ("--dataset-id", "bad id!", "dwl/paper-v0")),
    (("--format", "robomimic", "--dataset-id", "dwl/x-v0"), ("--dataset-id", "minari")),
    (("--format", "parquet"), ("--format", "parquet")),
])
def test_export_bad_options(tcap: Path, tmp_path: Path, args, words):
    refused(dwl("export", tmp_path / "o", "--store", tcap, *args), *words)
    assert not (tmp_path / "o").exists()


def test_export_of_a_missing_store(tmp_path: Path):
    refused(dwl("export", "--format", "robomimic", tmp_path / "o.hdf5", "--store", tmp_path / "none.h5"), "none.h5", "no such store")


def test_stretches_cut_at_runs_and_gaps():
    run = np.array([1, 1, 1, 2, 2, 2, -1, -1])
    step = np.array([0, 1, 5, 3, 4, 5, -1, -1])
    assert stretches(run, step) == [(0, 2), (2, 3), (3, 6), (6, 8)]
    assert stretches(np.zeros(0, int), np.zeros(0, int)) == []


def test_a_registered_format_is_exported_through_the_registry(tcap: Path, tmp_path: Path, monkeypatch):
    """A new format is one module plus one registration line: export finds it, passes its option, refuses others'."""
    written = {}
    fake = types.SimpleNamespace(
        NAME="fake", WHAT="a fake file", DIRECTORY=False, LAYOUT="x", OUT="a file", OPTIONS=("level",),
        check_options=lambda **o: None, write=lambda out, data, *, force=False, **o: written.update(o, n=len(data.episodes)),
        sniff=lambda p: False, read=None, recorded_env=None)
    monkeypatch.setitem(formats.REGISTRY, "fake", fake)
    monkeypatch.setattr(formats, "FORMATS", (*formats.FORMATS, "fake"))
    rows = export(tcap, fmt="fake", out=tmp_path / "o", level="3", dataset_id=None)
    assert [r.source for r in rows] == ["T", "C", "A", "P"] and written == {"level": "3", "n": sum(r.episodes for r in rows)}
    with pytest.raises(InputError, match="--level: only applies to --format fake"):
        export(tcap, fmt="robomimic", out=tmp_path / "o.hdf5", level="3")
    assert formats.format_help().endswith(" or fake (x).")
