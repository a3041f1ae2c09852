"""How a store's weights were last set (its last practice run or a saved relearning), from the store alone.

Apart from :mod:`dwl_cli.app.common` so that `dwl info` reads it without importing the experiments,
the policy and the simulator (start-up time); :mod:`dwl_cli.app.common` re-exports it.
"""

from __future__ import annotations

from dwl_cli import store


def last_learning(snap: store.Snapshot) -> dict | None:
    """How the store's weights were last set: by its last practice run (rule, eta, select, gamma from the
    run's record) or by a later `relearn-weights --save`; None if neither happened.  ``from`` says which.
    The runs and the relearn records are read from one snapshot of the store."""
    best = None
    practised = [r for r in snap.summary().runs if r.kind == "practice"]
    if practised:
        r = practised[-1]
        best = {"from": f"practice run {r.run_id}", "after_run": r.run_id, "rule": r.extra.get("rule"),
                "eta": r.extra.get("eta"), "select": r.extra.get("select") or "step", "gamma": r.extra.get("gamma")}
    for i, rec in enumerate(snap.records("relearn"), start=1):
        if rec.get("saved") and rec.get("after_run", -1) >= (best["after_run"] if best else -1):
            best = {"from": f"relearn record {i} (saved)", "after_run": rec["after_run"], "rule": rec.get("rule"),
                    "eta": repr(rec.get("eta")), "select": rec.get("select") or "step", "gamma": repr(rec.get("gamma", 0.0))}
    return best
