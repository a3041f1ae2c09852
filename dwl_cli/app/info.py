"""`dwl info`: a store's summary as plain data (track, policy, sources with points and weights, runs, weights records)."""

from __future__ import annotations

from pathlib import Path

from dwl_cli import store
from dwl_cli.app.learning import last_learning  # not from app.common: start-up time
from dwl_cli.app.settings import InfoSettings
from dwl_cli.core.models import PolicyConfig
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
        "track": {"name": s.track.name, "length_m": round(s.track.length, 6), "width_m": s.track.width},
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
