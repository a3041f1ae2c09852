"""Scenarios of sources with a known answer on Gymnasium envs, for ``dwl reproduce --env ID --scenario ...``.

Every source is made from an expert's own episodes in the env (:class:`EnvBenchmark`, :data:`BENCHMARKS` for the
standard envs dwl ships an expert for):

* ``teachers``: the expert and graded copies of it (action noise, a lag), each running its own episodes;
* ``corrupted``: G, the expert's episodes, and X, the same states with the action mirrored on blocks of steps;
* ``regional``: X, mirrored in one region of the state space (one observation dimension above its median),
  and S, clean everywhere but with its actions shrunk toward the centre of the action space;
* ``complement``: A mirrored in that region, B everywhere else.

A mirrored action is low + high - a (-a in a symmetric Box): a systematic error that averaging does not remove,
as the racetrack's flipped turn sign."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from dwl_cli.core.sim import STORE_RUNS
from dwl_cli.core.spaces import box_centre
from dwl_cli.envs.experts import EXPERTS, Expert, Graded, graded_runs
from dwl_cli.envs.gym_domain import GymDomain

Points = dict[str, tuple[np.ndarray, np.ndarray]]

CORRUPT_FRACTION, CORRUPT_BLOCK, CORRUPT_STREAM = 0.2, 15, 14
"""The corrupted scenario: each block of CORRUPT_BLOCK steps mirrored w.p. CORRUPT_FRACTION (generator [seed, 14])."""
SHRINK = 0.75
"""The regional scenario's clean source acts at this fraction of the expert's distance from the centre of the action space."""
SOURCE_STRIDE = 1000
"""A teachers-scenario source k runs episodes k·SOURCE_STRIDE + i (the expert: k = 0), so no two share a generator."""


@dataclass(frozen=True)
class EnvBenchmark:
    """An env's scenarios: its ``expert`` (obs (d,) -> action (q,)), the ``reward_bounds`` (lo, hi) that scale a
    return to [0, 1], the success ``threshold`` on the return (None: the spec's), the teachers scenario's graded
    sources ``teachers`` (name -> :class:`~dwl_cli.envs.experts.Graded` fields, noise as a fraction of half the
    action range), the observation dimension ``region_dim`` whose median splits the regional scenario's state
    space, and the ``episodes`` each source demonstrates."""

    env_id: str
    expert: Expert
    reward_bounds: tuple[float, float]
    threshold: float | None = None
    teachers: Mapping[str, Mapping[str, float]] = field(default_factory=lambda: {"expert": {}, "noisy": {"noise": 0.5},
                                                                                 "laggy": {"lag": 5}})
    region_dim: int = 0
    episodes: int = 20
    kwargs: Mapping[str, object] = field(default_factory=dict)
    expert_name: str = ""

    def domain(self) -> GymDomain:
        return GymDomain(self.env_id, dict(self.kwargs), threshold=self.threshold, reward_bounds=self.reward_bounds)

    def settings(self) -> dict:
        """What summary.json records of the benchmark."""
        name = self.expert_name or f"{self.expert.__module__}:{self.expert.__qualname__}"
        return {"env": self.env_id, "env_kwargs": dict(self.kwargs), "expert": name,
                "return_bounds": list(self.reward_bounds), "success_return": self.threshold,
                "graded": {k: dict(v) for k, v in self.teachers.items()}, "region_dim": self.region_dim,
                "episodes": self.episodes}


BENCHMARKS: dict[str, EnvBenchmark] = {
    "Pendulum-v1": EnvBenchmark("Pendulum-v1", EXPERTS["Pendulum-v1"], (-1500.0, 0.0), -400.0,
                                {"expert": {}, "noisy": {"noise": 1.0}, "laggy": {"lag": 5}}, region_dim=1, episodes=50),
    "LunarLanderContinuous-v3": EnvBenchmark("LunarLanderContinuous-v3", EXPERTS["LunarLanderContinuous-v3"],
                                             (-200.0, 300.0), None,
                                             {"expert": {}, "noisy": {"noise": 0.5}, "laggy": {"lag": 10}},
                                             region_dim=0, episodes=40),
    "InvertedPendulum-v5": EnvBenchmark("InvertedPendulum-v5", EXPERTS["InvertedPendulum-v5"], (0.0, 1000.0), None,
                                        {"expert": {}, "noisy": {"noise": 0.5}, "laggy": {"lag": 2}},
                                        region_dim=1, episodes=10),
}
"""The standard envs' scenarios.  The graded sources are picked from the falling part of docs/measured.md's
table of graded sources (their own mean return well below the expert's, above a random policy's)."""


def mirrored(act: np.ndarray, where: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """act (n, q) with a -> 2 c - a where ``where`` (n,) bool: c the box's centre, (low + high) / 2, or 0 on an
    unbounded dimension (:func:`~dwl_cli.core.spaces.box_centre`)."""
    centre = box_centre(low, high)
    out = np.array(act, dtype=float)
    out[where] = 2 * centre - out[where]
    return out


def _episodes(bench: EnvBenchmark, domain: GymDomain, grade: Mapping[str, float], seed: int, first: int) -> tuple:
    """(obs (n, d), act (n, q)) of ``bench.episodes`` episodes of the graded expert, runs first, first + 1, ..."""
    fields = dict(grade)
    if "noise" in fields:
        fields["noise"] = float(fields["noise"]) * float(domain.act_scale[0])
    source = Graded(bench.expert, domain.action.low, domain.action.high, **fields)  # type: ignore[arg-type]
    episodes, _ = graded_runs(domain, source, seed, range(first, first + bench.episodes), STORE_RUNS)
    return np.concatenate([e.obs for e in episodes]), np.concatenate([e.act for e in episodes])


def expert_points(bench: EnvBenchmark, domain: GymDomain, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The expert's demonstration of ``seed``: (obs (n, d), act (n, q)) of its ``episodes`` runs."""
    return _episodes(bench, domain, {}, seed, 0)


def scenario_points(scenario: str, bench: EnvBenchmark, domain: GymDomain, seed: int) -> Points:
    """``{source: (obs (n, d), act (n, q))}`` of ``scenario`` (teachers, corrupted, regional, complement) on ``seed``."""
    if scenario == "teachers":
        return {name: _episodes(bench, domain, grade, seed, k * SOURCE_STRIDE)
                for k, (name, grade) in enumerate(bench.teachers.items())}
    obs, act = expert_points(bench, domain, seed)
    low, high = domain.action.low, domain.action.high
    if scenario == "corrupted":
        rng = np.random.default_rng([seed, CORRUPT_STREAM])
        n = len(act)
        where = np.repeat(rng.random(-(-n // CORRUPT_BLOCK)) < CORRUPT_FRACTION, CORRUPT_BLOCK)[:n]
        return {"G": (obs, act), "X": (obs.copy(), mirrored(act, where, low, high))}
    region = obs[:, bench.region_dim] > np.median(obs[:, bench.region_dim])
    if scenario == "regional":
        centre = box_centre(low, high)
        return {"X": (obs, mirrored(act, region, low, high)), "S": (obs.copy(), centre + SHRINK * (act - centre))}
    if scenario == "complement":
        return {"A": (obs, mirrored(act, region, low, high)), "B": (obs.copy(), mirrored(act, ~region, low, high))}
    raise ValueError(f"no env scenario {scenario!r}")
