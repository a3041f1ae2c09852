"""Headless figures (matplotlib's Agg canvas, no pyplot) of the paper's Section V (Figs. 3-6) and of single runs.

Each ``plot_*`` writes exactly ``out`` at once (replacing it), in the format of its suffix (.png at 150 dpi,
.svg, .pdf), into an existing directory; InputError otherwise.  :class:`RunFrames` returns images instead.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon
from matplotlib.textpath import TextToPath
from matplotlib.ticker import MaxNLocator

from dwl_cli.experiments.stats import ERROR_BAR_LABELS, error_bar, wilson
from dwl_cli.core.track import Track
from dwl_cli.core.types import RunTrace
from dwl_cli.errors import InputError
from dwl_cli.ui.colours import NEUTRAL, ordered_sources, source_colours
from dwl_cli.files.fs import publish

SUFFIXES = (".png", ".svg", ".pdf")
DPI = 150
INK = "#333333"
OUTCOME_MARKERS = {"success": "*", "out_of_bounds": "X", "time_limit": "s"}


# ---------------------------------------------------------------- shared helpers
def check_out(out: Path) -> Path:
    """``out`` as a Path, refusing an unknown suffix, a missing parent directory or a directory ``out``."""
    out = Path(out)
    if out.suffix.lower() not in SUFFIXES:
        raise InputError(
            f"{out}: unknown figure format '{out.suffix}'; the file name must end in one of "
            f"{', '.join(SUFFIXES)}."
        )
    if not out.parent.is_dir():
        raise InputError(f"{out}: the directory '{out.parent}' does not exist; create it first or choose another path.")
    if out.is_dir() and not out.is_symlink():
        raise InputError(f"{out}: is a directory; expected the path of a figure file.")
    return out


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out: Path, tight: bool = False) -> None:
    """Write ``fig`` to ``out``; ``tight``: the image cut to what is drawn (an equal-aspect axes that the
    constrained layout cannot shrink would otherwise lose its labels at the edge)."""
    image = io.BytesIO()
    cut = {"bbox_inches": "tight", "pad_inches": 0.15} if tight else {}
    fig.savefig(image, format=out.suffix.lower()[1:], dpi=DPI, **cut)
    publish(out, image.getbuffer(), "the figure")


def _style(ax: Axes) -> None:
    ax.grid(True, color="#e0e0e0", linewidth=0.6)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)


_TOKENS = re.compile(r"[^,\s]+,?\s*|,\s*|\s+")
"""The pieces :func:`_fit` wraps between: words with the comma and spaces after them ("T,", "C,", "A ")."""


def _inches(text: str, fontsize: float) -> float:
    width, _, _ = TextToPath().get_text_width_height_descent(text, FontProperties(size=fontsize), ismath=False)
    return width / 72


def _fit(text: str, inches: float, fontsize: float) -> str:
    """``text`` with each line wrapped between words or after commas to at most ``inches`` at ``fontsize`` points."""
    out = []
    for part in text.split("\n"):
        line = ""
        for token in _TOKENS.findall(part):
            if line.strip() and _inches((line + token).rstrip(), fontsize) > inches:
                out.append(line.rstrip())
                line = token.lstrip()
            else:
                line += token
        out.append(line.rstrip())
    return "\n".join(out)


def _legend_columns(labels: list[str], inches: float, fontsize: float) -> int:
    used, n = 0.0, 0
    for label in labels:
        used += 0.6 + _inches(label, fontsize)  # the patch and the gaps, then the text
        if used > inches and n:
            break
        n += 1
    return n or 1


def _require(items: list, out: Path, what: str) -> None:
    if not items:
        raise InputError(f"{out}: nothing to plot: {what} is empty.")


# ---------------------------------------------------------------- Figs. 3 and 4: practice
def plot_weights(history: list[dict], out: Path) -> None:
    """Fig. 3: each source's normalized weight (solid) and data share (dashed) per practice run.

    ``history[i]``: ``run`` (1..N, not the store's run ID), ``weights`` and ``share`` by source (absent: 0).
    """
    out = check_out(out)
    _require(history, out, "the practice history")
    names = ordered_sources(n for h in history for n in [*h["weights"], *h["share"]])
    colours = source_colours(names)
    runs = [h["run"] for h in history]
    fig = _new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    for n in names:
        w = [h["weights"].get(n, 0.0) for h in history]
        share = [h["share"].get(n, 0.0) for h in history]
        ax.plot(runs, w, color=colours[n], linewidth=2.0, marker="o", markersize=3)
        ax.plot(runs, share, color=colours[n], linewidth=1.4, linestyle="--")
    handles = [Line2D([], [], color=colours[n], linewidth=2.0, label=f"source {n}") for n in names]
    handles += [
        Line2D([], [], color=INK, linewidth=2.0, label="weight (solid)"),
        Line2D([], [], color=INK, linewidth=1.4, linestyle="--", label="data share (dashed)"),
    ]
    fig.legend(handles=handles, loc="outside right center", frameon=False)
    ax.set_ylim(-0.02, 1.02)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("practice run (1 = the first after the demonstration)")
    ax.set_ylabel("normalized weight / fraction of data points")
    ax.set_title(f"Data source weights and data share during practice ({len(history)} runs)")
    _style(ax)
    _save(fig, out)


def plot_performance(history: list[dict], out: Path) -> None:
    """Fig. 4: running mean of mean speed (top) and distance (bottom) over the practice runs."""
    out = check_out(out)
    _require(history, out, "the practice history")
    runs = np.array([h["run"] for h in history])
    fig = _new_figure(7.0, 5.5)
    top, bottom = fig.subplots(2, 1, sharex=True)
    for ax, key, label in ((top, "mean_speed", "mean speed (m/s)"), (bottom, "distance", "distance (m)")):
        v = np.array([h[key] for h in history], dtype=float)
        running = np.cumsum(v) / np.arange(1, len(v) + 1)
        ax.plot(runs, v, linestyle="none", marker="o", markersize=4, color=INK, alpha=0.3, label="per run")
        ax.plot(runs, running, color=INK, linewidth=2.0, label="running mean")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0.0)
        _style(ax)
    top.legend(loc="lower right", frameon=False)
    bottom.xaxis.set_major_locator(MaxNLocator(integer=True))
    bottom.set_xlabel("practice run (1 = the first after the demonstration)")
    top.set_title(f"Execution performance during practice (running average, {len(history)} runs)")
    _save(fig, out)


# ---------------------------------------------------------------- Figs. 5 and 6: evaluation, relearning
BAR_NAMES = {"std": "± 1 std", "ci": "95% CI of the mean", "var": "± variance"}
"""Short names of the error bars (:data:`dwl_cli.experiments.error_bars.ERROR_BARS`) for axis labels and titles."""


def _bars(mean: list[float], std: list[float], n: list[int], kind: str, high: float) -> np.ndarray:
    """yerr (2, k) for ``errorbar``: each bar of ``kind`` kept inside [0, high]."""
    ends = np.array([error_bar(m, s, k, kind, 0.0, high) for m, s, k in zip(mean, std, n)]).reshape(-1, 2)
    return np.vstack([np.asarray(mean) - ends[:, 0], ends[:, 1] - np.asarray(mean)])


def plot_evaluation(record: dict, out: Path, error_bars: str = "std", bounds: dict | None = None) -> None:
    """Fig. 5: mean speed and distance per test condition, and each condition's success rate (Wilson 95%).

    ``error_bars``: std, ci or var, kept inside [0, ``bounds[key]``] (keys ``distance``, ``mean_speed``).
    """
    out = check_out(out)
    conds = record["conditions"]
    _require(conds, out, "the list of conditions")
    bounds = bounds or {}
    colours = source_colours(s for c in conds for s in c["sources"])
    styles = {
        "single": dict(hatch=None, label="one source only (solid, the source's colour)"),
        "equal": dict(facecolor="#d0d0d0", hatch="//", label="several sources, equal weights"),
        "learned": dict(facecolor="white", hatch="\\\\", label="several sources, learned weights"),
        "record": dict(facecolor="#f3e3c3", hatch="xx", label="several sources, a `dwl weigh` record's weights"),
    }
    kinds = ["single" if len(c["sources"]) == 1 else c["weights"] for c in conds]
    faces = [colours[c["sources"][0]] if k == "single" else styles[k]["facecolor"] for c, k in zip(conds, kinds)]
    x = np.arange(len(conds))
    width = max(6.0, 1.1 * len(conds) + 2.5)
    fig = _new_figure(width, 6.0)
    top, bottom = fig.subplots(2, 1, sharex=True)
    for ax, key, label in ((top, "mean_speed", "mean speed (m/s)"), (bottom, "distance", "distance (m)")):
        mean = [c[key]["mean"] for c in conds]
        std = [c[key].get("std", c[key]["var"] ** 0.5) for c in conds]
        bars = ax.bar(x, mean, width=0.65, color=faces, edgecolor=INK, linewidth=0.8)
        for bar, k in zip(bars, kinds):
            bar.set_hatch(styles[k]["hatch"])
        yerr = _bars(mean, std, [c["n"] for c in conds], error_bars, bounds.get(key, np.inf))
        ax.errorbar(x, mean, yerr=yerr, fmt="none", ecolor="black", elinewidth=1.0, capsize=4)
        ax.set_ylabel(f"{label}\n(error bars: {BAR_NAMES[error_bars]})")
        ax.set_ylim(bottom=0.0)
        _style(ax)
        ax.grid(False, axis="x")
    ticks = []
    slot = 0.9 * (width - 1.4) / len(conds)  # inches of x axis per condition (the y labels take ~1.4 in)
    for c in conds:
        lo, hi = wilson(round(c["success_rate"] * c["n"]), c["n"])
        ticks.append(_fit(f"{c['name']}\n{c['success_rate']:.0%} success\n[{lo:.0%}, {hi:.0%}], n={c['n']}", slot, 8))
    bottom.set_xticks(x, ticks, fontsize=8)
    handles = [
        Patch(facecolor=faces[kinds.index(k)] if k == "single" else styles[k]["facecolor"], edgecolor=INK,
              hatch=styles[k]["hatch"], label=styles[k]["label"])
        for k in styles if k in kinds
    ]
    ncols = _legend_columns([h.get_label() for h in handles], width - 0.4, 8)
    fig.legend(handles=handles, loc="outside lower center", ncols=ncols, frameon=False, fontsize=8)
    what = f"Evaluation record {record['record']}: test set" if record.get("record") is not None else "Test set"
    top.set_title(_fit(f"{what} executions on track '{record['track']}' (mean of {record['runs']} runs; "
                       f"error bars: {ERROR_BAR_LABELS[error_bars]}; success rates with their Wilson 95% interval)",
                       width - 1.6, 10), fontsize=10)  # centred over the axes: the y labels take ~1.4 in
    _save(fig, out)


def plot_relearn(record: dict, out: Path, error_bars: str = "std") -> None:
    """Fig. 6: each source's mean relearned weight over the repeats, ``error_bars`` (std, ci or var) in [0, 1]."""
    out = check_out(out)
    names, mean, var = record["sources"], record["mean"], record["var"]
    _require(names, out, "the list of sources")
    if not len(names) == len(mean) == len(var):
        raise InputError(f"{out}: 'sources', 'mean' and 'var' have different lengths ({len(names)}, {len(mean)}, {len(var)}).")
    repeats = record.get("n_repeats", record.get("repeats"))
    repeats = len(repeats) if isinstance(repeats, list) else int(repeats)
    std = record.get("std") or [v**0.5 for v in var]
    colours = source_colours(names)
    x = np.arange(len(names))
    width = max(5.0, 1.7 * len(names) + 1.5)  # a tick label "0.341 [0.269, 0.413]" is ~1.6 in at 10 pt
    fig = _new_figure(width, 4.2)
    ax = fig.add_subplot()
    ax.bar(x, mean, width=0.6, color=[colours[n] for n in names], edgecolor=INK, linewidth=0.8)
    yerr = _bars(mean, std, [repeats] * len(names), error_bars, 1.0)
    ax.errorbar(x, mean, yerr=yerr, fmt="none", ecolor="black", elinewidth=1.0, capsize=5)
    slot = 0.9 * (width - 1.0) / len(names)
    ax.set_xticks(x, [_fit(f"{n}\n{m:.3f} [{m - lo:.3f}, {m + hi:.3f}]", slot, 10) for n, m, lo, hi in zip(names, mean, *yerr)])
    ax.set_xlabel(f"data source (mean [{BAR_NAMES[error_bars]}])")
    ax.set_ylabel(f"normalized weight (error bars: {BAR_NAMES[error_bars]})")
    ax.set_ylim(0.0, 1.05)
    number = f"record {record['record']}, " if record.get("record") is not None else ""
    ax.set_title(_fit(
        f"Relearned data source weights ({ERROR_BAR_LABELS[error_bars]})\n"
        f"{number}{repeats} repeats of {record['runs']} runs, rule '{record['rule']}'", width - 1.2, 12))
    _style(ax)
    ax.grid(False, axis="x")
    _save(fig, out)


# ---------------------------------------------------------------- one run on the track
def _extent(track: Track, xy: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The lower-left and upper-right corners (2,) of the borders and points ``xy`` (n, 2), 0.2 m margin."""
    _, left, right = track.borders()
    pts = np.vstack([left, right] if xy is None else [left, right, xy])
    return pts.min(axis=0) - 0.2, pts.max(axis=0) + 0.2


def _draw_track(ax: Axes, track: Track) -> None:
    centre, left, right = track.borders()
    ax.fill(np.r_[left[:, 0], right[::-1, 0]], np.r_[left[:, 1], right[::-1, 1]], color="#f2f2f2", zorder=0)
    for border in (left, right):
        ax.plot(border[:, 0], border[:, 1], color=INK, linewidth=1.5, zorder=1)
    ax.plot(centre[:, 0], centre[:, 1], color="#b0b0b0", linewidth=0.8, linestyle="--", zorder=1)
    for i in (0, -1):  # start and finish lines
        ax.plot([left[i, 0], right[i, 0]], [left[i, 1], right[i, 1]], color=INK, linewidth=2.5, zorder=1)


def _step_colours(trace: RunTrace, out: Path) -> tuple[np.ndarray, list[Line2D]]:
    """The colour of each step of ``trace`` (its chosen source, grey for none) and legend handles."""
    k = trace.episode.steps
    if trace.chosen is None:
        colour = source_colours([trace.source])[trace.source] if trace.source else NEUTRAL
        label = f"source {trace.source}" if trace.source else "path"
        return np.full(k, colour), [Line2D([], [], color=colour, linewidth=2.5, label=label)]
    chosen = np.asarray(trace.chosen, dtype=int)
    if chosen.shape != (k,):
        raise InputError(f"{out}: run {trace.run_index} has {k} steps but {chosen.size} chosen-source entries.")
    names = list(trace.source_names)
    colours = source_colours(names)
    none = (chosen < 0) | (chosen >= len(names))
    palette = np.array([colours[n] for n in names] + [NEUTRAL])
    handles = [
        Line2D([], [], color=colours[n], linewidth=2.5, label=f"{n} ({int(np.sum(chosen == j))} steps)")
        for j, n in enumerate(names)
    ]
    if none.any():
        handles.append(Line2D([], [], color=NEUTRAL, linewidth=2.5, label=f"no source ({int(none.sum())} steps)"))
    return palette[np.where(none, len(names), chosen)], handles


def plot_run(track: Track, trace: RunTrace, out: Path, every: int = 30) -> None:
    """One run's path on the track, coloured by the source chosen at each step, step numbers every ``every``."""
    out = check_out(out)
    if every < 1:
        raise InputError(f"{out}: the step-mark interval must be at least 1, not {every}.")
    ep = trace.episode
    xy = np.asarray(ep.pose, dtype=float)[:, :2]
    lo, hi = _extent(track, xy)
    width, height = hi - lo
    fig = _new_figure(9.5, float(np.clip(6.5 * height / width, 3.0, 9.0)) + 1.2)
    ax = fig.add_subplot()
    _draw_track(ax, track)

    step_colour, handles = _step_colours(trace, out)
    if len(xy):
        segments = np.stack([xy[:-1], xy[1:]], axis=1)
        ax.add_collection(LineCollection(segments, colors=step_colour[:-1], linewidths=2.5, capstyle="round", zorder=3))
        marks = np.arange(every, len(xy), every)
        ax.scatter(xy[marks, 0], xy[marks, 1], s=10, color="black", zorder=4)
        for k in marks:
            ax.annotate(str(k), xy[k], xytext=(3, 3), textcoords="offset points", fontsize=7, zorder=5)
        ax.plot(*xy[0], marker="o", markersize=9, markerfacecolor="white", markeredgecolor="black", linestyle="none", zorder=6)
        ax.plot(*xy[-1], marker=OUTCOME_MARKERS[ep.outcome], markersize=12, color="black", linestyle="none", zorder=6)
    outcome = ep.outcome.replace("_", " ")
    handles += [
        Line2D([], [], marker="o", markersize=8, markerfacecolor="white", markeredgecolor="black", linestyle="none", label="start"),
        Line2D([], [], marker=OUTCOME_MARKERS[ep.outcome], markersize=9, color="black", linestyle="none",
               label=f"end: {outcome} (step {max(len(xy) - 1, 0)})"),
        Line2D([], [], marker="o", markersize=3, color="black", linestyle="none", label=f"step number, every {every}"),
    ]
    fig.legend(handles=handles, loc="outside right center", frameon=False, fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{trace.kind} run {trace.run_index} on '{trace.track}': {outcome}\n"
        f"distance {ep.distance:.2f} m of {track.length:.2f} m, mean speed {ep.mean_speed:.2f} m/s, {ep.steps} steps"
    )
    _style(ax)
    _save(fig, out, tight=True)


# ---------------------------------------------------------------- frames of a robot driving (Gymnasium's rgb_array)
class RunFrames:
    """Images of one robot driving ``track`` as :func:`plot_run` draws a run, the robot a triangle along its heading.

    Frames are ``size`` pixels along the track's longer side, both sides multiples of 16 (for video encoders);
    the track is drawn once and each :meth:`frame` redraws only the moving parts.
    """

    def __init__(self, track: Track, size: int = 640, every: int = 30, dpi: int = 100) -> None:
        if size < 64 or every < 1:
            raise InputError(f"RunFrames: size must be at least 64 pixels and every at least 1, got {size}, {every}.")
        self.track, self.every = track, every
        lo, hi = _extent(track)
        span = hi - lo
        self.width, self.height = (max(16, 16 * round(v / 16)) for v in size * span / span.max())
        view = span.max() / size * np.array([self.width, self.height])  # metres across the canvas: >= span
        lo, hi = lo - (view - span) / 2, hi + (view - span) / 2  # centred, the same scale on both axes
        self.view = (lo, hi)  # the lower-left and upper-right corners (2,) shown, in metres
        fig = Figure(figsize=(self.width / dpi, self.height / dpi), dpi=dpi)
        self._canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        _draw_track(ax, track)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        self._ax = ax
        self._path, = ax.plot([], [], color=NEUTRAL, linewidth=2.5, solid_capstyle="round", zorder=3, animated=True)
        self._marks, = ax.plot([], [], "o", markersize=2.5, color="black", zorder=4, animated=True)
        self._start, = ax.plot([], [], "o", markersize=8, markerfacecolor="white", markeredgecolor="black",
                               zorder=6, animated=True)
        self._end, = ax.plot([], [], "*", markersize=11, color="black", markeredgecolor="white", zorder=8,
                             animated=True)
        self._robot = ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, facecolor=INK, edgecolor="white",
                                           linewidth=0.8, zorder=7, animated=True))
        ax.text(0.01, 0.99, f"'{track.name}'", transform=ax.transAxes, va="top", ha="left", fontsize=9, color=INK)
        self._caption = ax.text(0.99, 0.99, "", transform=ax.transAxes, va="top", ha="right", fontsize=9,
                                color=INK, zorder=8, animated=True)
        length = 1.2 * track.half_width  # the robot's triangle: length along the heading, 0.6 of that wide
        self._shape = np.array([[0.6, 0.0], [-0.4, 0.3], [-0.4, -0.3]]) * length
        self._canvas.draw()
        self._background = self._canvas.copy_from_bbox(fig.bbox)

    def frame(self, path: np.ndarray, heading: float, outcome: str = "running", caption: str = "") -> np.ndarray:
        """The image (H, W, 3) uint8 of the robot at the end of ``path`` (k >= 1, 2) m, heading ``heading`` rad."""
        xy = np.asarray(path, dtype=float).reshape(-1, 2)
        self._canvas.restore_region(self._background)
        self._path.set_data(xy[:, 0], xy[:, 1])
        self._marks.set_data(xy[self.every::self.every, 0], xy[self.every::self.every, 1])
        self._start.set_data(xy[:1, 0], xy[:1, 1])
        over = outcome in OUTCOME_MARKERS
        self._end.set_marker(OUTCOME_MARKERS.get(outcome, "*"))
        self._end.set_data(xy[-1:, 0] if over else [], xy[-1:, 1] if over else [])
        c, s = np.cos(heading), np.sin(heading)
        self._robot.set_xy(xy[-1] + self._shape @ np.array([[c, s], [-s, c]]))
        self._caption.set_text(caption)
        for artist in (self._path, self._marks, self._start, self._robot, self._end, self._caption):
            self._ax.draw_artist(artist)
        return np.asarray(self._canvas.buffer_rgba())[:, :, :3].copy()
