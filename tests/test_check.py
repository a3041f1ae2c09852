"""`dwl check` (dwl_cli.app.check): a sound store passes; each kind of damage is found, named and exits 1."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import dwl, refused

from dwl_cli import store
from dwl_cli.app import check
from dwl_cli.store import index


@pytest.fixture(scope="module")
def sound(tmp_path_factory) -> Path:
    """A demonstration (run 1), a practice run without advice (2), advised, and two practice runs (3, 4)."""
    path = tmp_path_factory.mktemp("c") / "dwl.h5"
    assert dwl("demonstrate", "--store", path, "--seed", "5").exit_code == 0
    assert dwl("practice", "--store", path, "--runs", "1", "--advisor", "none", "--seed", "5").exit_code == 0
    assert dwl("advise", "--store", path, "--run", "2", "--advisor", "scripted").exit_code == 0
    r = dwl("practice", "--store", path, "--runs", "2", "--seed", "5", "--update", "baseline")
    assert r.exit_code == 0, r.stderr
    return path


@pytest.fixture
def copy(sound: Path, tmp_path: Path) -> Path:
    p = tmp_path / "copy.h5"
    shutil.copyfile(sound, p)
    return p


def test_sound_store_passes(sound: Path):
    r = dwl("check", "--store", sound, "--json")
    assert r.exit_code == 0, r.stdout + r.stderr
    d = json.loads(r.stdout)
    s = store.read_summary(sound)
    assert d["ok"] and d["problems"] == []
    assert (d["runs"], d["sources"], d["points"]) == (4, len(s.sources), sum(x.n_points for x in s.sources))
    assert d["updates_checked"] == 3  # runs 2, 3 and 4 recomputed
    assert d["schema_version"] == store.SCHEMA_VERSION and d["dwl_version"] == d["written_by"] == "0.1.0"
    r = dwl("check", "--store", sound)
    assert r.exit_code == 0 and r.stdout.strip().endswith("ok: the store is sound") and r.stderr == ""


def test_recomputed_update_is_what_practice_stored(sound: Path):
    previous = []
    for run in (x for x in store.read_summary(sound).runs if x.kind == "practice"):
        t = store.read_run(sound, run.run_id)
        np.testing.assert_array_equal(check.recomputed_log_weights(t, previous), t.log_weights_after)
        previous.append(run.history_entry())


def _set(name: str, value):
    def edit(f: h5py.File) -> None:
        group, _, attr = name.rpartition("@")
        f[group].attrs[attr] = value
    return edit


def _replace(name: str, fn):
    def edit(f: h5py.File) -> None:
        data = fn(f[name][()])
        del f[name]
        f.create_dataset(name, data=data)
    return edit


def _external(name: str):
    """Dataset ``name`` rewritten with its data in a raw file beside the store (h5py's ``external=``)."""
    def edit(f: h5py.File) -> None:
        data = f[name][()]
        del f[name]
        f.create_dataset(name, data=data, external=[(str(Path(f.filename).with_name("outside.raw")), 0, h5py.h5f.UNLIMITED)])
    return edit


def _virtual(name: str):
    """Dataset ``name`` made a virtual dataset over a copy of its values in another file."""
    def edit(f: h5py.File) -> None:
        data = f[name][()]
        source = Path(f.filename).with_name("source.h5")
        with h5py.File(source, "w") as s:
            s.create_dataset("x", data=data)
        layout = h5py.VirtualLayout(shape=data.shape, dtype=data.dtype)
        layout[...] = h5py.VirtualSource(str(source), "x", shape=data.shape)
        del f[name]
        f.create_virtual_dataset(name, layout)
    return edit


def _linked(name: str, external: bool):
    """Member ``name`` moved to another file (an external link in its place) or elsewhere in the store (a soft link)."""
    def edit(f: h5py.File) -> None:
        if external:
            with h5py.File(Path(f.filename).with_name("other.h5"), "w") as o:
                f.copy(f[name], o, "x")
            del f[name]
            f[name] = h5py.ExternalLink("other.h5", "x")
        else:
            f.move(name, "/elsewhere")
            f[name] = h5py.SoftLink("/elsewhere")
    return edit


def _contiguous(name: str):
    return _replace(name, lambda a: a)  # create_dataset without maxshape: not chunked, cannot grow


def _index_row(i: int, text: str | None = None, **values):
    """Row ``i`` of the run index with ``values`` instead of what it holds (or with ``text``)."""
    def edit(f: h5py.File) -> None:
        rows = index.rows(f)
        rows[i] = (text or json.dumps({**json.loads(rows[i]), **values})).encode()
        index.rewrite(f, rows)
    return edit


def _move_run(f: h5py.File) -> None:
    f.move("runs/000003", "runs/000009")


def _nan_at(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flat[7] = np.nan
    return a


def _shift(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a[0] += 0.01
    return a


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (_replace("runs/000003/log_weights_after", lambda a: a + 0.01), ["run 3", "log_weights_after", "update of the stored trace gives"]),
        (_replace("runs/000002/p", lambda a: a * 0.9), ["run 2", "p: expected probabilities", "summing to 1"]),
        (_move_run, ["runs: numbered", "without gaps", "missing [3"]),
        (_replace("runs/000001/obs", lambda a: a.astype(np.float32)), ["run 1", "obs has dtype float32, expected float64"]),
        (_replace("runs/000001/speed", _nan_at), ["run 1", "speed contains NaN or infinity (first at index (7,))"]),
        (_replace("runs/000001/act", lambda a: np.zeros((len(a), 3))), ["run 1", "act has shape", "expected (n, 2)"]),
        (_index_row(3, reward=0.123), ["run 4", "reward is 0.123, but the trace gives"]),
        (_index_row(3, run_index=7), ["run 4", "run_index is 7, expected the run number 4"]),
        (_index_row(3, source_names='["T", "Z"]'), ["run 4", "source_names lists ['Z']"]),
        (_set("sources/T@kind", "oracle"), ["source 'T'", "kind is 'oracle'"]),
        (_set("sources/T@log_weight", 3.0), ["source 'T'", "log_weight is 3.0, expected", "last practice run (4)"]),
        (_set("sources/T@log_weight", np.inf), ["source 'T'", "log_weight: expected a finite number, got inf"]),
        (_replace("sources/T/obs", _shift), ["source 'T'", "points taken from run 1 differ from that run's observations"]),
        (_replace("sources/T/act", lambda a: a * 0 + 5.0), ["source 'T'", "act: values outside the robot's action bounds"]),
        (_set("records/feedback/000001@payload", '{"run": NaN}'), ["record feedback 000001", "NaN is not allowed"]),
        (_set("/@policy", '{"bandwidth": -1}'), ["policy settings", "bandwidth"]),
        # issue 15, item 6: what a writer refuses, check lists
        (_external("sources/T/obs"), ["source 'T'", "obs keeps its data in external files", "outside.raw", "expected them in the store file"]),
        (_virtual("runs/000001/speed"), ["run 1", "speed keeps its data in the source files of a virtual dataset"]),
        (_linked("runs/000002/act", external=False), ["run 2", "act is a soft link to '/elsewhere', expected a dataset"]),
        (_linked("sources/T/act", external=True), ["source 'T'", "act is an external link to 'x' in 'other.h5', expected a dataset"]),
        (_linked("records", external=True), ["store", "/records is an external link to 'x' in 'other.h5', expected a group"]),
        (_contiguous("sources/T/origin_step"), ["source 'T'", "origin_step is not chunked with unlimited rows", "resizable"]),
        (_replace("sources/T/origin_run", lambda a: a.astype(np.float64)), ["source 'T'", "origin_run has dtype float64, expected int64"]),
        (_replace("runs/000002/chosen", lambda a: a.astype(np.int64)), ["run 2", "chosen has dtype int64, expected int16"]),
        (_set("sources/T@order", 0.0), ["source 'T'", "attribute order: expected an integer, got 0.0"]),
        (_index_row(2, steps=12.0), ["run 3", "attribute steps: expected an integer, got 12.0"]),
        (lambda f: f["runs"].create_dataset("000005", data=[1]), ["/runs", "000005 is a dataset, expected a group"]),
        (lambda f: f["records"].__setitem__("feedback2", f["records/feedback"]), ["/records", "feedback2 is another name of the group '/records/feedback'"]),
        (lambda f: f["runs"].__setitem__("000009", f["runs"]), ["/runs", "000009 is another name of the group '/runs'"]),  # a cycle
        # issue 16, item 4: the run index, the runs' attributes
        (_index_row(1, run_id=5), ["run 2", "attribute run_id is 5, expected 2"]),
        (lambda f: index.rewrite(f, index.rows(f)[:3]), ["run_index", "has 3 rows for 4 runs"]),
        (_index_row(0, "[1, 2]"), ["run_index row 0", "not a JSON object"]),
        (lambda f: f["run_index"].resize((5,)), ["run_index", "expected lines of UTF-8 text"]),
        (lambda f: f.__delitem__("run_index"), ["store", "dataset run_index is missing"]),
        (_set("runs/000002@kind", "practice"), ["run 2", "its group has attributes ['kind']"]),
    ],
)
def test_damage_is_found(copy: Path, edit, words):
    with h5py.File(copy, "r+") as f:
        edit(f)
    before = copy.read_bytes()
    r = dwl("check", "--store", copy)
    assert r.exit_code == 1, r.stdout + r.stderr
    problems = [line for line in r.stdout.splitlines() if line.startswith("problem: ")]
    assert problems, r.stdout
    assert any(all(w in line for w in words) for line in problems), (words, problems)
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dwl: error: ") and f"{len(problems)} problem(s) found" in err[0]
    assert copy.read_bytes() == before  # check never writes


def test_other_schema_version_refused(copy: Path):
    other = max(store.SUPPORTED_VERSIONS) + 1
    with h5py.File(copy, "r+") as f:
        f.attrs["schema_version"] = other
    r = dwl("check", "--store", copy)
    refused(r, str(copy), f"schema version {other}", "reads schema versions 1, 2")


def test_missing_and_not_a_store(tmp_path: Path):
    refused(dwl("check", "--store", tmp_path / "none.h5"), "no such store")
    (tmp_path / "x.h5").write_bytes(b"hello")
    refused(dwl("check", "--store", tmp_path / "x.h5"), "not a dwl store")


def test_check_finds_a_run_driven_on_another_track(tmp_path: Path):
    """A run recorded on another track (as a lost create race once wrote): its track name and its poses off the corridor."""
    from dwl_cli.core.models import RobotConfig
    from dwl_cli.core.teachers import demonstrate_scripted
    from dwl_cli.core.track import Track
    from dwl_cli.core.types import RunTrace
    from dwl_cli.io.loaders import load_profile, load_track

    path = tmp_path / "dwl.h5"
    assert dwl("demonstrate", "--store", path, "--track", "paper", "--bandwidth", "0.05", "-q").exit_code == 0
    ep = demonstrate_scripted(load_profile("expert"), Track(load_track("chicane")), RobotConfig(), 0, [0])[0].episode
    with store.transaction(path) as tx:
        tx.add_run(RunTrace(kind="demonstration", episode=ep, seed=0, run_index=2, track="chicane", source="T",
                            driver="scripted:expert"))
    r = dwl("check", "--store", path)
    assert r.exit_code == 1
    assert "run 2: recorded on track 'chicane', but the store's track is 'paper'" in r.stdout
    assert "outside the store's track 'paper'" in r.stdout and "not driven on this track" in r.stdout


def test_poses_are_judged_by_where_they_lie_not_by_the_progress_recorded(copy: Path):
    """The pose check clears a pose near the centerline point at the run's recorded progress, and locates
    the rest: a run whose progress was rewritten (pointing far along the track) but whose poses lie on it
    has a metric problem, and no pose problem; poses moved off the corridor are found whatever the progress."""
    with h5py.File(copy, "r+") as f:
        _replace("runs/000001/progress", lambda a: np.full_like(a, 5.0))(f)
    r = dwl("check", "--store", copy)
    assert r.exit_code == 1 and "run 1: distance is" in r.stdout, r.stdout
    assert "outside the store's track" not in r.stdout
    with h5py.File(copy, "r+") as f:
        _replace("runs/000002/pose", lambda a: a + np.array([0.0, 30.0, 0.0]))(f)
    r = dwl("check", "--store", copy)
    assert r.exit_code == 1 and "run 2: " in r.stdout and "pose(s) lie outside the store's track" in r.stdout, r.stdout
    assert "run 1: " in r.stdout and r.stdout.count("pose(s) lie outside") == 1
