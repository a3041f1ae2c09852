"""The ``local`` rule: state-dependent trust log w_i(z) = eta m_i(z), over the steps t source i drove,
m_i(z) = (sum_t K(z, z_t) c_t + KAPPA ḡ_i) / (sum_t K(z, z_t) + KAPPA); c_t = 0 within BLAME_SECONDS
before a failure, else 1 - SPEED_CREDIT (1 - v_t / v_max); ḡ_i the mean credit; K Gaussian (TRUST_BANDWIDTH)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dwl_cli.core.rules.base import RuleInput
from dwl_cli.core.selection import SourceSelection

BLAME_SECONDS = 2.0
"""A failure is blamed on the steps of the last this many seconds before it."""
SPEED_CREDIT = 0.1
"""How much of a safe step's credit its speed decides (the rest: that no failure followed it)."""
TRUST_BANDWIDTH = 0.2
"""The trust kernel's bandwidth on observations scaled to [0, 1]."""
KAPPA = 1.0
"""The prior's weight, in points at distance 0."""
PRIOR = 0.5
"""The mean credit before any step."""
SEGMENT = SourceSelection(hold=1, gamma=0.1)
"""The rule's default selection: a source drawn at every step, gamma 0.1."""


def step_credits(speed: np.ndarray, failed: bool, dt: float, v_max: float) -> np.ndarray:
    """c (k,) in [0, 1] of a run's steps at speeds (k,); ``failed``: the run left the track at its end."""
    v = np.clip(np.asarray(speed, dtype=float) / v_max, 0.0, 1.0)
    c = 1.0 - SPEED_CREDIT * (1.0 - v)
    if failed:
        c[max(0, len(c) - int(round(BLAME_SECONDS / dt))):] = 0.0
    return c


def credit_sums(chosen: np.ndarray, credits: np.ndarray, names: Sequence[str]) -> tuple[tuple[str, float, int], ...]:
    """Per source that drove a step: (name, sum of its steps' credits, its steps)."""
    chosen = np.asarray(chosen, dtype=np.int64)
    out = []
    for i, n in enumerate(names):
        mine = chosen == i
        if mine.any():
            out.append((n, float(np.sum(credits[mine])), int(mine.sum())))
    return tuple(out)


def mean_credits(names: Sequence[str], history: Sequence[Sequence[tuple[str, float, int]]]) -> np.ndarray:
    """ḡ (m,): each source's mean credit over the runs' ``(name, sum, steps)``; an untried source: the mean of all."""
    total = {n: [0.0, 0] for n in names}
    for sums in history:
        for n, s, k in sums:
            if n in total:
                total[n][0] += s
                total[n][1] += k
    steps = sum(v[1] for v in total.values())
    overall = sum(v[0] for v in total.values()) / steps if steps else PRIOR
    return np.array([v[0] / v[1] if v[1] else overall for v in total.values()])


class Local:
    """log w_i = eta * ḡ_i, the global part of the trust, from the runs' credits; any selection."""

    name = "local"
    summary = "trust by state: log w_i(z) = eta x kernel mean over z of the credits of the steps i drove"
    eta = 300.0
    selection = SEGMENT
    per_run = False
    by_state = True

    def update(self, log_weights: np.ndarray, run: RuleInput) -> np.ndarray:
        lw = np.array(log_weights, dtype=float)
        if not len(run.chosen):
            return lw
        g = mean_credits(run.names, [*(o.credit for o in run.history), run.credit])
        live = np.isfinite(lw)
        lw[live] = run.eta * g[live]
        return lw


RULE = Local()


@dataclass(frozen=True)
class PlaceTrust:
    """The ``local`` rule's trust: per source the scaled observations (n_i, 5) and credits (n_i,) of its steps."""

    points: tuple[np.ndarray, ...]
    credits: tuple[np.ndarray, ...]
    mean: np.ndarray
    eta: float
    bandwidth: float = TRUST_BANDWIDTH
    kappa: float = KAPPA

    def log_weights(self, z: np.ndarray) -> np.ndarray:
        """(B, m) float64: eta * m_i(z) at scaled observations z (B, 5)."""
        z = np.atleast_2d(np.asarray(z, dtype=float))
        out = np.empty((len(z), len(self.mean)))
        c = -0.5 / (self.bandwidth * self.bandwidth)
        for i, (x, cr) in enumerate(zip(self.points, self.credits)):
            if not len(x):
                out[:, i] = self.mean[i]
                continue
            d2 = (z * z).sum(axis=1)[:, None] + (x * x).sum(axis=1)[None, :] - 2.0 * (z @ x.T)
            w = np.exp(c * np.maximum(d2, 0.0))
            out[:, i] = (w @ cr + self.kappa * self.mean[i]) / (w.sum(axis=1) + self.kappa)
        return self.eta * out


def place_trust(names: Sequence[str], steps: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], eta: float,
                bandwidth: float | None = None, kappa: float | None = None) -> PlaceTrust:
    """The trust after practice runs ``steps``: per run (scaled obs (k, 5), chosen (k,), credits (k,))."""
    bandwidth = TRUST_BANDWIDTH if bandwidth is None else bandwidth
    kappa = KAPPA if kappa is None else kappa
    m = len(names)
    pts: list[list[np.ndarray]] = [[] for _ in range(m)]
    crs: list[list[np.ndarray]] = [[] for _ in range(m)]
    sums = []
    for z, chosen, c in steps:
        chosen = np.asarray(chosen, dtype=np.int64)
        for i in range(m):
            mine = chosen == i
            if mine.any():
                pts[i].append(np.asarray(z)[mine])
                crs[i].append(np.asarray(c)[mine])
        sums.append(credit_sums(chosen, np.asarray(c), names))
    cat = lambda parts, shape: np.concatenate(parts) if parts else np.zeros(shape)  # noqa: E731
    return PlaceTrust(tuple(cat(p, (0, 5)) for p in pts), tuple(cat(c, (0,)) for c in crs),
                      mean_credits(names, sums), float(eta), float(bandwidth), float(kappa))
