"""``sirius``: fixed class shares from the T/C/A labels (Sirius, Liu et al., RSS 2023): teacher -> demo,
confirmation -> rollout, advice -> intervention; intervention 0.5, demo its share of the points, rollout the
rest; a source's weight is its class's share times its share of the class's points."""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Needs, Weighing, WeighInput

CLASS_OF_KIND = {"teacher": "demo", "confirmation": "rollout", "advice": "intervention"}
"""dwl's source kinds as Sirius's sample classes."""
INTERVENTION_SHARE = 0.5
PRE_INTERVENTION_SHARE = 0.002
"""Sirius's fixed shares (the authors' code)."""


def class_shares(counts: dict[str, int]) -> dict[str, float]:
    """Each present class's share, summing to 1, from ``counts`` (points per class)."""
    total = sum(counts.values())
    present = {c for c, n in counts.items() if n > 0}
    rho = {}
    if "intervention" in present:
        rho["intervention"] = INTERVENTION_SHARE
    if "pre-intervention" in present:
        rho["pre-intervention"] = PRE_INTERVENTION_SHARE
    if "demo" in present:
        rho["demo"] = counts["demo"] / total
    if "rollout" in present:
        rho["rollout"] = max(0.0, 1.0 - sum(rho.values()))
    s = sum(rho.values())
    return {c: v / s for c, v in rho.items()} if s > 0 else {c: 1.0 / len(present) for c in present}


def sirius(inp: WeighInput) -> Weighing:
    cls = {s: CLASS_OF_KIND.get(inp.sources[s].kind, "demo") for s in inp.names}
    counts: dict[str, int] = {}
    for s in inp.names:
        counts[cls[s]] = counts.get(cls[s], 0) + inp.sources[s].n
    rho = class_shares(counts)
    total = sum(counts.values())
    w = np.array([rho[cls[s]] * inp.sources[s].n / counts[cls[s]] for s in inp.names])
    per_sample = {c: rho[c] / (counts[c] / total) for c in rho}
    return Weighing(w / w.sum(), {"class": cls, "class_points": counts, "class_share": rho,
                                  "sample_weight": per_sample})


SIRIUS = Method("sirius", "labels", "fixed class shares from the T/C/A labels (Sirius, RSS 2023)", sirius,
                Needs(labels=True))
