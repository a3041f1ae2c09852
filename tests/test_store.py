"""The store: round trips, transactions (one version each, re-run when another writer commits first), the log's
checkpoints and the packing of points, and refusing what is not a store or what no dwl writes."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import SHORT_TRACK, copy_store, dwl, log_entries, raised, refused, rewrite_log, store_bytes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dwl_cli import __version__
from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.errors import InputError, LockTimeout, StoreError
from dwl_cli.store import (
    SCHEMA_VERSION,
    read_all_points,
    read_point_origins,
    read_points,
    read_records,
    read_run,
    read_summary,
    remove,
    snapshot,
    store_exists,
    transaction,
    verify,
)
from dwl_cli.store.catalog import seal
from dwl_cli.store.schema import CHECKPOINT_EVERY, ENTRY_LIMIT, LEARNER_ARRAYS, POINT_SETS, RUN_ARRAYS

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


def rewrite_data(path: Path, key: str, edit) -> str:
    """Edit the data file holding dataset ``key`` with h5py (``edit(h5py.File)``) and give the catalog its new
    SHA-256 and size: the store is then consistent, checksums and all.  Returns the file's name."""
    for version, p in enumerate(log_entries(path), 1):
        e = json.loads(p.read_bytes().split(b"\n")[0])
        for name in e["files"]:
            with h5py.File(path / name, "r") as f:
                if key not in f:
                    continue
            with h5py.File(path / name, "r+") as f:
                edit(f)
            data = (path / name).read_bytes()

            def update(e: dict, name: str = name, data: bytes = data) -> None:
                e["files"][name] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}

            rewrite_log(path, version, update)
            return name
    raise AssertionError(f"no data file holds {key}")


def add_source(name: str = "alice", kind: str = "teacher", description: str = "expert teacher"):
    return lambda tx: tx.add_source(name, kind, description)


@pytest.fixture
def store(tmp_path: Path) -> Path:
    path = tmp_path / "store"
    transaction(path, add_source(), create=CREATE)
    return path


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "store"
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(6, 5)), rng.normal(size=(6, 2))
    full, plain = make_trace(4), make_trace(3, full=False)
    assert not store_exists(path)

    def change(tx) -> int:
        assert tx.created
        tx.add_source("alice", "teacher", "expert teacher")
        tx.add_source("bob", "advice", "corrections", introduced_run=1, log_weight=-0.5)
        assert tx.add_run(full) == 1
        assert tx.add_run(plain) == 2
        tx.add_points("alice", obs[:4], act[:4], run_id=1, steps=np.arange(4))
        tx.add_points("alice", obs[4:], act[4:])
        assert tx.summary.sources[0].n_points == 6
        return 42

    assert transaction(path, change, create=CREATE) == 42
    assert store_exists(path)

    s = read_summary(path)
    assert (s.schema_version, s.track, s.robot, s.policy, s.version) == (SCHEMA_VERSION, TRACK, RobotConfig(), CREATE[2], 1)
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
    origin_run, origin_step = read_point_origins(path)["alice"]
    np.testing.assert_array_equal(origin_run, [1, 1, 1, 1, -1, -1])
    np.testing.assert_array_equal(origin_step, [0, 1, 2, 3, -1, -1])


def test_run_ids_continue_and_weights_and_records(store: Path) -> None:
    def first(tx) -> None:
        assert [tx.add_run(make_trace(2, full=False)) for _ in range(2)] == [1, 2]
        assert tx.put_record("evaluation", {"mean": 1.5, "runs": [1, 2]}) == 1

    def second(tx) -> None:
        assert not tx.created
        assert [r.run_id for r in tx.summary.runs] == [1, 2]
        assert tx.add_run(make_trace(2, full=False)) == 3
        assert [(r.run_id, r.steps) for r in tx.summary.runs] == [(1, 2), (2, 2), (3, 2)]  # its own writes seen
        tx.set_log_weights({"alice": -2.25})
        assert tx.summary.log_weights == {"alice": -2.25}
        assert tx.put_record("evaluation", {"mean": 2.0}) == 2

    transaction(store, first)
    transaction(store, second, create=CREATE)  # create on an existing store of the same domain just opens it
    s = read_summary(store)
    assert [r.run_id for r in s.runs] == [1, 2, 3] and s.version == 3
    assert s.log_weights == {"alice": -2.25}
    assert read_records(store, "evaluation") == [{"mean": 1.5, "runs": [1, 2]}, {"mean": 2.0}]
    assert read_records(store, "relearn") == []
    refused(raised(InputError, read_run, store, 4), "no run 4")
    refused(raised(InputError, read_points, store, "carol"), "no source 'carol'")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(0, 40), split=st.integers(0, 40), data=st.data())
