"""Kernel regression (Eq. 1), support and source selection (Eq. 6), against hand-worked numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import reference
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.policy import (
    DwlDriver,
    KernelPolicy,
    kernel_regression,
    scale,
    selection_probabilities,
)

UNIT = PolicyConfig(bandwidth=1.0, obs_low=(0.0,) * 5, obs_high=(1.0,) * 5)
Z3 = np.array([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [0, 1, 0, 0, 0]], dtype=float)
A3 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def test_three_points_hand_worked():
    # query at z1: squared distances 0, 1, 1 -> kernels 1, e^-1/2, e^-1/2 (h = 1)
    pol = KernelPolicy(UNIT, {"T": (Z3, A3)})
    pred = pol.predict(np.zeros((1, 5)))
    k = math.exp(-0.5)
    assert pred.act[0, 0] == pytest.approx([1 / (1 + 2 * k), 0.0], abs=1e-12)
    assert pred.log_support[0, 0] == pytest.approx(0.0)
    # query at (0.5, 0.5, 0, 0, 0): distances^2 0.5, 0.5, 0.5 -> equal weights
    pred = pol.predict(np.array([[0.5, 0.5, 0, 0, 0]]))
    assert pred.act[0, 0] == pytest.approx(A3.mean(axis=0), abs=1e-12)
    assert pred.log_support[0, 0] == pytest.approx(-0.25)


def test_bandwidth_and_scaling_enter_the_exponent():
    cfg = PolicyConfig(bandwidth=0.5, obs_low=(0.0,) * 5, obs_high=(2.0,) * 5)
    pol = KernelPolicy(cfg, {"T": (Z3 * 2, A3)})  # scaled back to Z3
    pred = pol.predict(np.zeros((1, 5)))
    k = math.exp(-1 / (2 * 0.25))
    assert pred.act[0, 0, 0] == pytest.approx(1 / (1 + 2 * k))
    assert scale(np.array([[3.0, 3.0, 1.5, 5.0, 0.5]]), PolicyConfig(bandwidth=0.15))[0] == pytest.approx([1, 1, 0.5, 0.5, 0.5])


def test_far_from_data_tends_to_nearest_point_never_nan():
    pol = KernelPolicy(PolicyConfig(bandwidth=0.01), {"T": (Z3, A3)})
    pred = pol.predict(np.array([[3.0, 0.0, 0.0, 10.0, 1.0], [0.0, 3.0, 0.0, 0.0, 0.0]]))
    assert np.all(np.isfinite(pred.act)) and np.all(np.isfinite(pred.log_support))
    assert pred.act[0, 0] == pytest.approx(A3[1])
    assert pred.act[1, 0] == pytest.approx(A3[2])
    assert pred.log_support[0, 0] < -1e3


@settings(max_examples=60, deadline=None)
@given(
    pts=arrays(np.float64, st.tuples(st.integers(1, 30), st.just(5)), elements=st.floats(0, 1)),
    acts=st.data(),
    q=arrays(np.float64, (4, 5), elements=st.floats(-1, 2)),
    h=st.floats(0.005, 2.0),
)
def test_prediction_is_a_convex_combination(pts, acts, q, h):
    a = acts.draw(arrays(np.float64, (pts.shape[0], 2), elements=st.floats(-5, 5)))
    pred, logs = kernel_regression(q, pts, a, h)
    assert np.all(np.isfinite(pred)) and np.all(logs <= 1e-12)
    assert np.all(pred >= a.min(axis=0) - 1e-9) and np.all(pred <= a.max(axis=0) + 1e-9)


def test_a_slice_is_summed_in_lanes_whatever_its_length():
    """Sources of 1 to 200 points (partial blocks of 64): compiled and the numpy reference agree bit for bit, and with a
    plain sum to rounding."""
    from dwl_cli.core.policy import SourceKernel

    rng = np.random.default_rng(0)
    for n in (1, 2, 63, 64, 65, 127, 128, 129, 200):
        x, a, q = rng.random((n, 5)), rng.random((n, 2)), rng.random((7, 5))
        kern = SourceKernel(x, a, 0.3, cutoff=False)
        got, logs = kern.predict(q)
        twin, twin_logs = reference.source_predict(x, a, 0.3, q, cutoff=False)
        assert np.array_equal(got, twin) and np.array_equal(logs, twin_logs)
        w = np.exp(-((q[:, None, :] - x[None]) ** 2).sum(axis=2) / (2 * 0.09))
        np.testing.assert_allclose(got, (w @ a) / w.sum(axis=1, keepdims=True), rtol=1e-13, atol=1e-14)


def test_selection_probabilities_hand_worked():
    # w = (2, 1), support = (0.5, 1): w*s = (1, 1) -> p = (0.5, 0.5)
    p = selection_probabilities(np.log([2.0, 1.0]), np.log([[0.5, 1.0], [1.0, 1.0]]))
    assert p[0] == pytest.approx([0.5, 0.5])
    assert p[1] == pytest.approx([2 / 3, 1 / 3])
    # a source with weight 0 is never selected; tiny supports do not underflow
    p = selection_probabilities(np.array([-np.inf, 0.0, 0.0]), np.array([[0.0, -2000.0, -2001.0]]))
    assert p[0] == pytest.approx([0.0, 1 / (1 + math.exp(-1)), math.exp(-1) / (1 + math.exp(-1))])


def test_source_without_data_is_never_chosen():
    pol = KernelPolicy(UNIT, {"T": (Z3, A3), "C": (np.zeros((0, 5)), np.zeros((0, 2)))})
    assert pol.has_data.tolist() == [True, False]
    drv = DwlDriver(pol, np.zeros(2), [np.random.default_rng(i) for i in range(3)])
    act = drv.act(np.arange(3), 0, np.zeros((3, 5)), np.zeros((3, 4)), None)
    assert all(c == [0] for c in drv.chosen)
    assert np.allclose(act, pol.predict(np.zeros((3, 5))).act[:, 0])
    assert all(p[0][1] == 0.0 for p in drv.probs)


def test_driver_samples_sources_in_proportion_to_p():
    # two sources with identical support and weights 3:1 -> chosen about 75% / 25%
    pol = KernelPolicy(UNIT, {"T": (Z3, A3), "A": (Z3, -A3)})
    drv = DwlDriver(pol, np.log([3.0, 1.0]), [np.random.default_rng(5)])
    for t in range(4000):
        drv.act(np.array([0]), t, np.zeros((1, 5)), np.zeros((1, 4)), None)
    share = np.mean(np.array(drv.chosen[0]) == 0)
    assert share == pytest.approx(0.75, abs=0.03)
    assert drv.probs[0][0] == pytest.approx([0.75, 0.25])


def _expert_points():
    from dwl_cli.core.models import RobotConfig
    from dwl_cli.core.teachers import demonstrate_scripted
    from dwl_cli.core.track import Track
    from dwl_cli.files.loaders import load_profile, load_track

    demos = demonstrate_scripted(load_profile("expert"), Track(load_track("paper")), RobotConfig(), 0, range(1, 5))
    obs = np.concatenate([d.episode.obs for d in demos])
    return scale(obs, PolicyConfig(bandwidth=0.15)), np.concatenate([d.episode.act for d in demos])


@pytest.mark.parametrize("h", [0.0126, 0.05, 0.15])
@pytest.mark.parametrize("twin", [False, True], ids=["compiled", "reference"])
@pytest.mark.slow
def test_a_query_gets_the_same_bits_whatever_the_batch(h, twin):
    """Batches of 1 to 33 queries give each query exactly its own result (shards and workers rely on it).

    Compiled and the numpy reference (whose chunks of queries are made small, so a batch spans several).
    """
    from dwl_cli.core import policy

    x, act = _expert_points()
    queries = x[::41][:40] + 1e-3
    kern = policy.SourceKernel(x, act, h)
    run = (lambda z: reference.source_predict(x, act, h, z, chunk=3 * 500)) if twin else kern.predict
    alone = [run(queries[i : i + 1]) for i in range(len(queries))]
    for size in (2, 3, 4, 5, 8, 9, 13, 17, 33):
        for start in range(0, len(queries) - size, 5):
            pred, logs = run(np.ascontiguousarray(queries[start : start + size]))
            for j in range(size):
                assert np.array_equal(pred[j], alone[start + j][0][0])
                assert logs[j] == alone[start + j][1][0]


def test_sources_left_out_by_need_are_skipped_and_the_rest_keep_their_bits():
    x, act = _expert_points()
    cfg = PolicyConfig(bandwidth=0.15)
    obs = np.asarray(cfg.obs_low) + x * (np.asarray(cfg.obs_high) - np.asarray(cfg.obs_low))
    pol = KernelPolicy(cfg, {"T": (obs[::2], act[::2]), "A": (obs[1::2], act[1::2]), "C": (obs[::3], -act[::3])})
    q = obs[::53][:12]
    need = np.zeros((12, 3), dtype=bool)
    need[:, 0] = True
    need[::2, 1] = True  # source A for every other query, C for none
    full, part = pol.predict(q), pol.predict(q, need=need)
    np.testing.assert_array_equal(part.act[need], full.act[need])
    np.testing.assert_array_equal(part.log_support[need], full.log_support[need])
    assert np.all(part.act[~need] == 0.0) and np.all(part.log_support[~need] == -np.inf)


def test_the_policy_keeps_one_copy_of_the_points_and_each_source_predicts_as_alone():
    """A big store's points are most of an evaluation's memory: the policy's side-by-side arrays hold
    them once (each source's kernel a view of them), scaled and sorted as a kernel of its own source."""
    from dwl_cli.core.policy import SourceKernel

    x, act = _expert_points()
    cfg = PolicyConfig(bandwidth=0.05)
    obs = np.asarray(cfg.obs_low) + x * (np.asarray(cfg.obs_high) - np.asarray(cfg.obs_low))
    sources = {"T": (obs[::2], act[::2]), "E": (np.zeros((0, 5)), np.zeros((0, 2))), "A": (obs[1::2], act[1::2])}
    pol = KernelPolicy(cfg, sources)
    for i, (o, a) in enumerate(sources.values()):
        kern = pol._kernels[i]
        if kern is None:
            continue
        assert np.shares_memory(kern._x, pol._x_all) and np.shares_memory(kern._a, pol._a_all)
        alone = SourceKernel(scale(o, cfg), a, cfg.bandwidth)
        np.testing.assert_array_equal(kern._x, alone._x)
        np.testing.assert_array_equal(kern._a, alone._a)
        np.testing.assert_array_equal(kern._flags, alone._flags)
        q = scale(obs[::37], cfg)
        for got, want in zip(kern.predict(q), alone.predict(q)):
            np.testing.assert_array_equal(got, want)
    assert np.shares_memory(pol._flags_all, pol._x_all)
    assert pol._x_all.flags.c_contiguous and pol._a_all.flags.c_contiguous and pol._flags_all.flags.c_contiguous
    with pytest.raises(ValueError):
        KernelPolicy(cfg, {"T": (obs, act), "A": (obs[:, :4], act)})


def test_a_driver_with_a_weightless_source_acts_as_if_it_computed_it():
    """DwlDriver skips a source of weight 0 (it is never chosen): same choices, p and actions."""
    x, act = _expert_points()
    cfg = PolicyConfig(bandwidth=0.15)
    obs = np.asarray(cfg.obs_low) + x * (np.asarray(cfg.obs_high) - np.asarray(cfg.obs_low))
    pol = KernelPolicy(cfg, {"T": (obs[::2], act[::2]), "A": (obs[1::2], act[1::2])})
    lw = np.array([[0.0, -np.inf], [0.0, 0.0], [-np.inf, 0.2]])
    drv = DwlDriver(pol, lw, [np.random.default_rng(i) for i in range(3)])
    q = obs[::300][:3]
    got = drv.act(np.arange(3), 0, q, np.zeros((3, 4)), None)
    full = pol.predict(q)
    p = selection_probabilities(lw, full.log_support)
    np.testing.assert_array_equal(np.vstack(drv.probs), p)
    np.testing.assert_array_equal(got, full.act[np.arange(3), np.concatenate(drv.chosen)])
    assert np.concatenate(drv.chosen).tolist()[0] == 0 and np.concatenate(drv.chosen).tolist()[2] == 1


# --- the kernel cut-off on the border-side flag -------------------------------------------------

flag_points = st.integers(2, 60).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, 4), elements=st.floats(0, 1)),
        arrays(np.float64, (n,), elements=st.sampled_from([0.0, 0.5, 1.0])),
        arrays(np.float64, (n, 2), elements=st.floats(-1, 1)),
    )
)


