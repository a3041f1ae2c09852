"""dwl_cli.formats (registry, robomimic, minari) and `dwl export`: files written, read back by their tools, imported."""

from __future__ import annotations

import json
import shutil
import types
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from helpers import commit_elsewhere, dist_info, dwl, json_lines, raised, refused

from dwl_cli import __version__, store
from dwl_cli.app.export import export
from dwl_cli.errors import InputError
import dwl_cli.formats as formats
from dwl_cli.formats import detect, stretches
from dwl_cli.formats.common import box_json
from dwl_cli.formats.minari import MINARI_VERSION

ROOT = Path(__file__).resolve().parents[1]


def _copy(src: Path, to: Path) -> Path:
    """A copy of the store directory ``src`` at ``to``, to write to."""
    shutil.copytree(src, to)
    return to


def _files(path: Path) -> dict[str, bytes]:
    """Every file under the store directory ``path`` (by its path inside it) with its bytes."""
    return {p.relative_to(path).as_posix(): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tcap(tmp_path_factory) -> Path:
    """A store with T (a demonstration), C and A (advice on a practice run) and P (pairs without a run)."""
    path = tmp_path_factory.mktemp("interop") / "store"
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


@pytest.mark.slow
def test_robomimic_layout_reads_back_as_robomimic_reads_it(tcap: Path, exported):
    env_meta, by_key, total = robomimic_read(exported["robomimic"])
    assert env_meta["env_name"] == "dwl/Racetrack-v0" and env_meta["type"] == 2  # EnvType.GYM_TYPE
    assert env_meta["env_kwargs"]["track"]["name"] == "paper"
    points = store.read_all_points(tcap)
    splits = {"train", "valid"} | {f"{s}_{part}" for s in points for part in ("train", "valid")}
    assert set(by_key) == set(points) | splits
    by_key = {k: v for k, v in by_key.items() if k in points}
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


@pytest.mark.slow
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
@pytest.mark.slow  # its contract: test_contracts (faster, every rule / format)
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


def _robomimic_file(path: Path, masks: dict[str, list[str]], n_demos: int = 3, split_obs: bool = True,
                    env_name: str = "") -> Path:
    """A robomimic file as another tool writes it: obs/lr ... obs/flag, no dwl attributes."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        g = f.create_group("data")
        g.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 2, "env_kwargs": {}})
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
@pytest.mark.slow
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


@pytest.mark.parametrize("fmt", ["robomimic", "minari"])
def test_import_reports_each_sources_episodes_steps_and_points(tcap: Path, exported, tmp_path: Path, fmt: str):
    """What the export wrote per source (its --json) is what the import reports, in --json and in the table,
    which has no run, distance or reward columns."""
    r = dwl("export", "--format", fmt, tmp_path / "again", "--store", tcap, "--json")
    wrote = {row["source"]: (row["episodes"], row["steps"]) for row in json_lines(r.stdout)}
    points = {s.name: s.n_points for s in store.read_summary(tcap).sources}
    r = dwl("demonstrate", "--teacher-file", exported[fmt], "--store", tmp_path / "j.h5", "--json")
    assert r.exit_code == 0, r.stderr
    rows = json_lines(r.stdout)
    assert {row["source"]: (row["episodes"], row["steps"]) for row in rows} == wrote
    assert {row["source"]: row["points"] for row in rows} == points
    assert all(row["run"] is None and row["reward"] is None and row["distance"] is None for row in rows)
    r = dwl("demonstrate", "--teacher-file", exported[fmt], "--store", tmp_path / "t.h5")
    assert r.exit_code == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == f"imported -> {tmp_path / 't.h5'}"
    head = lines[2]
    assert all(h in head for h in ("Source", "From", "Episodes", "Steps", "Points"))
    assert not any(h in head for h in ("Run", "Reward", "Distance", "Outcome"))
    for name, (episodes, steps) in wrote.items():
        cells = next(line for line in lines if line.split("│")[1:2] == [f" {name:<6} "]).split("│")
        assert [c.strip() for c in cells[3:6]] == [str(episodes), str(steps), str(points[name])]


def test_import_takes_sources_from_filter_keys(tmp_path: Path):
    src = _robomimic_file(tmp_path / "other.hdf5", {"expert": ["demo_0", "demo_2"], "novice": ["demo_1"]}, n_demos=4)
    path = tmp_path / "s.h5"
    r = dwl("demonstrate", "--teacher-file", src, "--store", path, "--source", "rest", "--json")
    assert r.exit_code == 0, r.stderr
    rows = {row["source"]: (row["episodes"], row["steps"], row["points"]) for row in json_lines(r.stdout)}
    assert rows == {"expert": (2, 8, 8), "novice": (1, 4, 4), "rest": (1, 4, 4)}  # demo_3 has no filter key: --source
    s = store.read_summary(path)
    assert {x.name: x.kind for x in s.sources} == {"expert": "teacher", "novice": "teacher", "rest": "teacher"}
    with h5py.File(src, "r") as f:
        want = np.concatenate([np.column_stack([f[f"data/demo_{i}/obs/{k}"][()] for k in ("lr", "cr", "rr", "ratio", "flag")])
                               for i in (0, 2)])
    np.testing.assert_array_equal(store.read_points(path, "expert")[0], want)


def test_import_refusals_leave_the_store_untouched(tcap: Path, tmp_path: Path):
    path = _copy(tcap, tmp_path / "store")
    before = _files(path)
    overlap = _robomimic_file(tmp_path / "overlap.hdf5", {"all": ["demo_0", "demo_1"], "half": ["demo_1"]})
    refused(dwl("demonstrate", "--teacher-file", overlap, "--store", path), "overlap.hdf5", "mask/all", "demo_1",
            "disjoint", "--source-keys")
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
    assert _files(path) == before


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


def _datasets(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        out: dict[str, np.ndarray] = {}
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        return out


@pytest.mark.slow
def test_export_writes_one_version_of_the_store_while_another_process_commits(tcap: Path, tmp_path: Path,
                                                                             monkeypatch):
    """The summary, points, origins and runs of an export come from one snapshot: a commit by another process
    after the export has read the summary (a new run and its points) is not in the file, which is the old
    version's export, byte for byte in every dataset."""
    path, old = _copy(tcap, tmp_path / "store"), _copy(tcap, tmp_path / "old")
    first, version = store.Snapshot.summary, store.read_summary(path).version
    committed = []

    def summary_then_commit(snap):
        s = first(snap)
        if not committed:
            committed.append(snap.path)
            commit_elsewhere(snap.path)
        return s

    monkeypatch.setattr(store.Snapshot, "summary", summary_then_commit)
    r = dwl("export", "--format", "robomimic", tmp_path / "o.hdf5", "--store", path, "--json")
    monkeypatch.undo()
    assert r.exit_code == 0, r.stderr
    runs = len(store.read_summary(old).runs)
    after = store.read_summary(path)
    assert committed and after.version == version + 1 and len(after.runs) == runs + 1  # committed meanwhile
    want = dwl("export", "--format", "robomimic", tmp_path / "old.hdf5", "--store", old, "--json")
    assert json_lines(r.stdout) == [{**row, "out": str(tmp_path / "o.hdf5")} for row in json_lines(want.stdout)]
    got, expected = _datasets(tmp_path / "o.hdf5"), _datasets(tmp_path / "old.hdf5")
    assert sorted(got) == sorted(expected) and "data/demo_0/actions" in got
    for name, a in expected.items():
        np.testing.assert_array_equal(got[name], a, err_msg=name)
    now = dwl("export", "--format", "robomimic", tmp_path / "new.hdf5", "--store", path, "--json")
    assert json_lines(now.stdout)[0]["episodes"] == json_lines(want.stdout)[0]["episodes"] + 1  # the new run's T stretch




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
    rows = export(tcap, format="fake", out=tmp_path / "o", format_options={"level": "3"}, dataset_id=None)
    assert [r.source for r in rows] == ["T", "C", "A", "P"] and written == {"level": "3", "n": sum(r.episodes for r in rows)}
    with pytest.raises(InputError, match="--level: only applies to --format fake"):
        export(tcap, format="robomimic", out=tmp_path / "o.hdf5", format_options={"level": "3"})
    assert formats.format_help().endswith(" or fake (x).")


# ---------------------------------------------------------------- robomimic: the train/valid split
def robomimic_masks(path: Path) -> dict[str, list[str]]:
    """mask/<key> -> its demos, as robomimic reads them (byte strings decoded)."""
    with h5py.File(path, "r") as f:
        assert all(f[f"mask/{k}"].dtype.kind == "S" for k in f["mask"])  # arrays of b"demo_N"
        return {k: [d.decode("utf-8") for d in np.array(f[f"mask/{k}"][:])] for k in f["mask"]}


def split_train_val(path: Path, ratio: float = 0.1, filter_key: str | None = None) -> None:
    """robomimic 0.3.0's scripts/split_train_val.py (np.random.seed(0), then split_train_val_from_hdf5 and
    FileUtils.create_hdf5_filter_key), as it reads and writes the file."""
    np.random.seed(0)
    with h5py.File(path, "r") as f:
        demos = (sorted([elem.decode("utf-8") for elem in np.array(f[f"mask/{filter_key}"])]) if filter_key
                 else sorted(list(f["data"].keys())))
    mask = np.zeros(len(demos))
    mask[:int(ratio * len(demos))] = 1.0
    np.random.shuffle(mask)
    mask = mask.astype(int)
    names = ("train", "valid") if filter_key is None else (f"{filter_key}_train", f"{filter_key}_valid")
    for name, inds in zip(names, ((1 - mask).nonzero()[0], mask.nonzero()[0])):
        with h5py.File(path, "a") as f:
            if f"mask/{name}" in f:
                del f[f"mask/{name}"]
            f[f"mask/{name}"] = np.array([demos[i] for i in inds], dtype="S")


def test_robomimic_export_writes_a_seeded_split_per_source(tcap: Path, tmp_path: Path):
    out = tmp_path / "split.hdf5"
    assert dwl("export", "--format", "robomimic", out, "--store", tcap, "--valid-fraction", "0.5", "--seed", "3").exit_code == 0
    masks = robomimic_masks(out)
    sources = ["T", "C", "A", "P"]
    with h5py.File(out, "r") as f:
        every = sorted(f["data"], key=lambda k: int(k[5:]))
    assert sorted(masks["train"] + masks["valid"], key=lambda k: int(k[5:])) == every
    assert not set(masks["train"]) & set(masks["valid"])
    for s in sources:
        n = len(masks[s])
        assert sorted(masks[f"{s}_train"] + masks[f"{s}_valid"]) == sorted(masks[s])
        assert len(masks[f"{s}_valid"]) == int(0.5 * n)  # split_train_val.py's count, per source
        assert set(masks[f"{s}_valid"]) <= set(masks["valid"])
    assert masks["A_valid"] and not masks["T_valid"]  # 2 A demos: one valid; 1 T demo: none
    again = tmp_path / "again.hdf5"
    assert dwl("export", "--format", "robomimic", again, "--store", tcap, "--valid-fraction", "0.5", "--seed", "3").exit_code == 0
    assert robomimic_masks(again) == masks
    with h5py.File(out, "r") as f:
        assert f["data"].attrs["total"] == sum(len(store.read_points(tcap, s)[0]) for s in sources)
    bare = tmp_path / "bare.hdf5"
    assert dwl("export", "--format", "robomimic", bare, "--store", tcap, "--valid-fraction", "0").exit_code == 0
    assert set(robomimic_masks(bare)) == set(sources)


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(0, 30), min_size=1, max_size=4), fraction=st.floats(0, 0.99), seed=st.integers(0, 2**32))
def test_the_split_covers_each_source_once_with_robomimics_count(sizes, fraction, seed):
    from dwl_cli.formats.robomimic import split

    starts = np.concatenate([[0], np.cumsum(sizes)])
    demos = {f"s{i}": list(range(starts[i], starts[i + 1])) for i in range(len(sizes))}
    keys = split(demos, fraction, seed)
    if fraction == 0:
        assert keys == {}
        return
    for name, numbers in demos.items():
        train, valid = keys[f"{name}_train"], keys[f"{name}_valid"]
        assert sorted(train + valid) == numbers and not set(train) & set(valid)
        assert len(valid) == int(fraction * len(numbers)) and train == sorted(train) and valid == sorted(valid)
    assert sorted(keys["train"] + keys["valid"]) == list(range(starts[-1])) and keys["valid"] == sorted(keys["valid"])
    assert split(demos, fraction, seed) == keys


