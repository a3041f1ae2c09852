"""The HDF5 store: round trips, atomic transactions, locking and refusing what is not a store."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import raised, refused
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.errors import InputError, LockTimeout, StoreError
from dwl_cli.store import (
    SCHEMA_VERSION,
    read_all_points,
    read_points,
    read_records,
    read_run,
    read_summary,
    store_exists,
    transaction,
)
from dwl_cli.store.schema import LEARNER_ARRAYS, POINT_SETS, RUN_ARRAYS, RUN_SCALARS

REPO = Path(__file__).resolve().parents[1]
TRACK = TrackConfig.model_validate({"name": "t", "width": 1.0, "pieces": [{"type": "straight", "length": 5.0}]})
CREATE = (TRACK, RobotConfig(), PolicyConfig(bandwidth=0.1))


def make_trace(k: int = 4, full: bool = True, seed: int = 7) -> RunTrace:
    """A run of ``k`` steps; ``full`` fills every optional learner field and a key log."""
    rng = np.random.default_rng(seed)
    ep = Episode(obs=rng.random((k, 5)), act=rng.random((k, 2)), pose=rng.random((k, 3)), speed=rng.random(k),
                 progress=np.cumsum(rng.random(k)), outcome="out_of_bounds", distance=1.25, mean_speed=0.5,
                 reward=-3.5)
    if not full:
        return RunTrace(kind="demonstration", episode=ep, seed=seed, run_index=0, track="t", source="alice",
                        driver="expert")
    names = ("alice", "bob")
    return RunTrace(kind="practice", episode=ep, seed=2**100 + seed, run_index=3, track="t", driver="learner",
                    chosen=np.array([0, 1, -1, 1][:k], dtype=np.int16), p=rng.random((k, 2)), source_names=names,
                    log_weights_before=np.array([0.0, -0.5]), log_weights_after=np.array([0.1, -0.7]),
                    keys=("up", "", "left ü", "up+left")[:k], extra={"note": "x"})


def assert_trace_equal(got: RunTrace, want: RunTrace) -> None:
    for name in ("obs", "act", "pose", "speed", "progress"):
        np.testing.assert_array_equal(getattr(got.episode, name), getattr(want.episode, name))
    for name in ("outcome", "distance", "mean_speed", "reward"):
        assert getattr(got.episode, name) == getattr(want.episode, name)
    for name in ("chosen", "p", "log_weights_before", "log_weights_after"):
        g, w = getattr(got, name), getattr(want, name)
        assert (g is None) == (w is None)
        if w is not None:
            np.testing.assert_array_equal(g, w)
    for name in ("kind", "seed", "run_index", "track", "source", "driver", "source_names", "keys", "extra"):
        assert getattr(got, name) == getattr(want, name)


@pytest.fixture
def store(tmp_path: Path) -> Path:
    path = tmp_path / "dwl.h5"
    with transaction(path, create=CREATE) as txn:
        txn.add_source("alice", "teacher", "expert teacher")
    return path


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "dwl.h5"
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(6, 5)), rng.normal(size=(6, 2))
    full, plain = make_trace(4), make_trace(3, full=False)
    assert not store_exists(path)
    with transaction(path, create=CREATE) as txn:
        txn.add_source("alice", "teacher", "expert teacher")
        txn.add_source("bob", "advice", "corrections", introduced_run=1, log_weight=-0.5)
        assert txn.add_run(full) == 1
        assert txn.add_run(plain) == 2
        txn.add_points("alice", obs[:4], act[:4], run_id=1, steps=np.arange(4))
        txn.add_points("alice", obs[4:], act[4:])
        assert txn.summary.sources[0].n_points == 6
    assert store_exists(path)

    s = read_summary(path)
    assert (s.schema_version, s.track, s.robot, s.policy) == (SCHEMA_VERSION, TRACK, RobotConfig(), CREATE[2])
    assert s.source_names == ("alice", "bob")
    assert s.log_weights == {"alice": 0.0, "bob": -0.5}
    assert [(x.kind, x.description, x.introduced_run, x.n_points) for x in s.sources] == [
        ("teacher", "expert teacher", None, 6), ("advice", "corrections", 1, 0)]
    r1, r2 = s.runs
    assert (r1.run_id, r1.kind, r1.source, r1.seed, r1.run_index, r1.steps) == (1, "practice", None, 2**100 + 7, 3, 4)
    assert (r2.run_id, r2.source, r2.driver, r2.outcome, r2.distance, r2.mean_speed, r2.reward) == (
        2, "alice", "expert", "out_of_bounds", 1.25, 0.5, -3.5)

    got_obs, got_act = read_points(path, "alice")
    np.testing.assert_array_equal(got_obs, obs)
    np.testing.assert_array_equal(got_act, act)
    assert got_obs.dtype == np.float64 and got_act.shape == (6, 2)
    everything = read_all_points(path)
    assert list(everything) == ["alice", "bob"] and everything["bob"][0].shape == (0, 5)
    assert_trace_equal(read_run(path, 1), full)
    assert_trace_equal(read_run(path, 2), plain)
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["sources/alice/origin_run"][()], [1, 1, 1, 1, -1, -1])
        np.testing.assert_array_equal(f["sources/alice/origin_step"][()], [0, 1, 2, 3, -1, -1])


def test_run_ids_continue_and_weights_and_records(store: Path) -> None:
    with transaction(store) as txn:
        assert [txn.add_run(make_trace(2, full=False)) for _ in range(2)] == [1, 2]
        assert txn.put_record("evaluation", {"mean": 1.5, "runs": [1, 2]}) == 1
    with transaction(store, create=CREATE) as txn:  # create on an existing store just opens it
        assert [r.run_id for r in txn.summary.runs] == [1, 2]
        assert txn.add_run(make_trace(2, full=False)) == 3
        assert [(r.run_id, r.steps) for r in txn.summary.runs] == [(1, 2), (2, 2), (3, 2)]  # the cache sees it
        txn.set_log_weights({"alice": -2.25})
        assert txn.summary.log_weights == {"alice": -2.25}
        assert txn.put_record("evaluation", {"mean": 2.0}) == 2
    s = read_summary(store)
    assert [r.run_id for r in s.runs] == [1, 2, 3]
    assert s.log_weights == {"alice": -2.25}
    assert read_records(store, "evaluation") == [{"mean": 1.5, "runs": [1, 2]}, {"mean": 2.0}]
    assert read_records(store, "relearn") == []
    with pytest.raises(InputError, match="no run 4"):
        read_run(store, 4)
    with pytest.raises(InputError, match="no source 'carol'"):
        read_points(store, "carol")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(0, 40), split=st.integers(0, 40), data=st.data())
def test_points_round_trip(store: Path, n: int, split: int, data: st.DataObject) -> None:
    finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
    obs = data.draw(arrays(np.float64, (n, 5), elements=finite))
    act = data.draw(arrays(np.float64, (n, 2), elements=finite))
    name = f"s{len(read_summary(store).sources)}"
    with transaction(store) as txn:
        txn.add_source(name, "confirmation")
        txn.add_points(name, obs[:split], act[:split])
        txn.add_points(name, obs[split:], act[split:])
    got_obs, got_act = read_points(store, name)
    np.testing.assert_array_equal(got_obs, obs)
    np.testing.assert_array_equal(got_act, act)


def test_exception_leaves_store_identical(store: Path) -> None:
    before = store.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with transaction(store) as txn:
            txn.add_source("bob", "advice")
            txn.add_points("alice", np.ones((100, 5)), np.ones((100, 2)))
            txn.add_run(make_trace())
            raise RuntimeError("boom")
    assert store.read_bytes() == before
    assert sorted(p.name for p in store.parent.iterdir()) == ["dwl.h5", "dwl.h5.lock"]


@pytest.mark.parametrize(
    ("write", "field"),
    [
        (lambda t: t.add_points("alice", np.array([[0, 1, np.nan, 0, 0]]), np.zeros((1, 2))), "obs"),
        (lambda t: t.add_points("alice", np.zeros((2, 5)), np.array([[0, 0], [np.inf, 0]])), "act"),
        (lambda t: t.set_log_weights({"alice": float("nan")}), "log-weight"),
        (lambda t: t.add_source("bob", "advice", log_weight=float("-inf")), "log_weight"),
        (lambda t: t.add_run(RunTrace(kind="practice", episode=Episode(
            obs=np.zeros((2, 5)), act=np.zeros((2, 2)), pose=np.zeros((2, 3)), speed=np.array([0.0, np.nan]),
            progress=np.zeros(2), outcome="success", distance=0, mean_speed=0, reward=0), seed=1, run_index=0,
            track="t")), "speed"),
        (lambda t: t.put_record("evaluation", {"x": float("nan")}), "NaN"),
    ],
)
def test_non_finite_refused_and_store_unchanged(store: Path, write, field: str) -> None:
    before = store.read_bytes()
    with pytest.raises(InputError, match=field):
        with transaction(store) as txn:
            write(txn)
    assert store.read_bytes() == before


def test_bad_writes_refused(store: Path) -> None:
    with transaction(store) as txn:
        with pytest.raises(InputError, match="already has a source 'alice'"):
            txn.add_source("alice", "teacher")
        with pytest.raises(InputError, match="kind"):
            txn.add_source("bob", "oracle")
        with pytest.raises(InputError, match=r"shape \(n, 5\)"):
            txn.add_points("alice", np.zeros((3, 4)), np.zeros((3, 2)))
        with pytest.raises(InputError, match="not a stored run"):
            txn.add_points("alice", np.zeros((1, 5)), np.zeros((1, 2)), run_id=9)
        with pytest.raises(InputError, match="no source 'bob'"):
            txn.set_log_weights({"bob": 1.0})


CHILD = """
import sys
from pathlib import Path
from dwl_cli.store import transaction
with transaction(Path(sys.argv[1])):
    print("locked", flush=True)
    sys.stdin.readline()
