"""What `dwl demonstrate` shares between its racetrack and its env imports: the output row, adding a source,
parsing --source-keys."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dwl_cli import store
from dwl_cli.app.common import Progress
from dwl_cli.app.teachers import Points
from dwl_cli.core.bandwidth import CVData
from dwl_cli.errors import InputError


@dataclass(frozen=True)
class DemoRow:
    """One line of `dwl demonstrate` output: a run (episodes 1), or a source imported (outcome "imported", run,
    distance, mean speed and reward None; episodes None: the file records none, as recorded pairs)."""

    run: int | None
    source: str
    driver: str
    outcome: str
    episodes: int | None
    steps: int
    points: int
    distance: float | None
    mean_speed: float | None
    reward: float | None


def ensure_source(tx: store.Transaction, name: str, kind: str, description: str) -> None:
    """Add source ``name`` of ``kind`` unless the store has it (of another kind: InputError)."""
    current = {s.name: s for s in tx.summary.sources}
    if name in current:
        if current[name].kind != kind:
            raise InputError(
                f"--source: source '{name}' in the store is of kind '{current[name].kind}', not '{kind}'. "
                "Pick another source name."
            )
        return
    others = [s.log_weight for s in current.values() if s.n_points > 0]
    tx.add_source(name, kind, description, log_weight=float(np.mean(others)) if others else 0.0)


def parse_source_keys(value: str | None) -> tuple[str, ...] | None:
    """``--source-keys K1,K2`` -> ("K1", "K2"); None when not given."""
    if value is None:
        return None
    keys = tuple(k.strip() for k in value.split(",") if k.strip())
    if not keys:
        raise InputError(f"--source-keys: expected filter keys separated by commas (e.g. expert,novice), got '{value}'.")
    return keys


def import_points(tx: store.Transaction, taught: Sequence[Points], recorded: dict[str, list[CVData]],
                  progress: Progress | None, also: dict | None = None) -> list[DemoRow]:
    """Each imported source's points added (its source made if new), its "import" record put (with ``also``),
    its points appended to ``recorded[source]`` for the policy's CV: the output rows."""
    rows = []
    for p in taught:
        if p.refused is not None:
            raise InputError(p.refused)
        ensure_source(tx, p.source, p.kind, p.description)
        tx.add_points(p.source, p.obs, p.act)
        recorded.setdefault(p.source, []).append(CVData(p.obs, p.act))  # no run labels: +-1 step in file order
        tx.put_record("import", dict(p.record, **(also or {})))
        rows.append(DemoRow(None, p.source, p.driver, "imported", p.episodes, len(p.act), len(p.obs), None, None, None))
    if progress:
        progress(1, 1)
    return rows
