"""Frozen data types of simulated runs, shared by the simulator, teachers, learner and store."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Outcome = Literal["success", "out_of_bounds", "time_limit"]
RunKind = Literal["demonstration", "practice", "evaluation", "relearn"]
SOURCE_KINDS: tuple[str, ...] = ("teacher", "confirmation", "advice")
"""The kinds of a source (DESIGN §2): teacher demonstrations, confirmed stretches, advice-corrected stretches."""


@dataclass(frozen=True)
class Episode:
    """One robot's execution, as the simulator records it (k steps).

    obs:      (k, 5) float64  observation z_t seen before step t (lr, cr, rr, ratio, flag)
    act:      (k, 2) float64  action a_t executed at step t (v_target, omega), clipped to bounds
    pose:     (k, 3) float64  true pose (x, y, heading) at which z_t was seen
    speed:    (k,)   float64  executed (noisy) speed during step t, m/s
    progress: (k,)   float64  progress along the centerline after step t, m
    """

    obs: np.ndarray
    act: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    progress: np.ndarray
    outcome: Outcome
    distance: float
    mean_speed: float
    reward: float

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])


@dataclass(frozen=True)
class RunTrace:
    """A stored run: the episode plus who drove it and with which seed.

    Learner runs (issue 3) also fill ``chosen`` ((k,) int16 index into
    ``source_names``, -1 for none), ``p`` ((k, m) float64 selection
    probabilities over ``source_names``) and the log-weights before and after.
    ``keys`` is the teleop key log of a demonstration ((k,) strings), if any.
    """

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
