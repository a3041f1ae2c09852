"""The layers of the package (DESIGN §8), read from the source with ast: every import statement, lazy or not.

* The layers point down: core < io < store < app < cli (gym.py uses core and io only); ``dwl_cli``,
  ``dwl_cli.errors`` sit below every layer.
* h5py only in store/ and formats/; typer, rich and click only in cli/; gymnasium only in gym.py and envs/
  (the Gymnasium domains, above core, so that the core never needs gymnasium);
  numba (and its llvmlite) only in core/jit.py, the compiled loops; app imports envs only inside a function.
* No import cycle among dwl_cli's modules, counting function-local imports.
* A function-local import exists only for start-up time, and says so in a comment.
* Nothing imports ctypes or fcntl, or h5py's private or low-level names; the store (and every module of
  dwl_cli it imports) imports no POSIX-only module, so a store can be read and written on any system.
"""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dwl_cli"
MODULES = sorted(PACKAGE.rglob("*.py"))
ALLOWED = {"typer": ("cli",), "rich": ("cli",), "click": ("cli",), "h5py": ("store", "formats"),
           "gymnasium": ("gym.py", "envs/"), "minari": (), "numba": ("core/jit.py",), "llvmlite": ("core/jit.py",)}
BASE = {"dwl_cli", "dwl_cli.errors", "dwl_cli.cancel"}  # below every layer
ORDER = ("core", "experiments", "files", "formats", "ui", "plots", "store", "app", "cli")
LAYERS = {name: set(ORDER[: i + 1]) for i, name in enumerate(ORDER)}  # layer -> the layers it may import from
LAYERS |= {"gym": {"core", "files", "plots", "gym"},
           "envs": {"core", "envs"},  # dwl_cli/envs: Gymnasium envs as domains; gymnasium stays out of the core
           "main": {"cli", "entry"},
           "entry": {"cli"}}  # dwl_cli/entry.py: the script's entry point, above the command line
LAZY_ONLY = {("app", "envs")}  # app runs a policy in a Gymnasium env (`dwl demonstrate --env`): lazily, so
# that gymnasium is imported only by a command that runs an env, never at start-up or by the racetrack's path
LAZY_REASON = re.compile(r"start-?up", re.IGNORECASE)
NOWHERE = {"ctypes", "fcntl"}
POSIX_ONLY = {"fcntl", "termios", "resource", "pwd", "grp", "posix", "tty", "pty"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(name: str) -> str | None:
    if name in BASE:
        return None
    if name == "dwl_cli.__main__":
        return "main"
    if name == "dwl_cli.entry":
        return "entry"
    if name == "dwl_cli.gym":
        return "gym"
    return name.split(".")[1]


def resolve(path: Path, node: ast.ImportFrom) -> str:
    """The absolute module of a ``from ... import`` (relative imports resolved)."""
    if node.level == 0:
        return node.module or ""
    base = module_name(path).split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


@cache
def parsed(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


@cache
def imports(path: Path) -> tuple[tuple[str, ast.stmt, bool], ...]:
    """Every import in ``path``: (imported module, statement, inside a function?).

    ``from pkg import name`` imports the module ``pkg.name`` when that is a module of dwl_cli, else ``pkg``.
    """
    tree = parsed(path)
    out = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            local = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((a.name, child, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                mod = resolve(path, child)
                for a in child.names:
                    sub = f"{mod}.{a.name}"
                    out.append((sub if sub in KNOWN else mod, child, in_function))
            visit(child, local)

    visit(tree, False)
    return tuple(out)


KNOWN = {module_name(p) for p in MODULES}


def rel(path: Path) -> str:
    return path.relative_to(PACKAGE).as_posix()


@pytest.mark.slow
def test_heavy_imports_stay_in_their_module():
    for path in MODULES:
        for name, node, _ in imports(path):
            top = name.split(".")[0]
            if top in ALLOWED:
                assert any(rel(path).startswith(h) for h in ALLOWED[top]), f"dwl_cli/{rel(path)}:{node.lineno} imports {name}"


def test_layers_point_down():
    for path in MODULES:
        me = layer(module_name(path))
        for name, node, in_function in imports(path):
            if not name.startswith("dwl_cli") or name in BASE:
                continue
            if me is None:
                pytest.fail(f"dwl_cli/{rel(path)}:{node.lineno} imports {name}; it sits below every layer")
            if in_function and (me, layer(name)) in LAZY_ONLY:
                continue
            assert layer(name) in LAYERS[me], f"dwl_cli/{rel(path)}:{node.lineno} ({me}) imports {name} ({layer(name)})"


def test_every_function_local_import_says_it_is_for_start_up_time():
    for path in MODULES:
        lines = path.read_text().splitlines()
        for name, node, in_function in imports(path):
            if not in_function:
                continue
            near = lines[max(0, node.lineno - 2): node.end_lineno]  # the statement and the line above it
            assert any(LAZY_REASON.search(line) for line in near), (
                f"dwl_cli/{rel(path)}:{node.lineno}: a function-local import without a comment saying it is for "
                "start-up time (e.g. '# lazy: start-up time'); import it at the top of the module")


def test_no_import_cycles():
    graph = {module_name(p): {n for n, _, _ in imports(p) if n in KNOWN} for p in MODULES}
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def walk(m: str) -> None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                pytest.fail("import cycle: " + " -> ".join(path[path.index(n):] + [n]))
            if n not in state:
                walk(n)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            walk(m)


def test_nothing_imports_ctypes_or_fcntl_or_h5pys_private_or_low_level_names():
    for path in MODULES:
        for name, node, _ in imports(path):
            assert name.split(".")[0] not in NOWHERE, f"dwl_cli/{rel(path)}:{node.lineno} imports {name}"
            parts = name.split(".")
            assert not (parts[0] == "h5py" and len(parts) > 1), f"dwl_cli/{rel(path)}:{node.lineno} imports {name}"
            if isinstance(node, ast.ImportFrom) and name == "h5py":
                names = [a.name for a in node.names]
                assert not [n for n in names if n.startswith("_") or n.startswith("h5")], \
                    f"dwl_cli/{rel(path)}:{node.lineno} imports {names} from h5py"
        for node in ast.walk(parsed(path)):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "h5py":
                assert not (node.attr.startswith("_") or node.attr.startswith("h5")), \
                    f"dwl_cli/{rel(path)}:{node.lineno} uses h5py.{node.attr}"


def test_the_store_imports_nothing_posix_only():
    """Every module under dwl_cli/store, and every module of dwl_cli they import (directly or not, lazily or
    not): no POSIX-only module, so the store reads and writes on Windows too."""
    by_name = {module_name(p): p for p in MODULES}
    todo = [m for m in by_name if m.startswith("dwl_cli.store")]
    seen = set(todo)
    while todo:
        m = todo.pop()
        for name, node, _ in imports(by_name[m]):
            assert name.split(".")[0] not in POSIX_ONLY, f"dwl_cli/{rel(by_name[m])}:{node.lineno} imports {name}"
            if name in by_name and name not in seen:
                seen.add(name)
                todo.append(name)
    assert "dwl_cli.store.catalog" in seen and "dwl_cli.files.fs" in seen
