"""`dwl demonstrate --env ID --teacher sb3:[ALGO:]PATH.zip`: a stable-baselines3 model's deterministic predictions
are the teacher's actions, the store records the teacher as given; without SB3, for a file that is no model, or
for a model of other spaces: one line, exit 2, nothing written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, dwl, refused

pytest.importorskip("gymnasium")

from dwl_cli.store import read_summary, snapshot, store_exists  # noqa: E402

BOUNDS = ("--return-bounds=-1500,0", "--success-return=-400")


def demonstrate(path: Path, env: str, teacher: str, *args) -> object:
    return dwl("demonstrate", "--store", path, "-q", "--env", env, "--teacher", teacher, *BOUNDS, *args)


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """A PPO model of Pendulum-v1 after 1024 steps of training, saved as a zip, and the model loaded from it."""
    sb3 = pytest.importorskip("stable_baselines3")
    path = tmp_path_factory.mktemp("sb3") / "ppo_pendulum.zip"
    trained = sb3.PPO("MlpPolicy", "Pendulum-v1", n_steps=256, batch_size=64, n_epochs=2, seed=0, device="cpu")
    trained.learn(1024)
    trained.save(path)
    return path, sb3.PPO.load(path, device="cpu")


def refused_new(path: Path, *args) -> str:
    msg = refused(demonstrate(path, *args))
    assert not path.exists()
    return msg


@pytest.mark.slow
def test_an_sb3_model_demonstrates_its_deterministic_predictions_into_a_new_store(tmp_path: Path, model) -> None:
    zip_path, loaded = model
    path, teacher = tmp_path / "s", f"sb3:{zip_path}"
    r = demonstrate(path, "Pendulum-v1", teacher, "--runs", 2, "--seed", 4, "--source", "M", "--json")
    assert r.exit_code == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [(x["run"], x["source"], x["driver"], x["steps"]) for x in rows] == [(1, "M", teacher, 200), (2, "M", teacher, 200)]
    s = read_summary(path)
    assert (s.domain["env_id"], [x.description for x in s.sources]) == ("Pendulum-v1", [teacher])
    assert [x.driver for x in s.runs] == [teacher, teacher]
    with snapshot(path) as snap:
        runs = [snap.run(x.run_id).episode for x in s.runs]
        obs, act = snap.points("M")
    assert len(obs) == 400
    for ep in runs:
        want = np.array([loaded.predict(o, deterministic=True)[0] for o in ep.obs], dtype=float).clip(-2, 2)
        np.testing.assert_allclose(ep.act, want, atol=1e-6)
    np.testing.assert_allclose(act, np.concatenate([ep.act for ep in runs]))

    named = tmp_path / "named"  # the algorithm named: the same runs
    r = demonstrate(named, "Pendulum-v1", f"sb3:PPO:{zip_path}", "--runs", 2, "--seed", 4, "--source", "M")
    assert r.exit_code == 0, r.stderr
    with snapshot(named) as snap:
        np.testing.assert_array_equal(snap.points("M")[1], act)
    assert read_summary(named).sources[0].description == f"sb3:PPO:{zip_path}"

    graded = tmp_path / "graded"  # graded like a policy: teacher
    r = demonstrate(graded, "Pendulum-v1", teacher, "--runs", 1, "--seed", 4, "--source", "N", "--profile", "noise=0.5")
    assert r.exit_code == 0, r.stderr
    assert read_summary(graded).sources[0].description == f"{teacher} graded noise=0.5"


WEAK = """
import gymnasium as gym
import numpy as np


class Weak(gym.Env):
    observation_space = gym.spaces.Box(np.float32([-1, -1, -8]), np.float32([1, 1, 8]))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
"""
"""Pendulum's observation space, half its torque."""


@pytest.mark.slow
def test_a_file_that_is_no_model_or_a_model_of_other_spaces_is_refused(tmp_path: Path, model,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    zip_path, _ = model
    new = tmp_path / "new"
    assert "no file" in refused_new(new, "Pendulum-v1", f"sb3:{tmp_path / 'none.zip'}")
    text = tmp_path / "text.zip"
    text.write_text("not a zip")
    assert "is not a stable-baselines3 model zip" in refused_new(new, "Pendulum-v1", f"sb3:{text}")
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("data", "{}")
    assert "is not a stable-baselines3 model zip" in refused_new(new, "Pendulum-v1", f"sb3:{other}")
    assert "PPO-family policy" in refused_new(new, "Pendulum-v1", f"sb3:SAC:{zip_path}")
    msg = refused_new(new, "MountainCarContinuous-v0", f"sb3:{zip_path}")
    assert "the model's observation space is Box" in msg and "'MountainCarContinuous-v0''s is Box(" in msg
    (tmp_path / "weak_pendulum.py").write_text(WEAK)
    monkeypatch.syspath_prepend(str(tmp_path))
    msg = refused_new(new, "weak_pendulum:Weak", f"sb3:{zip_path}", "--max-steps", 5)
    assert "the model's action space is Box(-2.0, 2.0, (1,), float32)" in msg and "Box([-1.], [1.], (1,))" in msg


def test_without_stable_baselines3_the_extra_is_named(tmp_path: Path) -> None:
    fake = tmp_path / "m.zip"
    fake.write_bytes(b"PK")
    code = ("import sys; sys.modules['stable_baselines3'] = None; from dwl_cli.entry import main; "
            f"sys.argv = ['dwl', 'demonstrate', '--store', {str(tmp_path / 's')!r}, '--env', 'Pendulum-v1', "
            f"'--teacher', 'sb3:{fake}', '--return-bounds=-1500,0']; main()")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stdout == "", (r.returncode, r.stderr)
    assert r.stderr.count("\n") == 1 and "pip install 'dwl-lfd[sb3]'" in r.stderr and "Traceback" not in r.stderr
    assert not store_exists(tmp_path / "s")
