"""Domains: what the learner's runs execute in.  A domain has Box observation and action spaces, a step limit,
an action scale, and ``run``: a batch of B episodes of a driver, episode b drawing only from ``rngs[b]``.

* :class:`RacetrackDomain`: the racetrack; its ``run`` is :func:`dwl_cli.core.sim.simulate` (the compiled loop).
* :class:`SteppedDomain`: a domain that gives ``reset`` and ``step`` of a batch in Python; ``run`` is a
  generic loop over the active rows."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import numpy as np

from dwl_cli import cancel
from dwl_cli.core.models import ObsScaling, RobotConfig
from dwl_cli.errors import InputError
from dwl_cli.core.progress import Progress
from dwl_cli.core.rules.local import step_credits
from dwl_cli.core.sim import PROGRESS_STEPS, Driver, simulate
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES, action_bounds
from dwl_cli.core.track import Track
from dwl_cli.core.types import Episode, Outcome


@dataclass(frozen=True, eq=False)
class BoxSpace:
    """A continuous space, as Gymnasium's Box: low (n,), high (n,) float64 bounds and a name per dimension."""

    low: np.ndarray
    high: np.ndarray
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, dtype=float), np.asarray(self.high, dtype=float)
        if low.ndim != 1 or low.shape != high.shape or len(self.names) != low.shape[0]:
            raise ValueError(f"a BoxSpace needs low, high (n,) and n names; got {low.shape}, {high.shape} "
                             f"and {len(self.names)} names")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @property
    def dim(self) -> int:
        return len(self.names)

    def clip(self, x: np.ndarray) -> np.ndarray:
        """Points (..., n) clipped to the bounds, as a new float64 array."""
        return np.asarray(x, dtype=float).clip(self.low, self.high)

    def record(self) -> dict:
        """The space as JSON: low, high (None for an infinite bound) and names."""
        def bound(v: np.ndarray) -> list[float | None]:
            return [float(x) if np.isfinite(x) else None for x in v]

        return {"low": bound(self.low), "high": bound(self.high), "names": list(self.names)}


class Domain(Protocol):
    """What the learner's runs execute in (see the module's docstring)."""

    @property
    def observation(self) -> BoxSpace: ...

    @property
    def action(self) -> BoxSpace: ...

    @property
    def act_scale(self) -> np.ndarray:
        """(q,) the scale of each action dimension, for the bandwidth's CV and the advisors."""
        ...

    @property
    def max_steps(self) -> int: ...

    def run(self, driver: Driver, rngs: Sequence[np.random.Generator], max_steps: int | None = None,
            progress: Progress | None = None) -> list[Episode]:
        """B = ``len(rngs)`` episodes of ``driver``, episode b drawing only from ``rngs[b]``."""
        ...

    def record(self) -> dict:
        """What a store keeps of the domain, as JSON."""
        ...


def domain_name(domain: object) -> str:
    """What a run's record calls its domain: the track's name, an env's id, else the domain's class."""
    if isinstance(domain, RacetrackDomain):
        return domain.track.name
    return str(getattr(domain, "env_id", None) or type(domain).__name__)


def racetrack_of(domain: object, what: str) -> RacetrackDomain:
    """``domain`` if it is the racetrack, else an InputError saying that ``what`` needs the racetrack."""
    if not isinstance(domain, RacetrackDomain):
        raise InputError(f"{what} needs the racetrack (its track and robot), and the domain is "
                         f"{domain_name(domain)}: expected a racetrack store, or another advisor or rule.")
    return domain


@dataclass(frozen=True)
class RacetrackDomain:
    """The racetrack: ``track`` and ``robot``; observations (lr, cr, rr, ratio, flag), actions (v_target, omega)."""

    track: Track
    robot: RobotConfig

    @property
    def observation(self) -> BoxSpace:
        s = ObsScaling.for_robot(self.robot)
        return BoxSpace(np.array(s.obs_low), np.array(s.obs_high), OBS_NAMES)

    @property
    def action(self) -> BoxSpace:
        return BoxSpace(*action_bounds(self.robot), ACT_NAMES)

    @property
    def act_scale(self) -> np.ndarray:
        return np.array([self.robot.v_max, self.robot.omega_max])

    @property
    def max_steps(self) -> int:
        return self.robot.max_steps

    def run(self, driver: Driver, rngs: Sequence[np.random.Generator], max_steps: int | None = None,
            progress: Progress | None = None) -> list[Episode]:
        """:func:`dwl_cli.core.sim.simulate` on this track and robot."""
        return simulate(self.track, self.robot, driver, rngs, max_steps, progress)

    def step_credits(self, episode: Episode) -> np.ndarray:
        """The local rule's credits c (k,) of an episode's k steps (:func:`~dwl_cli.core.rules.local.step_credits`:
        by speed, and blamed if it left the track)."""
        return step_credits(episode.speed, episode.outcome == "out_of_bounds", self.robot.dt, self.robot.v_max)

    def record(self) -> dict:
        return {"kind": "racetrack", "track": self.track.config.model_dump(mode="json"),
                "robot": self.robot.model_dump(mode="json"), "observation": self.observation.record(),
                "action": self.action.record(), "max_steps": self.max_steps}


