"""Gymnasium envs as domains (dwl_cli.envs.gym_domain) and the experts of known quality (dwl_cli.envs.experts):
a run's numbers do not depend on its batch, the learner runs on an env, each expert meets its threshold, and a
graded source's mean return falls as its noise grows."""

from __future__ import annotations

import json
import pickle
import textwrap

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from dwl_cli.core.models import PolicyConfig  # noqa: E402
from dwl_cli.core.policy import KernelPolicy  # noqa: E402
from dwl_cli.core.rollout import Batch, execute_batches  # noqa: E402
from dwl_cli.envs.experts import (  # noqa: E402
    EXPERTS, inverted_pendulum, lunar_lander, pendulum, graded, graded_runs)
from dwl_cli.envs.gym_domain import GymDomain  # noqa: E402
from dwl_cli.errors import InputError  # noqa: E402

PENDULUM_THRESHOLD = -400.0
"""Pendulum-v1 has no reward_threshold; the expert's returns measured -114 to -342 (20 seeds), -166 mean (50)."""
SETTINGS = {"Pendulum-v1": dict(threshold=PENDULUM_THRESHOLD, reward_bounds=(-1500.0, 0.0)),
            "LunarLanderContinuous-v3": dict(reward_bounds=(-200.0, 300.0)),
            "InvertedPendulum-v5": dict(reward_bounds=(0.0, 1000.0))}
NEEDS = {"Pendulum-v1": None, "LunarLanderContinuous-v3": "Box2D", "InvertedPendulum-v5": "mujoco"}


def domain_of(env_id: str) -> GymDomain:
    if NEEDS[env_id]:
        pytest.importorskip(NEEDS[env_id])
    return GymDomain(env_id, **SETTINGS[env_id])


def _same(a, b):
    assert (a.outcome, a.reward, a.steps) == (b.outcome, b.reward, b.steps)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.act, b.act)


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "LunarLanderContinuous-v3"])
def test_a_run_is_the_same_in_a_batch_of_8_and_alone(env_id):
    dom = domain_of(env_id)
    source = graded(dom, EXPERTS[env_id], noise=0.3 * float(dom.act_scale[0]), corrupt=0.2)
    together, ret8 = graded_runs(dom, source, 5, range(8))
    for i in (0, 3, 7):
        alone, ret1 = graded_runs(dom, source, 5, [i])
        _same(together[i], alone[0])
        assert ret8[i] == ret1[0]
    assert len({ep.obs[0, 0] for ep in together}) == 8  # each run its own start
    again, _ = graded_runs(pickle.loads(pickle.dumps(dom)), source, 5, [3])  # a copy, as a worker gets: fresh envs
    _same(together[3], again[0])


def _pendulum_policy(dom: GymDomain, episodes: int, bandwidth: float) -> KernelPolicy:
    good, _ = graded_runs(dom, graded(dom, pendulum), 0, range(episodes))
    bad, _ = graded_runs(dom, graded(dom, pendulum, noise=2.0, corrupt=0.5), 0, range(100, 100 + episodes))
    sources = {name: (np.concatenate([e.obs for e in eps]), np.concatenate([e.act for e in eps]))
               for name, eps in (("expert", good), ("shaky", bad))}
    config = PolicyConfig(obs_low=(-1.0, -1.0, -8.0), obs_high=(1.0, 1.0, 8.0), bandwidth=bandwidth)  # the env's bounds
    return KernelPolicy(config, sources)


EXPERT_ONLY, SHAKY_ONLY, EQUAL = np.array([0.0, -np.inf]), np.array([-np.inf, 0.0]), np.array([0.0, 0.0])


