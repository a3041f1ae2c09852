"""`dwl export`: a store's sources cut into episodes and written in a format of :data:`dwl_cli.formats.REGISTRY`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from dwl_cli import store
from dwl_cli.app.common import env_refusal, replaces, settings_of, weights_record
from dwl_cli.app.settings import ExportSettings
from dwl_cli.core.progress import Progress, stages
from dwl_cli.core.sim import rewards_so_far
from dwl_cli.core.types import Episode
from dwl_cli.errors import InputError
import dwl_cli.formats as formats
from dwl_cli.formats import ExportData, ExportEpisode
from dwl_cli.formats.common import RUNNING, UNKNOWN

FORMATS: tuple[str, ...] = formats.FORMATS  # --format


@dataclass(frozen=True)
class ExportRow:

    format: str
    out: str
    source: str
    kind: str
    episodes: int
    steps: int


class _Stretch(NamedTuple):
    """One stretch of a source's points: rows [start, end) of its points, the run and the steps first..last
    of that run they were taken from, and whether they were (else run and steps say nothing)."""

    start: int
    end: int
    run: int
    first: int
    last: int
    from_run: bool


def _stretches(sources: tuple[store.SourceInfo, ...],
               origins: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, list[_Stretch]]:
    out = {}
    for src in sources:
        run_of, step_of = origins[src.name]
        spans = formats.stretches(run_of, step_of)
        starts = np.array([s for s, _ in spans], dtype=np.intp)
        ends = np.array([e for _, e in spans], dtype=np.intp)
        # a stretch's steps are consecutive where it has a run and steps, so its smallest step is its first
        from_run = (run_of[starts] >= 0) & (np.minimum.reduceat(step_of, starts) >= 0) if spans else np.zeros(0, bool)
        out[src.name] = [_Stretch(*row) for row in zip(starts.tolist(), ends.tolist(), run_of[starts].tolist(),
                                                       step_of[starts].tolist(), step_of[ends - 1].tolist(),
                                                       from_run.tolist())]
    return out


def export_data(path: Path, progress: Progress | None = None) -> ExportData:
    """The store at ``path`` (one snapshot) cut into episodes (:mod:`dwl_cli.formats.common`), sources in store order;
    ``progress(done, total)``: the store read (1 of 2), then its runs."""
    reading, cutting = stages(progress, [1, 1])
    with store.snapshot(path) as snap:
        summary = snap.summary()
        env_refusal(summary, path, "export")
        points, origins = snap.all_points(), snap.point_origins()
        stretches = _stretches(summary.sources, origins)
        episodes_of = snap.episodes(sorted({x.run for xs in stretches.values() for x in xs if x.from_run}))
    length, v_max = summary.track.length, summary.robot.v_max
    if reading:
        reading(1, 1)
    runs: dict[int, tuple[Episode, np.ndarray, np.ndarray, np.ndarray]] = {}
    for k, (run_id, (_, ep)) in enumerate(episodes_of.items()):
        if cutting:
            cutting(k, len(episodes_of))
        so_far = rewards_so_far(ep.progress, ep.speed, length, v_max)
        # at each observation t = 0 .. k (k: the one after the last step): progress and R_t; a run starts
        # where the centerline does, so its first observation's progress is 0 (the env's reset info too)
        at_obs = np.concatenate([[0.0], ep.progress]), np.concatenate([[0.0], so_far])
        runs[run_id] = (ep, np.diff(so_far, prepend=0.0), *at_obs)
    episodes = []
    for src in summary.sources:
        obs, act = points[src.name]
        for s, e, run_id, first, last, from_run in stretches[src.name]:
            if not from_run:
                nan = np.full(e - s + 1, np.nan)
                episodes.append(ExportEpisode(src.name, src.kind, run_id, -1, obs[s:e], act[s:e], np.zeros(e - s),
                                              obs[e - 1], False, nan, nan, UNKNOWN))
                continue
            episode, increments, progress, so_far = runs[run_id]
            k = episode.steps
            ends = last == k - 1
            episodes.append(ExportEpisode(
                src.name, src.kind, run_id, first, obs[s:e], act[s:e], increments[first:last + 1],
                obs[e - 1] if ends else episode.obs[last + 1],
                ends and episode.outcome in ("success", "out_of_bounds"),
                progress[first:last + 2], so_far[first:last + 2], episode.outcome if ends else RUNNING))
    return ExportData(tuple((s.name, s.kind) for s in summary.sources), tuple(episodes), summary.track, summary.robot)


def source_weights(path: Path, text: str) -> dict[str, float]:
    """``--weights``: each source's sample weight, w / (the largest w), from the store's learned weights
    (``learned``), equal ones (``equal``: 1) or a weights record of `dwl weigh` (its number or method)."""
    with store.snapshot(path) as snap:
        names = snap.summary().source_names
        if text == "equal":
            return dict.fromkeys(names, 1.0)
        if text == "learned":
            log_w = np.array([snap.summary().log_weights[n] for n in names], dtype=np.float64)
        else:
            n, record = weights_record(snap, text)
            w = record.get("weights", {})
            if missing := [s for s in names if s not in w]:
                raise InputError(f"--weights {text}: weights record {n} ({record.get('method')}) weighs "
                                 f"{', '.join(w)}, not {', '.join(missing)}; weigh again with `dwl weigh`, or "
                                 "pass --weights learned.")
            with np.errstate(divide="ignore"):
                log_w = np.log(np.array([float(w[s]) for s in names], dtype=np.float64))
    top = np.max(log_w) if np.isfinite(log_w).any() else 0.0
    return dict(zip(names, np.exp(log_w - top).tolist()))


def export(path: Path, settings: ExportSettings | None = None, /, *, format_options: Mapping[str, object] | None = None,
           progress: Progress | None = None, **options: Any) -> list[ExportRow]:
    """Write the store's sources to ``out`` as ``format`` (of :data:`dwl_cli.formats.FORMATS`), atomically;
    one row per source.

    ``settings``: an :class:`ExportSettings`, or its fields as keyword ``options``.  An existing ``out`` is
    refused unless ``force`` (a symlink is then replaced, not written through); the store, or a directory
    holding it, always.  The format's own options (``dataset_id``, ``valid_fraction``, ``seed``, ``weights``; a registered
    format's others in ``format_options``), None = not given, are refused by a format that does not take them.
    ``progress(done, total)``: the store read and cut into episodes, then the file written.
    """
    settings = settings_of(ExportSettings, settings, options)
    fmt, out, force = settings.format, settings.out, settings.force
    if fmt not in formats.FORMATS:
        raise InputError(f"--format: '{fmt}' is not one of {', '.join(formats.FORMATS)}.")
    target = formats.writer(fmt)
    own = {"dataset_id": settings.dataset_id, "valid_fraction": settings.valid_fraction, "seed": settings.seed,
           "weights": settings.weights}
    given = {key: value for key, value in {**own, **(format_options or {})}.items() if value is not None}
    for key in given:
        if key not in target.OPTIONS:
            takers = formats.taking(key)
            if not takers:
                raise TypeError(f"export() got an unexpected format option '{key}'")
            raise InputError(f"--{key.replace('_', '-')}: only applies to --format {' or '.join(takers)}.")
    target.check_options(**given)
    if replaces(out, path):
        raise InputError(f"{out}: is the store {path}{' or holds it' if target.DIRECTORY else ''}; exporting there "
                         "would replace the store. Choose another OUT.")
    if "weights" in given:
        given["weights"] = source_weights(path, str(given["weights"]))
    reading, writing = stages(progress, [1, 1])
    data = export_data(path, reading)
    if not data.episodes:
        raise InputError(f"{path}: the store has no points to export; record some with `dwl demonstrate` first.")
    target.write(out, data, force=force, **given)
    if writing:
        writing(1, 1)
    return [ExportRow(fmt, str(out), name, kind, sum(e.source == name for e in data.episodes),
                      sum(e.steps for e in data.episodes if e.source == name)) for name, kind in data.sources]