def test_points_round_trip(store: Path, n: int, split: int, data: st.DataObject) -> None:
    finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
    obs = data.draw(arrays(np.float64, (n, 5), elements=finite))
    act = data.draw(arrays(np.float64, (n, 2), elements=finite))
    name = f"s{len(read_summary(store).sources)}"

    def change(tx) -> None:
        tx.add_source(name, "confirmation")
        tx.add_points(name, obs[:split], act[:split])
        tx.add_points(name, obs[split:], act[split:])

    transaction(store, change)
    got_obs, got_act = read_points(store, name)
    np.testing.assert_array_equal(got_obs, obs)
    np.testing.assert_array_equal(got_act, act)


class _Abort(Exception):
    """Raised at the end of a change to commit nothing."""


_WRITE = st.one_of(
    st.tuples(st.just("source"), st.sampled_from(["teacher", "confirmation", "advice"]), st.floats(-3, 3),
              st.none() | st.integers(0, 3)),
    st.tuples(st.just("points"), st.integers(0, 5), st.integers(1, 4), st.booleans()),
    st.tuples(st.just("run"), st.booleans(), st.integers(1, 4)),
    st.tuples(st.just("weights"), st.integers(0, 5), st.floats(-5, 5)),
    st.tuples(st.just("record"), st.sampled_from(["feedback", "evaluation"])),
    st.tuples(st.just("policy"), st.floats(0.01, 0.5)),
)


def _write(tx, op: tuple, i: int, names: list[str]) -> None:
    """Write ``op`` (a draw of ``_WRITE``, the ``i``th of its change) through ``tx``; ``names``: the sources so far."""
    kind, *a = op
    if kind == "source":
        names.append(f"x{tx.next_run_id()}_{len(names)}_{i}")
        tx.add_source(names[-1], a[0], f"source {i}", introduced_run=a[2], log_weight=a[1])
    elif kind == "points":
        rng = np.random.default_rng(i)
        runs = tx.next_run_id() - 1
        tx.add_points(names[a[0] % len(names)], rng.random((a[1], 5)), rng.random((a[1], 2)),
                      run_id=runs if a[2] and runs else None, steps=np.arange(a[1]) if a[2] and runs else None)
    elif kind == "run":
        tx.add_run(make_trace(a[1], full=a[0], seed=i))
    elif kind == "weights":
        tx.set_log_weights({names[a[0] % len(names)]: a[1], names[0]: a[1] / 2})
    elif kind == "record":
        tx.put_record(a[0], {"i": i})
    else:
        tx.set_policy(PolicyConfig(bandwidth=a[0]))


def _summaries(store: Path, writes: list, read_between: bool) -> list:
    """The transaction's summary after each write (``read_between``) or once after them all (a fresh read
    of the same writes), the change aborted: nothing committed."""
    got, names = [], list(read_summary(store).source_names)

    def change(tx):
        for i, op in enumerate([None, *writes]):
            if op is not None:
                _write(tx, op, i - 1, names)
            if read_between or i == len(writes):
                got.append(tx.summary)
        raise _Abort

    with pytest.raises(_Abort):
        transaction(store, change)
    return got


def _same(a, b) -> None:
    assert a == b
    assert [r.extra for r in a.runs] == [r.extra for r in b.runs]  # (not compared by ==)


@pytest.mark.slow
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(writes=st.lists(_WRITE, max_size=7))
def test_a_transactions_summary_after_each_write_is_a_fresh_reads_and_the_committed_one(
        store: Path, writes: list) -> None:
    kept = _summaries(store, writes, read_between=True)
    for k in range(len(writes) + 1):
        _same(kept[k], _summaries(store, writes[:k], read_between=False)[0])
    final, names = [], list(read_summary(store).source_names)

    def change(tx):
        tx.summary  # read before the writes: kept through them
        for i, op in enumerate(writes):
            _write(tx, op, i, names)
        final.append(tx.summary)

    transaction(store, change)
    _same(final[0], read_summary(store))


def test_a_transaction_reads_its_summary_once_through_its_writes(store: Path, monkeypatch) -> None:
    from dwl_cli.store import reader, writer

    reads = []
    for module in (reader, writer):
        real = module.summary_of
        monkeypatch.setattr(module, "summary_of", lambda *a, real=real, **k: reads.append(1) or real(*a, **k))
    writes = [("run", True, 4), ("source", "advice", 0.5, 1), ("points", 1, 3, True), ("points", 0, 2, False),
              ("weights", 1, -0.5), ("record", "feedback")]
    names = ["alice"]

    def change(tx):
        for i, op in enumerate(writes):
            tx.summary
            _write(tx, op, i, names)
        return tx.summary

    s = transaction(store, change)
    assert len(reads) == 1  # read once, then kept up to date
    _same(s, read_summary(store))


