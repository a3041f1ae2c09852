"""Experts of known quality for standard Gymnasium envs, and sources graded from them.

* :func:`lunar_lander`: Gymnasium's own heuristic for ``LunarLanderContinuous-v3`` (needs box2d).
* :func:`pendulum`: an energy-pumping swing-up and a PD balance for ``Pendulum-v1``.
* :func:`inverted_pendulum`: a PD controller on the pole and cart for ``InvertedPendulum-v5`` (MuJoCo).

Each is a plain function obs (d,) -> action (q,).  :class:`Graded` makes a worse source from one (Gaussian
action noise, a lag, corrupted blocks of random actions); :class:`GradedDriver` drives a batch with it, each
episode's actions a function of its own observations and its own Generator only."""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable, Sequence

import numpy as np

from dwl_cli.core.sim import run_generators
from dwl_cli.core.types import Episode
from dwl_cli.envs.gym_domain import GymDomain

Expert = Callable[[np.ndarray], np.ndarray]

_CONTINUOUS = SimpleNamespace(unwrapped=SimpleNamespace(continuous=True))  # all the heuristic reads of its env


def lunar_lander(obs: np.ndarray) -> np.ndarray:
    """Gymnasium's ``heuristic`` for the continuous lander: obs (8,) -> (main, lateral) engine (2,) in [-1, 1]."""
    # lazy: start-up time, and it needs box2d (the extra envs)
    from gymnasium.envs.box2d.lunar_lander import heuristic

    return np.asarray(heuristic(_CONTINUOUS, obs), dtype=float)


PENDULUM_ENERGY = 15.0
"""Pendulum-v1's 0.5·θ'² + (3g/2l)·cos θ at rest upright (g = 10, l = 1): the energy the swing-up pumps to."""


def pendulum(obs: np.ndarray) -> np.ndarray:
    """Pendulum-v1: obs (cos θ, sin θ, θ') -> torque (1,) in [-2, 2].  Near the top (cos θ > 0.85) a PD on θ;
    elsewhere torque along θ' in proportion to the energy still missing."""
    c, s, w = (float(x) for x in obs[:3])
    theta = math.atan2(s, c)
    if c > 0.85:
        u = -10.0 * theta - 2.0 * w
    else:
        missing = PENDULUM_ENERGY - (0.5 * w * w + 15.0 * c)
        u = 2.0 * math.copysign(1.0, w if w != 0 else 1.0) * min(1.0, 0.5 * missing)
    return np.array([min(2.0, max(-2.0, u))])


INVERTED_PENDULUM_GAINS = (1.0, 12.0, 1.5, 1.5)
"""The PD gains on InvertedPendulum-v5's (cart x, pole angle, cart x', pole angle')."""


def inverted_pendulum(obs: np.ndarray) -> np.ndarray:
    """InvertedPendulum-v5: obs (x, θ, x', θ') -> force (1,) in [-3, 3], pushing the cart under the pole."""
    u = float(np.dot(INVERTED_PENDULUM_GAINS, np.asarray(obs[:4], dtype=float)))
    return np.array([min(3.0, max(-3.0, u))])


EXPERTS: dict[str, Expert] = {"LunarLanderContinuous-v3": lunar_lander, "Pendulum-v1": pendulum,
                              "InvertedPendulum-v5": inverted_pendulum}


@dataclass(frozen=True)
class Graded:
    """A source graded from ``expert``: it acts on the observation ``lag`` steps back (the first one until
    then), adds N(0, noise²) per action dimension, and in a fraction ``corrupt`` of blocks of ``block`` steps
    acts uniformly at random in [low, high] (q,)."""

    expert: Expert
    low: np.ndarray
    high: np.ndarray
    noise: float = 0.0
    lag: int = 0
    corrupt: float = 0.0
    block: int = 10

    def blocks(self, gen: np.random.Generator, steps: int) -> np.ndarray:
        """Which of an episode's ceil(steps / block) blocks are corrupted (bool), its Generator's first draws."""
        return gen.random(-(-steps // self.block)) < self.corrupt

    def act(self, seen: Sequence[np.ndarray], corrupted: np.ndarray, gen: np.random.Generator) -> np.ndarray:
        """The action (q,) at step t = len(seen) - 1, from the episode's observations so far and its Generator
        (every step draws q normals and q uniforms, used or not)."""
        t = len(seen) - 1
        a = np.asarray(self.expert(seen[max(0, t - self.lag)]), dtype=float)
        shake = gen.standard_normal(a.shape)
        wild = gen.uniform(self.low, self.high)
        if corrupted[t // self.block]:
            return wild
        return a + self.noise * shake


class GradedDriver:
    """A driver of B episodes with a :class:`Graded` source, episode b drawing only from ``gens[b]``."""

    def __init__(self, source: Graded, gens: Sequence[np.random.Generator], max_steps: int) -> None:
        self.source, self.gens = source, list(gens)
        self.seen: list[list[np.ndarray]] = [[] for _ in self.gens]
        self.corrupted = [source.blocks(g, max_steps) for g in self.gens]

    def act(self, rows: np.ndarray, t: int, obs: np.ndarray, state: object, loc: object) -> np.ndarray:
        """Actions (b, q) of the active rows (b,) from their observations (b, d)."""
        out = []
        for i, b in enumerate(rows):
            self.seen[b].append(np.array(obs[i], dtype=float))
            out.append(self.source.act(self.seen[b], self.corrupted[b], self.gens[b]))
        return np.array(out, dtype=float)


def graded_runs(domain: GymDomain, source: Graded, seed: int, run_indices: Sequence[int],
                namespace: int = 0) -> tuple[list[Episode], np.ndarray]:
    """The episodes of ``source`` in ``domain``, run i with dwl's generators of (seed, namespace, i), and their
    returns (B,)."""
    gens = [run_generators(seed, i, namespace) for i in run_indices]
    driver = GradedDriver(source, [g[1] for g in gens], domain.max_steps)
    episodes = domain.run(driver, [g[0] for g in gens])
    return episodes, np.array([e.ret for e in episodes], dtype=float)


def graded(domain: GymDomain, expert: Expert, noise: float = 0.0, lag: int = 0, corrupt: float = 0.0) -> Graded:
    """A :class:`Graded` source of ``expert`` with the domain's action bounds."""
    return Graded(expert, domain.action.low, domain.action.high, noise, lag, corrupt)
