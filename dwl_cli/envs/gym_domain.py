"""A Gymnasium environment as a dwl domain: :class:`GymDomain`, B single envs stepped over the active rows.  ::

    from dwl_cli.envs.gym_domain import GymDomain
    domain = GymDomain("Pendulum-v1", threshold=-400.0, reward_bounds=(-1500.0, 0.0))
    domain = GymDomain("mymod:MyEnv", {"size": 3}, threshold=1.0, reward_bounds=(0.0, 1.0), max_steps=200)

Each episode's randomness is dwl's per-episode Generator, given to the env through Gymnasium's documented
``np_random`` setter before a ``reset()`` without a seed (which keeps it)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Sequence

import numpy as np

from dwl_cli import __version__, install_extra, user_module
from dwl_cli.core.domain import BoxSpace, SteppedDomain, Transition
from dwl_cli.core.spaces import box_scale
from dwl_cli.errors import InputError

try:
    import gymnasium
except ModuleNotFoundError as e:  # pragma: no cover - exercised only without the extra
    if e.name != "gymnasium":
        raise
    raise ImportError(f"dwl_cli.envs needs gymnasium: {install_extra('envs')}, or pip install gymnasium") from e
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

VERSIONED = {"gymnasium": "gymnasium", "mujoco": "mujoco", "box2d": "Box2D", "numpy": "numpy"}
"""The packages whose versions a domain's record keeps (name in the record: distribution), where installed."""


def package_versions() -> dict[str, str]:
    """dwl's and the installed :data:`VERSIONED` packages' versions."""
    out = {"dwl": __version__}
    for key, dist in VERSIONED.items():
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out


def _box(env_id: str, which: str, space: Any) -> BoxSpace:
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        fix = ("wrap the env in gymnasium.wrappers.FlattenObservation" if which == "observation"
               else "choose an env with continuous actions")
        raise InputError(f"env {env_id!r}: its {which} space is {space}, and dwl needs a flat Box (n,); {fix}")
    letter = "obs" if which == "observation" else "act"
    return BoxSpace(space.low.astype(float), space.high.astype(float), tuple(f"{letter}{i}" for i in range(space.shape[0])))


def make_env(env_id: str, kwargs: dict, max_steps: int | None = None) -> gymnasium.Env:
    """``gymnasium.make(env_id, **kwargs)``; ``module:Class`` (a gymnasium.Env subclass in the user's module) is
    made from an :class:`EnvSpec` with that entry point, and ``module:EnvId`` as Gymnasium does (the module
    imported, then the id it registers).  ``max_steps`` overrides the spec's step limit."""
    limit = {} if max_steps is None else {"max_episode_steps": int(max_steps)}
    target: Any = env_id
    if ":" in env_id and "/" not in env_id:
        module, _, attr = env_id.partition(":")
        try:
            found = getattr(user_module(module), attr, None)
        except ImportError as e:
            raise InputError(f"env {env_id!r}: cannot import the module {module!r} ({e}); put it in "
                             "the current directory or on PYTHONPATH, or give a registered env id") from e
        if isinstance(found, type) and issubclass(found, gymnasium.Env):
            target = EnvSpec(id=env_id, entry_point=env_id, **limit)
            limit = {}
    try:
        return gymnasium.make(target, **limit, **kwargs)
    except (gymnasium.error.Error, TypeError) as e:
        raise InputError(f"env {env_id!r}: gymnasium cannot make it ({e}); check the id with "
                         "gymnasium.pprint_registry() and the kwargs") from e


def gives_is_success(env_id: str, kwargs: dict, act: Callable[[np.ndarray], np.ndarray], seed: int) -> bool:
    """Whether the env puts ``is_success`` in its info, from its reset and one step of ``act`` (obs (d,) ->
    action (q,)) in a fresh env seeded by ``seed``."""
    env = make_env(env_id, kwargs, 1)
    try:
        env.np_random = np.random.default_rng(seed)
        obs, info = env.reset()
        _, _, _, _, after = env.step(np.asarray(act(np.asarray(obs, dtype=float))).astype(env.action_space.dtype))
        return "is_success" in info or "is_success" in after
    finally:
        env.close()


@dataclass
class _Rows:
    """The batch's running state: per row its env, its return so far and its steps taken."""

    envs: list
    ret: np.ndarray
    steps: np.ndarray