@dataclass(frozen=True)
class Transition:
    """One step of b robots: obs (b, d) after it, reward (b,) of the step, terminated and success (b,) bool."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    success: np.ndarray


class SteppedDomain:
    """A domain stepped in Python: a subclass gives the :class:`Domain` properties, ``reset``, ``step`` and
    ``episode_reward``; ``run`` steps the active robots until each ends or ``max_steps``.  Its episodes hold
    obs (k, d) and act (k, q) clipped to the action space; the racetrack's arrays are empty (pose (k, 0)) or
    zero; an end terminated without success is ``"out_of_bounds"``, the one failure outcome."""

    observation: BoxSpace
    action: BoxSpace
    max_steps: int

    def reset(self, rngs: Sequence[np.random.Generator]) -> tuple[Any, np.ndarray]:
        """B robots' state (the subclass's own) and first observations (B, d), robot b drawing from ``rngs[b]``."""
        raise NotImplementedError

    def step(self, state: Any, rows: np.ndarray, act: np.ndarray, rngs: Sequence[np.random.Generator]) -> Transition:
        """Robots ``rows`` (b,) take actions act (b, q); their rows of ``state`` are updated in place."""
        raise NotImplementedError

    def episode_reward(self, ret: float) -> float:
        """An episode's reward in [0, 1] from its return (the sum of its steps' rewards)."""
        raise NotImplementedError

    def run(self, driver: Driver, rngs: Sequence[np.random.Generator], max_steps: int | None = None,
            progress: Progress | None = None) -> list[Episode]:
        """B = ``len(rngs)`` episodes of ``driver``, asked for each step's actions with no racetrack state or
        location (None), robot b drawing from ``rngs[b]``."""
        T = self.max_steps if max_steps is None else int(max_steps)
        B = len(rngs)
        state, first = self.reset(rngs)
        obs = np.array(first, dtype=float)
        seen: list[list[np.ndarray]] = [[] for _ in range(B)]  # per robot: its steps' obs (d,), act (q,)
        did: list[list[np.ndarray]] = [[] for _ in range(B)]
        ret = np.zeros(B)
        outcome: list[Outcome] = ["time_limit"] * B
        active = np.arange(B)
        for t in range(T):
            if active.size == 0:
                break
            cancel.check()  # a Ctrl-C stops the run here, between two steps
            z = obs[active]
            a = self.action.clip(driver.act(active, t, z, None, None))
            for i, b in enumerate(active):
                seen[b].append(z[i])
                did[b].append(a[i])
            tr = self.step(state, active, a, rngs)
            obs[active] = tr.obs
            ret[active] += tr.reward
            ended = np.asarray(tr.terminated, dtype=bool)
            won = ended & np.asarray(tr.success, dtype=bool)
            for b, w in zip(active[ended], won[ended]):
                outcome[b] = "success" if w else "out_of_bounds"
            active = active[~ended]
            if progress is not None and t % PROGRESS_STEPS == PROGRESS_STEPS - 1:
                progress(B - active.size + active.size * (t + 1) / T, B)
        if progress is not None:
            progress(B, B)
        return [self._episode(seen[b], did[b], outcome[b], float(ret[b])) for b in range(B)]

    def _episode(self, seen: list[np.ndarray], did: list[np.ndarray], outcome: Outcome, ret: float) -> Episode:
        k = len(seen)
        obs = np.array(seen, dtype=float).reshape(k, self.observation.dim)
        act = np.array(did, dtype=float).reshape(k, self.action.dim)
        return Episode(obs=obs, act=act, pose=np.zeros((k, 0)), speed=np.zeros(k), progress=np.zeros(k),
                       outcome=outcome, distance=0.0, mean_speed=0.0, reward=self.episode_reward(ret), ret=ret)
