"""Helpers of the formats' ``read``: opening a file, checking its arrays, grouping its episodes by source."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dwl_cli.core.models import PolicyConfig, RobotConfig
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES, action_bounds, obs_bounds
from dwl_cli.errors import InputError
from dwl_cli.formats.common import Imported, SourcePoints


# ---------------------------------------------------------------- reading
@contextmanager
def open_h5(path: Path, what: str) -> Iterator[h5py.File]:
    """``path`` opened read-only; InputError naming ``what`` if it cannot be opened or read in the block."""
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as e:
        raise InputError(f"{path}: cannot be read as {what} ({e}).") from None
    with f:
        try:
            yield f
        except (KeyError, ValueError, TypeError, OSError) as e:
            raise InputError(f"{path}: damaged {what} ({e}); expected the layout in `dwl export --help`.") from None


def rows(path: Path, where: str, a: Any, width: int) -> np.ndarray:
    """``a`` as (n, width) float64; anything else is refused, naming ``where`` in ``path``."""
    arr = np.asarray(a)
    if arr.ndim != 2 or arr.shape[1] != width or not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"{path}: {where}: expected numbers of shape (n, {width}), got {arr.dtype} {arr.shape}.")
    return arr.astype(np.float64)


def text(v: Any) -> str:
    """An HDF5 string (bytes from a dataset or a fixed-length attribute, str from h5py) as str."""
    return v.decode(errors="replace") if isinstance(v, bytes) else str(v)


def attr_str(attrs: h5py.AttributeManager, key: str) -> str | None:
    v = attrs.get(key)
    return None if v is None else text(v)


def source_kinds(text: Any) -> dict[str, str]:
    """name -> kind of the sources dwl's exports list (JSON ``[{name, kind}]``); {} when unreadable."""
    try:
        return {d["name"]: d["kind"] for d in (json.loads(text) if isinstance(text, (str, bytes)) else text or [])}
    except (ValueError, TypeError, KeyError, RecursionError):
        return {}


class SourceGroups:
    """The points read so far per source: first those the file lists, then others as their first episode comes."""

    def __init__(self, kinds: dict[str, str]):
        self._sources: dict[str | None, dict] = {n: {"kind": k, "obs": [], "act": []} for n, k in kinds.items()}

    def add(self, name: str | None, kind: str | None, obs: np.ndarray, act: np.ndarray) -> None:
        """One episode's obs (n, 5) and act (n, 2) for source ``name`` (None = the caller's default)."""
        s = self._sources.setdefault(name, {"kind": kind, "obs": [], "act": []})
        s["obs"].append(obs)
        s["act"].append(act)

    def imported(self, path: Path, fmt: str, unit: str, named_by: str) -> Imported:
        """The sources with points; a file with none is refused (``unit``: what it calls an episode)."""
        out = [SourcePoints(name, s["kind"], np.concatenate(s["obs"]), np.concatenate(s["act"]), len(s["obs"]))
               for name, s in self._sources.items() if s["obs"]]
        if not out:
            raise InputError(f"{path}: has no {unit} with data.")
        return Imported(path, fmt, tuple(out), named_by)


def check_ranges(imported: Imported, policy: PolicyConfig, robot: RobotConfig) -> None:
    """Refuse (naming the file, source, row and field) values that are not finite or out of bounds."""
    low = np.concatenate([obs_bounds(policy)[0], action_bounds(robot)[0]])
    high = np.concatenate([obs_bounds(policy)[1], action_bounds(robot)[1]])
    check_bounds(imported, low, high, OBS_NAMES + ACT_NAMES)


def check_bounds(imported: Imported, low: np.ndarray, high: np.ndarray, names: tuple[str, ...]) -> None:
    """Refuse values not finite or outside [low, high] (d + q,), observation then action fields ``names``."""
    for s in imported.sources:
        both = np.column_stack([s.obs, s.act])
        bad = ~np.isfinite(both) | (both < low) | (both > high)
        if bad.any():
            i, j = (int(x) for x in np.argwhere(bad)[0])
            raise InputError(
                f"{imported.path}: source {s.name or '(default)'}, point {i}: field '{names[j]}': {both[i, j]} is "
                f"outside [{low[j]:g}, {high[j]:g}]; nothing was stored."
            )
