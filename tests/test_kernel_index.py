"""The kernel's grid index (SourceKernel, KernelPolicy) against the dense loop and the numpy reference."""

from __future__ import annotations

import numpy as np
import pytest
import reference
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import CUTOFF_BOUND, DwlDriver, KernelPolicy, SourceKernel, scale
from dwl_cli.files.loaders import shipped_names

KINDS = ["exact", "bound"]


def _close(got, want, span):
    """act within 1e-12 of the actions' span, logs within 1e-12 relative (the index's bound)."""
    (act, logs), (act0, logs0) = got, want
    assert np.all(np.abs(act - act0) <= 1e-12 * np.maximum(span, 1e-300))
    assert np.all(np.abs(logs - logs0) <= 1e-12 * np.abs(logs0))


@pytest.fixture(scope="module")
def demonstrations():
    """Every shipped track x teacher profile: one scripted demonstration's scaled points and actions."""
    from dwl_cli.core.teachers import demonstrate_scripted
    from dwl_cli.core.track import Track
    from dwl_cli.files.loaders import load_profile, load_track

    cfg, out = PolicyConfig(bandwidth=0.0126), {}
    for track in shipped_names("tracks"):
        for prof in shipped_names("teachers"):
            demos = demonstrate_scripted(load_profile(prof), Track(load_track(track)), RobotConfig(), 0, range(1, 3))
            obs = np.concatenate([d.episode.obs for d in demos])
            out[track, prof] = scale(obs, cfg), np.concatenate([d.episode.act for d in demos])
    return out


@pytest.mark.parametrize("h", [0.0126, 0.05])
@pytest.mark.parametrize("kind", KINDS)
def test_every_tracks_demonstrations_give_the_dense_numbers(demonstrations, kind, h):
    """The index forced on: exact gives the dense loop's bits; bound within 1e-12 (here the same bits too)."""
    rng = np.random.default_rng(7)
    for x, a in demonstrations.values():
        z = x[rng.integers(0, len(x), 40)] + rng.normal(0, 0.01, (40, 5))
        z[:20, 4] = x[rng.integers(0, len(x), 20), 4]
        kern = SourceKernel(x, a, h, index=kind)
        assert kern.indexed or (kind == "exact" and h > 0.02)  # the exact radius spans the data: no grid
        got, want = kern.predict(z), reference.source_predict(x, a, h, z)
        if kind == "exact":
            assert all(np.array_equal(u, v) for u, v in zip(got, want))
        _close(got, want, np.ptp(a, axis=0))
        dense = SourceKernel(x, a, h, index=False).predict(z)
        assert all(np.array_equal(u, v) for u, v in zip(dense, want))


def test_the_rule_indexes_a_sparse_source_and_leaves_a_dense_one():
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.random((20000, 4)), rng.choice([0.0, 0.5, 1.0], 20000)])
    a = rng.normal(size=(20000, 2))
    assert SourceKernel(x, a, 0.005).indexed  # a few points within 0.05 of a query
    assert not SourceKernel(x, a, 0.2).indexed  # most of them
    assert not SourceKernel(x, a, 0.005, cutoff=False).indexed


index_points = st.integers(1, 300).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, 4), elements=st.floats(0, 1)),
        arrays(np.float64, (n,), elements=st.sampled_from([0.0, 0.5, 1.0])),
        arrays(np.float64, (n, 2), elements=st.floats(-1, 1)),
    )
)


@settings(max_examples=60, deadline=None)
@given(data=index_points, q=arrays(np.float64, (5, 4), elements=st.floats(-0.5, 1.5)),
       qflag=arrays(np.float64, (5,), elements=st.sampled_from([0.0, 0.5, 1.0, 0.3])),
       h=st.floats(0.002, 0.3), kind=st.sampled_from(KINDS))
def test_random_points_queries_and_bandwidths_give_the_dense_numbers(data, q, qflag, h, kind):
    ranges, flags, a = data
    x = np.column_stack([ranges, flags])
    z = np.column_stack([q, qflag])
    z[:2] = x[:2, :] + 1e-3 * q[:2, :1]  # some queries near points
    kern = SourceKernel(x, a, h, index=kind)
    got, want = kern.predict(z), reference.source_predict(x, a, h, z)
    if kind == "exact" or not kern.indexed:
        assert all(np.array_equal(u, v) for u, v in zip(got, want))
    _close(got, want, np.ptp(a, axis=0))
    dense = SourceKernel(x, a, h, cutoff=False).predict(z)  # no cut-off at all: within its stated bound
    assert np.all(np.abs(got[0] - dense[0]) <= CUTOFF_BOUND * np.ptp(a, axis=0) + 1e-13)


def test_a_policy_and_a_driver_give_each_sources_own_indexed_numbers():
    """KernelPolicy's side-by-side index arrays give each source what its own kernel gives; DwlDriver too."""
    rng = np.random.default_rng(11)
    cfg = PolicyConfig(bandwidth=0.005)
    lo, hi = np.asarray(cfg.obs_low), np.asarray(cfg.obs_high)

    def obs(k):
        o = lo + rng.random((k, 5)) * (hi - lo)
        o[:, 4] = rng.choice([0.0, 0.5, 1.0], k)
        return o

    src = {"T": (obs(9000), rng.normal(size=(9000, 2))), "E": (np.zeros((0, 5)), np.zeros((0, 2))),
           "A": (obs(4000), rng.normal(size=(4000, 2)))}
    pol = KernelPolicy(cfg, src)
    assert pol._kernels[0].indexed and pol._kernels[2].indexed
    q = np.concatenate([src["T"][0][:5], src["A"][0][:5]]) * 1.001
    pred = pol.predict(q)
    for i, (o, a) in enumerate(src.values()):
        if len(o):
            act, logs = SourceKernel(scale(o, cfg), a, cfg.bandwidth).predict(scale(q, cfg))
            assert np.array_equal(pred.act[:, i], act) and np.array_equal(pred.log_support[:, i], logs)
    ref_act, ref_logs = reference.policy_predict(cfg, src, q)
    np.testing.assert_allclose(pred.act, ref_act, rtol=0, atol=1e-12 * 8)
    np.testing.assert_allclose(pred.log_support, ref_logs, rtol=1e-12, atol=0)
    drv = DwlDriver(pol, np.zeros(3), [np.random.default_rng(i) for i in range(len(q))])
    got = drv.act(np.arange(len(q)), 0, q, np.zeros((len(q), 4)), None)
    assert np.array_equal(got, pred.act[np.arange(len(q)), np.concatenate(drv.chosen)])
