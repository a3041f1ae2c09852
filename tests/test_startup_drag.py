"""Start-up without fixed drag: scipy.stats only where a statistic needs it, the --error-bars names without
numpy, the cyclic garbage collector kept off the start-up's objects."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from helpers import dwl

ROOT = Path(__file__).resolve().parents[1]


def _modules(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys; print(' '.join(sys.modules))"],
                         capture_output=True, text=True, cwd=ROOT, check=True).stdout
    return set(out.split())


def test_the_error_bar_names_are_what_the_statistics_draw():
    from dwl_cli.core.values import BadValue
    from dwl_cli.experiments import stats
    from dwl_cli.experiments.error_bars import ERROR_BARS

    assert stats.ERROR_BARS is ERROR_BARS
    for kind in ERROR_BARS:
        lo, hi = stats.error_bar(1.0, 0.5, 4, kind)
        assert lo < 1.0 < hi
    with pytest.raises(BadValue):
        stats.error_bar(1.0, 0.5, 4, "sem")
    assert stats.ERROR_BAR_LABELS.keys() == set(ERROR_BARS)


def test_the_plot_command_lists_its_error_bars_without_numpy():
    mods = _modules("import dwl_cli.cli.plot as p\nassert p.ErrorBarsOpt.parser('ci') == 'ci'")
    assert not {m for m in mods if m.split(".")[0] in ("numpy", "scipy", "matplotlib")}


@pytest.mark.slow
def test_the_statistics_import_no_scipy_stats():
    mods = _modules("import dwl_cli.experiments.stats, dwl_cli.experiments.benchmark")
    assert "scipy.stats" not in mods and "scipy.special" not in mods
    mods = _modules("from dwl_cli.experiments.stats import paired, tost\nfrom dwl_cli.experiments.benchmark import "
                    "rank_correlation\npaired([1.0, 2.0, 4.0], [0.0, 1.5, 2.0])\ntost([1.0, 2.0], [0.5, 1.0], 1.0)\n"
                    "rank_correlation([0.5, 0.2, 0.3], [0, 1, 2])")
    assert "scipy.stats" not in mods and "scipy.special" in mods


CODE = """
import runpy, sys
sys.argv = ['dwl'] + sys.argv[1:]
try:
    runpy.run_module('dwl_cli', run_name='__main__')
finally:
    print('heavy:', *sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'dask', 'distributed', 'pandas')
                            or m.startswith(('scipy.stats', 'dwl_cli.plots'))), file=sys.stderr)
"""


@pytest.mark.slow
def test_dwl_evaluate_imports_no_statistics_figures_or_cluster(tmp_path: Path):
    store = tmp_path / "s"
    assert dwl("demonstrate", "--store", store, "--runs", 1, "--bandwidth", 0.05).exit_code == 0
    r = subprocess.run([sys.executable, "-c", CODE, "evaluate", "--store", str(store), "--runs", "1"],
                       capture_output=True, text=True, cwd=ROOT, check=False)
    assert r.returncode == 0 and r.stdout.strip(), r.stderr
    assert r.stderr.splitlines()[-1] == "heavy:", r.stderr


def test_the_entry_point_leaves_the_collector_on_after_start_up_and_frozen_at_exit():
    code = ("import gc, sys, time\nfrom dwl_cli import entry\nentry.SETTLE = 60.0\nsys.argv = ['dwl', '--version']\n"
            "try:\n    entry.main()\nexcept SystemExit:\n    pass\n"
            "print(gc.isenabled(), gc.get_freeze_count() > 0, file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stderr
    assert out.split() == ["False", "True"]  # a command shorter than SETTLE never collected; its objects frozen
    code = "import gc, time\nfrom dwl_cli import entry\nentry.settle()\nprint(gc.isenabled(), gc.get_freeze_count() > 0)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.split() == ["True", "True"]
