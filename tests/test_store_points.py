"""Reading a store's points (dwl_cli.store.reader): no second copy, and the check a writer can make a block at a time."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.errors import StoreError
from dwl_cli.store import read_all_points, read_points, reader, transaction

TRACK = TrackConfig.model_validate({"name": "t", "width": 1.0, "pieces": [{"type": "straight", "length": 5.0}]})
CREATE = (TRACK, RobotConfig(), PolicyConfig(bandwidth=0.1))


@pytest.fixture
def store(tmp_path: Path) -> Path:
    path = tmp_path / "dwl.h5"
    rng = np.random.default_rng(0)
    with transaction(path, create=CREATE) as txn:
        for name, n in (("alice", 50), ("empty", 0), ("bob", 23)):
            txn.add_source(name, "teacher")
            if n:
                txn.add_points(name, rng.random((n, 5)), rng.random((n, 2)))
    return path


def test_points_are_read_as_float64_arrays_the_reader_owns(store: Path):
    pts = read_all_points(store)
    assert [(k, o.shape, a.shape) for k, (o, a) in pts.items()] == [
        ("alice", (50, 5), (50, 2)), ("empty", (0, 5), (0, 2)), ("bob", (23, 5), (23, 2))]
    for o, a in pts.values():
        assert o.dtype == a.dtype == np.float64 and o.flags.owndata and o.flags.writeable and o.flags.c_contiguous
    o, a = read_points(store, "bob")
    np.testing.assert_array_equal(o, pts["bob"][0])
    np.testing.assert_array_equal(a, pts["bob"][1])


@pytest.mark.parametrize("rows", [1, 7, 1 << 16])
@pytest.mark.parametrize(("edit", "words"), [
    (lambda f: f["sources/bob/obs"].__setitem__((22, 4), np.nan), "bob': obs: contains NaN or infinity (first at index (22, 4))"),
    (lambda f: f["sources/alice/act"].__setitem__((31, 1), -np.inf), "(first at index (31, 1))"),
    (lambda f: (f["sources/alice/act"].__setitem__((3, 0), np.inf), f["sources/alice/obs"].__setitem__((40, 2), np.nan)),
     "source 'alice': obs: contains NaN or infinity (first at index (40, 2))"),
    (lambda f: f["sources/alice/obs"].resize((49, 5)), "source 'alice': act"),
    (lambda f: None, None),
])
def test_check_points_refuses_what_points_of_refuses_reading_a_block_at_a_time(store: Path, monkeypatch, rows, edit,
                                                                               words):
    monkeypatch.setattr(reader, "_CHECK_ROWS", rows)
    with h5py.File(store, "r+") as f:
        edit(f)
    with h5py.File(store, "r") as f:
        outcomes = []
        for check in (reader.points_of, reader.check_points):
            try:
                check(f, store)
                outcomes.append(None)
            except StoreError as e:
                outcomes.append(str(e))
    assert outcomes[0] == outcomes[1]
    assert outcomes[0] is None if words is None else words in outcomes[0]


# ---------------------------------------------------------------- points where they lie (store.points)
EDITS = [
    (lambda f: f["sources/bob/obs"].__setitem__((22, 4), np.nan), "bob': obs: contains NaN or infinity (first at index (22, 4))"),
    (lambda f: f["sources/alice/act"].__setitem__((31, 1), -np.inf), "alice': act: contains NaN or infinity (first at index (31, 1))"),
    (lambda f: None, None),
]


def test_stored_points_read_a_column_or_the_whole_array_as_read_all_points_does(store: Path):
    import pickle

    from dwl_cli.store import StoredArray, stored_points

    pts = read_all_points(store)
    with stored_points(store) as lazy:
        assert list(lazy) == list(pts)
        for name, (o, a) in lazy.items():
            assert isinstance(o, StoredArray) and (o.shape, a.shape, len(o)) == (pts[name][0].shape, pts[name][1].shape,
                                                                                 len(pts[name][0]))
            np.testing.assert_array_equal(np.asarray(o), pts[name][0])
            np.testing.assert_array_equal(pickle.loads(pickle.dumps(a)), pts[name][1])  # a worker gets the array
            for k in range(5):
                np.testing.assert_array_equal(o.column(k), pts[name][0][:, k])


@pytest.mark.parametrize(("edit", "words"), EDITS)
def test_stored_points_refuse_what_read_all_points_refuses(store: Path, edit, words):
    from dwl_cli.store import stored_points

    with h5py.File(store, "r+") as f:
        edit(f)
    try:
        read_all_points(store)
        expected = None
    except StoreError as e:
        expected = str(e)
    assert expected is None if words is None else words in expected
    got = []
    with stored_points(store) as lazy:
        for o, a in lazy.values():
            for read in [*(lambda k=k: o.column(k) for k in range(5)), *(lambda k=k: a.column(k) for k in range(2)),
                         lambda: np.asarray(o), lambda: np.asarray(a)]:
                try:
                    read()
                except StoreError as e:
                    got.append(str(e))
    assert set(got) == ({expected} if expected else set())


def test_a_policy_over_stored_points_is_the_policy_over_read_points(store: Path):
    from dwl_cli.core.policy import KernelPolicy
    from dwl_cli.store import stored_points

    config = CREATE[2]
    queries = np.random.default_rng(1).random((40, 5))
    queries[:, 4] = np.round(queries[:, 4] * 2) / 2
    want = KernelPolicy(config, read_all_points(store)).predict(queries)
    with stored_points(store) as lazy:
        got = KernelPolicy(config, lazy).predict(queries)
    assert want.act.tobytes() == got.act.tobytes() and want.log_support.tobytes() == got.log_support.tobytes()
