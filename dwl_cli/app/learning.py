"""How a store's weights were last set; apart from :mod:`dwl_cli.app.common` for `dwl info`'s start-up time."""

from __future__ import annotations

from dwl_cli import store


def last_learning(snap: store.Snapshot) -> dict | None:
    """Rule, eta, select and gamma of the store's last practice run or later saved relearning (``from`` says
    which); None if neither happened."""
    best = None
    practised = [r for r in snap.summary().runs if r.kind == "practice"]
    if practised:
        r = practised[-1]
        best = {"from": f"practice run {r.run_id}", "after_run": r.run_id, "rule": r.extra.get("rule"),
                "eta": r.extra.get("eta"), "select": r.extra.get("select") or "step", "gamma": r.extra.get("gamma")}
    for i, kind, rec in snap.numbered():
        if kind == "relearn" and rec.get("saved") and rec.get("after_run", -1) >= (best["after_run"] if best else -1):
            best = {"from": f"relearn record {i} (saved)", "after_run": rec["after_run"], "rule": rec.get("rule"),
                    "eta": repr(rec.get("eta")), "select": rec.get("select") or "step", "gamma": repr(rec.get("gamma", 0.0))}
    return best
