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
