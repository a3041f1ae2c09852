"""The bandwidth by cross-validation (core.bandwidth), `--bandwidth auto|H`, its record in the store and `dwl info`,
its refusals, and the property it is for: a T-only policy from one expert demonstration drives every shipped track."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import dwl, refused, rewrite_log, store_bytes
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dwl_cli import store
from dwl_cli.core.bandwidth import (
    GRID,
    STANDARDIZED_GRID,
    WINDOW,
    CVData,
    cv_curve,
    grid_for,
    select_bandwidth,
    window_of,
)
from dwl_cli.core.models import ObsScaling, PolicyConfig, RobotConfig
from dwl_cli.core.policy import SourceKernel, kernel_regression, scale
from dwl_cli.core.values import BadValue
from dwl_cli.files.loaders import shipped_names

UNIT = ObsScaling(obs_low=(0.0,) * 5, obs_high=(1.0,) * 5)
S = (1.0, 0.52)
ROOT = Path(__file__).resolve().parents[1]


def _reference(data: CVData, h: float, window, scaling=UNIT, cutoff=False) -> float:
    """CV(h) the slow way: dwl's kernel_regression on the data with each point's left-out points removed."""
    x, a = scale(data.obs, scaling), data.act
    n = len(x)
    runs = np.zeros(n, int) if data.runs is None else data.runs
    steps = np.arange(n) if data.steps is None else data.steps
    err, used = 0.0, 0
    for i in range(n):
        out = runs == runs[i]
        if window != "run":
            out &= np.abs(steps - steps[i]) <= window
        if out.all():
            continue
        p, _ = kernel_regression(x[i:i + 1], x[~out], a[~out], h, cutoff=cutoff)
        err += float(np.sum(((p[0] - a[i]) / S) ** 2))
        used += 1
    return err / used


def _walk(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = np.clip(0.5 + np.cumsum(rng.normal(0, 0.02, (n, 5)), axis=0), 0, 1)
    obs[:, 4] = rng.choice([0.0, 0.5, 1.0], n)
    return obs, np.column_stack([rng.uniform(0, 1, n), rng.uniform(-0.52, 0.52, n)])


@pytest.mark.parametrize("h", [0.01, 0.0316, 0.15, 0.5])
def test_cv_is_dwls_kernel_without_the_left_out_points(h):
    obs, act = _walk(120, 1)
    single = CVData(obs, act)
    runs = np.repeat([4, 7, 9], 40)
    several = CVData(obs, act, runs, np.tile(np.arange(40), 3))
    assert window_of(single.runs) == WINDOW == 1 and window_of(runs) == "run"
    for data, win in ((single, 1), (several, "run"), (single, 0), (several, 3)):
        got, used = cv_curve(data, UNIT, S, [h], window=win)
        assert used == 120
        for cutoff in (False, True):  # the dense kernel and SourceKernel's cut-off path
            assert got[0] == pytest.approx(_reference(data, h, win, cutoff=cutoff), rel=1e-10, abs=1e-12)
    # the policy's own scaling is the one used
    cfg = PolicyConfig(bandwidth=h, obs_high=(2.0, 2.0, 2.0, 4.0, 1.0))
    got, _ = cv_curve(CVData(obs * [2, 2, 2, 4, 1], act), cfg, S, [h])
    assert got[0] == pytest.approx(_reference(CVData(obs * [2, 2, 2, 4, 1], act), h, 1, cfg), rel=1e-10)


def test_source_kernel_agrees_on_a_held_out_point():
    obs, act = _walk(60, 2)
    keep = np.abs(np.arange(60) - 30) > 1
    x = scale(obs, UNIT)
    pred, _ = SourceKernel(x[keep], act[keep], 0.02).predict(x[30:31])
    ref, _ = kernel_regression(x[30:31], x[keep], act[keep], 0.02, cutoff=False)
    np.testing.assert_allclose(pred, ref, rtol=0, atol=1e-12)


def test_hand_worked_three_points_in_one_run():
    """+-1 step: point 0 is predicted by point 2 alone, point 2 by point 0, point 1 has nothing left (skipped)."""
    obs = np.zeros((3, 5))
    obs[:, 0] = [0.0, 0.1, 0.3]
    act = np.array([[0.2, 0.0], [0.5, 0.26], [0.8, -0.52]])
    curve, used = cv_curve(CVData(obs, act), UNIT, S, [0.05, 0.3])
    want = 0.5 * 2 * ((0.8 - 0.2) ** 2 + (0.52 / 0.52) ** 2)
    assert used == 2 and curve == pytest.approx([want, want], rel=1e-14)


def test_hand_worked_four_points_in_one_run():
    """Point 0 is predicted from points 2 and 3 with weights e^-(0.2^2)/(2h^2), e^-(0.4^2)/(2h^2); and so on."""
    obs = np.zeros((4, 5))
    obs[:, 0] = [0.0, 0.1, 0.2, 0.4]
    act = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.52], [1.0, -0.52]])
    h = 0.2

    def nw(i, js):
        w = [math.exp(-((obs[i, 0] - obs[j, 0]) ** 2) / (2 * h * h)) for j in js]
        return sum(wj * act[j] for wj, j in zip(w, js)) / sum(w)

    preds = {0: nw(0, [2, 3]), 1: nw(1, [3]), 2: nw(2, [0]), 3: nw(3, [0, 1])}
    want = np.mean([np.sum(((preds[i] - act[i]) / S) ** 2) for i in range(4)])
    curve, used = cv_curve(CVData(obs, act), UNIT, S, [h])
    assert used == 4 and curve[0] == pytest.approx(want, rel=1e-13)


def test_weights_are_relative_to_the_nearest_kept_point_never_nan():
    """At h = 0.01 points 0.5 apart weigh e^-1250 each (0 in float64): the nearest kept point's action, not 0/0."""
    obs = np.zeros((4, 5))
    obs[:, 0] = [0.0, 0.5, 1.0, 0.9]
    act = np.array([[0.1, 0.0], [0.2, 0.1], [0.3, 0.2], [0.4, 0.3]])
    curve, used = cv_curve(CVData(obs, act, np.array([0, 1, 2, 3])), UNIT, S, [0.01])
    # each point is predicted by its nearest other point: 0<-1, 1<-3 (0.4 away), 2<-3, 3<-2
    want = np.mean([np.sum(((act[j] - act[i]) / S) ** 2) for i, j in ((0, 1), (1, 3), (2, 3), (3, 2))])
    assert used == 4 and np.isfinite(curve[0]) and curve[0] == pytest.approx(want, rel=1e-14)


