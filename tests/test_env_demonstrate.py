"""`dwl demonstrate --env ID --teacher policy:MODULE:ATTR`: a store of a Gymnasium env with its domain record,
a standardized policy and the sources' points; `dwl info` shows the env; a user's own env in their own module;
each refusal is one line, exit 2, the store untouched."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, store_bytes

pytest.importorskip("gymnasium")

from dwl_cli.store import read_summary, snapshot  # noqa: E402

PENDULUM = ("--env", "Pendulum-v1", "--teacher", "policy:dwl_cli.envs.experts:pendulum", "--return-bounds=-1500,0",
            "--success-return=-400")


def demonstrate(path: Path, *args) -> object:
    return dwl("demonstrate", "--store", path, "-q", *args)


@pytest.fixture(scope="module")
def pendulum_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("env") / "p"
    r = demonstrate(path, *PENDULUM, "--runs", 2, "--seed", 3, "--source", "E", "--json")
    assert r.exit_code == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [(x["run"], x["source"], x["steps"], x["points"]) for x in rows] == [(1, "E", 200, 200), (2, "E", 200, 200)]
    assert all(0 <= x["reward"] <= 1 for x in rows)
    r = demonstrate(path, *PENDULUM[:4], "--runs", 1, "--seed", 3, "--source", "N", "--profile", "noise=0.5,lag=2")
    assert r.exit_code == 0, r.stderr
    return path


def test_a_pendulum_store_records_its_env_points_per_source_and_a_standardized_policy(pendulum_store: Path) -> None:
    s = read_summary(pendulum_store)
    d = s.domain
    assert (s.schema_version, s.track, d["kind"], d["env_id"], d["kwargs"]) == (4, None, "gym", "Pendulum-v1", {})
    assert d["observation"]["high"] == [1.0, 1.0, 8.0] and d["action"] == {"low": [-2.0], "high": [2.0], "names": ["act0"]}
    assert (d["max_steps"], d["success"], d["reward_bounds"]) == (200, {"by": "return", "threshold": -400.0}, [-1500.0, 0.0])
    assert "gymnasium" in d["versions"] and "dwl" in d["versions"]
    assert {x.name: x.n_points for x in s.sources} == {"E": 400, "N": 200}
    assert "noise=0.5,lag=2" in {x.name: x.description for x in s.sources}["N"]
    with snapshot(pendulum_store) as snap:
        obs, _ = snap.points("E")
    p = s.policy
    assert p.method == "standardize" and p.dim == 3 and p.selection.method == "cv" and set(p.selection.sources) == {"E"}
    np.testing.assert_allclose(p.obs_low, obs.mean(axis=0))  # the scaling is the first source's points'
    np.testing.assert_allclose(np.subtract(p.obs_high, p.obs_low), obs.std(axis=0))
    assert p.bandwidth in p.selection.grid and p.bandwidth == p.selection.grid[int(np.argmin(p.selection.curve))]


def test_info_shows_the_env_its_spaces_sources_and_the_kernels_cv_beside_the_action_variance(pendulum_store: Path) -> None:
    r = dwl("info", "--store", pendulum_store, "--json")
    assert r.exit_code == 0, r.stderr
    e = json.loads(r.stdout)
    assert e["track"] is None
    env = e["env"]
    assert (env["env_id"], env["kwargs"], env["observation_dim"], env["action_dim"]) == ("Pendulum-v1", {}, 3, 1)
    assert env["cv_at_h"] == min(e["policy"]["selection"]["curve"]) and env["action_variance"] > 0
    assert env["weak"] == (env["cv_at_h"] >= 0.5 * env["action_variance"])
    assert [(x["name"], x["points"]) for x in e["sources"]] == [("E", 400), ("N", 200)]
    text = dwl("info", "--store", pendulum_store)
    assert text.exit_code == 0, text.stderr
    assert "env Pendulum-v1 {}: observation (3,), action (1,), 200 steps" in text.stdout
    assert f"bandwidth {e['policy']['bandwidth']:.4g}" in text.stdout
    assert f"{env['cv_at_h']:.4g}" in text.stdout and f"{env['action_variance']:.4g}" in text.stdout
    assert ("the kernel is weak here" in text.stdout) == env["weak"]


MYMOD = '''
import gymnasium as gym
import numpy as np


class MyEnv(gym.Env):
    """A point on a line, pushed toward 0; success within 0.05 of it."""

    def __init__(self, start=1.0):
        self.observation_space = gym.spaces.Box(-5.0, 5.0, (2,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.start = start

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.start * self.np_random.uniform(0.5, 1.0)
        return np.array([self.x, 0.0]), {}

    def step(self, action):
        self.x += 0.1 * float(action[0])
        done = abs(self.x) < 0.05
        return np.array([self.x, 0.0]), -abs(self.x), done, False, {"is_success": done}


def policy(obs):
    return np.array([-np.clip(5 * obs[0], -1, 1)])


def wrong(obs):
    return np.zeros(3)
'''


@pytest.fixture
def mymod(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    name = f"mymod_{tmp_path.name.replace('-', '_')}"
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(MYMOD))
    monkeypatch.syspath_prepend(str(tmp_path))
    return name


def test_a_users_own_env_in_their_module_is_demonstrated_by_their_policy(tmp_path: Path, mymod: str) -> None:
    path = tmp_path / "s"
    args = ("--env", f"{mymod}:MyEnv", "--env-kwargs", '{"start": 2.0}', "--teacher", f"policy:{mymod}:policy",
            "--return-bounds=-20,0", "--max-steps", 60, "--runs", 3, "--json")
    r = demonstrate(path, *args)
    assert r.exit_code == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [x["outcome"] for x in rows] == ["success"] * 3 and all(x["steps"] < 60 for x in rows)
    s = read_summary(path)
    assert (s.domain["env_id"], s.domain["kwargs"], s.domain["success"], s.domain["max_steps"]) == (
        f"{mymod}:MyEnv", {"start": 2.0}, {"by": "is_success"}, 60)
    assert s.policy.method == "standardize" and s.policy.dim == 2
    assert {x.name: x.n_points for x in s.sources} == {"T": sum(x["steps"] for x in rows)}
    info = dwl("info", "--store", path)
    assert info.exit_code == 0 and f"env {mymod}:MyEnv" in info.stdout and "success info['is_success']" in info.stdout


def refused_env(path: Path, *args) -> str:
    """The one-line refusal of ``dwl demonstrate ARGS`` (exit 2), the store at ``path`` unchanged."""
    before = store_bytes(path) if path.exists() else None
    r = demonstrate(path, *args)
    assert r.exit_code == 2, (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert (store_bytes(path) if path.exists() else None) == before
    return r.stderr


def test_refusals_are_one_line_and_touch_no_store(tmp_path: Path, mymod: str, pendulum_store: Path) -> None:
    new = tmp_path / "new"
    own = ("--env", f"{mymod}:MyEnv", "--return-bounds=-20,0", "--max-steps", 30)
    assert "cannot import the module 'no_such_mod'" in refused_env(new, *own, "--teacher", "policy:no_such_mod:f")
    assert "has no callable 'nope'" in refused_env(new, *own, "--teacher", f"policy:{mymod}:nope")
    assert "shape (3,)" in refused_env(new, *own, "--teacher", f"policy:{mymod}:wrong")
    assert "--return-bounds: required" in refused_env(new, *PENDULUM[:4])
    assert "--success-return" in refused_env(new, *PENDULUM[:5])
    assert "--max-steps" in refused_env(new, *own[:3], "--teacher", f"policy:{mymod}:policy")
    assert "flat Box" in refused_env(new, "--env", "CartPole-v1", "--teacher", f"policy:{mymod}:policy",
                                     "--return-bounds=0,500")
    assert "give --env ID" in refused_env(new, "--teacher", "policy:dwl_cli.envs.experts:pendulum")
    assert not new.exists()
    other = refused_env(pendulum_store, *own, "--teacher", f"policy:{mymod}:policy")
    assert "made for env 'Pendulum-v1'" in other and "another --store" in other
    assert "--return-bounds" in refused_env(pendulum_store, *PENDULUM[:4], "--return-bounds=-1000,0")


def test_a_module_in_the_current_directory_is_found_as_python_would(tmp_path: Path) -> None:
    """The `dwl` script (which, unlike `python -m`, does not put the current directory on sys.path) finds the
    user's module in the current directory, for --env and for --teacher policy:."""
    script = Path(sys.executable).parent / "dwl"
    if not script.exists():
        pytest.skip("no dwl script beside this Python (not an installed venv)")
    (tmp_path / "herenv.py").write_text(textwrap.dedent(MYMOD))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([str(script), "demonstrate", "--store", "s", "--env", "herenv:MyEnv", "--teacher",
                        "policy:herenv:policy", "--return-bounds=-20,0", "--max-steps", "60", "--runs", "1", "--json"],
                       cwd=tmp_path, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["outcome"] == "success" and read_summary(tmp_path / "s").domain["env_id"] == "herenv:MyEnv"
