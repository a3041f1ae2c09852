"""`dwl plot`: the paper's figures (Figs. 3-6) from a store, or one run drawn on the track."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dwl_cli import store
from dwl_cli.core.track import Track
from dwl_cli.core.weights import normalized_weights
from dwl_cli.errors import InputError
from dwl_cli.io import figures as plots


def practice_history(path: Path) -> list[dict]:
    """Per practice run: weights after it (normalized), each source's data share, distance, mean speed."""
    s = store.read_summary(path)
    origins = store.read_origins(path)
    practice_runs = [r for r in s.runs if r.kind == "practice"]
    out = []
    for r in practice_runs:
        t = store.read_run(path, r.run_id)
        w = normalized_weights(np.asarray(t.log_weights_after))
        counts = {n: int(np.sum(o <= r.run_id)) for n, o in origins.items()}
        total = sum(counts.values()) or 1
        out.append({"run": r.run_id, "weights": dict(zip(t.source_names, map(float, w))),
                    "share": {n: c / total for n, c in counts.items() if c}, "distance": r.distance,
                    "mean_speed": r.mean_speed, "outcome": r.outcome})
    return out


FIGURES = ("weights", "performance", "evaluation", "relearn", "run")
"""``--figure``: Fig. 3 (weights), Fig. 4 (performance), Fig. 5 (evaluation), Fig. 6 (relearn), or one run."""


def plot(path: Path, *, figure: str, out: Path, run_id: int | None = None) -> Path:
    """Draw one of the paper's figures (or one run on the track) from the store into ``out``."""
    if figure not in FIGURES:
        raise InputError(f"--figure: expected one of {', '.join(FIGURES)}, got '{figure}'.")
    plots.check_out(Path(out))
    if figure in ("weights", "performance"):
        history = practice_history(path)
        if not history:
            raise InputError(f"{path}: no practice runs yet; figure '{figure}' needs `dwl practice` first.")
        (plots.plot_weights if figure == "weights" else plots.plot_performance)(history, Path(out))
    elif figure in ("evaluation", "relearn"):
        records = store.read_records(path, figure)
        if not records:
            cmd = "evaluate" if figure == "evaluation" else "relearn-weights"
            raise InputError(f"{path}: no {figure} record yet; figure '{figure}' needs `dwl {cmd}` first.")
        (plots.plot_evaluation if figure == "evaluation" else plots.plot_relearn)(records[-1], Path(out))
    else:
        if run_id is None:
            raise InputError("--figure run needs --run ID.")
        trace = store.read_run(path, run_id)
        plots.plot_run(Track(store.read_summary(path).track), trace, Path(out))
    return Path(out)
