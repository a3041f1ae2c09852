"""The direction of imports (DESIGN §8): typer and rich only in the cli package, h5py only in the store package,
gymnasium only in dwl_cli/gym.py."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dwl_cli"
ALLOWED = {"typer": ("cli",), "rich": ("cli",), "click": None, "h5py": ("store", "io/formats"), "gymnasium": ("gym.py",), "minari": None}


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_heavy_imports_stay_in_their_module(path: Path):
    rel = path.relative_to(PACKAGE)
    for name in imported_top_levels(path) & set(ALLOWED):
        home = ALLOWED[name]
        assert home is not None and any(rel.as_posix().startswith(h) for h in home), f"dwl_cli/{rel} imports {name}"