def test_the_split_follows_the_seed():
    from dwl_cli.formats.robomimic import split

    demos = {"A": list(range(0, 40)), "B": list(range(40, 47)), "E": []}
    keys = split(demos, 0.25, seed=0)
    assert [len(keys[f"{s}_valid"]) for s in demos] == [10, 1, 0]
    assert keys["valid"] == sorted(keys["A_valid"] + keys["B_valid"]) and len(keys["train"]) == 47 - 11
    assert split(demos, 0.25, seed=0) == keys and split(demos, 0.25, seed=1)["A_valid"] != keys["A_valid"]
    assert split(demos, 0.0, seed=0) == {}


@pytest.mark.parametrize("args, words", [
    (("--format", "robomimic", "--valid-fraction", "1"), ("--valid-fraction", "[0, 1)")),
    (("--format", "robomimic", "--valid-fraction", "-0.1"), ("--valid-fraction",)),
    (("--format", "minari", "--seed", "1"), ("--seed", "robomimic")),
    (("--format", "minari", "--valid-fraction", "0.2"), ("--valid-fraction", "robomimic")),
])
def test_export_split_options_are_checked(tcap: Path, tmp_path: Path, args, words):
    refused(dwl("export", tmp_path / "o", "--store", tcap, *args), *words)
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_source_named_like_a_split_key_needs_no_split(tmp_path: Path):
    path = tmp_path / "s.h5"
    assert dwl("demonstrate", "--store", path, "--source", "train").exit_code == 0
    out = tmp_path / "o.hdf5"
    refused(dwl("export", "--format", "robomimic", out, "--store", path), "source 'train'", "--valid-fraction 0")
    assert not out.exists()
    assert dwl("export", "--format", "robomimic", out, "--store", path, "--valid-fraction", "0").exit_code == 0
    assert robomimic_masks(out) == {"train": ["demo_0"]}
    back = tmp_path / "back.h5"  # train is a split by default: the demo takes its source attribute, train
    r = dwl("demonstrate", "--teacher-file", out, "--store", back, "--source-keys", "train", "--json")
    assert r.exit_code == 0, r.stderr
    assert [row["source"] for row in json_lines(r.stdout)] == ["train"]


