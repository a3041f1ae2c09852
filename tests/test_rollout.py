"""Lockstep execution (dwl_cli.core.rollout): groups of runs give every run the numbers it has alone."""

from __future__ import annotations

import numpy as np
import pytest

from dwl_cli.core import rollout
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.rollout import Batch, execute_batches
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track


@pytest.fixture(scope="module")
def setting():
    track, robot = Track(load_track("paper")), RobotConfig(time_limit=15.0)
    demos = demonstrate_scripted(load_profile("novice"), track, robot, 3, range(2))
    src = {"T": (demos[0].episode.obs, demos[0].episode.act),
           "A": (demos[1].episode.obs[::2], 0.9 * demos[1].episode.act[::2])}
    pol = KernelPolicy(PolicyConfig(bandwidth=0.05), src)
    lw = np.array([[0.0, -0.3], [0.0, 0.0], [-np.inf, 0.0], [0.0, -np.inf], [0.2, 0.0]])
    batches = [Batch(pol, lw, 7, [4, 0, 9, 2, 5], 1, lean=True), Batch(pol, np.zeros(2), 8, range(3)),
               Batch(pol, np.zeros((1, 2)), 9, range(2), selection=SourceSelection(5, 0.2)), Batch(pol, np.zeros(2), 1, [])]
    return track, robot, batches


def _arrays(ex):
    ep = ex.episode
    return (ep.obs, ep.act, ep.pose, ep.speed, ep.progress, ex.chosen, ex.p, ex.q), (ep.outcome, ep.reward, ex.run_index)


@pytest.mark.parametrize("group", [1, 2, 3, 7])
@pytest.mark.slow
def test_runs_stepped_in_groups_are_the_runs_stepped_together(setting, monkeypatch, group):
    track, robot, batches = setting
    together = execute_batches(batches, RacetrackDomain(track, robot))
    monkeypatch.setattr(rollout, "MAX_LOCKSTEP", group)
    grouped = execute_batches(batches, RacetrackDomain(track, robot))
    assert [len(r) for r in grouped] == [len(r) for r in together] == [5, 3, 2, 0]
    for a_runs, b_runs in zip(together, grouped):
        for a, b in zip(a_runs, b_runs):
            (xa, sa), (xb, sb) = _arrays(a), _arrays(b)
            assert sa == sb
            for u, v in zip(xa, xb):
                np.testing.assert_array_equal(u, v)
    assert [ex.run_index for ex in grouped[0]] == [4, 0, 9, 2, 5]


def test_per_step_q_is_p(setting):
    track, robot, batches = setting
    step, segment = execute_batches(batches[1:3], RacetrackDomain(track, robot))
    assert all(ex.q is ex.p for ex in step)
    assert all(ex.q is not ex.p for ex in segment)
