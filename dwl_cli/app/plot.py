"""`dwl plot`: the paper's figures (Figs. 3-6) from a store, or one run drawn on the track."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from dwl_cli import store
from dwl_cli.app.common import env_refusal, record_is, replaces, settings_of
from dwl_cli.app.settings import PlotSettings
from dwl_cli.experiments.error_bars import ERROR_BARS
from dwl_cli.core.track import Track
from dwl_cli.core.weights import normalized_weights
from dwl_cli.errors import InputError
from dwl_cli.plots import figures as plots


def practice_history(path: Path) -> list[dict]:
    """Per practice run: its number among them (``run``: 1..N), its store run ID (``run_id``), the normalized
    weights after it, each source's data share, distance, mean speed and outcome."""
    with store.snapshot(path) as snap:
        s, origins = snap.summary(), {n: run for n, (run, _) in snap.point_origins().items()}
        practice_runs = [r for r in s.runs if r.kind == "practice"]
        out = []
        for k, r in enumerate(practice_runs, start=1):
            t = snap.run(r.run_id)  # one at a time: a run's trace is read for its weights after it
            w = normalized_weights(np.asarray(t.log_weights_after))
            counts = {n: int(np.sum(o <= r.run_id)) for n, o in origins.items()}
            total = sum(counts.values()) or 1
            out.append({"run": k, "run_id": r.run_id, "weights": dict(zip(t.source_names, map(float, w))),
                        "share": {n: c / total for n, c in counts.items() if c}, "distance": r.distance,
                        "mean_speed": r.mean_speed, "outcome": r.outcome})
    return out


FIGURES = ("weights", "performance", "evaluation", "relearn", "run")
"""``--figure``: Fig. 3 (weights), Fig. 4 (performance), Fig. 5 (evaluation), Fig. 6 (relearn), or one run."""


def check_error_bars(error_bars: str) -> None:
    if error_bars not in ERROR_BARS:
        raise InputError(f"--error-bars: expected one of {', '.join(ERROR_BARS)}, got '{error_bars}'.")


RECORD_FIGURES = {"evaluation": "evaluate", "relearn": "relearn-weights"}
"""The figures that draw one store record (Fig. 5, Fig. 6), with the command that makes their records."""


def pick_record(snap: store.Snapshot, kind: str, number: int | None) -> dict:
    """Record ``number`` (1, 2, ... as the commands print them) of ``kind``, or the newest (None), with its
    ``record`` number."""
    path, records = snap.path, {n: r for n, k, r in snap.numbered() if k == kind}
    if not records:
        raise InputError(f"{path}: no {kind} record yet; figure '{kind}' needs `dwl {RECORD_FIGURES[kind]}` first.")
    if number is None:
        number = max(records)
    elif number not in records:
        raise InputError(f"--record: {path} has {kind} record{'s' if len(records) > 1 else ''} "
                         f"{', '.join(map(str, records))}, not {number}{record_is(snap, number)}; pick one of them "
                         f"(`dwl {RECORD_FIGURES[kind]}` prints the number of the record it makes).")
    return {**records[number], "record": number}


def plot(path: Path, settings: PlotSettings | None = None, /, **options: Any) -> Path:
    """Draw one of the paper's figures (or one run on the track) from the store into ``out``, whole or not at all.

    ``settings``: a :class:`PlotSettings`, or its fields as keyword ``options``.  An existing ``out`` is refused
    unless ``force`` (a symlink is then replaced, not written through); the store always.  ``error_bars``
    (Figs. 5 and 6) are kept inside their quantity's bounds; ``record``: see :func:`pick_record`.
    """
    settings = settings_of(PlotSettings, settings, options)
    figure, out, record, error_bars = settings.figure, settings.out, settings.record, settings.error_bars
    if figure not in FIGURES:
        raise InputError(f"--figure: expected one of {', '.join(FIGURES)}, got '{figure}'.")
    if record is not None and figure not in RECORD_FIGURES:
        raise InputError(f"--record: only --figure {' or '.join(RECORD_FIGURES)} draws a record, not '{figure}'.")
    check_error_bars(error_bars)
    plots.check_out(Path(out))
    if replaces(out, path):
        raise InputError(f"--out: {out} is the store {path}; drawing there would replace the store. Choose another path.")
    if os.path.lexists(out) and not settings.force:
        raise InputError(f"{out}: already exists; pass --force to replace it, or choose another path.")
    if figure in ("evaluation", "run"):
        env_refusal(store.read_summary(path), path, f"plot --figure {figure}")
    if figure in ("weights", "performance"):
        history = practice_history(path)
        if not history:
            raise InputError(f"{path}: no practice runs yet; figure '{figure}' needs `dwl practice` first.")
        (plots.plot_weights if figure == "weights" else plots.plot_performance)(history, Path(out))
    elif figure in RECORD_FIGURES:
        with store.snapshot(path) as snap:  # the record and its bounds, of one version
            chosen = pick_record(snap, figure, record)
            s = snap.summary() if figure == "evaluation" else None
        if s is not None:
            plots.plot_evaluation(chosen, Path(out), error_bars=error_bars,
                                  bounds={"distance": s.track.length, "mean_speed": s.robot.v_max})
        else:
            plots.plot_relearn(chosen, Path(out), error_bars=error_bars)
    else:
        if settings.run is None:
            raise InputError("--figure run needs --run ID.")
        with store.snapshot(path) as snap:
            trace, track = snap.run(settings.run), snap.summary().track
        plots.plot_run(Track(track), trace, Path(out))
    return Path(out)