class GymDomain(SteppedDomain):
    """A Gymnasium env with Box spaces as a domain: ``run`` steps B single envs (cached), actions clipped to the
    env's bounds.  An episode succeeds where its last ``info["is_success"]`` says so, else where its return
    reaches ``threshold`` (default the spec's ``reward_threshold``); its reward in [0, 1] is the return
    scaled by ``reward_bounds`` (lo, hi) and clipped.  An episode the env truncates unsuccessfully at
    ``max_steps`` is a ``"time_limit"``; one it ends otherwise unsuccessfully, ``"out_of_bounds"``."""

    def __init__(self, env_id: str, kwargs: dict | None = None, *, threshold: float | None = None,
                 reward_bounds: tuple[float, float] | None = None, max_steps: int | None = None) -> None:
        self.env_id, self.kwargs = env_id, dict(kwargs or {})
        try:
            json.dumps(self.kwargs, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise InputError(f"env {env_id!r}: its kwargs must be JSON (numbers, strings, lists, dicts): {e}") from e
        env = make_env(env_id, self.kwargs, max_steps)
        self._envs: list = [env]
        self._rows: _Rows | None = None
        self.spec = env.spec
        limit = max_steps if max_steps is not None else (self.spec.max_episode_steps if self.spec else None)
        if limit is None:
            raise InputError(f"env {env_id!r} has no step limit (spec max_episode_steps); give max_steps")
        self.max_steps = int(limit)
        self.observation = _box(env_id, "observation", env.observation_space)
        self.action = _box(env_id, "action", env.action_space)
        self._act_dtype = env.action_space.dtype
        self.threshold = threshold if threshold is not None else (self.spec.reward_threshold if self.spec else None)
        if reward_bounds is None or not reward_bounds[0] < reward_bounds[1]:
            raise InputError(f"env {env_id!r}: reward_bounds={reward_bounds}; give (lo, hi) with lo < hi, the "
                             "returns of a poor and of a good episode, to scale a return to a reward in [0, 1]")
        self.reward_bounds = (float(reward_bounds[0]), float(reward_bounds[1]))

    @property
    def act_scale(self) -> np.ndarray:
        """(q,) half the action range where it is finite, else 1."""
        return box_scale(self.action.low, self.action.high)

    def _env(self, b: int) -> gymnasium.Env:
        while len(self._envs) <= b:
            self._envs.append(make_env(self.env_id, self.kwargs, self.max_steps))
        return self._envs[b]

    def reset(self, rngs: Sequence[np.random.Generator]) -> tuple[_Rows, np.ndarray]:
        envs, first = [], []
        for b, gen in enumerate(rngs):
            env = self._env(b)
            env.np_random = gen  # Gymnasium's setter; reset() without a seed keeps it
            obs, _ = env.reset()
            envs.append(env)
            first.append(np.asarray(obs, dtype=float))
        self._rows = _Rows(envs, np.zeros(len(rngs)), np.zeros(len(rngs), dtype=int))
        return self._rows, np.array(first, dtype=float).reshape(len(rngs), self.observation.dim)

    def step(self, state: _Rows, rows: np.ndarray, act: np.ndarray, rngs: Sequence[np.random.Generator]) -> Transition:
        n = len(rows)
        obs, reward = np.empty((n, self.observation.dim)), np.empty(n)
        ended, success = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        for i, b in enumerate(rows):
            o, r, term, trunc, info = state.envs[b].step(act[i].astype(self._act_dtype))
            obs[i], reward[i] = np.asarray(o, dtype=float), float(r)
            state.ret[b] += float(r)
            state.steps[b] += 1
            if term or trunc:
                success[i] = self._succeeded(float(state.ret[b]), info)
                ended[i] = term or success[i] or state.steps[b] < self.max_steps
        return Transition(obs, reward, ended, success)

    def _succeeded(self, ret: float, info: dict) -> bool:
        if "is_success" in info:
            return bool(info["is_success"])
        if self.threshold is None:
            raise InputError(f"env {self.env_id!r} gives no info['is_success'] and its spec no reward_threshold; "
                             "give a threshold, the return of a successful episode")
        return ret >= self.threshold

    def episode_reward(self, ret: float) -> float:
        lo, hi = self.reward_bounds
        return float(np.clip((ret - lo) / (hi - lo), 0.0, 1.0))

    def run(self, driver: Any, rngs: Sequence[np.random.Generator], max_steps: int | None = None,
            progress: Any = None) -> list:
        """B = ``len(rngs)`` episodes of at most ``max_steps`` (never more than the env's limit)."""
        limit = self.max_steps if max_steps is None else min(int(max_steps), self.max_steps)
        return super().run(driver, rngs, limit, progress)

    def record(self) -> dict:
        """The domain as JSON: env id, kwargs, spec, package versions, spaces, step limit, success rule, reward bounds."""
        spec = None
        if self.spec is not None:
            try:
                spec = json.loads(self.spec.to_json())
            except (ValueError, TypeError):  # a callable entry point or kwargs that are not JSON
                spec = None
        rule = {"by": "is_success", "else_return_at_least": self.threshold}
        return {"kind": "gym", "env_id": self.env_id, "kwargs": self.kwargs, "spec": spec,
                "versions": package_versions(), "observation": self.observation.record(),
                "action": self.action.record(), "max_steps": self.max_steps, "success": rule,
                "reward_bounds": list(self.reward_bounds)}

    def __getstate__(self) -> dict:
        """Pickled without its envs (made again on use) or its running state."""
        return {k: v for k, v in self.__dict__.items() if k not in ("_envs", "_rows")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _envs=[], _rows=None)