def test_an_exception_in_the_change_commits_nothing(store: Path) -> None:
    before = store_bytes(store)

    def change(tx) -> None:
        tx.add_source("bob", "advice")
        tx.add_points("alice", np.ones((100, 5)), np.ones((100, 2)))
        tx.add_run(make_trace())
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        transaction(store, change)
    assert store_bytes(store) == before


def test_a_store_whose_creating_change_fails_is_not_made(tmp_path: Path) -> None:
    def change(tx) -> None:
        tx.add_source("alice", "teacher")
        raise InputError("refused")

    (tmp_path / "empty").mkdir()
    for path in (tmp_path / "store", tmp_path / "empty"):
        with pytest.raises(InputError, match="refused"):
            transaction(path, change, create=CREATE)
    assert [p.name for p in tmp_path.iterdir()] == ["empty"] and list((tmp_path / "empty").iterdir()) == []


def test_a_store_is_not_made_in_a_directory_holding_other_files(tmp_path: Path) -> None:
    mine = tmp_path / "results"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    refused(dwl("demonstrate", "--store", mine, "-q"), str(mine), "not a dwl store", "'notes.txt'", "new or empty directory")
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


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
    before = store_bytes(store)
    with pytest.raises(InputError, match=field):
        transaction(store, write)
    assert store_bytes(store) == before


def test_bad_writes_refused(store: Path) -> None:
    def change(tx) -> None:
        for fn, words in [
            (lambda: tx.add_source("alice", "teacher"), "already has a source 'alice'"),
            (lambda: tx.add_source("bob", "oracle"), "kind"),
            (lambda: tx.add_source("../x", "teacher"), "expected 1-64 letters"),
            (lambda: tx.add_points("alice", np.zeros((3, 4)), np.zeros((3, 2))), r"shape (n, 5)"),
            (lambda: tx.add_points("alice", np.zeros((1, 5)), np.zeros((1, 2)), run_id=9), "not a stored run"),
            (lambda: tx.set_log_weights({"bob": 1.0}), "no source 'bob'"),
            (lambda: tx.put_record("a/b", {}), "without '/'"),
        ]:
            refused(raised(InputError, fn), words)

    transaction(store, change)
    assert read_summary(store).source_names == ("alice",)


# ---------------------------------------------------------------- writers racing
def test_a_change_is_run_again_when_another_writer_commits_first(store: Path) -> None:
    """The change's first run commits another transaction inside itself, so its own commit finds the version
    taken: it runs again on the newer version, and each write lands once."""
    calls = []

    def change(tx) -> int:
        calls.append(tx.next_run_id())
        if len(calls) == 1:
            transaction(store, lambda other: other.add_run(make_trace(2, full=False, seed=1)))
        tx.put_record("evaluation", {"call": len(calls)})
        return tx.add_run(make_trace(3, full=False, seed=2))

    assert transaction(store, change) == 2
    assert calls == [1, 2]
    s = read_summary(store)
    assert [(r.run_id, r.seed, r.steps) for r in s.runs] == [(1, 1, 2), (2, 2, 3)] and s.version == 3
    assert read_records(store, "evaluation") == [{"call": 2}]


def test_writers_in_threads_each_commit_once(store: Path) -> None:
    n = 6
    errors: list[BaseException] = []

    def writer(i: int) -> None:
        def change(tx) -> None:
            tx.add_run(make_trace(2, full=False, seed=100 + i))
            tx.add_points("alice", np.full((1, 5), float(i)), np.zeros((1, 2)))
            tx.put_record("evaluation", {"writer": i})
        try:
            transaction(store, change)
        except BaseException as e:  # noqa: BLE001 (reported below)
            errors.append(e)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    s = read_summary(store)
    assert [r.run_id for r in s.runs] == list(range(1, n + 1)) and s.version == n + 1
    assert sorted(r.seed for r in s.runs) == [100 + i for i in range(n)]
    assert sorted(r["writer"] for r in read_records(store, "evaluation")) == list(range(n))
    obs, _ = read_points(store, "alice")
    assert sorted(obs[:, 0]) == list(map(float, range(n)))
    assert verify(store).problems == ()


def test_a_writer_that_always_loses_gives_up_after_its_timeout_having_written_nothing(store: Path) -> None:
    def change(tx) -> None:
        transaction(store, lambda other: other.put_record("evaluation", {"by": "other"}))
        tx.put_record("evaluation", {"by": "loser"})

    refused(raised(LockTimeout, transaction, store, change, timeout=0.05), str(store), "other writers kept committing",
            code=1)
    assert {r["by"] for r in read_records(store, "evaluation")} == {"other"}


# ---------------------------------------------------------------- what is not a store
def _random_bytes(p: Path) -> None:
    p.write_bytes(np.random.default_rng(1).bytes(4096))


