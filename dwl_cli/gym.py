"""dwl's racetrack as a Gymnasium environment, ``dwl/Racetrack-v0``, registered on import (extra ``gym``).  ::

    import gymnasium, dwl_cli.gym
    env = gymnasium.make("dwl/Racetrack-v0", track="paper")
    envs = gymnasium.make_vec("dwl/Racetrack-v0", num_envs=8, vectorization_mode="vector_entry_point")

Works with gymnasium 0.29 and 1.x; the native vector env (``RacetrackVectorEnv``) needs 1.x.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dwl_cli import install_extra

try:
    import gymnasium
except ModuleNotFoundError as e:  # pragma: no cover - exercised only without the extra
    if e.name != "gymnasium":
        raise
    raise ImportError(f"dwl_cli.gym needs gymnasium: {install_extra('gym')}, or pip install gymnasium") from e
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import VectorEnv
from gymnasium.vector.utils import batch_space

try:
    from gymnasium.vector import AutoresetMode  # gymnasium 1.1+ names the vector env's autoreset in its metadata
    _AUTORESET: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}
except ImportError:
    _AUTORESET = {}  # gymnasium 1.0 autoresets on the next step only and has no name for it

GYMNASIUM_1 = int(gymnasium.__version__.split(".")[0]) >= 1
"""Whether the installed gymnasium has the 1.x ``VectorEnv`` API (0.29's is the older step_async/step_wait one)."""

from dwl_cli.core.models import ObsScaling, RobotConfig, TrackConfig
from dwl_cli.core.sim import (
    CHUNK,
    NOISE_PER_STEP,
    draw_noise,
    observe,
    rewards,
    run_generators,
    start_states,
    step,
)
from dwl_cli.core.spaces import action_bounds
from dwl_cli.core.track import Track
from dwl_cli.errors import InputError
from dwl_cli.files.loaders import DEFAULT_TRACK, ENV_ID, env_kwargs, load_robot, load_track

_OUTCOMES = ("running", "success", "out_of_bounds", "time_limit")
_OUTCOME_NAMES = np.array(_OUTCOMES, dtype=object)  # indexed by the sub-envs' outcome codes at once
RENDER_MODES = ("rgb_array",)
MAX_EPISODE_STEPS = RobotConfig().max_steps
"""The registration's ``max_episode_steps`` (the default robot's 3600); pass ``max_episode_steps=`` with another robot."""

__all__ = ["ENV_ID", "EnvArgumentError", "GymnasiumVersionError", "RacetrackEnv", "RacetrackVectorEnv", "env_kwargs", "spaces_for"]


class EnvArgumentError(InputError, ValueError):
    """A bad action, render mode or reset option: both a ValueError and an InputError."""


class GymnasiumVersionError(InputError, ImportError):
    """A feature the installed gymnasium is too old for: both an ImportError and an InputError."""


def _track(track: str | Path | dict | TrackConfig) -> Track:
    if isinstance(track, TrackConfig):
        cfg = track
    elif isinstance(track, dict):
        cfg = TrackConfig.model_validate(track)
    else:
        cfg = load_track(str(track))
    return Track(cfg)


def _robot(robot: str | Path | dict | RobotConfig | None) -> RobotConfig:
    if robot is None or isinstance(robot, RobotConfig):
        return robot or RobotConfig()
    if isinstance(robot, dict):
        return RobotConfig.model_validate(robot)
    return load_robot(str(robot))


def spaces_for(robot: RobotConfig) -> tuple[spaces.Box, spaces.Box]:
    """The (observation, action) Box spaces of one robot: shapes (5,) and (2,), float64."""
    policy = ObsScaling.for_robot(robot)
    obs = spaces.Box(np.array(policy.obs_low), np.array(policy.obs_high), dtype=np.float64)
    act = spaces.Box(*action_bounds(robot), dtype=np.float64)
    return obs, act


class _Robots:
    """B robots on one track stepped as arrays, robot b drawing noise from its own generator.

    state (B, 4) (x, y, heading, v); noise (B, CHUNK, 5); t (B,) steps; so_far (B,) execution reward R_t.
    Truncates after ``limit`` steps: the robot's time limit, or a smaller ``max_steps`` (outcome ``running``).
    """

    def __init__(self, track: Track, robot: RobotConfig, n: int, max_steps: int | None = None) -> None:
        self.track, self.robot, self.n = track, robot, n
        self.limit = robot.max_steps if max_steps is None or max_steps < 0 else min(robot.max_steps, int(max_steps))
        self.state = np.zeros((n, 4))
        self.noise = np.zeros((n, CHUNK, NOISE_PER_STEP))
        self.t = np.zeros(n, dtype=np.int64)
        self.speed_sum = np.zeros(n)
        self.progress = np.zeros(n)
        self.so_far = np.zeros(n)
        self.outcome = np.zeros(n, dtype=np.int8)  # index into _OUTCOMES
        self.rngs: list[np.random.Generator | None] = [None] * n

    def start(self, rows: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """Put ``rows`` (b,) at the start, drawing from ``rngs`` (b generators); their observations (b, 5)."""
        rows = np.asarray(rows, dtype=np.int64)
        self.state[rows] = start_states(self.track, self.robot, rngs)  # start-pose noise first, as simulate
        for b, rng in zip(rows, rngs):
            self.rngs[b] = rng
            self.noise[b] = draw_noise(rng)
        self.t[rows] = 0
        self.speed_sum[rows] = 0.0
        self.so_far[rows] = 0.0
        self.outcome[rows] = 0
        self.progress[rows] = self.track.locate(self.state[rows, 0], self.state[rows, 1]).progress
        return self.observe(rows)

    def observe(self, rows: np.ndarray) -> np.ndarray:
        return observe(self.track, self.robot, self.state[rows], self.noise[rows, self.t[rows] % CHUNK, 2:])

    def step(self, rows: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step ``rows`` (b,) with actions (b, 2): observations (b, 5), rewards (b,), terminated, truncated (b,) bool."""
        r = self.robot
        a = np.asarray(action, dtype=np.float64).reshape(len(rows), 2)
        noise = self.noise[rows, self.t[rows] % CHUNK]
        res = step(self.track, r, self.state[rows], a, noise[:, :2])
        loc, won, lost = res.loc, res.won, res.lost
        self.state[rows] = res.state
        self.t[rows] += 1
        self.speed_sum[rows] += res.v_exec
        self.progress[rows] = loc.progress
        truncated = ~(won | lost) & (self.t[rows] >= self.limit)
        self.outcome[rows] = np.select([won, lost, truncated & (self.t[rows] >= r.max_steps)], [1, 2, 3], 0)
        total = rewards(np.minimum(loc.progress, self.track.length), self.speed_sum[rows] / self.t[rows],
                        self.track.length, r.v_max)
        reward = total - self.so_far[rows]
        self.so_far[rows] = total
        for b in rows[self.t[rows] % CHUNK == 0]:
            self.noise[b] = draw_noise(self.rngs[b])  # type: ignore[arg-type]
        return self.observe(rows), reward, won | lost, truncated

    def info(self, b: int) -> dict[str, Any]:
        return {"progress": float(self.progress[b]), "steps": int(self.t[b]),
                "execution_reward": float(self.so_far[b]), "outcome": _OUTCOMES[self.outcome[b]]}


def _checked_actions(action: Any, robot: RobotConfig, n: int, where: str) -> np.ndarray:
    """``action`` as (n, 2) float64; raises EnvArgumentError for another size or a non-finite number."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.size != 2 * n:
        size = "not numbers" if a is None else f"{a.size} number{'s' if a.size != 1 else ''}"
        raise EnvArgumentError(f"{where}: got the action {action!r} ({size}); {_expected_actions(robot, n)}.")
    a = a.reshape(n, 2)
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        what = (f"the action {a[0].tolist()} has" if n == 1 else
                f"the actions of sub-env {', '.join(map(str, np.flatnonzero(bad)))} ({a[bad].tolist()}) have")
        raise EnvArgumentError(f"{where}: {what} a NaN or infinite number; {_expected_actions(robot, n)}. "
                               f"{'The env was not stepped' if n == 1 else 'No sub-env was stepped'}; check the policy's output.")
    return a


def _expected_actions(robot: RobotConfig, n: int) -> str:
    rows = "2 finite numbers" if n == 1 else f"({n}, 2) finite numbers, one row per sub-env"
    return (f"expected {rows}: (v_target in [0, {robot.v_max}] m/s, omega in [-{robot.omega_max}, "
            f"{robot.omega_max}] rad/s; values outside are clipped)")


def _dwl_generators(seed: Any, options: dict, n: int) -> list[np.random.Generator] | None:
    """dwl's run generators for runs ``run_index .. run_index + n - 1`` if ``options`` asks for them."""
    if "run_index" not in options:
        return None
    if seed is None or isinstance(seed, (list, tuple)):
        raise EnvArgumentError("reset(options={'run_index': i}) needs one integer seed: reset(seed=s, options=...)")
    i0, ns = int(options["run_index"]), int(options.get("namespace", 0))
    return [run_generators(int(seed), i0 + b, ns)[0] for b in range(n)]


class RacetrackEnv(gymnasium.Env):
    """One robot on a dwl track, moved by dwl's own simulator (:func:`dwl_cli.core.sim.step`; docs/design.md).

    Action ``Box((2,))``: (v_target in [0, v_max] m/s, omega in [-omega_max, omega_max] rad/s), clipped; a wrong
    size or a non-finite number raises :class:`EnvArgumentError`.  Observation ``Box((5,))``: (lr, cr, rr in
    [0, max_range] m, lr/rr in [0, ratio_max], flag in [0, 1]).  Reward: the increment of R_t = 0.5
    distance/length + 0.5 mean_speed/v_max, so an episode's rewards sum to ``info["execution_reward"]``.
    Terminated at the track's end or off the corridor; truncated at the robot's time limit.

    ``track``: a shipped name, a TOML path, a dict or a TrackConfig; ``robot``: a TOML path, a dict or a
    RobotConfig; ``render_mode``: None or ``"rgb_array"``.  Reset options: ``run_index`` (and ``namespace``)
    draws from dwl's generator of that run; ``track`` switches the track.
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 30}

    def __init__(self, track: str | Path | dict | TrackConfig = DEFAULT_TRACK,
                 robot: str | Path | dict | RobotConfig | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise EnvArgumentError(f"dwl/Racetrack-v0: unknown render_mode={render_mode!r}; expected None or one of "
                                   f"{', '.join(RENDER_MODES)} (gym.make applies HumanRendering for 'human').")
        self.robot = _robot(robot)
        self._robots = _Robots(_track(track), self.robot, 1)
        self.observation_space, self.action_space = spaces_for(self.robot)
        self.metadata = {**type(self).metadata, "render_fps": round(1.0 / self.robot.dt, 6)}
        self.render_mode = render_mode
        self._frames: Any = None  # RunFrames of the current track, made at the first render
        self._path: list[np.ndarray] = []  # positions (2,) since the reset, kept only when rendering

    @property
    def track(self) -> Track:
        return self._robots.track

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        if "track" in options:
            self._robots.track = _track(options["track"])
            self._frames = None
        rngs = _dwl_generators(seed, options, 1) or [self.np_random]
        obs = self._robots.start(np.array([0]), rngs)
        self._path = [self._robots.state[0, :2].copy()] if self.render_mode else []
        return obs[0], self._robots.info(0)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = _checked_actions(action, self.robot, 1, "RacetrackEnv.step")
        obs, reward, terminated, truncated = self._robots.step(np.array([0]), a)
        if self.render_mode:
            self._path.append(self._robots.state[0, :2].copy())
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._robots.info(0)

    def render(self) -> np.ndarray | None:
        """The current frame (H, W, 3) uint8, or None (with a warning) without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn("RacetrackEnv.render() without a render mode: make the env with "
                                  "render_mode='rgb_array'.")
            return None
        if not self._path:
            raise gymnasium.error.ResetNeeded("RacetrackEnv.render(): call reset() before render().")
        if self._frames is None:
            from dwl_cli.plots.figures import RunFrames  # lazy: start-up time (matplotlib), only when rendering

            self._frames = RunFrames(self.track)
        r, info = self._robots, self._robots.info(0)
        outcome = info["outcome"]
        # a caption only once the episode is over: text is most of a frame's cost
        caption = "" if outcome == "running" else (f"{outcome.replace('_', ' ')} at step {info['steps']}: "
                                                   f"{info['progress']:.2f} of {self.track.length:.2f} m")
        return self._frames.frame(np.array(self._path), float(r.state[0, 2]), outcome, caption)


class RacetrackVectorEnv(VectorEnv):
    """``num_envs`` robots, each as a :class:`RacetrackEnv`, stepped as arrays; sub-env b is seeded ``s + b``.

    Autoreset mode ``NEXT_STEP``.  ``max_episode_steps`` (None or -1: the robot's time limit alone) truncates
    earlier, with outcome ``running``, as Gymnasium's TimeLimit does.  Needs gymnasium 1.x: with 0.29 it raises
    :class:`GymnasiumVersionError` (0.29's ``make_vec(..., vectorization_mode="sync")`` vectorizes RacetrackEnv).
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": 30, **_AUTORESET}

    def __init__(self, num_envs: int = 1, track: str | Path | dict | TrackConfig = DEFAULT_TRACK,
                 robot: str | Path | dict | RobotConfig | None = None, render_mode: str | None = None,
                 max_episode_steps: int | None = None) -> None:
        if not GYMNASIUM_1:
            raise GymnasiumVersionError(
                f"RacetrackVectorEnv needs gymnasium>=1.0 (its VectorEnv API), not the installed "
                f"{gymnasium.__version__}: pip install 'gymnasium>=1.0', or with {gymnasium.__version__} use "
                f"gymnasium.make_vec('{ENV_ID}', num_envs={num_envs}, vectorization_mode='sync').")
        if render_mode is not None:
            raise EnvArgumentError(f"RacetrackVectorEnv has no render modes (got render_mode={render_mode!r}); "
                                   "render sub-envs with gym.make_vec(..., vectorization_mode='sync', "
                                   "render_mode='rgb_array').")
        if int(num_envs) < 1:
            raise EnvArgumentError(f"num_envs must be at least 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.robot = _robot(robot)
        self._robots = _Robots(_track(track), self.robot, self.num_envs, max_episode_steps)
        self.single_observation_space, self.single_action_space = spaces_for(self.robot)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._gens: list[np.random.Generator | None] = [None] * self.num_envs
        self._done = np.zeros(self.num_envs, dtype=bool)

    @property
    def track(self) -> Track:
        return self._robots.track

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        options = dict(options or {})
        if "track" in options:
            self._robots.track = _track(options["track"])
        n = self.num_envs
        gens = _dwl_generators(seed, options, n)
        if gens is None:
            seeds = [None if seed is None else seed + b for b in range(n)] if not isinstance(seed, (list, tuple)) else list(seed)
            if len(seeds) != n:
                raise EnvArgumentError(f"reset(seed=[...]) needs {n} seeds, got {len(seeds)}")
            gens = [seeding.np_random(s)[0] if s is not None or g is None else g for s, g in zip(seeds, self._gens)]
        if isinstance(seed, int):
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        self._gens = list(gens)
        self._done[:] = False
        obs = self._robots.start(np.arange(n), self._gens)
        return obs, self._infos()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        n = self.num_envs
        actions = _checked_actions(actions, self.robot, n, "RacetrackVectorEnv.step")
        obs = np.zeros((n, 5))
        reward = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        again, going = np.flatnonzero(self._done), np.flatnonzero(~self._done)
        if again.size:
            obs[again] = self._robots.start(again, [self._gens[b] for b in again])  # type: ignore[misc]
        if going.size:
            obs[going], reward[going], terminated[going], truncated[going] = self._robots.step(going, actions[going])
        self._done = terminated | truncated
        return obs, reward, terminated, truncated, self._infos()

    def _infos(self) -> dict[str, Any]:
        r, mask = self._robots, np.ones(self.num_envs, dtype=bool)
        return {"progress": r.progress.copy(), "_progress": mask, "steps": r.t.copy(), "_steps": mask.copy(),
                "execution_reward": r.so_far.copy(), "_execution_reward": mask.copy(),
                "outcome": _OUTCOME_NAMES[r.outcome], "_outcome": mask.copy()}


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="dwl_cli.gym:RacetrackEnv",
                       vector_entry_point="dwl_cli.gym:RacetrackVectorEnv", max_episode_steps=MAX_EPISODE_STEPS)
