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
from dwl_cli.files.loaders import load_profile, load_track  # noqa: E402

SHORT = {"time_limit": 1.0}  # 30 steps: quick truncations
needs_1 = pytest.mark.skipif(not dgym.GYMNASIUM_1, reason="the native vector env needs gymnasium 1.x")


def test_registered_and_passes_the_env_checker():
    env = gym.make(dgym.ENV_ID, track="paper", render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # with its render check
        check_env(gym.make(dgym.ENV_ID).unwrapped)
    assert not [w for w in caught if "dwl" in str(w.filename)]
    assert env.spec.max_episode_steps == dgym.MAX_EPISODE_STEPS == RobotConfig().max_steps == 3600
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


@needs_1
def test_vector_env_equals_single_envs_and_autoresets_next_step():
    n = 3
    venv = gym.make_vec(dgym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", robot=SHORT)
    assert isinstance(venv.unwrapped, dgym.RacetrackVectorEnv)
    if hasattr(gym.vector, "AutoresetMode"):  # gymnasium 1.1+ (1.0 knows only next-step autoresets)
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
                (want, single), r, te, tu = s.reset(), 0.0, False, False
                resets += 1
            else:
                want, r, te, tu, single = s.step(a[b])
            done[b] = te or tu
            np.testing.assert_array_equal(obs[b], want)
            assert (reward[b], terminated[b], truncated[b]) == (r, te, tu)
            assert info["outcome"][b] == single["outcome"]
    assert resets >= n  # every sub-env was truncated at 30 steps and reset at least once
    assert info["steps"].shape == (n,)


@needs_1
def test_vector_env_with_dwl_run_indices_matches_dwl_runs():
    venv = dgym.RacetrackVectorEnv(2)
    obs, _ = venv.reset(seed=4, options={"run_index": 10})
    for b in range(2):
        single = dgym.RacetrackEnv()
        np.testing.assert_array_equal(obs[b], single.reset(seed=4, options={"run_index": 10 + b})[0])


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="needs one integer seed"):
        dgym.RacetrackEnv().reset(options={"run_index": 1})
    with pytest.raises(ValueError, match="render_mode='human'.*rgb_array"):
        dgym.RacetrackEnv(render_mode="human")


@needs_1
def test_the_vector_env_refuses_a_render_mode():
    with pytest.raises(ValueError, match="no render modes.*sync"):
        dgym.RacetrackVectorEnv(2, render_mode="rgb_array")


@pytest.mark.skipif(dgym.GYMNASIUM_1, reason="gymnasium 0.29 only")
def test_on_gymnasium_029_the_vector_env_names_the_version_it_needs_and_sync_vectorizes():
    with pytest.raises(dgym.GymnasiumVersionError, match=r"^RacetrackVectorEnv needs gymnasium>=1.0 .*not the installed "
                                                         r"0\.29.*vectorization_mode='sync'\)\.$") as caught:
        gym.make_vec(dgym.ENV_ID, num_envs=2, vectorization_mode="custom")
    assert isinstance(caught.value, ImportError) and caught.value.exit_code == 2
    venv = gym.make_vec(dgym.ENV_ID, num_envs=2, vectorization_mode="sync", robot=SHORT)
    obs, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(obs, [dgym.RacetrackEnv(robot=SHORT).reset(seed=7 + b)[0] for b in range(2)])
    *_, info = venv.step(np.full((2, 2), 0.5))
    assert list(info["outcome"]) == ["running", "running"]


@pytest.mark.slow
def test_dwl_imports_without_gymnasium():
    """Importing dwl and its CLI never imports gymnasium (gym.py is for users only); dwl_cli.gym says to install it."""
    code = ("import sys; sys.modules['gymnasium'] = None; import dwl_cli, dwl_cli.cli, dwl_cli.formats, "
            "dwl_cli.app; print('ok')\ntry:\n import dwl_cli.gym\nexcept ImportError as e:\n print(e)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.splitlines()[0] == "ok", r.stderr
    assert r.stdout.splitlines()[1].startswith("dwl_cli.gym needs gymnasium: pip install '.[gym]'")


# ---------------------------------------------------------------- the time limit in the spec
@needs_1
def test_max_episode_steps_in_the_spec_and_both_envs_truncate_alike():
    """The registration's max_episode_steps is the time limit in steps; a smaller one given to gym.make
    (TimeLimit) and to gym.make_vec (the native vector env) truncates both at the same step, outcome running."""
    assert gym.spec(dgym.ENV_ID).max_episode_steps == 3600
    env = gym.make(dgym.ENV_ID, robot=SHORT, max_episode_steps=20)
    venv = gym.make_vec(dgym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", robot=SHORT,
                        max_episode_steps=20)
    assert env.spec.max_episode_steps == 20
    env.reset(seed=3)
    venv.reset(seed=3)
    a = np.array([0.6, 0.05])
    for t in range(20):
        _, _, te, tu, info = env.step(a)
        _, _, vte, vtu, vinfo = venv.step(np.stack([a, a]))
        assert (te, tu) == (False, t == 19) and (vte[0], vtu[0]) == (te, tu)
    assert info["outcome"] == vinfo["outcome"][0] == "running" and info["steps"] == 20
    full = gym.make(dgym.ENV_ID, robot=SHORT)  # the robot's own 30 steps come first: outcome time_limit
    full.reset(seed=3)
    for _ in range(30):
        _, _, te, tu, info = full.step(a)
    assert tu and info["outcome"] == "time_limit"


@needs_1
def test_native_vector_infos_equal_sync_vector_envs_including_outcome():
    kw = dict(num_envs=3, robot={"time_limit": 2.0})  # 60 steps: resets inside the loop
    sync = gym.make_vec(dgym.ENV_ID, vectorization_mode="sync", **kw)
    native = gym.make_vec(dgym.ENV_ID, vectorization_mode="vector_entry_point", **kw)
    rng = np.random.default_rng(1)
    si, ni = sync.reset(seed=2)[1], native.reset(seed=2)[1]
    assert list(ni["outcome"]) == list(si["outcome"]) == ["running"] * 3
    seen = set()
    for _ in range(70):
        a = rng.uniform([0.0, -0.52], [1.0, 0.52], (3, 2))
        a[2] = [1.0, 0.52]  # sub-env 2 leaves the corridor (after about 45 steps)
        *_, si = sync.step(a)
        *_, ni = native.step(a)
        assert sorted(si) == sorted(ni)
        for k in si:
            np.testing.assert_array_equal(ni[k], si[k], err_msg=k)
        assert ni["outcome"].dtype == object
        seen.update(ni["outcome"])
    assert {"running", "time_limit", "out_of_bounds"} <= seen


# ---------------------------------------------------------------- NaN and infinite actions
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_action_is_refused_and_the_episode_goes_on_untouched(bad):
    from dwl_cli.errors import InputError

    env, twin = gym.make(dgym.ENV_ID), gym.make(dgym.ENV_ID)
    env.reset(seed=8)
    twin.reset(seed=8)
    for e in (env, twin):
        e.step(np.array([0.7, 0.1]))
    with pytest.raises(ValueError, match=r"RacetrackEnv.step: the action \[.*\] has a NaN or infinite number; "
                                         r"expected 2 finite numbers: \(v_target in \[0, 1.0\] m/s") as caught:
        env.step(np.array([0.5, bad]))
    assert isinstance(caught.value, InputError) and caught.value.exit_code == 2
    for _ in range(5):
        a = np.array([0.8, -0.2])
        np.testing.assert_array_equal(env.step(a)[0], twin.step(a)[0])
    with pytest.raises(ValueError, match=r"got the action \[0.5\] \(1 number\); expected 2 finite numbers"):
        env.step([0.5])


@needs_1
def test_a_non_finite_action_in_the_vector_env_names_the_sub_env_and_steps_none():
    venv, twin = dgym.RacetrackVectorEnv(3), dgym.RacetrackVectorEnv(3)
    venv.reset(seed=4)
    twin.reset(seed=4)
    a = np.full((3, 2), 0.5)
    bad = a.copy()
    bad[1, 0] = np.nan
    with pytest.raises(dgym.EnvArgumentError, match=r"the actions of sub-env 1 \(\[\[nan, 0.5\]\]\) have a NaN "
                                                     r"or infinite number; expected \(3, 2\) finite numbers.*No sub-env was stepped"):
        venv.step(bad)
    stepped, twin_stepped = venv.step(a), twin.step(a)
    np.testing.assert_array_equal(stepped[0], twin_stepped[0])
    np.testing.assert_array_equal(stepped[4]["steps"], [1, 1, 1])
    with pytest.raises(ValueError, match=r"\(4 numbers\); expected \(3, 2\)"):
        venv.step(np.zeros((2, 2)))


# ---------------------------------------------------------------- rgb_array rendering
def _robot_at(frame: np.ndarray, other: np.ndarray, frames) -> np.ndarray:
    """(x, y) m: the centre of the robot's triangle (figures.INK) in ``frame``, the ink pixels ``other`` lacks."""
    rows, cols = np.nonzero(np.all(frame == (51, 51, 51), axis=2) & ~np.all(other == (51, 51, 51), axis=2))
    assert len(rows) > 20, "a triangle, not a stray pixel"
    (x0, y0), (x1, y1) = frames.view
    return np.array([x0 + (cols.mean() + 0.5) / frames.width * (x1 - x0), y1 - (rows.mean() + 0.5) / frames.height * (y1 - y0)])


def test_rgb_array_frames_show_the_robot_where_it_is():
    """The triangle drawn is at the progress along the track the env's info gives, at the start and 45 steps on."""
    from dwl_cli.plots.figures import RunFrames

    env = gym.make(dgym.ENV_ID, render_mode="rgb_array")
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] == 30
    _, start_info = env.reset(seed=0)
    first = env.render()
    u = env.unwrapped
    assert first.shape == (384, 640, 3) and first.dtype == np.uint8  # paper track, 640 px its longer side
    for _ in range(45):
        info = env.step(np.array([1.0, 0.0]))[4]
    frame = env.render()
    frames = RunFrames(u.track)  # the env's frames: the same view of the same track
    start, here = _robot_at(first, frame, frames), _robot_at(frame, first, frames)
    assert np.linalg.norm(here - start) > 0.5
    for xy, said in ((start, start_info), (here, info)):
        loc = u.track.locate(xy[:1], xy[1:])
        # the triangle's centre is 0.08 half-widths behind the robot; a pixel is 0.016 m
        assert abs(loc.progress[0] - said["progress"]) < 0.06 and abs(loc.lateral[0]) < u.track.half_width
    np.testing.assert_array_equal(env.render(), frame)  # rendering twice draws the same
    again = gym.make(dgym.ENV_ID, render_mode="rgb_array")
    again.reset(seed=0)
    np.testing.assert_array_equal(again.render(), first)  # the same seed draws the same frames
    again.reset(seed=0, options={"track": "chicane"})
    assert again.render().shape == (544, 640, 3)  # the new track's frames
    plain = gym.make(dgym.ENV_ID)
    plain.reset(seed=0)
    assert plain.render() is None  # no render mode: None (and Gymnasium's warning), as Gymnasium's envs


@pytest.mark.slow
def test_record_video_writes_an_episode_of_frames(tmp_path):
    """RecordVideo (needs moviepy, in the test extra) writes one video per episode: 1 + 30 frames at 30 fps."""
    pytest.importorskip("moviepy")
    from moviepy import VideoFileClip

    env = gym.wrappers.RecordVideo(gym.make(dgym.ENV_ID, render_mode="rgb_array", robot=SHORT), str(tmp_path / "v"),
                                   episode_trigger=lambda e: True, name_prefix="dwl")
    for episode in range(2):
        env.reset(seed=episode)
        done = False
        while not done:
            *_, terminated, truncated, _ = env.step(np.array([0.8, 0.1]))
            done = terminated or truncated
    env.close()
    videos = sorted(p.name for p in (tmp_path / "v").iterdir())
    assert videos == ["dwl-episode-0.mp4", "dwl-episode-1.mp4"]
    with VideoFileClip(str(tmp_path / "v" / videos[0])) as clip:
        assert clip.fps == 30 and tuple(clip.size) == (640, 384)
        assert clip.duration == pytest.approx(31 / 30, abs=0.05)