@settings(max_examples=60, deadline=None)
@given(obs=arrays(np.float64, (7, 5), elements=st.floats(0, 1)), act=arrays(np.float64, (7, 2), elements=st.floats(-1, 1)),
       runs=st.lists(st.integers(0, 2), min_size=7, max_size=7))
def test_cv_is_finite_and_non_negative(obs, act, runs):
    for r in (None, np.array(runs)):
        curve, used = cv_curve(CVData(obs, act, r), UNIT, S)
        if used:
            assert np.all(np.isfinite(curve)) and np.all(curve >= 0)


@settings(max_examples=60, deadline=None)
@given(pts=arrays(np.float64, (2, 5), elements=st.floats(0, 1), unique=True),
       act=arrays(np.float64, (2, 2), elements=st.floats(-1, 1)))
def test_two_points_in_two_runs_predict_each_other(pts, act):
    """Leave-one-run-out on 2 points: each is predicted by the other's action, whatever h."""
    curve, used = cv_curve(CVData(pts, act, np.array([0, 1])), UNIT, S)
    want = float(np.sum(((act[1] - act[0]) / S) ** 2))
    assert used == 2 and np.allclose(curve, want, rtol=1e-12, atol=1e-300)


def test_one_global_h_is_the_argmin_of_the_point_weighted_mean():
    o1, a1 = _walk(80, 3)
    o2, a2 = _walk(40, 4)
    h, how = select_bandwidth({"T": CVData(o1, a1), "C": CVData(o2, a2), "E": CVData(o1[:1], a1[:1])}, UNIT, S)
    c1, n1 = cv_curve(CVData(o1, a1), UNIT, S)
    c2, n2 = cv_curve(CVData(o2, a2), UNIT, S)
    pooled = (n1 * c1 + n2 * c2) / (n1 + n2)
    assert how.method == "cv" and how.grid == GRID and len(GRID) == 18
    assert GRID[0] == 0.01 and GRID[-1] == pytest.approx(0.5, rel=1e-15)
    np.testing.assert_allclose(how.curve, pooled, rtol=1e-15)
    assert h == GRID[int(np.argmin(pooled))] and how.points == n1 + n2 == 120
    assert set(how.sources) == {"T", "C"}  # E's single point has nothing to cross-validate
    assert how.sources["T"].argmin == GRID[int(np.argmin(c1))] and how.sources["T"].window == 1


