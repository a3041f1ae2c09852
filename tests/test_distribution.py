"""dwl_cli's distribution: named dwl-lfd (``dwl`` on the package index is another project), the command
``dwl``, the import package ``dwl_cli``; the extras as the README and the error messages show them."""

from __future__ import annotations

import importlib.metadata as md
import sys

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