@pytest.mark.parametrize("filter_key", [None, "A"])
def test_export_then_robomimics_split_then_import(tcap: Path, exported, tmp_path: Path, filter_key):
    """The round trip export -> split_train_val.py (which replaces mask/train and mask/valid, or writes
    mask/A_train and mask/A_valid) -> import: the splits are not sources, every source comes back."""
    path = tmp_path / "split.hdf5"
    shutil.copyfile(exported["robomimic"], path)
    split_train_val(path, 0.5, filter_key)
    masks = robomimic_masks(path)
    assert len(masks["train" if filter_key is None else "A_train"]) > 0
    back = tmp_path / "back.h5"
    r = dwl("demonstrate", "--teacher-file", path, "--store", back, "--json")
    assert r.exit_code == 0, r.stderr
    assert [row["source"] for row in json_lines(r.stdout)] == ["T", "C", "A", "P"]
    for name, (obs, act) in store.read_all_points(tcap).items():
        got = store.read_points(back, name)
        np.testing.assert_array_equal(got[0], obs)
        np.testing.assert_array_equal(got[1], act)


def test_source_keys_choose_the_sources(tmp_path: Path):
    masks = {"expert": ["demo_0", "demo_2"], "novice": ["demo_1"], "20_percent": ["demo_0"],
             "20_percent_train": ["demo_0"], "train": ["demo_0", "demo_1", "demo_2"], "valid": ["demo_3"]}
    src = _robomimic_file(tmp_path / "keys.hdf5", masks, n_demos=4)
    path = tmp_path / "s.h5"
    refused(dwl("demonstrate", "--teacher-file", src, "--store", path), "mask/20_percent", "mask/expert",
            "--source-keys")  # 20_percent (not a split: no key is its base) overlaps expert
    r = dwl("demonstrate", "--teacher-file", src, "--store", path, "--source-keys", "expert, novice", "--json")
    assert r.exit_code == 0, r.stderr
    assert {row["source"]: row["points"] for row in json_lines(r.stdout)} == {"expert": 8, "novice": 4, "T": 4}
    other = tmp_path / "o.h5"
    refused(dwl("demonstrate", "--teacher-file", src, "--store", other, "--source-keys", "expert,nope"),
            "--source-keys", "nope", "keys.hdf5", "20_percent_train")
    refused(dwl("demonstrate", "--store", other, "--source-keys", "expert"), "--source-keys", "robomimic")
    refused(dwl("demonstrate", "--store", other, "--source-keys", " , "), "--source-keys")
    assert not other.exists()


