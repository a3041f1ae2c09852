"""One version of a store (store.snapshot): a snapshot's parts all come from the version it read, whatever
another process commits meanwhile; the next snapshot sees the new version."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import commit_elsewhere, raised, refused

from dwl_cli import store
from dwl_cli.errors import InputError


def _counts(parts: dict) -> dict[str, int]:
    return {name: len(first) for name, (first, _) in parts.items()}


@pytest.mark.slow
def test_a_snapshots_parts_are_of_the_version_it_opened_while_another_process_commits(practiced: Path,
                                                                                      copy_store) -> None:
    """The parts of a snapshot are read after another process has committed a new version (run 4 and its points):
    they are all of the version the snapshot opened; a snapshot opened afterwards reads the new one."""
    path = copy_store(practiced)
    points_before, feedback_before = store.read_all_points(path), store.read_records(path, "feedback")
    with store.snapshot(path) as snap:
        s = snap.summary()
        commit_elsewhere(path)  # run 4 and its points, committed while the snapshot is open
        assert store.read_summary(path).version == s.version + 1
        points, origins = snap.all_points(), snap.point_origins()
        episodes, feedback = snap.episodes(r.run_id for r in s.runs), snap.records("feedback")
        traces = {i: snap.run(i) for i in (1, 3)}
        refused(raised(InputError, snap.run, 4), "no run 4 (the store has 3 runs)")
        assert snap.summary() is s  # read once per snapshot
    # every part is the old version's, and they agree with each other
    assert len(s.runs) == 3 == max(int(run.max()) for run, _ in origins.values() if len(run))
    assert _counts(points) == _counts(origins) == {src.name: src.n_points for src in s.sources} == _counts(points_before)
    for name, (obs, act) in points.items():
        np.testing.assert_array_equal(obs, points_before[name][0])
        np.testing.assert_array_equal(act, points_before[name][1])
    assert [summary for summary, _ in episodes.values()] == list(s.runs)
    assert [ep.steps for _, ep in episodes.values()] == [r.steps for r in s.runs]
    assert [t.episode.steps for t in traces.values()] == [s.runs[0].steps, s.runs[2].steps]
    assert feedback == feedback_before and len(feedback) == 2
    # after the block, a new read sees the new version: one run more, T's points of run 4
    after = store.read_summary(path)
    new_origins = store.read_point_origins(path)
    assert [r.run_id for r in after.runs] == [1, 2, 3, 4] and after.runs[3].kind == "demonstration"
    grown = after.sources[0].n_points - s.sources[0].n_points
    assert grown == after.runs[3].steps and int((new_origins["T"][0] == 4).sum()) == grown
    assert store.read_run(path, 4).episode.steps == after.runs[3].steps
    commit_elsewhere(path)
    assert len(store.read_summary(path).runs) == 5


def test_a_caller_error_in_the_block_is_its_own_and_a_snapshot_stays_its_version(practiced: Path, copy_store) -> None:
    """The reads are guarded (a damaged file is one StoreError), the caller's code is not: its KeyError stays one.
    A snapshot is one version: read after its block, or after another commit, it gives that version."""
    with pytest.raises(KeyError, match="not the store's"):
        with store.snapshot(practiced) as snap:
            snap.summary()
            raise KeyError("not the store's")
    path = copy_store(practiced)
    with store.snapshot(path) as snap:
        runs = snap.summary().runs
    store.transaction(path, lambda tx: tx.put_record("evaluation", {"after": "the snapshot"}))
    assert snap.summary().runs == runs and snap.records("evaluation") == store.read_records(practiced, "evaluation")
    assert _counts(snap.all_points()) == _counts(store.read_all_points(path))
    assert store.read_records(path, "evaluation")[-1] == {"after": "the snapshot"}


def test_snapshots_open_each_store_and_same_domain_reads_each_from_its_own(practiced: Path, demonstrated: Path) -> None:
    from dwl_cli.app.common import same_domain

    with store.snapshots([practiced, demonstrated]) as snaps:
        loaded = same_domain(snaps)
    assert [len(s.runs) for s, _ in loaded] == [3, 1] and [snap.path for snap in snaps] == [practiced, demonstrated]
    assert _counts(loaded[1][1]) == _counts(store.read_all_points(demonstrated))