def test_the_learner_runs_on_pendulum_with_a_policy_from_the_experts_points():
    dom = domain_of("Pendulum-v1")
    policy = _pendulum_policy(dom, 6, 0.05)
    runs = execute_batches([Batch(policy, EXPERT_ONLY, 1, range(4)), Batch(policy, SHAKY_ONLY, 1, range(4))], dom)
    alone = execute_batches([Batch(policy, EXPERT_ONLY, 1, [2])], dom)[0][0]
    _same(runs[0][2].episode, alone.episode)
    for ex in runs[0] + runs[1]:
        ep = ex.episode
        assert ep.obs.shape == (200, 3) and ep.act.shape == (200, 1)
        assert np.all(np.abs(ep.act) <= 2.0) and 0.0 <= ep.reward <= 1.0
    assert all((ex.chosen == 0).all() for ex in runs[0]) and all((ex.chosen == 1).all() for ex in runs[1])


@pytest.mark.slow
def test_on_pendulum_trusting_the_expert_beats_equal_weights_which_beat_the_shaky_source():
    dom = domain_of("Pendulum-v1")
    policy = _pendulum_policy(dom, 50, 0.01)
    runs = execute_batches([Batch(policy, lw, 1, range(20)) for lw in (EXPERT_ONLY, EQUAL, SHAKY_ONLY)], dom)
    expert, equal, shaky = (np.mean([ex.episode.reward for ex in r]) for r in runs)
    assert expert > equal > shaky, (expert, equal, shaky)


def test_the_record_names_the_env_its_versions_spaces_and_rules():
    dom = domain_of("Pendulum-v1")
    rec = json.loads(json.dumps(pickle.loads(pickle.dumps(dom)).record(), allow_nan=False))
    assert rec["kind"] == "gym" and rec["env_id"] == "Pendulum-v1" and rec["kwargs"] == {}
    assert rec["spec"]["id"] == "Pendulum-v1" and rec["max_steps"] == 200
    assert set(rec["versions"]) >= {"dwl", "gymnasium", "numpy"}
    assert rec["observation"] == {"low": [-1.0, -1.0, -8.0], "high": [1.0, 1.0, 8.0], "names": ["obs0", "obs1", "obs2"]}
    assert rec["action"] == {"low": [-2.0], "high": [2.0], "names": ["act0"]}
    assert rec["success"] == {"by": "is_success", "else_return_at_least": PENDULUM_THRESHOLD}
    assert rec["reward_bounds"] == [-1500.0, 0.0]
    np.testing.assert_array_equal(dom.act_scale, [2.0])
    g = GymDomain("Pendulum-v1", {"g": 9.81}, threshold=-300.0, reward_bounds=(-1500.0, 0.0), max_steps=50)
    assert g.record()["kwargs"] == {"g": 9.81} and g.record()["max_steps"] == 50
    assert graded_runs(g, graded(g, pendulum), 0, [0])[0][0].steps == 50


def test_an_env_with_infinite_bounds_records_them_as_null():
    rec = domain_of("InvertedPendulum-v5").record()
    assert rec["observation"]["low"] == [None] * 4 and rec["action"]["high"] == [3.0]
    assert rec["success"]["else_return_at_least"] == 950.0  # the spec's reward_threshold
    assert "mujoco" in rec["versions"]


