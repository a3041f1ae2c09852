"""The kernel policy on observations of any dimension d and actions of any q: its scaling (bounds or
standardized, recorded), the cut-off dimension, and KernelPolicy / DwlDriver against the numpy reference."""

from __future__ import annotations

import json

import numpy as np
import pydantic
import pytest
import reference
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.core.models import BandwidthSelection, ObsScaling, PolicyConfig, RobotConfig, to_json
from dwl_cli.core.policy import DwlDriver, GroupedDriver, KernelPolicy, SourceKernel, scale
from dwl_cli.core.selection import SourceSelection

# the JSON of the racetrack's default configs, taken from main before observations of any dimension
GOLDEN_POLICY = ('{"bandwidth": 0.05, "obs_high": [3.0, 3.0, 3.0, 10.0, 1.0], "obs_low": [0.0, 0.0, 0.0, 0.0, 0.0], '
                 '"selection": null}')
GOLDEN_SCALING = '{"obs_high": [3.0, 3.0, 3.0, 10.0, 1.0], "obs_low": [0.0, 0.0, 0.0, 0.0, 0.0]}'
GOLDEN_SELECTED = ('{"bandwidth": 0.0123, "obs_high": [2.5, 2.5, 2.5, 7.0, 1.0], "obs_low": [0.0, 0.0, 0.0, 0.0, 0.0], '
                   '"selection": {"curve": [1.0, 0.5], "grid": [0.01, 0.02], "method": "cv", "points": 3, '
                   '"sources": {}}}')
DIMS = [1, 3, 4, 8, 11]


def test_the_racetrack_configs_json_is_unchanged():
    robot = RobotConfig()
    assert to_json(PolicyConfig.for_robot(robot, 0.05)) == GOLDEN_POLICY
    assert to_json(PolicyConfig(bandwidth=0.05)) == GOLDEN_POLICY
    assert to_json(ObsScaling.for_robot(robot)) == GOLDEN_SCALING
    sel = BandwidthSelection(method="cv", grid=(0.01, 0.02), curve=(1.0, 0.5), points=3)
    assert to_json(PolicyConfig.for_robot(RobotConfig(max_range=2.5, ratio_max=7.0), 0.0123, sel)) == GOLDEN_SELECTED
    back = PolicyConfig.model_validate(json.loads(GOLDEN_POLICY))
    assert back.method == "bounds" and back.cut_dim is None and back == PolicyConfig.for_robot(robot, 0.05)


def test_standardizing_records_mean_and_std_and_reads_back_the_same_scaling():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.normal(2.0, 3.0, 500), np.full(500, 7.0), rng.uniform(-1, 1, 500)])
    s = ObsScaling.standardized(pts)
    assert s.method == "standardize" and s.dim == 3
    assert np.allclose(s.obs_low, pts.mean(axis=0)) and np.allclose(np.subtract(s.obs_high, s.obs_low), [pts[:, 0].std(), 1.0, pts[:, 2].std()])
    z = scale(pts, s)
    assert np.allclose(z.mean(axis=0), [0, 0, 0]) and np.allclose(z.std(axis=0), [1, 0, 1])
    cfg = PolicyConfig.standardized(pts, 0.3)
    assert cfg.cut_dim == 0  # the widest scaled range (dim 0: normal, dim 2: uniform in about +-1.7 std)
    text = to_json(cfg)
    assert json.loads(text)["method"] == "standardize" and json.loads(text)["cut_dim"] == 0
    back = PolicyConfig.model_validate(json.loads(text))
    assert back == cfg and np.array_equal(scale(pts, back), scale(pts, cfg))


@pytest.mark.parametrize("bad", [dict(obs_low=(0.0, 0.0), obs_high=(1.0,)), dict(obs_low=(), obs_high=()),
                                 dict(obs_low=(0.0, 1.0), obs_high=(1.0, 1.0)),
                                 dict(obs_low=(0.0,), obs_high=(1.0,), cut_dim=1)])
def test_a_scaling_of_unequal_lengths_empty_or_flat_or_a_cut_past_d_is_refused(bad):
    with pytest.raises(pydantic.ValidationError):
        PolicyConfig(bandwidth=0.1, **bad)


def test_standardizing_refuses_no_points_or_non_finite_ones():
    for pts in (np.zeros((0, 3)), np.array([[0.0, np.nan]]), np.zeros(4)):
        with pytest.raises(ValueError, match="finite"):
            ObsScaling.standardized(pts)


def _sources(d: int, q: int, seed: int, sizes=(300, 120, 0)):
    rng = np.random.default_rng(seed)
    out = {}
    for name, n in zip("TAC", sizes):
        obs = rng.normal(0.0, 1.0, (n, d)) * (1.0 + np.arange(d)) + np.arange(d)
        out[name] = (obs, np.sin(obs @ rng.normal(size=(d, q))) + 0.1 * rng.normal(size=(n, q)))
    return out


def _nadaraya_watson(zq, x, a, h):
    """The plain kernel regression, no cut-off: (B, q) and log-supports (B,)."""
    l = -((zq[:, None, :] - x[None, :, :]) ** 2).sum(axis=2) / (2 * h * h)
    w = np.exp(l - l.max(axis=1, keepdims=True))
    return (w @ a) / w.sum(axis=1, keepdims=True), l.max(axis=1)


