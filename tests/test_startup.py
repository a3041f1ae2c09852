"""Start-up: `dwl info` reads a store without importing what only the experiments need (issue 16, item 6)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from helpers import dwl

ROOT = Path(__file__).resolve().parents[1]
CODE = """
import sys
from dwl_cli.cli import main
sys.argv = ['dwl'] + sys.argv[1:]
try:
    main()
except SystemExit:
    pass
print('heavy:', *sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'scipy', 'matplotlib')
              or m.startswith(('dwl_cli.experiments.evaluation', 'dwl_cli.core.policy', 'dwl_cli.core.sim',
                               'dwl_cli.core.rollout', 'dwl_cli.core.teachers', 'dwl_cli.files.shards'))), file=sys.stderr)
"""


@pytest.mark.slow
def test_dwl_info_imports_neither_numba_scipy_nor_the_experiments(tmp_path: Path):
    store = tmp_path / "s.h5"
    assert dwl("demonstrate", "--store", store, "--runs", 1, "--bandwidth", 0.05).exit_code == 0
    for args in (["info", "--store", str(store)], ["info", "--store", str(store), "--json"]):
        r = subprocess.run([sys.executable, "-c", CODE, *args], capture_output=True, text=True, cwd=ROOT, check=True)
        assert r.stdout.strip() and r.stderr.splitlines()[-1] == "heavy:", r.stderr


@pytest.mark.slow
def test_dwl_check_of_a_sound_store_loads_neither_numba_nor_scipy(tmp_path: Path):
    """`dwl check` clears every pose of a sound store without the compiled locator (0.6 s to load numba
    and its cache) and checks a shipped track's overlaps without scipy's KD-tree (0.2 s to import)."""
    store = tmp_path / "s.h5"
    assert dwl("demonstrate", "--store", store, "--runs", 1, "--bandwidth", 0.05).exit_code == 0
    assert dwl("practice", "--store", store, "--runs", 1, "-q").exit_code == 0
    r = subprocess.run([sys.executable, "-c", CODE, "check", "--store", str(store)], capture_output=True, text=True,
                       cwd=ROOT, check=True)
    assert r.stdout.strip().endswith("ok: the store is sound")
    heavy = r.stderr.splitlines()[-1].split()[1:]
    assert not [m for m in heavy if m.split(".")[0] in ("numba", "scipy")], heavy
