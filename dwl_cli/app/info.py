"""`dwl info`: a store's summary as plain data (track, policy, sources with points and weights, runs)."""

from __future__ import annotations

from pathlib import Path

from dwl_cli import store


def info(path: Path) -> dict:
    """A summary of the store: track, robot, policy, sources with point counts and weights, runs."""
    s = store.read_summary(path)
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
        "policy": {"bandwidth": s.policy.bandwidth},
        "sources": [
            {
                "name": src.name,
                "kind": src.kind,
                "points": src.n_points,
                "share": src.n_points / total,
                "log_weight": src.log_weight,
                "introduced_run": src.introduced_run,
                "description": src.description,
            }
            for src in s.sources
        ],
        "runs": {"total": len(s.runs), **by_kind},
    }