def test_robomimic_observations_as_flat_and_unknown_keys_refused(tmp_path: Path):
    src = _robomimic_file(tmp_path / "flat.hdf5", {}, split_obs=False)
    with h5py.File(src, "r+") as f:
        want = np.concatenate([f[f"data/demo_{i}/obs/z"][()] for i in range(3)])
        for i in range(3):
            f.move(f"data/demo_{i}/obs/z", f"data/demo_{i}/obs/flat")  # robomimic's EnvGym key
    path = tmp_path / "s.h5"
    assert dwl("demonstrate", "--teacher-file", src, "--store", path).exit_code == 0
    np.testing.assert_array_equal(store.read_points(path, "T")[0], want)
    with h5py.File(src, "r+") as f:
        f["data/demo_1/obs/robot0_eef_pos"] = np.zeros((4, 3))
    refused(dwl("demonstrate", "--teacher-file", src, "--store", tmp_path / "x.h5"),
            "flat.hdf5", "data/demo_1/obs", "robot0_eef_pos", "another robot")
    assert not (tmp_path / "x.h5").exists()


def test_a_robomimic_file_of_another_env_is_refused(tmp_path: Path, demonstrated: Path, copy_store):
    lift = _robomimic_file(tmp_path / "lift.hdf5", {}, split_obs=False, env_name="Lift")
    path = copy_store(demonstrated)
    before = _files(path)
    refused(dwl("demonstrate", "--teacher-file", lift, "--store", path), "lift.hdf5", "env_args", "'Lift'",
            "dwl/Racetrack-v0")
    assert _files(path) == before


