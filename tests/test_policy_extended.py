"""KernelPolicy.extended: new points appended to a policy give every array of a policy built from all of them."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dwl_cli.core import policy as policy_module
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.policy import KernelPolicy

CFG = PolicyConfig(bandwidth=0.01)
ARRAYS = ("_offsets", "_x_all", "_a_all", "_cols_all", "_flags_all", "_params", "_cuts", "_grids", "_starts_all")


def assert_same(got: KernelPolicy, want: KernelPolicy) -> None:
    """Bit for bit: the names, every side-by-side array and each source's kernel numbers."""
    assert got.names == want.names and got.sizes == want.sizes
    for name in ARRAYS:
        u, v = getattr(got, name), getattr(want, name)
        assert u.dtype == v.dtype and u.shape == v.shape and u.tobytes() == v.tobytes(), name
    for k, w in zip(got._kernels, want._kernels):
        assert (k is None) == (w is None)
        if k is not None:
            assert k._params().tobytes() == w._params().tobytes() and k._cut == w._cut
            assert k.index_share == w.index_share and k.indexed == w.indexed


@st.composite
def points(draw, n_max: int = 60):
    """obs (k, 5) within the config's box, its flag column from few values (ties), act (k, 2)."""
    k = draw(st.integers(0, n_max))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(CFG.obs_low), np.asarray(CFG.obs_high)
    obs = lo + rng.random((k, 5)) * (hi - lo)
    if draw(st.booleans()):  # clustered: a grid index has cells to skip
        obs[:, :4] = lo[:4] + (hi - lo)[:4] * rng.choice([0.1, 0.5, 0.9], (k, 4))
    obs[:, 4] = rng.choice(np.linspace(lo[4], hi[4], draw(st.integers(1, 4))), k)
    return obs, rng.normal(size=(k, 2))


@st.composite
def growth(draw):
    """Existing sources (some empty) and new points for some of them and for new ones."""
    names = ["T", "C", "A", "E"][: draw(st.integers(1, 4))]
    before = {n: draw(points()) for n in names}
    new = {}
    for n in draw(st.permutations(names + ["N1", "N2"])):
        if draw(st.booleans()):
            new[n] = draw(points(30))
    return before, new


def joined(before: dict, new: dict) -> dict:
    out = {n: (np.concatenate([o, new[n][0]]), np.concatenate([a, new[n][1]])) if n in new else (o, a)
           for n, (o, a) in before.items()}
    out.update({n: v for n, v in new.items() if n not in before})
    return out


@pytest.mark.slow
@pytest.mark.parametrize("forced", [False, True])
@settings(max_examples=60, deadline=None)
@given(case=growth(), bandwidth=st.sampled_from([0.01, 0.05, 0.5]))
def test_an_extended_policy_is_the_policy_of_all_its_points(forced, case, bandwidth):
    """Random existing and new points (ties in the flag, empty and new sources); the grid index forced on too."""
    before, new = case
    cfg = CFG.model_copy(update={"bandwidth": bandwidth})
    with pytest.MonkeyPatch.context() as mp:
        if forced:  # the rule takes any index of more than one cell
            mp.setattr(policy_module, "INDEX_MAX_SHARE", 2.0)
        got = KernelPolicy(cfg, before).extended(new)
        want = KernelPolicy(cfg, joined(before, new))
    assert_same(got, want)


def test_extending_twice_and_predictions():
    """Two extensions in turn give the full build's arrays and predictions."""
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(CFG.obs_low), np.asarray(CFG.obs_high)

    def obs(k):
        o = lo + rng.random((k, 5)) * (hi - lo)
        o[:, 4] = rng.choice([lo[4], hi[4]], k)
        return o

    src = {"T": (obs(3000), rng.normal(size=(3000, 2))), "C": (np.zeros((0, 5)), np.zeros((0, 2)))}
    first = {"C": (obs(200), rng.normal(size=(200, 2))), "A": (obs(50), rng.normal(size=(50, 2)))}
    second = {"A": (obs(70), rng.normal(size=(70, 2))), "C": (obs(1), rng.normal(size=(1, 2)))}
    got = KernelPolicy(CFG, src).extended(first).extended(second)
    want = KernelPolicy(CFG, joined(joined(src, first), second))
    assert_same(got, want)
    q = obs(20)
    p, r = got.predict(q), want.predict(q)
    assert p.act.tobytes() == r.act.tobytes() and p.log_support.tobytes() == r.log_support.tobytes()


def test_extending_refuses_points_of_other_dimensions():
    pol = KernelPolicy(CFG, {"T": (np.full((3, 5), 0.5), np.zeros((3, 2)))})
    with pytest.raises(ValueError):
        pol.extended({"T": (np.zeros((2, 4)), np.zeros((2, 2)))})