@settings(max_examples=80, deadline=None)
@given(data=flag_points, q=arrays(np.float64, (6, 4), elements=st.floats(-0.5, 1.5)),
       qflag=arrays(np.float64, (6,), elements=st.sampled_from([0.0, 0.5, 1.0, 0.3]) | st.floats(-0.2, 1.2)),
       h=st.floats(0.01, 0.4))
@pytest.mark.slow
def test_cutoff_is_within_its_stated_bound_of_the_dense_kernel(data, q, qflag, h):
    from dwl_cli.core.policy import CUTOFF_BOUND

    ranges, flags, a = data
    x = np.column_stack([ranges, flags])
    z = np.column_stack([q, qflag])
    cut, cut_logs = kernel_regression(z, x, a, h, cutoff=True)
    dense, dense_logs = kernel_regression(z, x, a, h, cutoff=False)
    span = a.max(axis=0) - a.min(axis=0)
    assert np.all(np.abs(cut - dense) <= CUTOFF_BOUND * span + 1e-13)
    # the log-support: the same nearest point, each l_j computed alike in any slice: the same bits
    assert np.array_equal(cut_logs, dense_logs)
    exact = np.array([-np.min(np.sum((x - zz) ** 2, axis=1)) / (2 * h * h) for zz in z])
    np.testing.assert_allclose(dense_logs, np.minimum(exact, 0.0), rtol=32 * 2.0**-53, atol=1e-300)


