"""Reading a store's points: arrays of their own, equal to what was written, whatever the number of commits
and rows they were written in."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.store import read_all_points, read_point_origins, read_points, transaction

TRACK = TrackConfig.model_validate({"name": "t", "width": 1.0, "pieces": [{"type": "straight", "length": 5.0}]})
CREATE = (TRACK, RobotConfig(), PolicyConfig(bandwidth=0.1))
SOURCES = (("alice", 50), ("empty", 0), ("bob", 23))


@pytest.fixture
def store(tmp_path: Path) -> tuple[Path, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """A store of three sources (one empty) and the points written to it, in two commits."""
    path = tmp_path / "store"
    rng = np.random.default_rng(0)
    written = {name: (rng.random((n, 5)), rng.random((n, 2))) for name, n in SOURCES}

    def first(tx) -> None:
        for name, _ in SOURCES:
            tx.add_source(name, "teacher")
        tx.add_points("alice", written["alice"][0][:20], written["alice"][1][:20])

    def second(tx) -> None:
        tx.add_points("alice", written["alice"][0][20:], written["alice"][1][20:])
        tx.add_points("bob", *written["bob"])

    transaction(path, first, create=CREATE)
    transaction(path, second)
    return path, written


def test_points_are_read_as_read_only_float64_arrays(store):
    path, written = store
    pts = read_all_points(path)
    assert [(k, o.shape, a.shape) for k, (o, a) in pts.items()] == [
        ("alice", (50, 5), (50, 2)), ("empty", (0, 5), (0, 2)), ("bob", (23, 5), (23, 2))]
    for name, (o, a) in pts.items():
        assert o.dtype == a.dtype == np.float64 and not o.flags.writeable and o.flags.c_contiguous
        np.testing.assert_array_equal(o, written[name][0])
        np.testing.assert_array_equal(a, written[name][1])
    o, a = read_points(path, "bob")
    np.testing.assert_array_equal(o, pts["bob"][0])
    np.testing.assert_array_equal(a, pts["bob"][1])
    with pytest.raises(ValueError, match="read-only"):
        o[:] = -1.0  # shared with later reads: a caller copies what it changes
    mine = o.copy()
    mine[:] = -1.0
    np.testing.assert_array_equal(read_points(path, "bob")[0], written["bob"][0])


@pytest.mark.slow
def test_big_points_round_trip(tmp_path: Path):
    """A million points of one source, in one commit and then a second: read back equal, origins and all."""
    path = tmp_path / "store"
    rng = np.random.default_rng(1)
    n = 1 << 20
    obs, act = rng.normal(size=(n, 5)), rng.normal(size=(n, 2))
    transaction(path, lambda tx: (tx.add_source("big", "teacher"), tx.add_points("big", obs, act)), create=CREATE)
    transaction(path, lambda tx: tx.add_points("big", obs[:10], act[:10], steps=None))
    got_obs, got_act = read_points(path, "big")
    np.testing.assert_array_equal(got_obs, np.concatenate([obs, obs[:10]]))
    np.testing.assert_array_equal(got_act, np.concatenate([act, act[:10]]))
    origin_run, origin_step = read_point_origins(path)["big"]
    assert origin_run.shape == origin_step.shape == (n + 10,) and set(np.unique(origin_run)) == {-1}


def test_a_policy_over_stored_points_is_the_policy_over_the_written_points(store):
    from dwl_cli.core.policy import KernelPolicy

    path, written = store
    config = CREATE[2]
    queries = np.random.default_rng(1).random((40, 5))
    queries[:, 4] = np.round(queries[:, 4] * 2) / 2
    want = KernelPolicy(config, written).predict(queries)
    got = KernelPolicy(config, read_all_points(path)).predict(queries)
    assert want.act.tobytes() == got.act.tobytes() and want.log_support.tobytes() == got.log_support.tobytes()