def _old_single_file_store(p: Path) -> None:
    with h5py.File(p, "w") as f:
        f.attrs.update(format="dwl-store", schema_version=2)
        f.create_group("sources")


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (_random_bytes, "is a file, not a dwl store (a directory)"),
        (Path.touch, "is a file, not a dwl store (a directory)"),
        (_old_single_file_store, "a single-file store of an older dwl, which this dwl does not read"),
    ],
)
def test_a_file_is_not_a_store(tmp_path: Path, make, words: str) -> None:
    path = tmp_path / "bad.h5"
    make(path)
    before = path.read_bytes()
    for attempt in (read_summary, lambda p: read_points(p, "alice"), lambda p: read_run(p, 1), verify, remove,
                    lambda p: transaction(p, add_source()), lambda p: transaction(p, add_source(), create=CREATE)):
        refused(raised(StoreError, attempt, path), words, str(path))
    assert path.read_bytes() == before and sorted(tmp_path.iterdir()) == [path]


def test_an_old_single_file_store_given_to_store_is_refused_with_one_line(tmp_path: Path) -> None:
    path = tmp_path / "dwl.h5"
    _old_single_file_store(path)
    before = path.read_bytes()
    for args in (["info"], ["practice", "--runs", 1], ["demonstrate"], ["check"], ["export", tmp_path / "x.hdf5", "--format", "robomimic"]):
        refused(dwl(args[0], "--store", path, *args[1:], "-q"), str(path), "a single-file store of an older dwl")
    assert path.read_bytes() == before


def _three_commits(p: Path) -> None:
    transaction(p, add_source(), create=CREATE)
    transaction(p, lambda tx: tx.add_points("alice", np.zeros((2, 5)), np.zeros((2, 2))))
    transaction(p, lambda tx: tx.put_record("evaluation", {}))


def _committed_then(edit):
    """A store of three versions made by this process under another name (a store this process did not write:
    it reads the edited log afresh), then ``edit``."""
    def make(p: Path) -> None:
        made = p.with_name("made")
        _three_commits(made)
        shutil.copytree(made, p)
        edit(p)
    return make


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (Path.mkdir, "not a dwl store"),
        (lambda p: (p.mkdir(), (p / "notes.txt").write_text("mine")), "not a dwl store"),
        (lambda p: (p.mkdir(), (p / "log").mkdir()), "not a dwl store"),
        (_committed_then(lambda p: rewrite_log(p, 1, lambda e: e.update(schema_version=99))),
         "log/00000000000000000001.json was made by a newer dwl (schema 99); upgrade dwl"),
        (_committed_then(lambda p: rewrite_log(p, 1, lambda e: e.update(schema_version=2))),
         "log/00000000000000000001.json: schema_version: Input should be 3 or 4"),
        (_committed_then(lambda p: rewrite_log(p, 1, lambda e: e.update(format="other"))),
         "format: Input should be 'dwl-store'"),
        (_committed_then(lambda p: log_entries(p)[0].write_bytes(log_entries(p)[0].read_bytes()[:50])),
         "log/00000000000000000001.json fails its checksum"),
        (_committed_then(lambda p: log_entries(p)[0].unlink()), "the log starts at version 2 without a checkpoint"),
        (_committed_then(lambda p: log_entries(p)[1].unlink()), "the log has no entry for version 2"),
        (_committed_then(lambda p: log_entries(p)[2].rename(p / "log" / f"{9:020d}.json")), "the log has no entry for version 3"),
        (_committed_then(lambda p: (lambda e: (e.unlink(), e.mkdir()))(log_entries(p)[2])),
         "log/00000000000000000003.json: is a directory, not a regular file"),
    ],
)
def test_a_directory_is_read_as_a_store_only_if_its_log_is_sound(tmp_path: Path, make, words: str) -> None:
    path = tmp_path / "store"
    make(path)
    before = store_bytes(path)
    for attempt in (read_summary, read_all_points, lambda p: transaction(p, add_source("bob")), remove):
        refused(raised(StoreError, attempt, path), words, str(path))
    assert store_bytes(path) == before


def test_missing_store(tmp_path: Path) -> None:
    path = tmp_path / "none"
    for attempt in (read_summary, lambda p: transaction(p, add_source()), remove, verify):
        refused(raised(StoreError, attempt, path), "no such store. Create one with `dwl demonstrate --store")
    assert list(tmp_path.iterdir()) == []