def test_nothing_to_cross_validate_is_a_bad_value():
    with pytest.raises(BadValue, match="nothing to cross-validate"):
        select_bandwidth({"T": CVData(np.zeros((1, 5)), np.zeros((1, 2)))}, UNIT, S)
    with pytest.raises(BadValue):  # one run of 2 points: +-1 step leaves nothing
        select_bandwidth({"T": CVData(np.zeros((2, 5)), np.zeros((2, 2)))}, UNIT, S)


# ---------------------------------------------------------------- the command line

def test_auto_is_the_default_and_is_recorded(tmp_path: Path):
    path = tmp_path / "s"
    r = dwl("demonstrate", "--store", path, "--profile", "expert", "--seed", 100, "-q", "--json")
    assert r.exit_code == 0, r.stderr
    pol = store.read_summary(path).policy
    sel = pol.selection
    assert sel is not None and sel.method == "cv" and sel.grid == GRID and sel.sources["T"].window == 1
    obs, act = store.read_points(path, "T")
    curve, used = cv_curve(CVData(obs, act), pol, (1.0, 0.52))
    np.testing.assert_array_equal(sel.curve, curve)  # the JSON round trip keeps every bit
    assert used == sel.points == sel.sources["T"].points == len(obs)
    assert pol.bandwidth == GRID[int(np.argmin(curve))] == sel.sources["T"].argmin and 0.01 <= pol.bandwidth < 0.05
    assert PolicyConfig.model_validate(store.verify(path).state.settings["policy"]) == pol  # as the log holds it
    assert dwl("check", "--store", path).exit_code == 0
    info = json.loads(dwl("info", "--store", path, "--json").stdout)["policy"]
    assert info["bandwidth"] == pol.bandwidth and info["selection"]["method"] == "cv"
    assert info["selection"]["cv_min"] == min(curve) and info["selection"]["windows"] == ["+-1 step"]
    assert info["selection"]["sources"]["T"]["argmin"] == pol.bandwidth
    text = dwl("info", "--store", path).stdout
    assert f"bandwidth {pol.bandwidth:.4g}" in text
    assert "auto: CV over 18 values in [0.01, 0.5], +-1 step" in text and f"T {pol.bandwidth:.4g}" in text


def test_several_runs_are_left_out_run_by_run(expert_demonstrated: Path):
    path = expert_demonstrated  # two expert demonstrations
    sel = store.read_summary(path).policy.selection
    assert sel.sources["T"].window == "run"
    assert "leave-one-run-out" in dwl("info", "--store", path).stdout


@pytest.fixture(scope="module")
def fixed(tmp_path_factory) -> Path:
    """`dwl demonstrate --bandwidth 0.15`."""
    path = tmp_path_factory.mktemp("fixed") / "s"
    assert dwl("demonstrate", "--store", path, "--bandwidth", "0.15", "-q").exit_code == 0
    return path


def test_a_fixed_bandwidth_still_works(fixed: Path):
    path = fixed
    pol = store.read_summary(path).policy
    assert pol.bandwidth == 0.15 and pol.selection.method == "fixed"
    assert "bandwidth chosen: fixed" in dwl("info", "--store", path).stdout
    assert dwl("check", "--store", path).exit_code == 0


def test_imported_pairs_are_cross_validated_in_file_order(tmp_path: Path):
    path = tmp_path / "s"
    f = ROOT / "teachers" / "example-pairs.jsonl"
    assert dwl("demonstrate", "--store", path, "--teacher-file", f, "-q").exit_code == 0
    pol = store.read_summary(path).policy
    obs, act = store.read_points(path, "T")
    curve, _ = cv_curve(CVData(obs, act), pol, (1.0, 0.52))
    assert pol.selection.sources["T"].window == 1 and pol.bandwidth == GRID[int(np.argmin(curve))]


@pytest.mark.parametrize("value", ["0", "-1", "inf", "nan", "abc", "1e9"])
def test_bad_bandwidths_are_refused_and_no_store_is_made(tmp_path: Path, value: str):
    path = tmp_path / "s"
    refused(dwl("demonstrate", "--store", path, "--bandwidth", value), "--bandwidth", value)
    assert not path.exists()
    refused(dwl("reproduce", "--out", tmp_path / "r", "--bandwidth", value), "--bandwidth", value)
    assert not (tmp_path / "r").exists()