# ---------------------------------------------------------------- Minari: step infos, combining, other tools' datasets
def test_minari_step_infos_carry_outcome_progress_and_source(tcap: Path, exported, monkeypatch, tmp_path: Path):
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ds = minari.MinariDataset(exported["minari"] / "data")
    eps = list(ds.iterate_episodes())
    for ep in eps:
        assert set(ep.infos) == {"progress", "steps", "execution_reward", "outcome", "source", "kind", "run"}
        assert all(len(v) == len(ep.observations) for v in ep.infos.values())  # one per observation, as DataCollector
    t, c = eps[0], eps[1]
    run = store.read_run(tcap, int(t.infos["run"][0])).episode
    assert t.infos["source"][0] == b"T" and list(t.infos["steps"]) == list(range(run.steps + 1))
    np.testing.assert_array_equal(t.infos["progress"], np.concatenate([[0.0], run.progress]))
    assert t.infos["execution_reward"][-1] == pytest.approx(run.reward)
    assert [o.decode() for o in t.infos["outcome"]] == ["running"] * run.steps + [run.outcome]
    practice = store.read_run(tcap, 2).episode
    s = int(c.infos["steps"][0])
    np.testing.assert_array_equal(c.infos["progress"], np.concatenate([[0.0], practice.progress])[s:s + len(c.actions) + 1])
    assert {o.decode() for o in c.infos["outcome"]} == {"running"}  # the run goes on after the stretch
    assert set(eps[-1].infos["outcome"]) == {b"unknown"} and np.isnan(eps[-1].infos["progress"]).all()  # P: no run
    advised = ds.filter_episodes(lambda ep: ep.infos["source"][0] == b"A")  # Minari's own selection
    assert advised.total_episodes == 2 and {e.infos["kind"][0] for e in advised.iterate_episodes()} == {b"advice"}


