"""`dwl info`: a store's summary as plain data (track, policy, sources with points and weights, runs, weights records)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dwl_cli import store
from dwl_cli.app.learning import last_learning  # not from app.common: start-up time
from dwl_cli.app.settings import InfoSettings
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.spaces import box_scale
from dwl_cli.store.schema import WEIGHTS_RECORD


def _window(w: str | int) -> str:
    return "leave-one-run-out" if w == "run" else f"+-{w} step" + ("s" if w != 1 else "")


def selection(policy: PolicyConfig) -> dict:
    """How the store's h was chosen: method, and for "cv" the grid, the CV minimum, the windows, each
    source's argmin; ``text`` says it in one line (method "not recorded" for a config made in code)."""
    sel = policy.selection
    if sel is None:
        return {"method": "not recorded", "text": "not recorded"}
    if sel.method == "fixed":
        return {"method": "fixed", "text": "fixed (--bandwidth)"}
    windows = sorted({_window(c.window) for c in sel.sources.values()})
    cv_min = min(sel.curve)
    per = {name: {"argmin": c.argmin, "window": _window(c.window), "points": c.points, "curve": list(c.curve)}
           for name, c in sel.sources.items()}
    text = (f"auto: CV over {len(sel.grid)} values in [{min(sel.grid):.3g}, {max(sel.grid):.3g}], "
            f"{' / '.join(windows)}, {sel.points} points, CV minimum {cv_min:.4g}; per-source argmin "
            + ", ".join(f"{n} {c.argmin:.4g}" for n, c in sel.sources.items()))
    best = sel.grid[sel.curve.index(cv_min)]
    edge = "lower" if best == min(sel.grid) else "upper" if best == max(sel.grid) else None
    if edge is not None:
        text += (f"; h {best:.3g} is the grid's {edge} edge: the CV minimum may lie {'below' if edge == 'lower' else 'above'}"
                 " it (give --bandwidth to choose another)")
    return {"method": "cv", "text": text, "edge": edge, "grid": list(sel.grid), "curve": list(sel.curve), "cv_min": cv_min,
            "points": sel.points, "windows": windows, "sources": per}


def info(path: Path, settings: InfoSettings | None = None, /) -> dict:
    """A summary of the store, read from one snapshot: track, robot, policy, sources with point counts and
    weights (``weight``: normalized, :attr:`~dwl_cli.core.types.StoreSummary.weights`), runs."""
    del settings  # `dwl info` has no options
    with store.snapshot(path) as snap:
        return _info(snap)


def _info(snap: store.Snapshot) -> dict:
    s, path = snap.summary(), snap.path
    weights = s.weights.values()
    by_kind: dict[str, int] = {}
    for r in s.runs:
        by_kind[r.kind] = by_kind.get(r.kind, 0) + 1
    total = sum(src.n_points for src in s.sources) or 1
    return {
        "store": str(path),
        "schema_version": s.schema_version,
        "dwl_version": s.dwl_version,
        "written_by": s.written_by or s.dwl_version,
        "created": s.created,
        "track": None if s.track is None else {"name": s.track.name, "length_m": round(s.track.length, 6),
                                               "width_m": s.track.width},
        **({} if s.track is not None else {"env": env(snap)}),
        "policy": {"bandwidth": s.policy.bandwidth, "selection": selection(s.policy)},
        "sources": [
            {
                "name": src.name,
                "kind": src.kind,
                "points": src.n_points,
                "share": src.n_points / total,
                "log_weight": src.log_weight,
                "weight": float(w),
                "introduced_run": src.introduced_run,
                "description": src.description,
            }
            for src, w in zip(s.sources, weights)
        ],
        "runs": {"total": len(s.runs), **by_kind},
        "learning": learning(snap),
        "weights_records": weights_records(snap),
    }


WEAK = 0.5
"""The kernel is weak where its CV error at the chosen h is above this fraction of the actions' variance."""


def env(snap: store.Snapshot) -> dict:
    """A store of a Gymnasium env: its id, kwargs, spaces' dimensions, success rule, return bounds, and the
    kernel's CV error at h beside the actions' variance (per source about its mean, scaled as the CV's, summed
    over action dimensions, point-weighted over the sources the CV ran on); ``weak`` when the error is not below :data:`WEAK` times it."""
    d, policy = snap.domain(), snap.summary().policy
    low, high = np.array(d["action"]["low"], dtype=float), np.array(d["action"]["high"], dtype=float)
    scale = box_scale(low, high)
    sel = policy.selection
    used = None if sel is None or not sel.sources else set(sel.sources)
    acts = [a / scale for name, (_, a) in snap.all_points().items() if len(a) and (used is None or name in used)]
    variance = (sum(float(a.var(axis=0).sum()) * len(a) for a in acts) / sum(len(a) for a in acts)) if acts else None
    cv = None if sel is None or sel.method != "cv" else float(sel.curve[sel.grid.index(policy.bandwidth)])
    weak = None if cv is None or not variance else bool(cv >= WEAK * variance)
    return {"env_id": d.get("env_id"), "kwargs": d.get("kwargs", {}), "versions": d.get("versions", {}),
            "observation_dim": len(d["observation"]["names"]), "action_dim": len(d["action"]["names"]),
            "max_steps": d["max_steps"], "success": d.get("success"), "reward_bounds": d.get("reward_bounds"),
            "scaling": policy.method, "cv_at_h": cv, "action_variance": variance, "weak": weak}


def weights_records(snap: store.Snapshot) -> list[dict]:
    """The store's weights records (`dwl weigh`): number, method, whether an oracle, the weights, the last run then."""
    return [{"record": i, "method": r.get("method"), "oracle": bool(r.get("oracle")), "weights": {n: r["weights"][n] for n in r.get("sources", r.get("weights", {}))},
             "after_run": r.get("after_run")}
            for i, k, r in snap.numbered() if k == WEIGHTS_RECORD]


def learning(snap: store.Snapshot) -> dict | None:
    """How the weights were last set (:func:`~dwl_cli.app.learning.last_learning`), with a ``text`` line."""
    out = last_learning(snap)
    if out is None:
        return None
    out["text"] = (f"rule {out['rule']}, eta {out['eta']}, select {out['select']}"
                   + (f", gamma {out['gamma']}" if out["gamma"] not in (None, "0.0") else "") + f" ({out['from']})")
    return out