def test_auto_on_a_single_point_is_refused(tmp_path: Path):
    path, pairs = tmp_path / "s", tmp_path / "one.jsonl"
    pairs.write_text(json.dumps({"z": [1.0, 1.0, 1.0, 1.0, 0.5], "a": [0.5, 0.0]}) + "\n")
    refused(dwl("demonstrate", "--store", path, "--teacher-file", pairs), "--bandwidth", "nothing to cross-validate")
    assert not path.exists()  # no store, not even its directory
    assert dwl("demonstrate", "--store", path, "--teacher-file", pairs, "--bandwidth", "0.05").exit_code == 0


def test_a_store_without_its_bandwidth_is_refused(fixed: Path, copy_store):
    path = copy_store(fixed)
    rewrite_log(path, 1, lambda e: e["settings"]["policy"].pop("bandwidth"))
    before = store_bytes(path)
    for args in (("info",), ("evaluate", "--runs", 1), ("demonstrate",)):
        refused(dwl(*args, "--store", path), str(path), "policy", "bandwidth", "Field required")
    assert store_bytes(path) == before


# ---------------------------------------------------------------- the property

def _expert_demo(path: Path, track: str, seed: int = 100):
    from dwl_cli.app.demonstrate import demonstrate

    rows = [r for r in demonstrate(path, profile="expert", seed=seed, track=track, retry_failed=10) if r.points]
    assert len(rows) == 1 and rows[0].outcome == "success"
    return rows[0]


@pytest.mark.parametrize("track", shipped_names("tracks"))
@pytest.mark.slow
def test_a_policy_from_one_expert_demonstration_drives_its_track(tmp_path: Path, track: str):
    """Held-out seed 100, h by cross-validation: >= 9/10 runs complete, within 10% of the teacher's speed."""
    from dwl_cli.app.evaluate import evaluate

    path = tmp_path / "s"
    demo = _expert_demo(path, track)
    assert store.read_summary(path).policy.selection.method == "cv"
    res = evaluate(path, sources="T", runs=10, seed=100)["conditions"][0]
    assert res["success_rate"] >= 0.9
    assert abs(res["mean_speed"]["mean"] / demo.mean_speed - 1) <= 0.10


def test_robot_bounds_scale_the_cv(tmp_path: Path):
    robot = RobotConfig()
    assert PolicyConfig.for_robot(robot, 0.1).obs_high == ObsScaling.for_robot(robot).obs_high == (3.0, 3.0, 3.0, 10.0, 1.0)


def test_a_large_source_is_cross_validated_on_evenly_spaced_queries_and_references(monkeypatch: pytest.MonkeyPatch):
    """Past MAX_QUERIES / MAX_REFERENCES points the CV predicts evenly spaced query points from evenly spaced
    reference points: the same numbers as the full CV of those points, each left out with its +-1 step."""
    from dwl_cli.core import bandwidth

    rng = np.random.default_rng(7)
    obs, act = rng.uniform(0, 1, (40, 5)) * [3, 3, 3, 10, 1], rng.uniform(0, 1, (40, 2))
    monkeypatch.setattr(bandwidth, "MAX_QUERIES", 8)
    monkeypatch.setattr(bandwidth, "MAX_REFERENCES", 20)
    got, used = bandwidth.cv_curve(bandwidth.CVData(obs, act), ObsScaling(), (1.0, 0.52), grid=(0.05, 0.2))
    q, r = (np.linspace(0, 39, k).round().astype(int) for k in (8, 20))  # evenly spaced, the first and the last
    x = scale(obs, ObsScaling())
    want = []
    for h in (0.05, 0.2):
        errs = []
        for i in q:
            keep = [j for j in r if abs(j - i) > 1]
            lk = -np.sum((x[keep] - x[i]) ** 2, axis=1) / (2 * h * h)
            w = np.exp(lk - lk.max())
            errs.append(np.sum(((w @ act[keep] / w.sum() - act[i]) / [1.0, 0.52]) ** 2))
        want.append(np.mean(errs))
    assert used == 8 and np.allclose(got, want, rtol=1e-10, atol=0)


