"""The robomimic format: one HDF5 file of demos, written from a store and read into one.

Layout (``robomimic/utils/file_utils.py``, ``SequenceDataset``; episodes as in
:mod:`dwl_cli.io.formats.common`)::

    data            attrs: total (samples), env_args (JSON: env_name "dwl/Racetrack-v0", type 2 =
                    robomimic's EnvType.GYM_TYPE, env_kwargs {track, robot} for gym.make),
                    dwl_sources (JSON [{name, kind}])
    data/demo_N     attrs: num_samples, source, kind, run (-1 = none), start_step (-1 = none)
        obs/z (n,5) f8   next_obs/z (n,5) f8   actions (n,2) f8   rewards (n,) f8   dones (n,) i8
    mask/<source>   (demos,) bytes: the demos of each source; the sources' masks are disjoint

``dones`` is 1 at the last sample of every demo (robomimic's "done at the end of the trajectory"
convention); the Minari export keeps termination and truncation apart.

**Import**: observations ``obs/z`` (n, 5) or ``obs/lr``, ``cr``, ``rr``, ``ratio``, ``flag``;
actions (n, 2); each demo's source taken from the filter key that lists it (filter keys must
then be disjoint), else its ``source`` attribute; demos without a source are given the caller's
default.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dwl_cli import __version__
from dwl_cli.core.models import RobotConfig, TrackConfig
from dwl_cli.core.spaces import OBS_NAMES
from dwl_cli.errors import InputError
from dwl_cli.io.files import HDF5_SIGNATURE, read_signature
from dwl_cli.io.formats.common import (
    ENV_ID,
    ExportData,
    ExportEpisode,
    Imported,
    SourceGroups,
    attr_str,
    env_from_spec,
    env_kwargs,
    h5_file,
    open_h5,
    replacing,
    rows,
    source_kinds,
)

NAME = "robomimic"
WHAT = "a robomimic HDF5 file"
DIRECTORY = False
LAYOUT = "data/demo_N, mask/<source>"
OUT = "the HDF5 file to write"
OPTIONS: tuple[str, ...] = ()
ROBOMIMIC_GYM_TYPE = 2  # robomimic.envs.env_base.EnvType.GYM_TYPE
_SUFFIXES = (".hdf5", ".h5", ".he5")


# ---------------------------------------------------------------- writing
def check_options(**options: Any) -> None:
    """robomimic takes no options."""
    del options


def _next_obs(e: ExportEpisode) -> np.ndarray:
    """(n, 5): observation after each step, the final one last."""
    return np.concatenate([e.obs[1:], e.final_obs[None, :]])


def write(out: Path, data: ExportData, *, force: bool = False, **options: Any) -> None:
    """Write ``data`` to ``out`` in robomimic's layout (see the module docstring)."""
    del options
    env_args = {"env_name": ENV_ID, "type": ROBOMIMIC_GYM_TYPE, "env_kwargs": env_kwargs(data.track, data.robot)}
    with replacing(out, force, directory=DIRECTORY) as tmp, h5_file(tmp) as f:
        g = f.create_group("data")
        g.attrs["total"] = int(sum(e.steps for e in data.episodes))
        g.attrs["env_args"] = json.dumps(env_args)
        g.attrs["dwl_sources"] = json.dumps([{"name": n, "kind": k} for n, k in data.sources])
        g.attrs["dwl_version"] = __version__
        names: dict[str, list[str]] = {n: [] for n, _ in data.sources}
        for i, e in enumerate(data.episodes):
            d = g.create_group(f"demo_{i}")
            d.attrs.update(num_samples=e.steps, source=e.source, kind=e.kind, run=e.run, start_step=e.start_step)
            d.create_dataset("obs/z", data=e.obs)
            d.create_dataset("next_obs/z", data=_next_obs(e))
            d.create_dataset("actions", data=e.act)
            d.create_dataset("rewards", data=e.rewards)
            dones = np.zeros(e.steps, dtype=np.int64)
            dones[-1:] = 1
            d.create_dataset("dones", data=dones)
            names[e.source].append(f"demo_{i}")
        for source, demos in names.items():
            f.create_dataset(f"mask/{source}", data=np.array(demos, dtype="S"))