def test_a_new_store_gets_the_usual_file_modes(tmp_path: Path) -> None:
    path = tmp_path / "store"
    transaction(path, lambda tx: (add_source()(tx), tx.add_run(make_trace())), create=CREATE)
    umask = os.umask(0)
    os.umask(umask)
    dirs = [path, *(p for p in path.rglob("*") if p.is_dir())]
    files = [p for p in path.rglob("*") if not p.is_dir()]
    assert sorted(p.name for p in dirs) == ["data", "log", "store", "tmp"]
    assert {p.parent.name for p in files} == {"log", "data"}
    assert {p.stat().st_mode & 0o777 for p in dirs} == {0o777 & ~umask}
    assert {p.stat().st_mode & 0o777 for p in files} == {0o666 & ~umask}


def test_files_no_version_names_are_ignored_by_readers_and_writers(store: Path) -> None:
    """A killed writer's leftovers: a half-written data file in tmp/ and in data/, a temporary entry in log/,
    a stray name; readers and writers see the store as its log says, and `dwl check` lists them as garbage."""
    transaction(store, lambda tx: tx.add_points("alice", np.ones((3, 5)), np.ones((3, 2))))
    want = read_all_points(store)
    for name in ("tmp/0123456789abcdef0123456789abcdef.h5", "data/0123456789abcdef0123456789abcdef.h5",
                 "log/.tmp-0123456789abcdef", "log/notes.json", "log/00000000000000000009.json.bak"):
        (store / name).write_bytes(b"half-written")
    assert read_summary(store).version == 2
    transaction(store, lambda tx: tx.add_points("alice", np.zeros((1, 5)), np.zeros((1, 2))))
    got = read_all_points(store)["alice"][0]
    np.testing.assert_array_equal(got, np.concatenate([want["alice"][0], np.zeros((1, 5))]))
    integrity = verify(store)
    assert integrity.problems == ()
    assert {p.name for p in integrity.garbage} >= {"0123456789abcdef0123456789abcdef.h5", ".tmp-0123456789abcdef"}


def test_every_write_records_the_dwl_version(store: Path) -> None:
    rewrite_log(store, 1, lambda e: e.update(dwl_version="0.0.1"))
    s = read_summary(store)
    assert (s.dwl_version, s.written_by) == (__version__, "0.0.1")  # made by this dwl, last written by 0.0.1
    transaction(store, lambda tx: None)
    s = read_summary(store)
    assert (s.dwl_version, s.written_by, s.version) == (__version__, __version__, 2)
    assert all(json.loads(p.read_bytes().split(b"\n")[0])["dwl_version"] for p in log_entries(store))


def _points_store(p: Path) -> None:
    transaction(p, add_source(), create=CREATE)
    transaction(p, lambda tx: (tx.add_points("alice", np.zeros((3, 5)), np.zeros((3, 2))), tx.add_run(make_trace())))


_SUMMARY = (read_summary, lambda p: transaction(p, lambda tx: tx.summary))
_POINTS = (read_all_points, lambda p: read_points(p, "alice"), lambda p: transaction(p, lambda tx: tx.points()))


@pytest.mark.parametrize(
    ("edit", "readers", "words"),
    [
        (lambda p: rewrite_log(p, 1, lambda e: e["sources"]["alice"].update(log_weight=float("nan"))), _SUMMARY,
         "sources.alice.log_weight: Input should be a finite number"),
        (lambda p: rewrite_log(p, 1, lambda e: e["sources"]["alice"].update(log_weight="heavy")), _SUMMARY,
         "sources.alice.log_weight: Input should be a valid number"),
        (lambda p: rewrite_log(p, 1, lambda e: e["sources"]["alice"].update(kind="oracle")), _SUMMARY,
         "sources.alice.kind: Input should be"),
        (lambda p: rewrite_log(p, 2, lambda e: e["runs"][0].update(run_index=1.5)), _SUMMARY,
         "runs.0.run_index: Input should be a valid integer"),
        (lambda p: rewrite_log(p, 2, lambda e: e["runs"][0].update(run_id=7)), _SUMMARY, "numbers its runs [7] after run 0"),
        (lambda p: rewrite_log(p, 2, lambda e: e.update(colour="red")), _SUMMARY, "colour: Extra inputs are not permitted"),
        (lambda p: rewrite_log(p, 2, lambda e: e["points"][0].update(source="carol")), _SUMMARY,
         "names source 'carol', which it does not have"),
        (lambda p: rewrite_log(p, 2, lambda e: e.update(files={})), _SUMMARY, "which no entry lists"),
        (lambda p: rewrite_log(p, 1, lambda e: e["settings"]["track"].update(width=-1)), _SUMMARY, "track settings"),
        (lambda p: rewrite_log(p, 2, lambda e: e["points"][0].update(n=4)), _POINTS,
         "points/alice/obs: shape (3, 5), expected (4, 5)"),
        (lambda p: rewrite_data(p, "points/alice/act", lambda f: f["points/alice/act"].__setitem__(1, np.inf)), _POINTS,
         "points/alice/act: holds NaN or infinity"),
        (lambda p: rewrite_data(p, "runs/000001/speed", lambda f: f["runs/000001/speed"].__setitem__(2, np.nan)),
         (lambda p: read_run(p, 1), lambda p: transaction(p, lambda tx: tx.run(1))), "run 1: speed: holds NaN or infinity"),
    ],
)
def test_reading_refuses_what_no_writer_writes(tmp_path: Path, edit, readers, words: str) -> None:
    """Entries edited by hand and sealed again with their checksums, data files edited and listed again with
    theirs: every reader refuses the store with one line naming it, the problem and `dwl check`, and
    `dwl check` calls it damaged."""
    from dwl_cli.app.check import check_store

    path = tmp_path / "store"
    _points_store(path)
    edit(path)
    before = store_bytes(path)
    for attempt in readers:
        refused(raised(StoreError, attempt, path), str(path), "damaged dwl store", words, f"`dwl check --store {path}`")
    assert store_bytes(path) == before
    assert check_store(path).problems