"""


@pytest.mark.parametrize(("method", "suffix"), [("flock", ".lock"), ("lockfile", ".lck")])
def test_lock_held_by_another_process(store: Path, monkeypatch: pytest.MonkeyPatch, method: str, suffix: str) -> None:
    monkeypatch.setenv("DWL_LOCK", method)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(store)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, env=env)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == b"locked"
        t0 = time.monotonic()
        with pytest.raises(LockTimeout, match=rf"more than 0.3 s \(lock file .*dwl.h5{suffix}\).*--lock-timeout"):
            with transaction(store, lock_timeout=0.3):
                pass
        assert time.monotonic() - t0 >= 0.3
    finally:
        child.communicate(b"\n", timeout=20)
    assert child.returncode == 0
    with transaction(store, lock_timeout=1.0) as txn:  # released
        txn.add_source("bob", "advice")
    assert read_summary(store).source_names == ("alice", "bob")
    assert (store.parent / f"dwl.h5{suffix}").exists() == (method == "flock")


def _random_bytes(p: Path) -> None:
    p.write_bytes(np.random.default_rng(1).bytes(4096))


def _hdf5_without_attrs(p: Path) -> None:
    with h5py.File(p, "w") as f:
        f.create_dataset("x", data=np.arange(3))


def _version_99(p: Path) -> None:
    with h5py.File(p, "w") as f:
        f.attrs.update(format="dwl-store", schema_version=99)


def _truncated(p: Path) -> None:
    with transaction(p, create=CREATE) as txn:
        txn.add_source("alice", "teacher")
        txn.add_points("alice", np.ones((5000, 5)), np.ones((5000, 2)))
    p.write_bytes(p.read_bytes()[:30000])


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (_random_bytes, "not a dwl store (not an HDF5 file)"),
        (Path.touch, "not a dwl store (not an HDF5 file)"),
        (Path.mkdir, "is a directory"),
        (_hdf5_without_attrs, "not a dwl store (no schema_version attribute)"),
        (_version_99, "schema version 99, but this dwl (0.1.0) reads schema versions 1"),
        (_truncated, "damaged dwl store"),
    ],
)
def test_not_a_store(tmp_path: Path, make, words: str) -> None:
    path = tmp_path / "bad.h5"
    make(path)
    before = None if path.is_dir() else path.read_bytes()
    for attempt in (read_summary, lambda p: read_points(p, "alice"), lambda p: read_run(p, 1),
                    lambda p: transaction(p).__enter__(), lambda p: transaction(p, create=CREATE).__enter__()):
        with pytest.raises(StoreError) as err:
            attempt(path)
        assert words in str(err.value) and str(path) in str(err.value)
    if before is not None:
        assert path.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_missing_store(tmp_path: Path) -> None:
    path = tmp_path / "none.h5"
    for attempt in (read_summary, lambda p: transaction(p).__enter__()):
        with pytest.raises(StoreError, match="no such store. Create one with `dwl demonstrate --store"):
            attempt(path)
    assert list(tmp_path.iterdir()) == []


def test_new_store_gets_the_usual_file_mode(tmp_path: Path) -> None:
    path = tmp_path / "dwl.h5"
    with transaction(path, create=CREATE):
        pass
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_orphaned_temp_files_ignored_by_readers_and_removed_by_the_next_writer(store: Path) -> None:
    orphan = store.parent / ".dwl.h5.ab12cd_9.tmp"  # as mkstemp names them; a killed writer's
    orphan.write_bytes(b"half-written")
    other = store.parent / ".dwl.h5.x.ab12cd_9.tmp"  # another store's (dwl.h5.x), kept
    other.write_bytes(b"not ours")
    assert read_summary(store).source_names == ("alice",)
    with transaction(store) as txn:
        txn.add_source("bob", "advice")
    assert not orphan.exists() and other.read_bytes() == b"not ours"
    assert sorted(p.name for p in store.parent.iterdir()) == [".dwl.h5.x.ab12cd_9.tmp", "dwl.h5", "dwl.h5.lock"]


def test_every_write_records_the_dwl_version(store: Path) -> None:
    with h5py.File(store, "r+") as f:
        f.attrs["written_by"] = "0.0.1"
    assert read_summary(store).written_by == "0.0.1"
    with transaction(store):
        pass
    s = read_summary(store)
    assert (s.dwl_version, s.written_by) == ("0.1.0", "0.1.0")


_SUMMARY = (read_summary, lambda p: transaction(p).__enter__())


@pytest.mark.parametrize(
    ("edit", "readers", "words"),
    [
        (lambda f: f["sources/alice"].attrs.__setitem__("log_weight", np.nan), _SUMMARY,
         "source 'alice': attribute log_weight: expected a finite number, got nan"),
        (lambda f: f["sources/alice"].attrs.__setitem__("log_weight", "heavy"), _SUMMARY,
         "source 'alice': attribute log_weight: expected a finite number, got 'heavy'"),
        (lambda f: f["sources/alice/obs"].resize((4, 5)), (*_SUMMARY, read_all_points),
         "source 'alice': act"),
        (lambda f: f["sources/alice/act"].__setitem__(1, np.inf), (read_all_points, lambda p: read_points(p, "alice")),
         "source 'alice': act: contains NaN or infinity (first at index (1, 0))"),
    ],
)
def test_reading_refuses_what_no_writer_writes(store: Path, edit, readers, words: str) -> None:
    with transaction(store) as txn:
        txn.add_points("alice", np.zeros((3, 5)), np.zeros((3, 2)))
    with h5py.File(store, "r+") as f:
        edit(f)
    before = store.read_bytes()
    for attempt in (*readers, lambda p: transaction(p).__enter__()):
        with pytest.raises(StoreError, match="damaged dwl store") as err:
            attempt(store)
        assert str(store) in str(err.value) and "dwl check --store" in str(err.value) and words in str(err.value)
    assert store.read_bytes() == before


def test_reading_a_run_refuses_nan(store: Path) -> None:
    with transaction(store) as txn:
        txn.add_run(make_trace())
    with h5py.File(store, "r+") as f:
        f["runs/000001/speed"][2] = np.nan
    with pytest.raises(StoreError, match=r"stored run 1: .*speed: contains NaN or infinity \(first at index \(2,\)\)"):
        read_run(store, 1)


def test_ctrl_c_while_the_temp_file_is_made_arrives_after_it_is_named() -> None:
    """The transaction's temp file is made with SIGINT held, so the cleanup always knows its name."""
    import os
    import signal

    from dwl_cli.store.signals import sigint_deferred

    reached = []
    with pytest.raises(KeyboardInterrupt):
        with sigint_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the signal is caught now, and held
            reached.append("end of block")
    assert reached == ["end of block"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_store_another_process_created_meanwhile_is_appended_to_only_for_its_own_track(tmp_path: Path):
    """The loser of a create race (issue 15, item 1) sees the winner's store: refused for another track or
    robot, an append like any other for the same (and then it does not choose the store's policy)."""
    from dwl_cli.io.loaders import load_track

    path = tmp_path / "new.h5"
    robot = RobotConfig()
    paper, chicane = load_track("paper"), load_track("chicane")
    with transaction(path, create=(paper, robot, PolicyConfig(bandwidth=0.05))) as tx:  # the winner
        assert tx.created
    before = path.read_bytes()
    for track, bot in ((chicane, robot), (paper, RobotConfig(v_max=2.0))):
        with pytest.raises(InputError, match="another process created this store while this one waited") as e:
            with transaction(path, create=(track, bot, PolicyConfig(bandwidth=0.05))):
                pass
        assert "track 'paper'" in str(e.value) and "\n" not in str(e.value)
        assert path.read_bytes() == before
    with transaction(path, create=(paper, robot, PolicyConfig(bandwidth=0.05))) as tx:  # the same domain: an append
        assert not tx.created


# ---------------------------------------------------------------- a damaged store is refused by writers, not copied forward
SHORT_TRACK = """name = "short"
width = 0.8
[start]
x = 0.0
y = 0.0
heading_deg = 0.0
[[pieces]]
type = "straight"
length = 1.0
[[pieces]]
type = "arc"
radius = 1.0
angle_deg = 60.0
direction = "left"
[[pieces]]
type = "straight"
length = 0.5
"""


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """Made by the command line on a short track: a demonstration by source T (run 1, with a key log) and a
    practice run without advice (run 2, with the learner's datasets) and its empty feedback record."""
    from helpers import dwl

    d = tmp_path_factory.mktemp("made")
    (d / "short.toml").write_text(SHORT_TRACK)
    path = d / "dwl.h5"
    assert dwl("demonstrate", "--store", path, "--track", d / "short.toml", "--seed", 1, "-q").exit_code == 0
    assert dwl("practice", "--store", path, "--runs", 1, "--advisor", "none", "-q").exit_code == 0
    with h5py.File(path, "r") as f:
        assert {"keys", "chosen", "p"} <= {*f["runs/000001"], *f["runs/000002"]} and "feedback" in f["records"]
    return path


@pytest.fixture
def damaged_copy(made: Path, tmp_path: Path):
    """``damaged_copy(edit)``: a copy of ``made`` changed by ``edit(h5py.File)``, and its bytes."""
    def make(edit) -> tuple[Path, bytes]:
        path = tmp_path / "dwl.h5"
        path.write_bytes(made.read_bytes())
        with h5py.File(path, "r+") as f:
            edit(f)
        return path, path.read_bytes()
    return make


def _retyped(name: str, dtype: str):
    """Dataset ``name`` rewritten with another dtype, chunked and resizable as a writer makes it."""
    def edit(f: h5py.File) -> None:
        data = f[name][()]
        del f[name]
        data = np.zeros(data.shape) if data.dtype == object else data.astype(dtype)  # keys: numbers
        f.create_dataset(name, data=data, chunks=True, maxshape=(None, *data.shape[1:]))
    return edit


def _attr(group: str, name: str, value):
    return lambda f: f[group].attrs.__setitem__(name, value)


def set_run_attr(f: h5py.File, run_id: int, name: str, value) -> None:
    """Set attribute ``name`` of run ``run_id`` (kept in its row of the run index) by hand."""
    import json

    from dwl_cli.store import index

    rows = index.rows(f)
    row = json.loads(rows[run_id - 1])
    rows[run_id - 1] = json.dumps({**row, name: value(row[name]) if callable(value) else value}).encode()
    index.rewrite(f, rows)


def _run_attr(run_id: int, name: str, value):
    return lambda f: set_run_attr(f, run_id, name, value)


def _delete(name: str):
    return lambda f: f.__delitem__(name)


def _as_dataset(name: str):
    def edit(f: h5py.File) -> None:
        del f[name]
        f.create_dataset(name, data=np.zeros(3))
    return edit


def _contiguous(name: str):
    """Dataset ``name`` rewritten with the same values, not chunked (so it cannot grow)."""
    def edit(f: h5py.File) -> None:
        data = f[name][()]
        del f[name]
        f.create_dataset(name, data=data)
    return edit


def _external(name: str):
    """Dataset ``name`` rewritten with its data in a raw file beside the store (h5py's ``external=``)."""
    def edit(f: h5py.File) -> None:
        data = f[name][()]
        del f[name]
        raw = Path(f.filename).with_name(name.replace("/", "_") + ".raw")
        f.create_dataset(name, data=data, external=[(str(raw), 0, h5py.h5f.UNLIMITED)])
    return edit


def _soft_link(name: str):
    """Dataset ``name`` moved to /elsewhere, with a soft link to it in its place."""
    def edit(f: h5py.File) -> None:
        f.move(name, "/elsewhere")
        f[name] = h5py.SoftLink("/elsewhere")
    return edit


WRITERS = {
    "practice": ["practice", "--runs", 1, "-q"],
    "demonstrate": ["demonstrate", "-q"],
    "advise": ["advise", "--run", 2, "--advisor", "scripted", "-q"],
    "relearn-weights --save": ["relearn-weights", "--runs", 1, "--repeats", 1, "--save", "-q"],
    "evaluate": ["evaluate", "--runs", 1, "-q"],
}
DAMAGE = {
    "point dataset of another dtype": (_retyped("sources/T/origin_run", "f8"),
                                       "source 'T': origin_run has dtype float64, expected int64"),
    "run dataset of another dtype": (_retyped("runs/000002/p", "f4"), "run 2: p has dtype float32, expected float64"),
    "float where an integer attribute": (_attr("sources/T", "order", 0.0),
                                         "source 'T': attribute order: expected an integer, got 0.0"),
    "float run attribute": (_run_attr(1, "run_index", 1.0),
                            "run 1: attribute run_index: expected an integer, got 1.0"),
    "missing group": (_delete("records"), "store: group /records is missing"),
    "group replaced by a dataset": (_as_dataset("sources"), "store: /sources is a dataset, expected a group"),
    "points in external storage": (_external("sources/T/obs"), "source 'T': obs keeps its data in external files"),
    "unchunked dataset a writer resizes": (_contiguous("sources/T/act"),
                                           "source 'T': act is not chunked with unlimited rows"),
    "soft link where a dataset should be": (_soft_link("runs/000001/obs"),
                                            "run 1: obs is a soft link to '/elsewhere', expected a dataset"),
}


@pytest.mark.parametrize("damage", DAMAGE)
@pytest.mark.parametrize("writer", WRITERS)
def test_every_writer_refuses_a_damaged_store_and_leaves_it_as_it_was(damaged_copy, writer: str, damage: str) -> None:
    """Issue 15, item 6: exit 2, one line naming the store and the field (and `dwl check`), nothing written."""
    from helpers import dwl, refused

    edit, words = DAMAGE[damage]
    path, before = damaged_copy(edit)
    refused(dwl(*WRITERS[writer][:1], "--store", path, *WRITERS[writer][1:]), str(path), "damaged dwl store", words,
            f"`dwl check --store {path}`")
    assert path.read_bytes() == before
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def _dtype_elsewhere(name: str) -> str:
    return "f8" if name in ("origin_run", "origin_step", "chosen", "keys") else "f4"


SCHEMA_DATASETS = [("sources/T", "source 'T'", n) for n in POINT_SETS] + [
    ("runs/000002", "run 2", n) for n in (*RUN_ARRAYS, *LEARNER_ARRAYS)] + [("runs/000001", "run 1", "keys")]


@pytest.mark.parametrize(("group", "where", "name"), SCHEMA_DATASETS, ids=[f"{g}/{n}" for g, _, n in SCHEMA_DATASETS])
def test_every_dataset_of_the_schema_of_another_dtype_is_refused_and_listed_by_check(
        damaged_copy, group: str, where: str, name: str) -> None:
    """Every dataset of the schema (:mod:`dwl_cli.store.schema`), stored with another dtype: a transaction refuses
    the store before it yields, and `dwl check` lists the same problem (the two share the check)."""
    from helpers import refused

    from dwl_cli.app.check import check_store

    path, before = damaged_copy(_retyped(f"{group}/{name}", _dtype_elsewhere(name)))
    with pytest.raises(StoreError) as err:
        with transaction(path):
            pytest.fail("the transaction yielded")
    refused(err, str(path), f"{where}: {name} has dtype")
    assert path.read_bytes() == before
    problem = str(err.value).split("damaged dwl store: ")[1].split("; no dwl writes that")[0]
    assert problem in check_store(path).problems


INT_ATTRS = [("sources/T", "source 'T'", "order"), ("sources/T", "source 'T'", "introduced_run")] + [
    ("runs/000001", "run 1", n) for n, t in RUN_SCALARS.items() if t is int and n != "seed"]  # a run's: its index row


@pytest.mark.parametrize(("group", "where", "name"), INT_ATTRS, ids=[f"{g}@{n}" for g, _, n in INT_ATTRS])
def test_a_float_where_the_schema_has_an_integer_attribute_is_refused_and_listed_by_check(
        damaged_copy, group: str, where: str, name: str) -> None:
    from helpers import refused

    from dwl_cli.app.check import check_store

    def edit(f: h5py.File) -> None:
        if group.startswith("runs/"):
            set_run_attr(f, int(group[5:]), name, float)
        else:
            f[group].attrs[name] = float(f[group].attrs[name])

    path, before = damaged_copy(edit)
    for attempt in (read_summary, lambda p: transaction(p).__enter__()):
        refused(raised(StoreError, attempt, path), str(path), f"{where}: attribute {name}: expected an integer, got")
    assert path.read_bytes() == before
    assert any(p.startswith(f"{where}: attribute {name}: expected an integer") for p in check_store(path).problems)


# ---------------------------------------------------------------- a commit costs what it reads and writes (issue 16, item 4)
def _sealed(path: Path) -> bool:
    """Whether readers trust ``path`` as its last commit left it (:mod:`dwl_cli.store.seal`)."""
    from dwl_cli.store import access

    with h5py.File(path, "r", locking=False) as f:
        return access.trusted(f, Path(os.path.realpath(path)), os.fstat(f.id.get_vfd_handle()))


def test_a_commit_seals_the_store_and_any_other_change_breaks_the_seal(store: Path, tmp_path: Path) -> None:
    import shutil

    assert _sealed(store) and (store.parent / "dwl.h5.lock").read_text().startswith("dwl-seal 1 ")
    with h5py.File(store, "r+") as f:
        f.attrs["written_by"] = f.attrs["written_by"]  # the same value, written by another program
    assert not _sealed(store)
    with transaction(store):
        pass
    assert _sealed(store)
    copy = tmp_path / "copy.h5"
    shutil.copyfile(store, copy)
    assert not _sealed(copy)
    os.chmod(store, 0o640)  # changes the file's ctime, as any write does
    assert not _sealed(store)
    with transaction(store):
        pass
    (store.parent / "dwl.h5.lock").write_text("dwl-seal 1 0 0 0 0 0\n")
    assert not _sealed(store)


def test_a_commit_on_a_sealed_store_reads_only_what_it_uses(store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No run group is opened for the summary of a sealed store, and a commit reads no run it does not ask
    for; a store changed by another program is checked in full again, every run read."""
    from dwl_cli.store import commit, reader

    with transaction(store) as txn:
        for i in range(5):
            txn.add_run(make_trace(seed=i))
    calls: list[str] = []
    run_attrs, run_of = reader._run_attrs, commit.run_of
    monkeypatch.setattr(reader, "_run_attrs", lambda *a: calls.append("attrs") or run_attrs(*a))
    monkeypatch.setattr(commit, "run_of", lambda *a: calls.append("run") or run_of(*a))
    assert [r.run_id for r in read_summary(store).runs] == [1, 2, 3, 4, 5]
    with transaction(store) as txn:
        assert txn.next_run_id() == 6 and len(txn.summary.runs) == 5
        txn.put_record("evaluation", {"runs": 5})
        txn.add_run(make_trace(seed=9))
    assert calls == []
    assert read_summary(store).runs[-1].run_id == 6 and read_records(store, "evaluation") == [{"runs": 5}]
    with h5py.File(store, "r+") as f:
        f.attrs["written_by"] = f.attrs["written_by"]
    with transaction(store):
        pass
    assert calls.count("run") == 6 and calls.count("attrs") >= 6


def test_the_run_index_holds_the_runs_attributes(store: Path) -> None:
    """Version 2: a run's attributes are its row of the run index, and only there; a row edited by hand is
    read as it says when no dwl writer refuses it, and refused (and listed by check) when no dwl writes it."""
    import json

    from dwl_cli.app.check import check_store
    from dwl_cli.store import index

    with transaction(store) as txn:
        txn.add_run(make_trace())
    with h5py.File(store, "r") as f:
        row = json.loads(index.rows(f)[0])
        assert dict(f["runs/000001"].attrs) == {}
    assert row["seed"] == str(2**100 + 7) and row["reward"] == -3.5 and json.loads(row["extra"]) == {"note": "x"}
    assert sorted(row) == sorted([*RUN_SCALARS, "extra", "source", "source_names", "track"])
    with h5py.File(store, "r+") as f:
        set_run_attr(f, 1, "reward", -3.25)
    assert read_summary(store).runs[0].reward == read_run(store, 1).episode.reward == -3.25
    with h5py.File(store, "r+") as f:
        set_run_attr(f, 1, "steps", 4.0)
        f["runs/000001"].attrs["steps"] = 4
    before = store.read_bytes()
    for attempt in (read_summary, lambda p: read_run(p, 1), lambda p: transaction(p).__enter__()):
        refused(raised(StoreError, attempt, store), "damaged dwl store", "run 1: attribute steps: expected an integer, got 4.0")
    assert store.read_bytes() == before
    problems = check_store(store).problems
    assert "run 1: attribute steps: expected an integer, got 4.0" in problems
    assert "run 1: its group has attributes ['steps'], which version 2 keeps in the run index" in problems


def _index_problems(problems) -> list[str]:
    return [p for p in problems if p.startswith("run_index") or "run index" in p or "dataset run_index" in p]


def test_a_version_1_store_is_read_and_gets_its_run_index_at_its_next_write(store: Path) -> None:
    import json

    from dwl_cli.app.check import check_store
    from dwl_cli.store import index

    with transaction(store) as txn:
        txn.add_run(make_trace())
        txn.add_run(make_trace(seed=8))
    with h5py.File(store, "r+") as f:  # the store as a dwl of schema version 1 wrote it
        for i, text in enumerate(index.rows(f)):
            f[f"runs/{i + 1:06d}"].attrs.update(json.loads(text))
        del f["run_index"]
        f.attrs["schema_version"] = 1
    s = read_summary(store)
    assert s.schema_version == 1 and [r.run_id for r in s.runs] == [1, 2]
    assert not _index_problems(check_store(store).problems)
    with transaction(store) as txn:
        assert txn.add_run(make_trace(seed=9)) == 3
    s = read_summary(store)
    assert s.schema_version == SCHEMA_VERSION == 2 and [r.run_id for r in s.runs] == [1, 2, 3] and _sealed(store)
    assert not _index_problems(check_store(store).problems)
    with h5py.File(store, "r") as f:
        assert len(index.rows(f)) == 3 and f["run_index"].maxshape == (None,)
        assert [dict(f[f"runs/{k}"].attrs) for k in f["runs"]] == [{}, {}, {}]  # the attributes moved


_OPS = st.lists(st.one_of(
    st.tuples(st.just("write"), st.integers(0, 30_000), st.binary(min_size=1, max_size=9000)),
    st.tuples(st.just("read"), st.integers(0, 30_000), st.integers(0, 9000)),
    st.tuples(st.just("truncate"), st.integers(0, 30_000), st.just(0)),
), max_size=25)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(base=st.binary(max_size=20_000), ops=_OPS)
def test_the_overlay_is_the_store_file_with_the_writes_on_top(tmp_path: Path, base: bytes, ops) -> None:
    """What HDF5 reads through the overlay is what a file would hold, and the commit's copy of the store file
    with the overlay's pages written over it is that file (:mod:`dwl_cli.store.overlay`)."""
    from dwl_cli.store.overlay import Copier, Overlay, patch

    src, ref = tmp_path / "store", tmp_path / "reference"
    src.write_bytes(base)
    ref.write_bytes(base)
    fd = os.open(src, os.O_RDONLY)
    try:
        over, want = Overlay(fd, len(base)), open(ref, "r+b", buffering=0)  # a file: truncate may extend it
        for op, pos, arg in ops:
            over.seek(pos)
            want.seek(pos)
            if op == "write":
                assert over.write(arg) == want.write(arg)
            elif op == "read":
                buf = bytearray(arg)
                n = over.readinto(buf)
                assert bytes(buf[:n]) == want.read(arg)
            else:
                over.truncate(pos)
                want.truncate(pos)
            assert over.size == os.fstat(want.fileno()).st_size
        want.close()
        dst = tmp_path / "copy"
        out = os.open(dst, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            Copier(out, fd, len(base)).wait()
            patch(out, over)
        finally:
            os.close(out)
        assert dst.read_bytes() == ref.read_bytes() and src.read_bytes() == base
    finally:
        os.close(fd)


@pytest.mark.parametrize("how", ["copy_file_range", "read/write"])
def test_the_copy_falls_back_where_the_file_system_cannot_clone(tmp_path: Path, monkeypatch, how: str) -> None:
    import errno

    from dwl_cli.store import overlay

    data = np.random.default_rng(1).bytes(3 * overlay._STEP // 2)
    (tmp_path / "a").write_bytes(data)
    monkeypatch.setattr(overlay, "_clone", lambda dst, src: False)
    if how == "read/write":
        def no_range(*a):
            raise OSError(errno.EXDEV, os.strerror(errno.EXDEV))

        monkeypatch.setattr(os, "copy_file_range", no_range)
    src = os.open(tmp_path / "a", os.O_RDONLY)
    dst = os.open(tmp_path / "b", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        assert overlay.Copier(dst, src, len(data)).wait() == how
    finally:
        os.close(src)
        os.close(dst)
    assert (tmp_path / "b").read_bytes() == data


@given(numbers=st.sets(st.integers(1, 999_999), max_size=40), track_order=st.booleans())
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_the_last_member_by_name_is_the_highest_record_number(tmp_path: Path, numbers: set[int], track_order: bool) -> None:
    """put_record numbers the next record from the group's last name in HDF5's name index (read from its end,
    not every name): for six-digit numbers that is the highest, whatever order they were made in."""
    from dwl_cli.store.schema import number_key
    from dwl_cli.store.values import last_member

    with h5py.File(tmp_path / f"n{len(numbers)}.h5", "w", track_order=track_order) as f:
        g = f.create_group("kind", track_order=track_order)
        for n in sorted(numbers, key=lambda n: (n * 7919) % 1_000_003):  # not in order
            g.create_group(number_key(n))
        assert last_member(g) == (number_key(max(numbers)) if numbers else None)


def test_stored_of_says_what_h5py_says_of_every_layout(tmp_path: Path) -> None:
    """stored_of reads no creation property list for a dataset whose data have an address in the file
    (contiguous, in the file); every other layout is read from it: the same answers as h5py's own."""
    from dwl_cli.store.values import stored_of

    with h5py.File(tmp_path / "l.h5", "w") as f:
        f.create_dataset("contiguous", data=np.arange(10.0))
        f.create_dataset("empty", shape=(0, 5), dtype="f8")
        f.create_dataset("chunked", data=np.arange(10.0), chunks=(5,), maxshape=(None,))
        f.create_dataset("filtered", data=np.arange(10.0), chunks=(5,), compression="gzip")
        f.create_dataset("external", shape=(4,), dtype="f8", external=[(str(tmp_path / "x.raw"), 0, h5py.h5f.UNLIMITED)])
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_layout(h5py.h5d.COMPACT)
        h5py.h5d.create(f.id, b"compact", h5py.h5t.IEEE_F64LE, h5py.h5s.create_simple((4,)), dcpl=dcpl)
        layout = h5py.VirtualLayout(shape=(10,), dtype="f8")
        layout[:] = h5py.VirtualSource(f["contiguous"])
        f.create_virtual_dataset("virtual", layout)
        for name, ds in f.items():
            s = stored_of(ds)
            assert (s.shape, s.chunked, s.maxshape) == (ds.shape, ds.chunks is not None, ds.maxshape), name
            assert s.compressed == (ds.compression is not None), name
            assert bool(s.outside) == (ds.is_virtual or bool(ds.external)), name


@pytest.mark.parametrize("userblock", [0, 512])
def test_values_read_from_the_file_descriptor_are_h5pys(tmp_path: Path, userblock: int) -> None:
    """Given the file's descriptor, values_of reads a contiguous dataset's bytes where HDF5 says they lie
    (past a user block too, in either byte order): the values h5py reads; every other layout is read by
    HDF5 as before."""
    from dwl_cli.store.values import stored_of, values_of

    path = tmp_path / "v.h5"
    rng = np.random.default_rng(3)
    with h5py.File(path, "w", userblock_size=userblock) as f:
        f.create_dataset("f8", data=rng.normal(size=(7, 5)))
        f.create_dataset("big_endian", data=rng.normal(size=6).astype(">f8"))
        f.create_dataset("i16", data=rng.integers(-5, 5, 9).astype(np.int16))
        f.create_dataset("chunked", data=rng.normal(size=10), chunks=(4,), maxshape=(None,))
        f.create_dataset("filtered", data=np.arange(10.0), chunks=(5,), compression="gzip")
        f.create_dataset("scalar", data=2.5)
    with h5py.File(path, "r") as f:
        fd = f.id.get_vfd_handle()
        for name, ds in f.items():
            s = stored_of(ds)
            assert (s.offset is not None) == (name in ("f8", "big_endian", "i16", "scalar")), name
            got = values_of(ds, s, fd)
            assert got.dtype == ds.dtype and np.array_equal(got, ds[()]), name
            assert name == "scalar" or (got.flags.writeable and got.flags.c_contiguous)


def test_a_short_read_from_the_descriptor_is_not_taken(tmp_path: Path) -> None:
    """Fewer bytes from the descriptor than the dataset needs (here: an offset 8 bytes before the file's
    end): values_of does not take them; HDF5 reads the dataset."""
    import dataclasses

    from dwl_cli.store.values import stored_of, values_of

    path = tmp_path / "s.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("a", data=np.arange(100.0))
    with h5py.File(path, "r") as f:
        ds = f["a"]
        s = dataclasses.replace(stored_of(ds), offset=path.stat().st_size - 8)
        assert np.array_equal(values_of(ds, s, f.id.get_vfd_handle()), np.arange(100.0))


def test_a_process_reuses_the_runs_its_last_commit_sealed_only_while_nothing_wrote_since(
        practiced: Path, copy_store, tmp_path: Path) -> None:
    """`dwl practice --runs N` commits N times: from the second on, a transaction takes the runs its
    process's last commit sealed instead of parsing the run index, but only while the file has that
    seal's stamp; what it takes is what parsing gives."""
    from helpers import dwl

    from dwl_cli.store import commit
    from dwl_cli.store.seal import stamp_of

    path = copy_store(practiced)
    r = dwl("practice", "--store", path, "--runs", "3", "--seed", "5", "-q")
    assert r.exit_code == 0, r.stderr
    stamp, runs = commit._runs_sealed_here[path]
    assert stamp == stamp_of(os.stat(path))
    assert runs == read_summary(path).runs  # what the run index gives, parsed afresh
    planted = runs[:-1]  # not the store's: seen only if the transaction takes the kept runs
    commit._runs_sealed_here[path] = (stamp, planted)
    with transaction(path) as tx:
        assert tx.runs == planted
    assert commit._runs_sealed_here[path][1] == planted  # (what that commit sealed)
    commit._runs_sealed_here[path] = (stamp_of(os.stat(path)), planted)
    os.utime(path, ns=(time.time_ns(), time.time_ns()))  # another program wrote to it since
    with transaction(path) as tx:
        assert tx.runs == runs  # parsed (and checked in full: the seal no longer matches either)


@pytest.mark.parametrize("locking", [None, True, "best-effort"])
def test_a_store_a_python_user_holds_open_in_h5py_is_read_and_committed_beside_it(
        demonstrated: Path, copy_store, locking) -> None:
    """A notebook's ``h5py.File(store)`` (HDF5's file locking by default) left open in the process that calls
    dwl: HDF5 opens a file once per process and refuses a second opening with other locking flags, which
    once read as a damaged store. dwl reads it beside the handle, a practice commit copies (the handle's
    lock is a reader's) and the handle keeps its version.  (A handle opened with ``locking=False`` holds no
    lock: a commit then patches the file under it, as under a plain ``cp``; the README says so.)"""
    from dwl_cli.app.practice import practice
    from dwl_cli.store import read_summary

    path = copy_store(demonstrated)
    inode = path.stat().st_ino
    with h5py.File(path, "r", **({} if locking is None else {"locking": locking})) as f:
        assert [r.run_id for r in read_summary(path).runs] == [1]
        assert [row.run for row in practice(path, runs=1, seed=3)] == [2]
        assert path.stat().st_ino != inode and list(f["runs"]) == ["000001"]
        assert [r.run_id for r in read_summary(path).runs] == [1, 2]