# ---------------------------------------------------------------- reading
def sniff(path: Path) -> bool:
    """An HDF5 file (by its signature); a file named .hdf5/.h5/.he5 that is not one is refused."""
    path = Path(path)
    if path.is_dir():
        return False
    try:
        head = read_signature(path, "a teacher file (a dataset, a teleop log or recorded pairs)")
    except OSError:
        return False
    if head == HDF5_SIGNATURE:
        return True
    if path.suffix.lower() in _SUFFIXES:
        raise InputError(f"{path}: not an HDF5 file (its first bytes are not HDF5's signature); expected a "
                         "robomimic file (data/demo_N), a Minari dataset directory, a teleop log or recorded pairs.")
    return False


def _masks(path: Path, f: h5py.File) -> dict[str, str]:
    """demo -> the filter key that lists it; two keys listing one demo are refused."""
    by_mask: dict[str, str] = {}
    for key, names in (f["mask"].items() if "mask" in f else []):
        for raw in np.asarray(names[()]).reshape(-1):
            demo = raw.decode() if isinstance(raw, bytes) else str(raw)
            if demo in by_mask:
                raise InputError(
                    f"{path}: filter keys mask/{by_mask[demo]} and mask/{key} both list {demo}; dwl takes each "
                    "demo's source from the one filter key that lists it, so they must be disjoint."
                )
            by_mask[demo] = key
    return by_mask


def _obs(path: Path, demo: str, obs_g: h5py.Group, n: int) -> np.ndarray:
    """(n, 5): ``obs/z``, or the columns ``obs/lr`` ... ``obs/flag`` side by side."""
    if "z" in obs_g:
        return rows(path, f"data/{demo}/obs/z", obs_g["z"][()], 5)
    if all(k in obs_g for k in OBS_NAMES):
        cols = [np.asarray(obs_g[k][()]).reshape(n, -1) if np.asarray(obs_g[k][()]).size == n
                else None for k in OBS_NAMES]
        if any(c is None for c in cols):
            raise InputError(f"{path}: data/{demo}/obs: each of {', '.join(OBS_NAMES)} must have one value per action.")
        return rows(path, f"data/{demo}/obs", np.column_stack(cols), 5)
    raise InputError(
        f"{path}: data/{demo}/obs: expected a dataset 'z' of shape (n, 5) or datasets "
        f"{', '.join(OBS_NAMES)}; found {', '.join(obs_g) or 'none'}."
    )


def read(path: Path) -> Imported:
    """The points per source of a robomimic file (see the module docstring)."""
    path = Path(path)
    with open_h5(path, "a robomimic file") as f:
        if "data" not in f or not isinstance(f["data"], h5py.Group):
            raise InputError(f"{path}: no 'data' group; expected a robomimic file (data/demo_N) or a Minari dataset directory.")
        demos = sorted((k for k in f["data"] if re.fullmatch(r"demo_\d+", k)), key=lambda k: int(k[5:]))
        if not demos:
            raise InputError(f"{path}: 'data' has no demo_N groups; expected a robomimic file.")
        kinds = source_kinds(f["data"].attrs.get("dwl_sources"))
        by_mask = _masks(path, f)
        groups = SourceGroups(kinds)
        for demo in demos:
            d = f["data"][demo]
            if "actions" not in d or "obs" not in d:
                raise InputError(f"{path}: data/{demo}: expected datasets 'actions' and 'obs/...'.")
            act = rows(path, f"data/{demo}/actions", d["actions"][()], 2)
            obs = _obs(path, demo, d["obs"], len(act))
            if len(obs) != len(act):
                raise InputError(f"{path}: data/{demo}: {len(obs)} observations for {len(act)} actions; expected as many.")
            name = by_mask.get(demo) or attr_str(d.attrs, "source")
            kind = kinds.get(name) if name else None
            groups.add(name, kind or attr_str(d.attrs, "kind"), obs, act)
        return groups.imported(path, NAME, "demos", "filter keys")


def recorded_env(path: Path) -> tuple[TrackConfig, RobotConfig] | None:
    """The track and robot ``data.attrs['env_args']`` records (as dwl's export writes it), or None."""
    path = Path(path)
    with open_h5(path, "a robomimic file") as f:
        text = f["data"].attrs.get("env_args") if "data" in f and isinstance(f["data"], h5py.Group) else None
    return env_from_spec(text, path, "data.attrs['env_args']")
