"""The compiled loops (dwl_cli.core.jit) against the numpy reference (tests/reference.py): the same bits.

Per step on random states and observations (every shipped track, far off the track too), per query on
random sources (cut-off, dense, far from every point, observations of 1 to 7 dimensions and 1 to 3
actions), per driver step.  Also: the weights' exponential against numpy's, and that nothing that
starts fast imports numba.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import reference
from reference import exp_weights

from dwl_cli.core import sim
from dwl_cli.core.kernel_math import UNDERFLOW
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import DwlDriver, KernelPolicy, SourceKernel, selection_probabilities
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_track, shipped_names

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("progress", "lateral", "offset", "tangent", "piece")


def test_the_weights_exponential_is_within_2_ulp_of_numpys():
    x = np.concatenate([-np.linspace(0.0, 708.0, 400_001), -np.random.default_rng(0).random(100_000) * 30])
    got, ref = exp_weights(x), np.exp(x)
    assert np.max(np.abs(got - ref) / np.spacing(ref)) <= 2
    assert exp_weights(np.array([0.0, -0.0]))[0] == 1.0 and exp_weights(np.array([-0.0]))[0] == 1.0
    assert np.all(exp_weights(np.array([UNDERFLOW - 1e-9, -745.0, -1e6, -np.inf])) == 0.0)


@pytest.mark.parametrize("name", shipped_names("tracks"))
def test_a_step_and_an_observation_are_the_same_bits(name: str):
    track, robot = Track(load_track(name)), RobotConfig()
    rng = np.random.default_rng(len(name))
    n = 3000
    x, y, h = track.point_at(rng.uniform(-1.0, track.length + 1.0, n))
    x, y = x + rng.normal(0, 0.4, n), y + rng.normal(0, 0.4, n)  # inside, near and off the corridor
    state = np.column_stack([x, y, h + rng.normal(0, 1.5, n), rng.uniform(0, 1.2, n)])
    action, noise = rng.uniform(-1.5, 1.5, (n, 2)), rng.standard_normal((n, 5))
    got, want = track.locate(x, y), reference.locate(track, x, y)
    for f in FIELDS:
        assert np.array_equal(getattr(got, f), getattr(want, f)), f
    angle = rng.uniform(-7, 7, (n, 3))
    for a, b in zip(track.cast(x, y, angle, 3.0), reference.cast(track, x, y, angle, 3.0)):
        assert np.array_equal(a, b)
    assert np.array_equal(sim.observe(track, robot, state, noise[:, 2:]), reference.observe(track, robot, state, noise[:, 2:]))
    got, want = sim.step(track, robot, state, action, noise[:, :2]), reference.step(track, robot, state, action, noise[:, :2])
    for f in ("state", "action", "v_exec", "won", "lost"):
        assert np.array_equal(getattr(got, f), getattr(want, f)), f
    for f in FIELDS:
        assert np.array_equal(getattr(got.loc, f), getattr(want.loc, f)), f


@pytest.mark.parametrize("h", [0.0126, 0.05, 0.15, 1.0])
def test_a_query_is_the_same_bits(h: float):
    rng = np.random.default_rng(int(h * 1e4))
    for _ in range(40):
        n = int(rng.integers(1, 2500))
        x = rng.random((n, 5))
        x[:, 4] = rng.choice([0.0, 0.5, 1.0], n)
        a = rng.normal(size=(n, 2))
        z = rng.uniform(-0.5, 1.5, (int(rng.integers(1, 12)), 5))  # some far from every point (shifted sums)
        z[:, 4] = rng.choice([0.0, 0.5, 1.0, 0.3], len(z))
        for cutoff in (True, False):
            kern = SourceKernel(x, a, h, cutoff=cutoff)
            for u, v in zip(kern.predict(z), reference.source_predict(x, a, h, z, cutoff)):
                assert np.array_equal(u, v)


@pytest.mark.parametrize("d, q", [(1, 1), (3, 2), (4, 3), (5, 1), (7, 2)])
def test_a_query_of_any_dimensions_is_the_same_bits(d: int, q: int):
    rng = np.random.default_rng(10 * d + q)
    for h in (0.02, 0.3):
        n = int(rng.integers(1, 700))
        x = rng.random((n, d))
        x[:, min(d - 1, 4)] = rng.choice([0.0, 0.5, 1.0], n)
        a, z = rng.normal(size=(n, q)), rng.uniform(-0.5, 1.5, (9, d))
        for cutoff in (True, False):
            for u, v in zip(SourceKernel(x, a, h, cutoff=cutoff).predict(z), reference.source_predict(x, a, h, z, cutoff)):
                assert u.shape == v.shape and np.array_equal(u, v)


def test_selection_probabilities_are_the_same_bits():
    rng = np.random.default_rng(4)
    ls = np.where(rng.random((50, 4)) < 0.2, -np.inf, rng.uniform(-900, 0, (50, 4)))
    ls[:, 2] = rng.uniform(-50, 0, 50)
    lw = np.log(rng.random(4))
    assert np.array_equal(selection_probabilities(lw, ls), reference.selection_probabilities(lw, ls))


def _sources():
    rng = np.random.default_rng(1)
    obs = lambda k: np.column_stack([rng.uniform(0, 3, (k, 3)), rng.uniform(0, 10, k), rng.choice([0, 0.5, 1], k)])
    return {"T": (obs(900), rng.normal(size=(900, 2))), "A": (obs(300), rng.normal(size=(300, 2))),
            "C": (np.zeros((0, 5)), np.zeros((0, 2)))}


@pytest.mark.parametrize("selection", [SourceSelection(), SourceSelection(4, 0.2), SourceSelection(0, 0.1),
                                       SourceSelection(3, greedy=True)], ids=["step", "segment", "run", "greedy"])
@pytest.mark.parametrize("lean", [False, True])
def test_a_drivers_step_is_the_same_bits(selection: SourceSelection, lean: bool):
    """DwlDriver.act in one compiled call (jit.drive) against the reference, for 7 robots over 40 steps."""
    cfg, src = PolicyConfig(bandwidth=0.05), _sources()
    lw = np.array([[0.0, -0.4, 0.0], [0.0, -np.inf, 0.0], [-np.inf, 0.1, 0.0]] * 2 + [[0.2, 0.0, 0.0]])
    obs = np.column_stack([np.random.default_rng(2).uniform(0, 3, (40, 7, 3)).reshape(-1, 3),
                           np.random.default_rng(3).uniform(0, 10, 280), np.tile([0.0, 0.5, 1.0, 0.5], 70)]).reshape(40, 7, 5)
    drv = DwlDriver(KernelPolicy(cfg, src), lw, [np.random.default_rng(i) for i in range(7)], selection, lean)
    ref = reference.ReferenceDriver(cfg, src, lw, [np.random.default_rng(i) for i in range(7)], selection, lean)
    for t in range(40):
        assert np.array_equal(drv.act(np.arange(7), t, obs[t], np.zeros((7, 4)), None), ref.act(t, obs[t]))
    assert all(np.array_equal(u, v) for u, v in zip(drv.chosen, np.array(ref.chosen).T))
    assert all(np.array_equal(u, v) for u, v in zip(drv.probs, np.array(ref.probs).transpose(1, 0, 2)))
    with pytest.raises(ValueError, match="no source"):
        DwlDriver(KernelPolicy(cfg, src), np.array([-np.inf, -np.inf, 0.0]),
                  [np.random.default_rng(0)]).act(np.arange(1), 0, obs[0, :1], None, None)


@pytest.mark.slow
def test_short_commands_do_not_import_numba():
    code = ("import sys\nfrom dwl_cli.cli import main\nsys.argv = ['dwl'] + sys.argv[1:]\ntry:\n    main()\n"
            "except SystemExit:\n    pass\nprint('numba' in sys.modules, 'dwl_cli.core.jit' in sys.modules, file=sys.stderr)")
    for args in (["--help"], ["info", "--store", str(ROOT / "no-such-store.h5")], ["info", "--help"]):
        r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT)
        assert r.stderr.split()[-2:] == ["False", "False"], (args, r.stderr)