def test_the_log_kernel_has_only_a_relative_rounding_error():
    """h = 0.01, duplicate points, queries near them: the direct difference (x_j - z) loses nothing to
    cancellation (the expanded dot product a BLAS product needs was off by up to 1e-10 here)."""
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.random((40, 4)), np.repeat([0.0, 1.0], 20)])
    x[20:] = x[:20]
    z = x[:10] + rng.normal(0, 1e-3, (10, 5))
    for cutoff in (True, False):
        _, logs = kernel_regression(z, x, rng.random((40, 2)), 0.01, cutoff=cutoff)
        exact = np.array([-np.min(np.sum((x - zz) ** 2, axis=1)) / (2e-4) for zz in z])
        assert np.all(np.abs(logs - exact) <= 32 * 2.0**-53 * np.abs(exact))


def test_a_query_visits_only_the_points_on_its_side():
    """Flags 0 and 1 are e^-200 apart at h = 0.05: the cut-off result is the kernel over one side alone."""
    from dwl_cli.core.policy import SourceKernel

    rng = np.random.default_rng(3)
    left = np.column_stack([rng.random((300, 4)), np.zeros(300)])
    right = np.column_stack([rng.random((200, 4)), np.ones(200)])
    a_left, a_right = rng.random((300, 2)), rng.random((200, 2)) + 5.0
    kern = SourceKernel(np.concatenate([right, left]), np.concatenate([a_right, a_left]), 0.05)
    z = np.column_stack([rng.random((5, 4)), np.zeros(5)])
    got, logs = kern.predict(z)
    own, own_logs = kernel_regression(z, left, a_left, 0.05, cutoff=False)
    np.testing.assert_array_equal(got, own)  # same points, same order: the same bits
    np.testing.assert_array_equal(logs, own_logs)
    assert np.all(got < 1.0)  # nothing of the other side (actions near 5) leaks in