@pytest.mark.parametrize("q", [1, 3])
@pytest.mark.parametrize("d", DIMS)
@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**16), h=st.sampled_from([0.05, 0.2, 0.6, 2.0]), standardize=st.booleans())
def test_the_policy_predicts_the_references_bits_for_any_d_and_q(d, q, seed, h, standardize):
    src = _sources(d, q, seed)
    pts = np.concatenate([o for o, _ in src.values()])
    cfg = (PolicyConfig.standardized(pts, h) if standardize else
           PolicyConfig(bandwidth=h, obs_low=tuple(pts.min(axis=0) - 1), obs_high=tuple(pts.max(axis=0) + 1)))
    pol = KernelPolicy(cfg, src)
    obs = np.concatenate([pts[::37] + 0.01, np.random.default_rng(seed + 1).normal(0, 3, (9, d))])
    got = pol.predict(obs)
    act, logs = reference.policy_predict(cfg, src, obs)
    assert got.act.shape == (len(obs), 3, q)
    assert np.array_equal(got.act, act) and np.array_equal(got.log_support, logs)
    for i, (o, a) in enumerate(list(src.values())[:2]):  # and the plain Nadaraya-Watson, within the cut-off's bound
        want, top = _nadaraya_watson(scale(obs, cfg), scale(o, cfg), a, h)
        assert np.allclose(got.act[:, i], want, rtol=0, atol=1e-9 * (1 + np.ptp(a)))
        assert np.allclose(got.log_support[:, i], np.minimum(top, 0.0), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("q", [1, 3])
@pytest.mark.parametrize("d", DIMS)
@pytest.mark.parametrize("selection", [SourceSelection(), SourceSelection(4, 0.2), SourceSelection(3, greedy=True)],
                         ids=["step", "segment", "greedy"])
def test_a_drivers_steps_are_the_references_for_any_d_and_q(d, q, selection):
    src = _sources(d, q, 7)
    cfg = PolicyConfig.standardized(np.concatenate([o for o, _ in src.values()]), 0.4)
    lw = np.array([[0.0, -0.4, 0.0], [0.0, -np.inf, 0.0], [-np.inf, 0.1, 0.0], [0.2, 0.0, 0.0]])
    obs = np.random.default_rng(8).normal(0, 2, (20, 4, d)) + np.arange(d)
    drv = DwlDriver(KernelPolicy(cfg, src), lw, [np.random.default_rng(i) for i in range(4)], selection)
    ref = reference.ReferenceDriver(cfg, src, lw, [np.random.default_rng(i) for i in range(4)], selection)
    for t in range(20):
        a = drv.act(np.arange(4), t, obs[t], None, None)
        assert a.shape == (4, q) and np.array_equal(a, ref.act(t, obs[t]))
    assert all(np.array_equal(u, v) for u, v in zip(drv.chosen, np.array(ref.chosen).T))
    assert all(np.array_equal(u, v) for u, v in zip(drv.probs, np.array(ref.probs).transpose(1, 0, 2)))


@pytest.mark.parametrize("d, q", [(1, 1), (3, 3), (8, 1), (11, 3)])
def test_an_extended_policy_and_a_grouped_driver_keep_d_and_q(d, q):
    src = _sources(d, q, 3)
    cfg = PolicyConfig.standardized(np.concatenate([o for o, _ in src.values()]), 0.5)
    half = {n: (o[: len(o) // 2], a[: len(a) // 2]) for n, (o, a) in src.items()}
    rest = {n: (o[len(o) // 2:], a[len(a) // 2:]) for n, (o, a) in src.items()}
    obs = np.random.default_rng(4).normal(0, 2, (6, d))
    grown, whole = KernelPolicy(cfg, half).extended(rest), KernelPolicy(cfg, src)
    assert np.array_equal(grown.predict(obs).act, whole.predict(obs).act)
    empty = KernelPolicy(cfg, {n: (np.zeros((0, d)), np.zeros((0, q))) for n in "TA"})
    assert (empty.d, empty.q) == (d, q) and empty.extended(rest).sizes == {"T": 150, "A": 60, "C": 0}
    assert empty.predict(obs).act.shape == (6, 2, q)
    drivers = [DwlDriver(whole, np.zeros(3), [np.random.default_rng(i)]) for i in range(2)]
    out = GroupedDriver(drivers).act(np.arange(2), 0, obs[:2], None, None)
    alone = DwlDriver(whole, np.zeros(3), [np.random.default_rng(1)]).act(np.arange(1), 0, obs[1:2], None, None)
    assert out.shape == (2, q) and np.array_equal(out[1:], alone)


def test_the_cut_dimension_is_the_configs_and_the_racetracks_stays_the_flag():
    src = _sources(8, 2, 5)
    pts = np.concatenate([o for o, _ in src.values()])
    base = PolicyConfig.standardized(pts, 0.1)
    obs = pts[::11] + 0.003
    preds = []
    for k in (0, 4, 7):
        cfg = base.model_copy(update={"cut_dim": k})
        assert SourceKernel(src["T"][0], src["T"][1], 0.1, config=cfg)._cut_dim == k
        preds.append(KernelPolicy(cfg, src).predict(obs).act)
        assert np.array_equal(preds[-1], reference.policy_predict(cfg, src, obs)[0])
    assert np.allclose(preds[0], preds[1], rtol=0, atol=1e-9) and np.allclose(preds[0], preds[2], rtol=0, atol=1e-9)
    racetrack = PolicyConfig(bandwidth=0.05)
    assert SourceKernel(np.zeros((2, 5)), np.zeros((2, 2)), 0.05, config=racetrack)._cut_dim == 4


def test_points_of_another_dimension_than_the_scaling_are_refused():
    with pytest.raises(ValueError, match="3 observation dimensions but the policy's scaling has 5"):
        KernelPolicy(PolicyConfig(bandwidth=0.1), {"T": (np.zeros((4, 3)), np.zeros((4, 1)))})