def test_a_store_another_process_created_meanwhile_is_appended_to_only_for_its_own_track(tmp_path: Path) -> None:
    """The loser of a create race sees the winner's store: refused for another track or robot, an append like
    any other for the same (and then it does not choose the store's policy)."""
    from dwl_cli.files.loaders import load_track

    path = tmp_path / "new"
    robot = RobotConfig()
    paper, chicane = load_track("paper"), load_track("chicane")
    assert transaction(path, lambda tx: tx.created, create=(paper, robot, PolicyConfig(bandwidth=0.05)))  # the winner
    before = store_bytes(path)
    for track, bot in ((chicane, robot), (paper, RobotConfig(v_max=2.0))):
        refused(raised(InputError, transaction, path, add_source(), create=(track, bot, PolicyConfig(bandwidth=0.05))),
                str(path), "another process created this store meanwhile, for another track or robot")
        assert store_bytes(path) == before
    assert not transaction(path, lambda tx: tx.created, create=(paper, robot, PolicyConfig(bandwidth=0.2)))
    assert read_summary(path).policy.bandwidth == 0.05


def test_a_restored_backup_is_what_the_next_commit_of_a_process_builds_on(store: Path, tmp_path: Path) -> None:
    """A backup restored with a plain copy (of another history at the version this process last committed, then
    of an older version) is what the next commit of this process builds on."""
    backup, other = tmp_path / "backup", tmp_path / "other"
    shutil.copytree(store, backup)  # version 1
    shutil.copytree(store, other)
    transaction(store, lambda tx: tx.add_run(make_trace(2, full=False, seed=1)))  # this process's version 2
    transaction(other, lambda tx: tx.add_run(make_trace(5, full=False, seed=2)))  # another version 2
    for restored in (other, backup):
        shutil.rmtree(store)
        shutil.copytree(restored, store)
        want = read_summary(restored)
        transaction(store, lambda tx: tx.put_record("evaluation", {"after": "restore"}))
        s = read_summary(store)
        assert s.runs == want.runs and s.version == want.version + 1
        assert read_records(store, "evaluation") == [*read_records(restored, "evaluation"), {"after": "restore"}]
        assert verify(store).problems == ()


def test_a_store_a_python_user_holds_open_in_h5py_is_read_and_committed_beside_it(tmp_path: Path) -> None:
    """A notebook's ``h5py.File`` on a data file (HDF5's file locking by default) left open in the process
    that calls dwl: HDF5 refuses a second opening of a file with other locking flags; dwl reads it anyway,
    commits beside it, and the handle keeps reading the same file."""
    path = tmp_path / "store"
    transaction(path, lambda tx: (add_source()(tx), tx.add_points("alice", np.ones((3, 5)), np.ones((3, 2)))),
                create=CREATE)
    (name,) = (path / "data").iterdir()
    for locking in (None, True, "best-effort", False):
        with h5py.File(name, "r", **({} if locking is None else {"locking": locking})) as f:
            n = read_summary(path).sources[0].n_points
            assert len(read_points(path, "alice")[0]) == n
            transaction(path, lambda tx: tx.add_points("alice", np.ones((3, 5)), np.ones((3, 2))))
            assert len(read_points(path, "alice")[0]) == n + 3 and f["points/alice/obs"].shape == (3, 5)
    assert verify(path).problems == ()


