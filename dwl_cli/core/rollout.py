"""Lockstep execution of DWL policies: several policies' runs stepped together in one simulation; a run
gives the same numbers whatever its batch (its generators come from (seed, namespace, run index))."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dwl_cli.core.domain import Domain
from dwl_cli.core.policy import DwlDriver, GroupedDriver, KernelPolicy
from dwl_cli.core.progress import Progress, scaled
from dwl_cli.core.selection import STEP, SourceSelection
from dwl_cli.core.sim import run_generators
from dwl_cli.core.types import Episode


@dataclass(frozen=True)
class Execution:
    """A learner execution: the episode, chosen (k,) int16, p (k, m) p(z_t), q (k, m) the draw's probabilities."""

    episode: Episode
    chosen: np.ndarray
    p: np.ndarray
    run_index: int
    q: np.ndarray | None = None

    @property
    def driver(self) -> int:
        """The source that chose step 0 (under run selection, the one that drove the whole run); -1 for no step."""
        return int(self.chosen[0]) if len(self.chosen) else -1


@dataclass(frozen=True)
class Batch:
    """One policy's runs: log_weights (m,) or (b, m) over ``policy.names``; run i draws from (seed, namespace, i)."""

    policy: KernelPolicy
    log_weights: np.ndarray
    seed: int
    run_indices: Sequence[int]
    namespace: int = 0
    selection: SourceSelection = STEP
    lean: bool = False  # p(z_t) computed only where a source is drawn (see DwlDriver): the same runs, cheaper
    trust: object = None
    """State-dependent log-weights (``PlaceTrust.log_weights(z)``, :mod:`dwl_cli.core.rules.local`) used instead of
    ``log_weights`` where a source has data: one for every run, or a sequence of one per run (None: none)."""

    def trusts(self, js: Sequence[int]) -> list | None:
        if self.trust is None:
            return None
        if isinstance(self.trust, (list, tuple)):
            return [self.trust[j] for j in js]
        return [self.trust] * len(js)


MAX_LOCKSTEP = 1024
"""The most runs stepped together in one simulation.  More are stepped in consecutive groups of this many
(a run's numbers do not depend on its group), so that the simulator's and the drivers' records of the steps
in flight stay bounded however many runs a command executes."""


def execute_batches(batches: Sequence[Batch], domain: Domain,
                    progress: Progress | None = None) -> list[list[Execution]]:
    """Every batch's runs stepped together in ``domain`` (in groups of :data:`MAX_LOCKSTEP`): per batch, its
    executions."""
    rows = [(k, j) for k, bt in enumerate(batches) for j in range(len(bt.run_indices))]
    out: list[list[Execution]] = [[] for _ in batches]
    for g in range(0, len(rows), MAX_LOCKSTEP):
        group_progress = scaled(progress, g, min(MAX_LOCKSTEP, len(rows) - g), len(rows))
        parts: dict[int, list[int]] = {}  # batch -> its runs (positions in run_indices) in this group
        for k, j in rows[g : g + MAX_LOCKSTEP]:
            parts.setdefault(k, []).append(j)
        drivers, sim_rngs = [], []
        for k, js in parts.items():
            bt = batches[k]
            gens = [run_generators(bt.seed, bt.run_indices[j], bt.namespace) for j in js]
            lw = np.asarray(bt.log_weights, dtype=float)
            if lw.ndim == 2 and len(lw) == len(bt.run_indices):  # one row per run: this group's rows
                lw = lw[js[0] : js[-1] + 1]
            drivers.append(DwlDriver(bt.policy, lw, [x[1] for x in gens], bt.selection, bt.lean, bt.trusts(js)))
            sim_rngs += [x[0] for x in gens]
        driver = drivers[0] if len(drivers) == 1 else GroupedDriver(drivers)
        episodes = domain.run(driver, sim_rngs, progress=group_progress)
        start = 0
        for (k, js), drv in zip(parts.items(), drivers):
            mine = episodes[start : start + len(js)]
            indices = [batches[k].run_indices[j] for j in js]
            sel = batches[k].selection
            probs = drv.probs
            qs = probs if sel.hold == 1 and sel.gamma == 0 else drv.decision_probs  # per step, q is p: not copied
            out[k] += [Execution(ep, c, p, i, q) for ep, c, p, i, q in zip(mine, drv.chosen, probs, indices, qs)]
            start += len(js)
    return out


def execute(
    policy: KernelPolicy,
    log_weights: np.ndarray,
    domain: Domain,
    seed: int,
    run_indices: Sequence[int],
    namespace: int = 0,
    selection: SourceSelection = STEP,
) -> list[Execution]:
    """One batch: the policy executed in ``domain`` once per run index; log_weights (m,) or (B, m), -inf never chosen."""
    return execute_batches([Batch(policy, log_weights, seed, run_indices, namespace, selection)], domain)[0]
