"""dwl_cli's distribution: named dwl-lfd (``dwl`` on the package index is another project), the command
``dwl``, the import package ``dwl_cli``; the extras as the README and the error messages show them."""

from __future__ import annotations

import importlib.metadata as md
import json
import os
import subprocess
import sys
import tarfile

import pytest

from helpers import ROOT, dist_info

import dwl_cli
from dwl_cli import DISTRIBUTION, __version__, install_extra

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def test_pyproject_names_the_distribution_dwl_lfd_with_the_command_dwl():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["name"] == DISTRIBUTION == "dwl-lfd"
    assert project["scripts"] == {"dwl": "dwl_cli.entry:main"}
    assert {"gym", "minari", "dask", "test"} <= set(project["optional-dependencies"])


def test_built_metadata_is_found_by_name_with_the_packages_version(tmp_path):
    """importlib.metadata's lookups by the new name (version, extras) on the metadata a wheel of this tree installs."""
    info = dist_info(tmp_path)
    assert info.name == f"dwl_lfd-{__version__}.dist-info"
    (dist,) = md.distributions(name="dwl-lfd", path=[str(tmp_path)])
    assert dist.metadata["Name"] == "dwl-lfd" and dist.version == __version__ == "0.1.0"
    assert {"gym", "minari", "dask"} <= set(dist.metadata.get_all("Provides-Extra"))
    assert not list(md.distributions(name="dwl", path=[str(tmp_path)]))


def test_install_hints_show_the_extra_from_a_clone_and_name_dwl_lfd():
    hint = install_extra("gym")
    assert hint.startswith("pip install '.[gym]'") and "dwl-lfd" in hint and "'dwl[" not in hint
    assert dwl_cli.__name__ == "dwl_cli"


def test_no_file_shows_the_old_distribution_name():
    """No README line, help text, message or export metadata says `dwl[extra]` (the index's other dwl)."""
    files = [ROOT / "README.md", *(ROOT / "dwl_cli").rglob("*.py"), *(ROOT / "tests").rglob("*.py")]
    said = [f"{p.relative_to(ROOT)}:{i}" for p in files if p.name != "test_distribution.py"
            for i, line in enumerate(p.read_text().splitlines(), 1) if "dwl[" in line or "dwl\\[" in line]
    assert said == []


@pytest.mark.slow
def test_the_wheel_built_from_the_sdist_installs_and_runs(tmp_path):
    """What a user of the package index gets: the sdist of this tree, a wheel built from that sdist alone, the
    wheel installed (no network, no dependencies: this venv has them) and its own `dwl` script run from another
    directory: `--help`, and a short demonstrate on the shipped paper track and novice profile (data files of
    the wheel)."""
    build = pytest.importorskip("hatchling.build")
    here = os.getcwd()
    try:
        os.chdir(ROOT)
        sdist = tmp_path / build.build_sdist(str(tmp_path))
        with tarfile.open(sdist) as tar:
            safe = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}  # Python 3.10 before .12 has no filters
            tar.extractall(tmp_path / "src", **safe)
        (tree,) = (tmp_path / "src").iterdir()
        os.chdir(tree)
        wheel = tmp_path / build.build_wheel(str(tmp_path))
    finally:
        os.chdir(here)
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--target", str(target),
                    str(wheel)], check=True)
    env = {**os.environ, "PYTHONPATH": str(target), "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    work = tmp_path / "work"
    work.mkdir()

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(target / "bin" / "dwl"), *args], cwd=work, env=env, capture_output=True, text=True)

    r = run("--help")
    assert r.returncode == 0 and "demonstrate" in r.stdout, r.stderr
    where = subprocess.run([sys.executable, "-c", "import dwl_cli; print(dwl_cli.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True).stdout
    assert where.startswith(str(target)), where  # the installed copy, not this tree
    r = run("demonstrate", "--store", "s", "--runs", "1", "--profile", "novice", "--track", "paper", "--json")
    assert r.returncode == 0, r.stderr
    (row,) = [json.loads(x) for x in r.stdout.splitlines()]
    assert row["source"] == "T" and row["steps"] > 0 and (work / "s" / "log").is_dir()
