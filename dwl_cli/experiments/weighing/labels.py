"""``sirius``: fixed class weights from the interaction labels (Liu, Nasiriany, Zhang, Bao & Zhu, "Robot
Learning on the Job: Human-in-the-Loop Autonomy and Learning During Deployment", RSS 2023).

Sirius trains weighted behaviour cloning on four classes of samples -- human demonstrations, robot
rollouts, human interventions and the robot's pre-intervention samples -- reweighted so that each class
takes a fixed share of the weighted data (the authors' code, ``WeightedDataset._sirius_reweight`` of
github.com/UT-Austin-RPL/sirius): with r_c = n_c / N each class's share of the samples,

    rho_intervention = 0.5,   rho_pre-intervention = 0.002,   rho_demo = r_demo,
    rho_rollout = 1 - rho_intervention - rho_demo - rho_pre-intervention,
    per-sample weight of class c:  w_c = rho_c / r_c.

**Adapted to dwl.**  The classes are the sources' kinds (DESIGN section 2): ``teacher`` -> demonstration,
``confirmation`` (the robot's own executed actions, approved) -> rollout, ``advice`` (the teacher's
correction of what the robot did) -> intervention.  dwl keeps no pre-intervention samples (an advised
stretch is stored corrected), so that class is absent.  A class absent from the store takes no share
(its rho is 0), the rollout class takes what remains (at least 0), and the shares are renormalised to
sum to 1; without interventions this is plain BC (``proportional``).  Within a class every sample has
the same weight, so a source's DWL weight is its class's share times its share of the class's points
(:func:`~dwl_cli.experiments.weighing.base.shares`: a source weight is a share of the weighted loss).  The
constants 0.5 and 0.002 are the paper's code's; nothing here was chosen by looking at results.

Needs: the sources' kinds (T/C/A labels).  No evaluation runs.  Where every source has one kind (the
``teachers`` and ``corrupted`` scenarios) it cannot tell them apart and equals ``proportional``.
"""

from __future__ import annotations

import numpy as np

from dwl_cli.experiments.weighing.base import Method, Needs, Weighing, WeighInput

CLASS_OF_KIND = {"teacher": "demo", "confirmation": "rollout", "advice": "intervention"}
"""dwl's source kinds as Sirius's sample classes."""
INTERVENTION_SHARE = 0.5
PRE_INTERVENTION_SHARE = 0.002
"""Sirius's fixed shares (the authors' code)."""


def class_shares(counts: dict[str, int]) -> dict[str, float]:
    """Each present class's share rho_c of the weighted data, summing to 1 (module docstring); ``counts``:
    points per class (demo, rollout, intervention, pre-intervention), a class with 0 points is absent."""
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
    """W_i = rho_class(i) * n_i / n_class(i); the classes, their shares and per-sample weights in ``detail``."""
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