# ---------------------------------------------------------------- the log's checkpoints and the packing of points
@pytest.mark.slow
def test_a_checkpoint_is_a_shortcut_that_gives_the_same_state_as_the_log(store: Path) -> None:
    """Every CHECKPOINT_EVERY versions the committer writes a checkpoint; a reader given a damaged one reads the
    log instead, and the same state; without any checkpoint the log is read whole, and a writer continues it."""
    for i in range(CHECKPOINT_EVERY + 5):  # records only: no data files
        transaction(store, lambda tx, i=i: tx.put_record("evaluation", {"i": i}))
    checkpoint = store / "log" / f"{CHECKPOINT_EVERY:020d}.checkpoint.json"
    assert [p.name for p in (store / "log").glob("*.checkpoint.json")] == [checkpoint.name]

    def state(p: Path):
        with snapshot(p) as snap:
            return snap.summary(), snap.records("evaluation")

    want = state(store)
    assert want[0].version == CHECKPOINT_EVERY + 6 and [r["i"] for r in want[1]] == list(range(CHECKPOINT_EVERY + 5))
    good = checkpoint.read_bytes()
    damages = {
        "cut short": lambda: checkpoint.write_bytes(good[:100]),
        "a value changed": lambda: checkpoint.write_bytes(good.replace(b'{"i":3}', b'{"i":4}', 1)),
        "empty": lambda: checkpoint.write_bytes(b""),
        "larger than an entry may be": lambda: os.truncate(checkpoint, ENTRY_LIMIT + 1),
        "a directory": lambda: (checkpoint.unlink(), checkpoint.mkdir()),
        "a FIFO": lambda: (checkpoint.unlink(), os.mkfifo(checkpoint)) if hasattr(os, "mkfifo") else None,
        "another version's, sealed": lambda: checkpoint.write_bytes(
            seal(good.split(b"\n")[0].replace(b'"version":64', b'"version":63', 1))),
    }
    assert b'{"i":3}' in good and b'"version":64' in good
    for what, damage in damages.items():
        damage()
        assert state(store) == want, what
        assert any(checkpoint.name in p for p in verify(store).problems), what
        if checkpoint.is_dir():
            checkpoint.rmdir()
        else:
            checkpoint.unlink()
        checkpoint.write_bytes(good)
    checkpoint.unlink()
    assert state(store) == want
    transaction(store, lambda tx: tx.put_record("evaluation", {"i": "last"}))
    assert state(store)[0].version == want[0].version + 1 and verify(store).problems == ()


@pytest.mark.slow
def test_points_in_many_files_are_packed_at_a_checkpoint_and_read_the_same(store: Path) -> None:
    """Every commit adds a few points in its own data file; the commit at a checkpoint packs the newest files'
    points (those no bigger than what is packed with them) into its own file: the next version reads the same
    points from a few files, and the files it no longer uses become garbage."""
    rng = np.random.default_rng(5)
    transaction(store, lambda tx: tx.add_source("bob", "advice"))
    for version in range(3, 2 * CHECKPOINT_EVERY):
        obs, act = rng.random((3, 5)), rng.random((3, 2))
        transaction(store, lambda tx, o=obs, a=act, v=version: tx.add_points(("alice", "bob")[v % 2], o, a))
    before, origins = read_all_points(store), read_point_origins(store)
    files_before = {p.file for p in verify(store).state.points}
    assert len(files_before) >= CHECKPOINT_EVERY - 1
    transaction(store, lambda tx: tx.add_points("alice", np.zeros((1, 5)), np.zeros((1, 2))))
    integrity = verify(store)
    files_after = {p.file for p in integrity.state.points}
    assert integrity.problems == () and integrity.state.version == 2 * CHECKPOINT_EVERY
    assert len(files_after) <= 2
    assert {f"data/{p.name}" for p in integrity.garbage} >= files_before - files_after
    after = read_all_points(store)
    np.testing.assert_array_equal(after["alice"][0], np.concatenate([before["alice"][0], np.zeros((1, 5))]))
    np.testing.assert_array_equal(after["bob"][0], before["bob"][0])
    np.testing.assert_array_equal(after["bob"][1], before["bob"][1])
    np.testing.assert_array_equal(read_point_origins(store)["bob"][0], origins["bob"][0])
    for p in integrity.garbage:  # what `dwl check --repair` may remove: the store reads the same without it
        p.unlink()
    for name, (obs, act) in read_all_points(store).items():
        np.testing.assert_array_equal(obs, after[name][0])


# ---------------------------------------------------------------- removing a store
def test_remove_deletes_a_store_and_refuses_what_is_not_one(store: Path, tmp_path: Path) -> None:
    transaction(store, lambda tx: tx.add_run(make_trace()))
    remove(store)
    assert not store.exists() and sorted(tmp_path.iterdir()) == []
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("not a store")
    refused(raised(StoreError, remove, mine), str(mine), "not a dwl store")
    assert (mine / "thesis.tex").read_text() == "not a store"