@pytest.mark.slow
def test_minari_combine_datasets_keeps_what_dwl_needs(tcap: Path, tmp_path: Path, monkeypatch):
    minari = pytest.importorskip("minari")
    root = tmp_path / "root"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    for name in ("a", "b"):
        assert dwl("export", "--format", "minari", root / "dwl" / f"{name}-v0", "--store", tcap,
                   "--dataset-id", f"dwl/{name}-v0").exit_code == 0
    combined = minari.combine_datasets([minari.load_dataset("dwl/a-v0"), minari.load_dataset("dwl/b-v0")], "dwl/ab-v0")
    assert combined.total_episodes == 2 * minari.load_dataset("dwl/a-v0").total_episodes
    back = tmp_path / "back.h5"
    r = dwl("demonstrate", "--teacher-file", root / "dwl" / "ab-v0", "--store", back, "--json")
    assert r.exit_code == 0, r.stderr
    assert [row["source"] for row in json_lines(r.stdout)] == ["T", "C", "A", "P"]
    assert {s.name: s.kind for s in store.read_summary(back).sources} == {
        "T": "teacher", "C": "confirmation", "A": "advice", "P": "teacher"}
    assert store.read_summary(back).track == store.read_summary(tcap).track  # env_spec survives the combination
    for name, (obs, act) in store.read_all_points(tcap).items():
        got = store.read_points(back, name)
        np.testing.assert_array_equal(got[0], np.concatenate([obs, obs]))
        np.testing.assert_array_equal(got[1], np.concatenate([act, act]))


def test_minari_export_makes_missing_directories_on_a_fresh_machine(tcap: Path, tmp_path: Path, monkeypatch):
    """The README's example with no ~/.minari: `dwl export --format minari $ROOT/dwl/paper-v0` then load_dataset."""
    minari = pytest.importorskip("minari")
    root = tmp_path / "fresh" / ".minari" / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    r = dwl("export", "--format", "minari", root / "dwl" / "paper-v0", "--store", tcap)
    assert r.exit_code == 0, r.stderr
    assert minari.load_dataset("dwl/paper-v0").total_episodes == 5
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    refused(dwl("export", "--format", "minari", blocker / "dwl" / "paper-v0", "--store", tcap), "afile", "not a directory")


