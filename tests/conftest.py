"""Stores built once per test session, for every test file (copy one with ``copy_store`` before writing to it).

Each is made by the command line, as a user would; none is ever modified.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Callable

import pytest
from helpers import dwl


def _run(*args) -> None:
    r = dwl(*args)
    assert r.exit_code == 0, (args, r.stderr, r.exception)


def _copy(src: Path, d: Path, name: str = "store") -> Path:
    """A copy of the store (a directory) ``src`` as ``d/name``, as `cp -r` makes it."""
    d.mkdir(parents=True, exist_ok=True)
    shutil.copytree(src, d / name)
    return d / name


@pytest.fixture(scope="session")
def demonstrated(tmp_path_factory) -> Path:
    """`dwl demonstrate --seed 0`: one demonstration (run 1) by the novice profile on the paper track."""
    path = tmp_path_factory.mktemp("demonstrated") / "store"
    _run("demonstrate", "--store", path, "--seed", "0", "-q")
    return path


@pytest.fixture(scope="session")
def practiced(demonstrated: Path, tmp_path_factory) -> Path:
    """``demonstrated``, then `dwl practice --runs 2 --seed 0` with the scripted advisor (runs 2, 3)."""
    path = _copy(demonstrated, tmp_path_factory.mktemp("practiced"))
    _run("practice", "--store", path, "--runs", "2", "--seed", "0", "-q")
    return path


@pytest.fixture(scope="session")
def unadvised(demonstrated: Path, tmp_path_factory) -> Path:
    """``demonstrated``, then `dwl practice --runs 1 --advisor none`: practice run 2 awaits advice."""
    path = _copy(demonstrated, tmp_path_factory.mktemp("unadvised"))
    _run("practice", "--store", path, "--runs", "1", "--advisor", "none", "-q")
    return path


@pytest.fixture(scope="session")
def expert_demonstrated(tmp_path_factory) -> Path:
    """`dwl demonstrate --profile expert --runs 2 --seed 3`: two successful demonstrations (runs 1, 2)."""
    path = tmp_path_factory.mktemp("expert") / "store"
    _run("demonstrate", "--store", path, "--profile", "expert", "--runs", "2", "--seed", "3", "-q")
    return path


@pytest.fixture(scope="session")
def env_store(tmp_path_factory) -> Path:
    """A store of Pendulum-v1 (:func:`helpers.pendulum_store`: sources E and N, one run each); tests copy it."""
    pytest.importorskip("gymnasium")
    from helpers import pendulum_store

    return pendulum_store(tmp_path_factory.mktemp("envstore") / "p")


@pytest.fixture
def copy_store(tmp_path: Path) -> Callable[..., Path]:
    """``copy_store(src, name="store")``: a copy of the store ``src`` in this test's tmp_path, to write to."""
    return lambda src, name="store": _copy(src, tmp_path, name)
