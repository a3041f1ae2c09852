"""The compiled loops (dwl_cli.core.jit) against their numpy twins: the same bits, step by step and run by run.

Per step on random states and observations (every shipped track, far off the track too), per query on
random sources (cut-off, dense, far from every point), and on whole episodes through the user-facing
switch ``DWL_NUMBA=0`` in a fresh process.  Also: the weights' exponential against numpy's, and that
nothing that starts fast imports numba.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dwl_cli.core import compiled, sim
from dwl_cli.core.kernel_math import UNDERFLOW, exp_weights
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import DwlDriver, KernelPolicy, SourceKernel
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_track, shipped_names

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("progress", "lateral", "offset", "tangent", "piece")
pytestmark = pytest.mark.skipif(compiled.kernels() is None, reason="numba is not importable (or DWL_NUMBA=0)")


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
    got, want = track.locate(x, y), track._locate_numpy(x, y)
    for f in FIELDS:
        assert np.array_equal(getattr(got, f), getattr(want, f)), f
    angle = rng.uniform(-7, 7, (n, 3))
    for a, b in zip(track.cast(x, y, angle, 3.0), track._cast_numpy(x, y, angle, 3.0)):
        assert np.array_equal(a, b)
    assert np.array_equal(sim.observe(track, robot, state, noise[:, 2:]), sim._observe_numpy(track, robot, state, noise[:, 2:]))
    got, want = sim.step(track, robot, state, action, noise[:, :2]), sim._step_numpy(track, robot, state, action, noise[:, :2])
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
            for u, v in zip(kern.predict(z), kern._predict_numpy(z)):
                assert np.array_equal(u, v)


def _policy(h: float) -> KernelPolicy:
    rng = np.random.default_rng(1)
    obs = lambda k: np.column_stack([rng.uniform(0, 3, (k, 3)), rng.uniform(0, 10, k), rng.choice([0, 0.5, 1], k)])
    return KernelPolicy(PolicyConfig(bandwidth=h), {"T": (obs(900), rng.normal(size=(900, 2))),
                                                    "A": (obs(300), rng.normal(size=(300, 2))),
                                                    "C": (np.zeros((0, 5)), np.zeros((0, 2)))})


@pytest.mark.parametrize("selection", [SourceSelection(), SourceSelection(4, 0.2), SourceSelection(0, 0.1)],
                         ids=["step", "segment", "run"])
@pytest.mark.parametrize("lean", [False, True])
def test_a_drivers_step_is_the_same_bits(monkeypatch, selection: SourceSelection, lean: bool):
    """DwlDriver.act in one compiled call (jit.drive) against its numpy path, for 7 robots over 40 steps."""
    pol = _policy(0.05)
    lw = np.array([[0.0, -0.4, 0.0], [0.0, -np.inf, 0.0], [-np.inf, 0.1, 0.0]] * 2 + [[0.2, 0.0, 0.0]])
    obs = np.column_stack([np.random.default_rng(2).uniform(0, 3, (40, 7, 3)).reshape(-1, 3),
                           np.random.default_rng(3).uniform(0, 10, 280), np.tile([0.0, 0.5, 1.0, 0.5], 70)]).reshape(40, 7, 5)
    runs = []
    for twin in (False, True):
        if twin:
            monkeypatch.setattr(compiled, "kernels", lambda: None)
        drv = DwlDriver(pol, lw, [np.random.default_rng(i) for i in range(7)], selection, lean)
        acts = [drv.act(np.arange(7), t, obs[t], np.zeros((7, 4)), None) for t in range(40)]
        runs.append((acts, drv.chosen, drv.probs))
    for u, v in zip(*runs):
        assert all(np.array_equal(a, b) for a, b in zip(u, v))
    with pytest.raises(ValueError, match="no source"):
        DwlDriver(pol, np.array([-np.inf, -np.inf, 0.0]), [np.random.default_rng(0)]).act(np.arange(1), 0, obs[0, :1], None, None)


EPISODES = """
import hashlib, sys, numpy as np
from dwl_cli.core import compiled
from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.policy import KernelPolicy
from dwl_cli.core.rollout import Batch, execute_batches
from dwl_cli.core.selection import SourceSelection
from dwl_cli.core.teachers import demonstrate_scripted
from dwl_cli.core.track import Track
from dwl_cli.files.loaders import load_profile, load_track
digest = hashlib.sha256()
for name in ("paper", "chicane"):
    track, robot = Track(load_track(name)), RobotConfig(time_limit=12.0)
    demos = demonstrate_scripted(load_profile("novice"), track, robot, 3, range(2))
    for d in demos:
        digest.update(d.episode.obs.tobytes() + d.episode.act.tobytes())
    src = {"T": (demos[0].episode.obs, demos[0].episode.act), "A": (demos[1].episode.obs[::2], 0.9 * demos[1].episode.act[::2])}
    for h in (0.0126, 0.15):
        pol = KernelPolicy(PolicyConfig(bandwidth=h), src)
        for runs in execute_batches([Batch(pol, np.array([0.0, -0.3]), 7, range(3)),
                                     Batch(pol, np.zeros(2), 8, range(2), selection=SourceSelection(5, 0.2))], track, robot):
            for ex in runs:
                ep = ex.episode
                for arr in (ep.obs, ep.act, ep.pose, ep.speed, ep.progress, ex.chosen, ex.p, np.array([ep.reward])):
                    digest.update(np.ascontiguousarray(arr).tobytes())
print(compiled.kernels() is None, "numba" in sys.modules, digest.hexdigest())
"""


@pytest.mark.slow
def test_whole_episodes_are_the_same_bits_with_dwl_numba_0():
    """Demonstrations and learner runs (two tracks, two bandwidths, two selections) in a process with the
    compiled loops and one with DWL_NUMBA=0: the same digest of every array; the second never imports numba."""
    out = []
    for env in ({}, {compiled.ENV: "0"}):
        r = subprocess.run([sys.executable, "-c", EPISODES], capture_output=True, text=True, cwd=ROOT,
                           env={**os.environ, **env}, check=True)
        out.append(r.stdout.split())
    assert out[0][:2] == ["False", "True"] and out[1][:2] == ["True", "False"]
    assert out[0][2] == out[1][2]


@pytest.mark.slow
def test_short_commands_do_not_import_numba():
    code = ("import sys\nfrom dwl_cli.cli import main\nsys.argv = ['dwl'] + sys.argv[1:]\ntry:\n    main()\n"
            "except SystemExit:\n    pass\nprint('numba' in sys.modules, 'dwl_cli.core.jit' in sys.modules, file=sys.stderr)")
    for args in (["--help"], ["info", "--store", str(ROOT / "no-such-store.h5")], ["info", "--help"]):
        r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT)
        assert r.stderr.split()[-2:] == ["False", "False"], (args, r.stderr)