def test_a_query_with_no_point_near_its_flag_is_computed_densely():
    x = np.array([[0.1, 0.2, 0.3, 0.4, 0.0], [0.5, 0.5, 0.5, 0.5, 1.0]])
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    z = np.array([[0.1, 0.2, 0.3, 0.4, 0.5], [0.1, 0.2, 0.3, 0.4, 0.0]])
    for h in (0.01, 0.05):
        cut, logs = kernel_regression(z, x, a, h)
        dense, dense_logs = kernel_regression(z, x, a, h, cutoff=False)
        np.testing.assert_allclose(cut, dense, rtol=0, atol=1e-15)
        np.testing.assert_allclose(logs, dense_logs, rtol=1e-12, atol=1e-12)


def test_a_query_far_from_its_side_falls_back_to_the_dense_kernel():
    """Its own side's only point is far (l = -100), the other side's near (l = -50): it is computed densely."""
    from dwl_cli.core.policy import SourceKernel

    x = np.array([[0.5, 0.5, 0, 0, 0.0], [0.0, 0, 0, 0, 0.5]])
    a = np.array([[1.0, 0.0], [-1.0, 0.0]])
    z = np.zeros((1, 5))
    assert SourceKernel(x, a, 0.05)._cut  # flags 0.5 apart are beyond the cut-off's half-width
    cut, logs = kernel_regression(z, x, a, 0.05)
    dense, dense_logs = kernel_regression(z, x, a, 0.05, cutoff=False)
    np.testing.assert_allclose(cut, dense, rtol=0, atol=1e-15)
    assert cut[0] == pytest.approx([-1.0, 0.0])  # the other side's point, as the dense kernel says
    assert logs[0] == pytest.approx(-50.0)


@pytest.mark.slow
def test_importing_policy_changes_no_process_state_and_probes_nothing():
    """The BLAS thread limit happens on the first computation, not at import; numba only then too."""
    import subprocess
    import sys

    code = (
        "import numpy, threadpoolctl, sys\n"
        "before = [i['num_threads'] for i in threadpoolctl.threadpool_info()]\n"
        "import dwl_cli.core.policy as p\n"
        "after = [i['num_threads'] for i in threadpoolctl.threadpool_info()]\n"
        "assert before == after, (before, after)\n"
        "assert 'scipy.spatial' not in sys.modules\n"
        "import dwl_cli.core.track, dwl_cli.core.sim, dwl_cli.core.rollout\n"
        "assert 'scipy.spatial' not in sys.modules and 'numba' not in sys.modules\n"
        "p.kernel_regression(__import__('numpy').zeros((1, 5)), __import__('numpy').ones((3, 5)), "
        "__import__('numpy').ones((3, 2)), 0.15)\n"
        "assert all(i['num_threads'] == 1 for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
