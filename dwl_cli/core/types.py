"""Frozen data types of simulated runs, shared by the simulator, teachers, learner and store."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from dwl_cli.core.models import PolicyConfig, RobotConfig, TrackConfig
from dwl_cli.core.rules.base import RunOutcome
from dwl_cli.core.values import BadValue
from dwl_cli.core.weights import normalized_weights

Outcome = Literal["success", "out_of_bounds", "time_limit"]
RunKind = Literal["demonstration", "practice", "evaluation", "relearn"]
SourceKind = Literal["teacher", "confirmation", "advice"]
SOURCE_KINDS: tuple[str, ...] = get_args(SourceKind)
"""The kinds of a source: teacher demonstrations, confirmed stretches, advice-corrected stretches."""


@dataclass(frozen=True)
class Episode:
    """One robot's execution of k steps: obs (k, 5) seen before each step, act (k, 2) executed (clipped),
    pose (k, 3) true (x, y, heading), speed (k,) m/s executed, progress (k,) m after each step (a domain that is not
    the racetrack: pose (k, 0), the others zero); ``ret`` the raw return and ``metrics`` the domain's own, if any."""

    obs: np.ndarray
    act: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    progress: np.ndarray
    outcome: Outcome
    distance: float
    mean_speed: float
    reward: float
    ret: float | None = None
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])


@dataclass(frozen=True)
class RunTrace:
    """A stored run: the episode, driver, seed; a learner's chosen (k,) int16 into ``source_names``
    (-1: none), p (k, m) and log-weights before and after; ``keys`` a teleop key log."""

    kind: RunKind
    episode: Episode
    seed: int
    run_index: int
    track: str
    source: str | None = None
    driver: str = ""
    chosen: np.ndarray | None = None
    p: np.ndarray | None = None
    source_names: tuple[str, ...] = ()
    log_weights_before: np.ndarray | None = None
    log_weights_after: np.ndarray | None = None
    keys: tuple[str, ...] | None = None
    extra: dict[str, str] = field(default_factory=dict)


# ---------------------------------------------------------------- what a store holds, but its arrays
@dataclass(frozen=True)
class SourceInfo:
    """A data source: ``n_points`` stored points and its current (finite) log-weight."""

    name: str
    kind: str
    description: str
    introduced_run: int | None
    n_points: int
    log_weight: float


@dataclass(frozen=True)
class RunSummary:
    """The scalars of one stored run (its arrays are read with :meth:`Snapshot.run`)."""

    run_id: int
    kind: str
    source: str | None
    driver: str
    seed: int
    run_index: int
    outcome: str
    steps: int
    distance: float | None
    """A racetrack run's distance and mean speed (None: a run of another domain)."""
    mean_speed: float | None
    reward: float
    extra: dict[str, Any] = field(default_factory=dict, compare=False)
    """A learner run's record of its update (rule, eta, entry, select, gamma; driver under run selection)."""
    ret: float | None = None
    metrics: dict[str, float] = field(default_factory=dict, compare=False)

    def history_entry(self) -> RunOutcome:
        """This run as a weight rule's history sees it (:class:`~dwl_cli.core.rules.RunOutcome`)."""
        try:
            credit = tuple((str(n), float(c), int(k)) for n, c, k in json.loads(self.extra.get("credit", "[]")))
        except (TypeError, ValueError):
            raise BadValue("credit", f"run {self.run_id}'s recorded credit {self.extra.get('credit')!r} is not a list of "
                                     "[source, sum, steps]; run `dwl check` on the store.") from None
        return RunOutcome(self.reward, self.outcome == "success", self.extra.get("driver") or None, credit)


@dataclass(frozen=True)
class StoreSummary:
    """Everything in a store except the arrays: sources in insertion order, runs by id."""

    path: Path
    schema_version: int
    dwl_version: str
    created: str
    track: TrackConfig | None
    """The racetrack's track and robot (None in a store of another domain)."""
    robot: RobotConfig | None
    policy: PolicyConfig
    sources: tuple[SourceInfo, ...]
    runs: tuple[RunSummary, ...]
    written_by: str = ""
    version: int = 0
    """The catalog version read (the number of commits)."""
    domain: dict[str, Any] | None = field(default=None, compare=False)
    """The store's ``settings.domain`` as stored (None: the racetrack of ``track`` and ``robot``)."""

    @property
    def source_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sources)

    @property
    def log_weights(self) -> dict[str, float]:
        return {s.name: s.log_weight for s in self.sources}

    @property
    def weights(self) -> dict[str, float]:
        """The sources' normalized weights by name, as `dwl info` prints them (0 for log w = -inf)."""
        return dict(zip(self.source_names, normalized_weights([s.log_weight for s in self.sources]).tolist()))