def test_a_cv_minimum_at_the_grids_edge_is_said_so_and_an_interior_one_is_not():
    from dwl_cli.app.info import selection
    from dwl_cli.core.models import BandwidthSelection

    def said(curve: tuple[float, ...]) -> dict:
        sel = BandwidthSelection(method="cv", grid=(0.01, 0.02, 0.04), curve=curve, points=10)
        return selection(PolicyConfig.for_robot(RobotConfig(), 0.01, sel))

    low, mid, high = said((1.0, 2.0, 3.0)), said((2.0, 1.0, 3.0)), said((3.0, 2.0, 1.0))
    assert (low["edge"], mid["edge"], high["edge"]) == ("lower", None, "upper")
    assert "h 0.01 is the grid's lower edge: the CV minimum may lie below it" in low["text"]
    assert "h 0.04 is the grid's upper edge: the CV minimum may lie above it" in high["text"]
    assert "edge" not in mid["text"]


@pytest.mark.parametrize("h", ["1e-200", "1e-155", "0", "-1", "101", "nan", "inf"])
def test_a_bandwidth_outside_the_kernels_domain_is_refused_before_anything_is_written(tmp_path: Path, h: str):
    path = tmp_path / "s"
    refused(dwl("demonstrate", "--store", path, "--bandwidth", h, "-q"), "--bandwidth", "[1e-150, 100]", h)
    assert not path.exists()
    with pytest.raises(ValueError):
        PolicyConfig.for_robot(RobotConfig(), float(h))  # nor read from a store (its settings are validated)


@pytest.mark.slow
def test_the_smallest_bandwidth_drives_practises_and_checks(tmp_path: Path):
    path = tmp_path / "s"
    assert dwl("demonstrate", "--store", path, "--bandwidth", "1e-150", "-q").exit_code == 0
    assert dwl("practice", "--store", path, "--runs", 2, "-q").exit_code == 0
    assert dwl("check", "--store", path).exit_code == 0
    assert store.read_summary(path).policy.bandwidth == 1e-150


def _smooth_8d(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(raw obs (n, 8) of spreads 0.1..5, their standard x (n, 8), f(x) (n, 2)): a known smooth function of 5 dims."""
    spread = np.linspace(0.1, 5.0, 8)
    x = rng.normal(size=(n, 8))
    f = np.column_stack([np.sin(1.5 * x[:, 0]) + 0.5 * x[:, 1] * x[:, 2], 10 * np.cos(x[:, 3] - x[:, 4])])
    return x * spread + 3.0, x, f


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_cv_finds_the_bandwidth_region_of_least_true_error_in_8_dimensions(seed):
    """Standardized 8-D observations, actions of scales 1 and 10: CV's h is within a grid step of the h whose
    prediction is nearest the noiseless function on fresh points, and far better there than the grid's ends."""
    rng = np.random.default_rng(seed)
    raw, _, f = _smooth_8d(2000, rng)
    act = f + rng.normal(0.0, 0.3, f.shape) * [1.0, 10.0]
    scaling = ObsScaling.standardized(raw)
    h, how = select_bandwidth({"T": CVData(raw, act)}, scaling, (1.0, 10.0))
    assert how.grid == STANDARDIZED_GRID == tuple(np.geomspace(0.03, 3.0, 18))
    test_raw, _, test_f = _smooth_8d(500, rng)
    true = np.array([np.mean(np.sum(((kernel_regression(scale(test_raw, scaling), scale(raw, scaling), act, g)[0]
                                      - test_f) / [1.0, 10.0]) ** 2, axis=1)) for g in how.grid])
    k = how.grid.index(h)
    assert 0 < k < len(how.grid) - 1 and abs(k - int(np.argmin(true))) <= 1
    assert true[k] < 0.6 * min(true[0], true[-1]) and how.curve[k] < 0.7 * min(how.curve[0], how.curve[-1])


def test_the_action_scale_is_per_dimension_and_the_grid_follows_the_scaling():
    rng = np.random.default_rng(3)
    obs, act = rng.normal(size=(300, 3)), rng.normal(size=(300, 3))
    s = ObsScaling.standardized(obs)
    curve, _ = cv_curve(CVData(obs, act), s, (1.0, 2.0, 0.5))
    stretched, _ = cv_curve(CVData(obs, act * [3.0, 1.0, 7.0]), s, (3.0, 2.0, 3.5))
    assert np.allclose(curve, stretched, rtol=1e-12) and len(curve) == len(STANDARDIZED_GRID)
    assert grid_for(s) == STANDARDIZED_GRID and grid_for(UNIT) == GRID
    for bad in ((1.0, 2.0), (1.0, 0.0, 1.0)):
        with pytest.raises(ValueError, match="3 positive numbers, one per action dimension"):
            cv_curve(CVData(obs, act), s, bad)
