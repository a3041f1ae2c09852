"""Figures: each one in each format from small hand-made inputs, and the refusals."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.colors import to_hex

from dwl_cli.core.track import Track
from dwl_cli.core.types import Episode, RunTrace
from dwl_cli.errors import InputError
from dwl_cli.plots import figures as plots
from dwl_cli.ui.colours import CORE_COLOURS, NEUTRAL
from dwl_cli.files.loaders import load_track

MAGIC = {".png": (b"\x89PNG",), ".svg": (b"<?xml", b"<svg"), ".pdf": (b"%PDF",)}
TRACK = Track(load_track("paper"))


def _stats(mean: float, var: float) -> dict:
    return {"mean": mean, "var": var, "std": var**0.5}


def _history() -> list[dict]:
    """Five practice runs: A appears at run 2, C at run 4 (absent from the earlier entries)."""
    rows = []
    for run in range(1, 6):
        w, share = {"T": 1.0}, {"T": 1.0}
        if run >= 2:
            w, share = {"T": 0.7, "A": 0.3}, {"T": 0.8, "A": 0.2}
        if run >= 4:
            w, share = {"T": 0.5, "A": 0.2, "C": 0.3}, {"T": 0.6, "A": 0.3, "C": 0.1}
        rows.append({"run": run, "weights": w, "share": share, "distance": 2.0 * run, "mean_speed": 0.3 + 0.02 * run})
    return rows


def _evaluation() -> dict:
    conds = [
        {"name": n, "sources": [n], "weights": "learned", "n": 4, "success_rate": sr,
         "distance": _stats(d, 0.4), "mean_speed": _stats(v, 0.002)}
        for n, sr, d, v in (("T", 0.75, 9.0, 0.40), ("C", 0.5, 7.5, 0.42), ("A", 0.25, 6.0, 0.30))
    ]
    conds += [
        {"name": f"T,C,A {w}", "sources": ["T", "C", "A"], "weights": w, "n": 4, "success_rate": 1.0,
         "distance": _stats(10.3, 0.01), "mean_speed": _stats(0.43, 0.001)}
        for w in ("equal", "learned")
    ]
    return {"track": "paper", "runs": 4, "conditions": conds}


def _relearn() -> dict:
    return {"sources": ["T", "C", "A"], "mean": [0.5, 0.3, 0.2], "var": [0.01, 0.02, 0.005],
            "runs": 10, "repeats": 3, "rule": "ratio"}


def _trace(chosen: np.ndarray | None, source: str | None = None, kind: str = "practice") -> RunTrace:
    """A 90-step path along the first 4 m of the paper track, weaving a little."""
    s = np.linspace(0.0, 4.0, 90)
    x, y, h = TRACK.point_at(s)
    pose = np.column_stack([x, y + 0.05 * np.sin(3 * s), h])
    k = len(s)
    ep = Episode(obs=np.zeros((k, 5)), act=np.zeros((k, 2)), pose=pose, speed=np.full(k, 0.4), progress=s,
                 outcome="out_of_bounds", distance=4.0, mean_speed=0.4, reward=0.4)
    return RunTrace(kind=kind, episode=ep, seed=1, run_index=3, track="paper", source=source,
                    chosen=chosen, source_names=("T", "C", "A") if chosen is not None else ())


CHOSEN = np.repeat(np.array([0, 2, -1, 1, 0], dtype=np.int16), 18)

FIGURES = {
    "weights": lambda out: plots.plot_weights(_history(), out),
    "performance": lambda out: plots.plot_performance(_history(), out),
    "evaluation": lambda out: plots.plot_evaluation(_evaluation(), out),
    "relearn": lambda out: plots.plot_relearn(_relearn(), out),
    "run": lambda out: plots.plot_run(TRACK, _trace(CHOSEN), out, every=20),
    "demonstration": lambda out: plots.plot_run(TRACK, _trace(None, source="T", kind="demonstration"), out),
}


@pytest.fixture
def figures(monkeypatch) -> list:
    """The figures saved during a test, in order."""
    from matplotlib.figure import Figure

    saved = []
    real = Figure.savefig

    def keep(fig, *args, **kw):
        saved.append(fig)
        return real(fig, *args, **kw)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def _png_size(path: Path) -> tuple[int, int]:
    return struct.unpack(">II", path.read_bytes()[16:24])


# ---------------------------------------------------------------- every figure, every format
@pytest.mark.parametrize("suffix", sorted(MAGIC))
@pytest.mark.parametrize("name", sorted(FIGURES))
@pytest.mark.slow
def test_each_figure_in_each_format(tmp_path, name, suffix):
    out = tmp_path / f"{name}{suffix}"
    assert FIGURES[name](out) is None
    assert [p.name for p in tmp_path.iterdir()] == [out.name]
    assert out.read_bytes().startswith(MAGIC[suffix])
    if suffix == ".png":
        w, h = _png_size(out)
        assert 600 <= w <= 2500 and 300 <= h <= 2000


def test_png_is_150_dpi(tmp_path):
    out = tmp_path / "w.png"
    plots.plot_weights(_history(), out)
    assert _png_size(out) == (1050, 630)  # 7.0 x 4.2 in at 150 dpi


def test_suffix_is_case_insensitive(tmp_path):
    out = tmp_path / "w.PNG"
    plots.plot_weights(_history(), out)
    assert out.read_bytes().startswith(b"\x89PNG")


# ---------------------------------------------------------------- refusals
@pytest.mark.parametrize("name", sorted(FIGURES))
def test_bad_suffix_is_refused(tmp_path, name):
    out = tmp_path / "figure.jpg"
    with pytest.raises(InputError, match=r"figure\.jpg.*\.png, \.svg, \.pdf"):
        FIGURES[name](out)
    assert not out.exists()


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_missing_parent_dir_is_refused(tmp_path, name):
    out = tmp_path / "nowhere" / "figure.png"
    with pytest.raises(InputError, match="does not exist"):
        FIGURES[name](out)
    assert not out.parent.exists()


def test_empty_inputs_and_bad_step_interval_are_refused(tmp_path):
    out = tmp_path / "f.png"
    with pytest.raises(InputError, match="empty"):
        plots.plot_weights([], out)
    with pytest.raises(InputError, match="empty"):
        plots.plot_evaluation({"track": "paper", "runs": 1, "conditions": []}, out)
    with pytest.raises(InputError, match="different lengths"):
        plots.plot_relearn({**_relearn(), "var": [0.1]}, out)
    with pytest.raises(InputError, match="at least 1"):
        plots.plot_run(TRACK, _trace(CHOSEN), out, every=0)
    assert not out.exists()


# ---------------------------------------------------------------- content
def test_source_missing_from_early_entries_is_zero_there(tmp_path, figures):
    plots.plot_weights(_history(), tmp_path / "w.svg")
    ax = figures[0].axes[0]
    c = to_hex(CORE_COLOURS["C"])
    lines = [ln for ln in ax.get_lines() if to_hex(ln.get_color()) == c]
    weight, share = (ln for ln in lines if ln.get_linestyle() == "-"), (ln for ln in lines if ln.get_linestyle() == "--")
    assert list(next(weight).get_ydata()) == [0.0, 0.0, 0.0, 0.3, 0.3]
    assert list(next(share).get_ydata()) == [0.0, 0.0, 0.0, 0.1, 0.1]
    assert list(lines[0].get_xdata()) == [1, 2, 3, 4, 5]


@pytest.mark.slow
def test_running_mean_is_the_cumulative_average(tmp_path, figures):
    plots.plot_performance(_history(), tmp_path / "p.svg")
    distance_axis = figures[0].axes[1]
    per_run, running = distance_axis.get_lines()
    assert list(per_run.get_ydata()) == [2.0, 4.0, 6.0, 8.0, 10.0]
    assert list(running.get_ydata()) == pytest.approx([2.0, 3.0, 4.0, 5.0, 6.0])


def test_evaluation_bars_colours_and_hatches(tmp_path, figures):
    plots.plot_evaluation(_evaluation(), tmp_path / "e.svg")
    bars = figures[0].axes[0].patches
    assert [to_hex(b.get_facecolor()) for b in bars[:3]] == [CORE_COLOURS[n] for n in "TCA"]
    assert [b.get_hatch() for b in bars] == [None, None, None, "//", "\\\\"]
    assert to_hex(bars[4].get_facecolor()) == "#ffffff"


def test_run_path_is_coloured_by_chosen_source(tmp_path, figures):
    plots.plot_run(TRACK, _trace(CHOSEN), tmp_path / "r.svg")
    (path,) = [c for c in figures[0].axes[0].collections if isinstance(c, LineCollection)]
    colours = [to_hex(c) for c in path.get_colors()]
    assert len(colours) == len(CHOSEN) - 1
    expected = [CORE_COLOURS["T"], CORE_COLOURS["A"], NEUTRAL, CORE_COLOURS["C"]]
    assert [colours[i] for i in (0, 18, 36, 54)] == expected


def test_chosen_of_the_wrong_length_is_refused(tmp_path):
    with pytest.raises(InputError, match="90 steps but 10"):
        plots.plot_run(TRACK, _trace(CHOSEN[:10]), tmp_path / "r.png")


# ---------------------------------------------------------------- error bars: labelled, of the kind asked, inside bounds
def _bar_ends(ax) -> list[tuple[float, float]]:
    (bars,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    return [(float(seg[0][1]), float(seg[1][1])) for seg in bars.get_segments()]


@pytest.mark.parametrize("kind, label", [("std", "± 1 std"), ("ci", "95% CI of the mean"), ("var", "± variance")])
@pytest.mark.slow
def test_evaluation_error_bars_are_what_their_label_says(tmp_path, figures, kind, label):
    plots.plot_evaluation(_evaluation(), tmp_path / "e.svg", error_bars=kind, bounds={"distance": 10.34, "mean_speed": 1.0})
    speed, distance = figures[0].axes
    assert label in speed.get_ylabel() and label in distance.get_ylabel()
    assert plots.ERROR_BAR_LABELS[kind] in speed.get_title().replace("\n", " ")  # wrapped to the figure's width
    # T: distance 9.0 with variance 0.4 over n = 4 runs; the all-sources rows 10.3 with variance 0.01
    sd = 0.4**0.5
    half = {"std": sd, "var": 0.4, "ci": 3.182446305284263 * sd / 2}[kind]
    lo, hi = _bar_ends(distance)[0]
    assert (lo, hi) == (pytest.approx(9.0 - half), pytest.approx(min(10.34, 9.0 + half)))
    assert all(0.0 <= a <= b <= 10.34 for a, b in _bar_ends(distance))  # never past the track's length
    assert all(0.0 <= a <= b <= 1.0 for a, b in _bar_ends(speed))
    ticks = [t.get_text() for t in distance.get_xticklabels()]
    assert ticks[0] == "T\n75% success\n[30%, 95%], n=4"  # Wilson 95% interval of 3 of 4


def test_distance_bar_is_clipped_at_the_track_length(tmp_path, figures):
    plots.plot_evaluation(_evaluation(), tmp_path / "e.svg", error_bars="std", bounds={"distance": 10.34})
    lo, hi = _bar_ends(figures[0].axes[1])[3]  # all-equal: 10.3 ± 0.1 would reach 10.4
    assert (lo, hi) == (pytest.approx(10.2), pytest.approx(10.34))


@pytest.mark.parametrize("kind", ["std", "ci", "var"])
@pytest.mark.slow
def test_relearn_error_bars_stay_inside_0_1_and_say_what_they_are(tmp_path, figures, kind):
    rec = {**_relearn(), "mean": [0.9, 0.08, 0.02], "var": [0.04, 0.01, 0.0025]}
    plots.plot_relearn(rec, tmp_path / "r.svg", error_bars=kind)
    ax = figures[0].axes[0]
    assert plots.BAR_NAMES[kind] in ax.get_ylabel() and plots.ERROR_BAR_LABELS[kind] in ax.get_title().replace("\n", " ")
    assert all(0.0 <= a <= b <= 1.0 for a, b in _bar_ends(ax))
    assert "3 repeats of 10 runs" in ax.get_title()
    if kind == "std":
        assert _bar_ends(ax)[0] == (pytest.approx(0.7), pytest.approx(1.0))


@pytest.mark.slow
def test_practice_axes_count_practice_runs(tmp_path, figures):
    plots.plot_weights(_history(), tmp_path / "w.svg")
    plots.plot_performance(_history(), tmp_path / "p.svg")
    assert figures[0].axes[0].get_xlabel().startswith("practice run (1 = the first after the demonstration)")
    assert figures[1].axes[1].get_xlabel().startswith("practice run")
    assert list(figures[1].axes[1].get_lines()[0].get_xdata()) == [1, 2, 3, 4, 5]


# ---------------------------------------------------------------- nothing cut off, nothing drawn over its neighbour
def _condition(name: str, sources: list[str], weights: str, n: int = 20) -> dict:
    return {"name": name, "sources": sources, "weights": weights, "n": n, "success_rate": 0.85,
            "distance": _stats(9.0, 0.4), "mean_speed": _stats(0.4, 0.002)}


def _texts_inside(fig) -> None:
    """Every text of ``fig`` (titles, labels, ticks, legend) lies inside the figure, and the x tick labels of
    each axes do not overlap."""
    from matplotlib.text import Text

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    drawn, page = fig.get_tightbbox(renderer), fig.bbox_inches  # inches: all that was drawn, the figure
    tol = 1 / fig.dpi
    assert (page.x0 - tol <= drawn.x0 and drawn.x1 <= page.x1 + tol and page.y0 - tol <= drawn.y0
            and drawn.y1 <= page.y1 + tol), (drawn, page, [t.get_text() for t in fig.findobj(Text)])
    for ax in fig.axes:
        spans = sorted((e.x0, e.x1) for e in (t.get_window_extent(renderer) for t in ax.get_xticklabels()
                                               if t.get_visible() and t.get_text()))
        assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:])), spans


LONG = ["expert-teleop-2024", "novice-keyboard", "sloppy-joystick"]
EVALUATIONS = {
    "one condition": [_condition("T,C (equal)", ["T", "C"], "equal")],
    "one source, paper conditions": [_condition("T", ["T"], "equal"), _condition("all-equal", ["T"], "equal"),
                                     _condition("all-learned", ["T"], "learned")],
    "long source names": [_condition(n, [n], "equal") for n in LONG]
    + [_condition(f"{','.join(LONG)} ({w})", LONG, w) for w in ("equal", "learned")],
    "seven conditions": [_condition(n, [n], "equal") for n in ("T", "C", "A", "expert", "novice")]
    + [_condition("all-equal", ["T", "C", "A", "expert", "novice"], "equal"),
       _condition("all-learned", ["T", "C", "A", "expert", "novice"], "learned")],
}


@pytest.mark.parametrize("case", sorted(EVALUATIONS))
@pytest.mark.slow
def test_evaluation_labels_are_not_clipped(tmp_path, figures, case):
    record = {"track": "a-track-with-a-rather-long-name-v2", "runs": 20, "conditions": EVALUATIONS[case], "record": 12}
    plots.plot_evaluation(record, tmp_path / "e.png")
    _texts_inside(figures[0])
    assert figures[0].axes[0].get_title().startswith("Evaluation record 12:")


@pytest.mark.parametrize("names", [["T"], ["T", "C", "A"], [*LONG, "T", "C", "A"]])
@pytest.mark.slow
def test_relearn_labels_are_not_clipped(tmp_path, figures, names):
    m = len(names)
    rec = {"sources": names, "mean": [1 / m] * m, "var": [0.01] * m, "runs": 50, "repeats": 10, "rule": "softmax-mean",
           "record": 3}
    plots.plot_relearn(rec, tmp_path / "r.png")
    _texts_inside(figures[0])
    assert "record 3, 10 repeats of 50 runs" in figures[0].axes[0].get_title().replace("\n", " ")