def test_a_users_own_env_class_is_a_domain(tmp_path, monkeypatch):
    (tmp_path / "walk_e4.py").write_text(textwrap.dedent('''
        import numpy as np, gymnasium
        from gymnasium import spaces

        class Walk(gymnasium.Env):
            def __init__(self, goal=1.0):
                self.goal = goal
                self.observation_space = spaces.Box(-10.0, 10.0, (2,), np.float64)
                self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                self.x = self.np_random.uniform(-0.5, 0.5)
                return np.array([self.x, self.goal]), {}

            def step(self, a):
                self.x += 0.1 * float(a[0]) + 0.01 * self.np_random.standard_normal()
                done = abs(self.x - self.goal) < 0.05
                return np.array([self.x, self.goal]), -abs(self.x - self.goal), done, False, {"is_success": done}
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    dom = GymDomain("walk_e4:Walk", {"goal": 2.0}, reward_bounds=(-100.0, 0.0), max_steps=100)
    assert dom.observation.dim == 2 and dom.max_steps == 100
    source = graded(dom, lambda obs: np.array([np.sign(obs[1] - obs[0])]), noise=0.1)
    eps, ret = graded_runs(dom, source, 0, range(3))
    assert all(ep.outcome == "success" and ep.steps < 100 for ep in eps) and np.all(ret < 0)
    assert dom.record()["env_id"] == "walk_e4:Walk" and dom.record()["kwargs"] == {"goal": 2.0}
    with pytest.raises(InputError, match="give max_steps"):
        GymDomain("walk_e4:Walk", reward_bounds=(-1.0, 0.0))


def test_what_the_domain_refuses():
    with pytest.raises(InputError, match=r"env 'CartPole-v1': its action space is Discrete\(2\)"):
        GymDomain("CartPole-v1", reward_bounds=(0.0, 500.0))
    with pytest.raises(InputError, match="reward_bounds=None; give"):
        GymDomain("Pendulum-v1", threshold=-400.0)
    with pytest.raises(InputError, match="env 'NoSuchEnv-v0': gymnasium cannot make it"):
        GymDomain("NoSuchEnv-v0", reward_bounds=(0.0, 1.0))
    with pytest.raises(InputError, match="env 'json:Nope-v0': gymnasium cannot make it"):
        GymDomain("json:Nope-v0", reward_bounds=(0.0, 1.0))  # Gymnasium's module:EnvId, an id json does not register
    with pytest.raises(InputError, match="cannot import the module 'no_such_module_e4'"):
        GymDomain("no_such_module_e4:Env", reward_bounds=(0.0, 1.0))
    with pytest.raises(InputError, match="env 'Pendulum-v1': gymnasium cannot make it .*wind"):
        GymDomain("Pendulum-v1", {"wind": 1.0}, threshold=-400.0, reward_bounds=(-1500.0, 0.0))
    no_rule = GymDomain("Pendulum-v1", reward_bounds=(-1500.0, 0.0))
    with pytest.raises(InputError, match="no info\\['is_success'\\] .* give a threshold"):
        graded_runs(no_rule, graded(no_rule, pendulum), 0, [0])


def _expert_returns(env_id: str, n: int = 20) -> tuple[np.ndarray, list]:
    dom = domain_of(env_id)
    eps, ret = graded_runs(dom, graded(dom, EXPERTS[env_id]), 0, range(n))
    return ret, [ep.outcome for ep in eps]


def test_the_lunar_lander_heuristic_lands():
    ret, outcomes = _expert_returns("LunarLanderContinuous-v3")
    assert (ret >= 200).sum() >= 18 and outcomes.count("success") == (ret >= 200).sum()
    assert lunar_lander(np.zeros(8)).shape == (2,)


def test_the_pendulum_expert_swings_up_and_balances():
    ret, outcomes = _expert_returns("Pendulum-v1")
    assert (ret >= PENDULUM_THRESHOLD).all() and outcomes == ["success"] * 20


@pytest.mark.slow
def test_the_inverted_pendulum_pd_balances_for_the_whole_episode():
    ret, outcomes = _expert_returns("InvertedPendulum-v5")
    assert (ret == 1000).all() and outcomes == ["success"] * 20
    assert inverted_pendulum(np.zeros(4)).tolist() == [0.0]


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "LunarLanderContinuous-v3", "InvertedPendulum-v5"])
def test_a_graded_sources_mean_return_falls_with_its_noise(env_id):
    dom = domain_of(env_id)
    means = [graded_runs(dom, graded(dom, EXPERTS[env_id], noise=s * float(dom.act_scale[0])), 7, range(50), 3)[1].mean()
             for s in (0.0, 0.5, 1.0)]
    assert means[0] > means[1] > means[2], means