# ---------------------------------------------------------------- a damaged store is refused by writers, not added to
@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """Made by the command line on a short track: a demonstration by source T (run 1, with a key log) and a
    practice run without advice (run 2, with the learner's datasets) and its empty feedback record."""
    d = tmp_path_factory.mktemp("made")
    (d / "short.toml").write_text(SHORT_TRACK)
    path = d / "store"
    assert dwl("demonstrate", "--store", path, "--track", d / "short.toml", "--seed", 1, "-q").exit_code == 0
    assert dwl("practice", "--store", path, "--runs", 1, "--advisor", "none", "-q").exit_code == 0
    assert [r.kind for r in read_summary(path).runs] == ["demonstration", "practice"]
    return path


@pytest.fixture
def made_copy(made: Path, tmp_path: Path) -> Path:
    return copy_store(made, tmp_path)


def _data_file_of(path: Path, key: str) -> Path:
    for p in sorted((path / "data").iterdir()):
        with h5py.File(p, "r") as f:
            if key in f:
                return p
    raise AssertionError(key)


def _flip(p: Path, at: float = 0.5) -> None:
    data = bytearray(p.read_bytes())
    data[int(len(data) * at)] ^= 0x10
    p.write_bytes(bytes(data))


def _damaged(edit, of: str | None = None):
    """A damage: ``edit(file)`` of the data file holding dataset ``of`` (or of the store, if None); the damage's
    words are the file's name in the store."""
    def damage(p: Path) -> str:
        f = _data_file_of(p, of) if of else p
        edit(f)
        return str(f.relative_to(p)) if of else ""
    return damage


DAMAGE = {
    "a byte of a data file flipped": _damaged(_flip, "runs/000002/p"),
    "a data file missing": _damaged(Path.unlink, "runs/000001/obs"),
    "a data file cut short": _damaged(lambda f: f.write_bytes(f.read_bytes()[:-100]), "runs/000001/obs"),
    "a byte of a log entry flipped": lambda p: (_flip(log_entries(p)[0], 0.3), "log/00000000000000000001.json")[1],
    "a log entry missing": lambda p: (log_entries(p)[0].unlink(), "the log starts at version 2 without a checkpoint")[1],
}
WRITERS = {
    "practice": ["practice", "--runs", 1, "-q"],
    "demonstrate": ["demonstrate", "-q"],
    "advise": ["advise", "--run", 2, "--advisor", "scripted", "-q"],
    "relearn-weights --save": ["relearn-weights", "--runs", 1, "--repeats", 1, "--save", "-q"],
    "evaluate": ["evaluate", "--runs", 1, "-q"],
}


@pytest.mark.parametrize("damage", DAMAGE)
@pytest.mark.parametrize("writer", WRITERS)
@pytest.mark.slow
def test_every_writer_refuses_a_damaged_store_and_leaves_it_as_it_was(made_copy: Path, writer: str, damage: str) -> None:
    """Exit 2, one line naming the store and the problem (and `dwl check`), nothing written."""
    words = DAMAGE[damage](made_copy)
    before = store_bytes(made_copy)
    refused(dwl(*WRITERS[writer][:1], "--store", made_copy, *WRITERS[writer][1:]), str(made_copy), "damaged dwl store",
            words, f"`dwl check --store {made_copy}`")
    assert store_bytes(made_copy) == before


def _dtype_elsewhere(name: str) -> str:
    return "f8" if name in ("origin_run", "origin_step", "chosen", "keys") else "f4"


SCHEMA_DATASETS = [f"points/T/{n}" for n in POINT_SETS] + [
    f"runs/000002/{n}" for n in (*RUN_ARRAYS, *LEARNER_ARRAYS)] + ["runs/000001/keys"]


@pytest.mark.parametrize("key", SCHEMA_DATASETS)
def test_every_dataset_of_the_schema_of_another_dtype_is_refused_and_listed_by_check(made_copy: Path, key: str) -> None:
    """Every dataset of the schema (:mod:`dwl_cli.store.schema`), rewritten with another dtype in a data file
    the catalog then lists with its new checksum: the reader of that dataset refuses the store, and `dwl check`
    lists the dataset."""
    from dwl_cli.app.check import check_store

    def edit(f: h5py.File) -> None:
        data = f[key][()]
        del f[key]
        f.create_dataset(key, data=data.astype(_dtype_elsewhere(key.rsplit("/", 1)[1])), fletcher32=True)

    file = rewrite_data(made_copy, key, edit)
    before = store_bytes(made_copy)
    read = (lambda p: read_point_origins(p) and read_all_points(p)) if key.startswith("points/") else \
        (lambda p: read_run(p, int(key.split("/")[1])))
    refused(raised(StoreError, read, made_copy), str(made_copy), "damaged dwl store", file)
    assert store_bytes(made_copy) == before
    problems = check_store(made_copy).problems
    assert any(key in p and file in p for p in problems), problems
