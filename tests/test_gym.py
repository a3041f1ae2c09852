"""dwl_cli.gym: the racetrack as a Gymnasium env and vector env, on the project's one simulator."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import dwl_cli.gym as dgym  # noqa: E402
from dwl_cli.core.models import RobotConfig
from dwl_cli.core.teachers import demonstrate_scripted  # noqa: E402
from dwl_cli.core.track import Track  # noqa: E402
from dwl_cli.io.loaders import load_profile, load_track  # noqa: E402

SHORT = {"time_limit": 1.0}  # 30 steps: quick truncations


def test_registered_and_passes_the_env_checker():
    env = gym.make(dgym.ENV_ID, track="paper")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert not [w for w in caught if "dwl" in str(w.filename)]
    assert env.observation_space.shape == (5,) and env.action_space.shape == (2,)
    assert env.observation_space.dtype == np.float64
    np.testing.assert_array_equal(env.observation_space.high, [3.0, 3.0, 3.0, 10.0, 1.0])
    np.testing.assert_array_equal(env.action_space.low, [0.0, -0.52])
    np.testing.assert_array_equal(env.action_space.high, [1.0, 0.52])


def test_same_actions_give_dwls_recorded_run_and_rewards_sum_to_its_reward():
    """With dwl's generator of (seed, run), the env reproduces a recorded demonstration exactly."""
    track, robot = Track(load_track("paper")), RobotConfig()
    ep = demonstrate_scripted(load_profile("expert"), track, robot, 5, [2])[0].episode
    env = dgym.RacetrackEnv("paper")
    obs, info = env.reset(seed=5, options={"run_index": 2})
    seen, total = [obs], 0.0
    for t, a in enumerate(ep.act):
        obs, r, terminated, truncated, info = env.step(a)
        seen.append(obs)
        total += r
        assert (terminated or truncated) == (t == ep.steps - 1)
    np.testing.assert_array_equal(np.array(seen[:-1]), ep.obs)
    assert info["outcome"] == ep.outcome == "success"
    assert total == pytest.approx(ep.reward, abs=1e-12)
    assert info["execution_reward"] == pytest.approx(ep.reward, abs=1e-12)
    assert info["progress"] == pytest.approx(ep.progress[-1])


def test_seeding_is_deterministic_and_time_limit_truncates():
    env = dgym.RacetrackEnv(robot=SHORT)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        rows = [obs]
        for _ in range(30):
            obs, r, terminated, truncated, _ = env.step(np.array([0.5, 0.0]))
            rows.append(obs)
        runs.append(np.array(rows))
        assert truncated and not terminated
    np.testing.assert_array_equal(runs[0], runs[1])
    other, _ = env.reset(seed=12)
    assert not np.array_equal(other, runs[0][0])


def test_leaving_the_corridor_terminates():
    env = dgym.RacetrackEnv()
    env.reset(seed=0)
    for _ in range(3600):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.52]))
        if terminated or truncated:
            break
    assert terminated and info["outcome"] == "out_of_bounds"


def test_vector_env_equals_single_envs_and_autoresets_next_step():
    n = 3
    venv = gym.make_vec(dgym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", robot=SHORT)
    assert isinstance(venv.unwrapped, dgym.RacetrackVectorEnv)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert venv.observation_space.shape == (n, 5) and venv.action_space.shape == (n, 2)
    singles = [dgym.RacetrackEnv(robot=SHORT) for _ in range(n)]
    obs, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(obs, [s.reset(seed=7 + b)[0] for b, s in enumerate(singles)])
    rng, done, resets = np.random.default_rng(0), [False] * n, 0
    for _ in range(70):
        a = rng.uniform([0.0, -0.52], [1.0, 0.52], (n, 2))
        obs, reward, terminated, truncated, info = venv.step(a)
        for b, s in enumerate(singles):
            if done[b]:
                want, r, te, tu = s.reset()[0], 0.0, False, False
                resets += 1
            else:
                want, r, te, tu, _ = s.step(a[b])
            done[b] = te or tu
            np.testing.assert_array_equal(obs[b], want)
            assert (reward[b], terminated[b], truncated[b]) == (r, te, tu)
    assert resets >= n  # every sub-env was truncated at 30 steps and reset at least once
    assert info["steps"].shape == (n,)


def test_vector_env_with_dwl_run_indices_matches_dwl_runs():
    venv = dgym.RacetrackVectorEnv(2)
    obs, _ = venv.reset(seed=4, options={"run_index": 10})
    for b in range(2):
        single = dgym.RacetrackEnv()
        np.testing.assert_array_equal(obs[b], single.reset(seed=4, options={"run_index": 10 + b})[0])


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="needs one integer seed"):
        dgym.RacetrackEnv().reset(options={"run_index": 1})
    with pytest.raises(ValueError, match="render"):
        dgym.RacetrackEnv(render_mode="human")


def test_dwl_imports_without_gymnasium():
    """Importing dwl and its CLI never imports gymnasium (gym.py is for users only)."""
    code = ("import sys; sys.modules['gymnasium'] = None; import dwl_cli, dwl_cli.cli, dwl_cli.io.formats, "
            "dwl_cli.app; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