@pytest.mark.filterwarnings("ignore:`eval_env` is set to None")
def test_a_dataset_recorded_with_minaris_data_collector_makes_a_store(tmp_path: Path, monkeypatch):
    """minari.DataCollector(gym.make("dwl/Racetrack-v0", track=...)) records the env's keyword arguments (a
    track name); a new store takes that track, or --track / --robot."""
    minari = pytest.importorskip("minari")
    pytest.importorskip("jax")  # DataCollector's episode buffers need minari[create]
    gym = pytest.importorskip("gymnasium")
    import dwl_cli.gym  # noqa: F401

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    env = minari.DataCollector(gym.make("dwl/Racetrack-v0", track="chicane"), record_infos=True)
    for seed in (0, 1):
        env.reset(seed=seed)
        for _ in range(30):
            if any(env.step(np.array([0.6, 0.05]))[2:4]):
                break
    ds = env.create_dataset("tests/chicane-v0", algorithm_name="constant", author="t", author_email="t@example.org",
                            code_permalink="https://example.org", description="two short episodes")
    eps = list(ds.iterate_episodes())
    assert "outcome" in eps[0].infos  # the env's info, recorded
    path = tmp_path / "from-minari.h5"
    r = dwl("demonstrate", "--teacher-file", Path(ds.spec.data_path), "--store", path, "--json")
    assert r.exit_code == 0, r.stderr
    assert store.read_summary(path).track.name == "chicane"
    obs, act = store.read_points(path, "T")
    np.testing.assert_array_equal(obs, np.concatenate([e.observations[:-1] for e in eps]))
    np.testing.assert_array_equal(act, np.concatenate([e.actions for e in eps]))
    given = tmp_path / "given.h5"
    robot = tmp_path / "robot.toml"
    robot.write_text("v_max = 1.0\n")
    r = dwl("demonstrate", "--teacher-file", Path(ds.spec.data_path), "--store", given, "--track", "paper", "--robot", robot)
    assert r.exit_code == 0, r.stderr
    assert store.read_summary(given).track.name == "paper"


def test_a_minari_dataset_of_another_env_is_refused(tcap: Path, tmp_path: Path):
    ds = _minari_copy(tcap, tmp_path)
    meta_file = ds / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    spec = json.loads(meta["env_spec"])
    meta["env_spec"] = json.dumps(dict(spec, id="CartPole-v1", entry_point="gymnasium.envs.classic_control:CartPoleEnv"))
    meta_file.write_text(json.dumps(meta))
    refused(dwl("demonstrate", "--teacher-file", ds, "--store", tmp_path / "s.h5"), "metadata.json", "'CartPole-v1'",
            "dwl/Racetrack-v0")
    assert not (tmp_path / "s.h5").exists()
    refused(dwl("demonstrate", "--teacher-file", ds, "--store", tmp_path / "s.h5", "--source-keys", "A"),
            "--source-keys", "robomimic")


def test_a_recorded_env_names_its_track_and_robot_as_gym_make_takes_them(tmp_path: Path):
    from dwl_cli.core.models import RobotConfig
    from dwl_cli.formats.common import env_from_spec

    where = tmp_path / "metadata.json"
    track, robot = env_from_spec({"id": "dwl/Racetrack-v0", "kwargs": {"track": "chicane"}}, where, "env_spec")
    assert track.name == "chicane" and robot == RobotConfig()
    assert env_from_spec({"id": "dwl/Racetrack-v0", "kwargs": {}}, where, "env_spec")[0].name == "paper"  # the env's default
    assert env_from_spec({"id": "dwl/Racetrack-v0", "kwargs": {"track": "nowhere"}}, where, "env_spec", track=False) == (None, RobotConfig())
    assert env_from_spec({"env_name": "", "env_kwargs": {}}, where, "env_args") is None
    refused(raised(InputError, env_from_spec, {"id": "dwl/Racetrack-v0", "kwargs": {"track": "nowhere"}}, where,
                   "env_spec"), "metadata.json", "env_spec", "nowhere", "--track")
