"""The robomimic format: one HDF5 file of demos; split and import rules in docs/interop.md ("Exports", "Import")::

    data            attrs: total, env_args (JSON {env_name, type 2, env_kwargs {track, robot}}),
                    dwl_sources (JSON [{name, kind}]), dwl_version
    data/demo_N     attrs: num_samples, source, kind, run (-1 = none), start_step (-1 = none)
        obs/z (n,5) f8   next_obs/z (n,5) f8   actions (n,2) f8   rewards (n,) f8   dones (n,) i8 (1 at the end)
    mask/<source>   (demos,) bytes, disjoint; mask/train, mask/valid, mask/<source>_train, mask/<source>_valid
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import h5py
import numpy as np

from dwl_cli import __version__
from dwl_cli.core.models import RobotConfig, TrackConfig
from dwl_cli.core.spaces import OBS_NAMES
from dwl_cli.errors import InputError
from dwl_cli.files.fs import HDF5_SIGNATURE, read_signature, write_new
from dwl_cli.formats.common import (
    ENV_ID,
    ExportData,
    ExportEpisode,
    Foreign,
    Imported,
    NamedEnv,
    check_env_name,
    env_from_spec,
    env_kwargs,
    env_spec,
    named_env,
    replacing,
    widths,
)
from dwl_cli.formats.reading import (
    SourceGroups,
    attr_str,
    open_h5,
    rows,
    source_kinds,
    text,
)

NAME = "robomimic"
WHAT = "a robomimic HDF5 file"
DIRECTORY = False
LAYOUT = "data/demo_N, mask/<source>, mask/train|valid"
OUT = "the HDF5 file to write"
OPTIONS: tuple[str, ...] = ("valid_fraction", "seed")
READ_OPTIONS: tuple[str, ...] = ("source_keys",)
ROBOMIMIC_GYM_TYPE = 2  # robomimic.envs.env_base.EnvType.GYM_TYPE
VALID_FRACTION = 0.1  # robomimic's split_train_val.py --ratio default
SPLITS = ("train", "valid")
SPLIT_KEY = 3
"""The first spawn key of the split's generators, ``(3, i)``: fixed, as it decides every export's split."""
OBS_KEYS = ("z", "flat")
_SUFFIXES = (".hdf5", ".h5", ".he5")


# ---------------------------------------------------------------- writing
def check_options(*, valid_fraction: float | None = None, seed: int | None = None) -> None:
    """Refuse a validation fraction outside [0, 1) or a negative seed."""
    if valid_fraction is not None and not (isinstance(valid_fraction, (int, float)) and 0 <= valid_fraction < 1):
        raise InputError(f"--valid-fraction: expected a number in [0, 1), got {valid_fraction}.")
    if seed is not None and (not isinstance(seed, int) or seed < 0):
        raise InputError(f"--seed: expected a whole number >= 0, got {seed}.")


def _next_obs(e: ExportEpisode) -> np.ndarray:
    return np.concatenate([e.obs[1:], e.final_obs[None, :]])


def split(demos: dict[str, list[int]], valid_fraction: float, seed: int) -> dict[str, list[int]]:
    """The split's filter keys (``<source>_train``, ``<source>_valid``, ``train``, ``valid``) -> ascending demo numbers.

    Each source's ``int(valid_fraction * n)`` valid demos are drawn by its own generator; {} for fraction 0."""
    if valid_fraction == 0:
        return {}
    keys: dict[str, list[int]] = {"train": [], "valid": []}
    for i, (source, numbers) in enumerate(demos.items()):
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(SPLIT_KEY, i))))
        valid = set(rng.permutation(len(numbers))[:int(valid_fraction * len(numbers))].tolist())
        keys[f"{source}_train"] = [n for j, n in enumerate(numbers) if j not in valid]
        keys[f"{source}_valid"] = [n for j, n in enumerate(numbers) if j in valid]
        keys["train"] += keys[f"{source}_train"]
        keys["valid"] += keys[f"{source}_valid"]
    keys["train"].sort()
    keys["valid"].sort()
    return keys


def write(out: Path, data: ExportData, *, force: bool = False, valid_fraction: float | None = None,
          seed: int | None = None) -> None:
    """Write ``data`` to ``out`` in robomimic's layout (see the module docstring)."""
    demos: dict[str, list[int]] = {n: [] for n, _ in data.sources}
    for i, e in enumerate(data.episodes):
        demos[e.source].append(i)
    splits = split(demos, VALID_FRACTION if valid_fraction is None else valid_fraction, seed or 0)
    clash = next((s for s in demos if s in splits), None)
    if clash is not None:
        raise InputError(f"source '{clash}': its filter key mask/{clash} would be a key of the train/valid split "
                         "(train, valid, <source>_train, <source>_valid); export with --valid-fraction 0 (no split).")
    env_args = {"env_name": ENV_ID, "type": ROBOMIMIC_GYM_TYPE, "env_kwargs": env_kwargs(data.track, data.robot)}
    with replacing(out, force, directory=DIRECTORY) as tmp:
        image = io.BytesIO()
        with h5py.File(image, "w", libver="v108") as f:  # compact headers: HDF5 1.8 and later
            g = f.create_group("data")
            g.attrs.update(total=sum(e.steps for e in data.episodes), env_args=json.dumps(env_args),
                           dwl_sources=json.dumps([{"name": n, "kind": k} for n, k in data.sources]),
                           dwl_version=__version__)
            for i, e in enumerate(data.episodes):
                d = g.create_group(f"demo_{i}")
                d.attrs.update(num_samples=e.steps, source=e.source, kind=e.kind, run=e.run, start_step=e.start_step)
                dones = np.zeros(e.steps, dtype=np.int64)
                dones[-1:] = 1
                d.create_group("obs").create_dataset("z", data=e.obs)
                d.create_group("next_obs").create_dataset("z", data=_next_obs(e))
                for key, values in (("actions", e.act), ("rewards", e.rewards), ("dones", dones)):
                    d.create_dataset(key, data=values)
            mask = f.create_group("mask")
            for key, numbers in {**demos, **splits}.items():
                mask.create_dataset(key, data=np.array([f"demo_{n}" for n in numbers], dtype="S"))
        write_new(tmp, image.getbuffer())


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


def is_split(key: str, keys: set[str]) -> bool:
    """Whether filter key ``key`` is a split (``train``, ``valid``, ``<k>_train`` / ``<k>_valid`` beside ``<k>``)."""
    if key in SPLITS:
        return True
    base, _, tail = key.rpartition("_")
    return tail in SPLITS and base in keys


def _masks(path: Path, f: h5py.File, source_keys: tuple[str, ...] | None) -> dict[str, str]:
    """demo -> the source key that lists it; two source keys listing one demo are refused."""
    masks = f["mask"] if "mask" in f and isinstance(f["mask"], h5py.Group) else {}
    keys = set(masks)
    if source_keys is None:
        chosen = [k for k in masks if not is_split(k, keys)]
    else:
        unknown = [k for k in source_keys if k not in keys]
        if unknown:
            raise InputError(f"--source-keys: {', '.join(unknown)} {'is not a filter key' if len(unknown) == 1 else 'are not filter keys'} "
                             f"of {path}; its filter keys are {', '.join(sorted(keys)) or 'none'}.")
        chosen = list(dict.fromkeys(source_keys))
    by_mask: dict[str, str] = {}
    for key in chosen:
        for raw in np.asarray(masks[key][()]).reshape(-1):
            demo = text(raw)
            if demo in by_mask:
                raise InputError(
                    f"{path}: filter keys mask/{by_mask[demo]} and mask/{key} both list {demo}; dwl takes each "
                    "demo's source from the one filter key that lists it, so they must be disjoint. Choose the "
                    "keys that are sources with --source-keys K1,K2."
                )
            by_mask[demo] = key
    return by_mask


def _obs(path: Path, demo: str, obs_g: h5py.Group, n: int) -> np.ndarray:
    """(n, 5): ``obs/z``, ``obs/flat``, or the columns ``obs/lr`` ... ``obs/flag`` side by side."""
    where = f"data/{demo}/obs"
    unknown = [k for k in obs_g if k not in OBS_KEYS + OBS_NAMES]
    if unknown:
        raise InputError(
            f"{path}: {where}: unknown observation keys {', '.join(sorted(unknown)[:8])}; dwl's observations are "
            f"'z' or 'flat' of shape (n, 5), or {', '.join(OBS_NAMES)}: this file holds another robot's observations."
        )
    for key in OBS_KEYS:
        if key in obs_g:
            return rows(path, f"{where}/{key}", obs_g[key][()], 5)
    if all(k in obs_g for k in OBS_NAMES):
        cols = [np.asarray(obs_g[k][()]) for k in OBS_NAMES]
        if any(c.size != n for c in cols):
            raise InputError(f"{path}: {where}: each of {', '.join(OBS_NAMES)} must have one value per action.")
        return rows(path, where, np.column_stack([c.reshape(n) for c in cols]), 5)
    raise InputError(
        f"{path}: {where}: expected a dataset 'z' or 'flat' of shape (n, 5) or datasets "
        f"{', '.join(OBS_NAMES)}; found {', '.join(obs_g) or 'none'}."
    )


def _flat(path: Path, demo: str, obs_g: h5py.Group, width: int) -> np.ndarray:
    """(n, width): ``obs/flat`` or ``obs/z`` of a foreign env's file."""
    for key in ("flat", "z"):
        if key in obs_g:
            return rows(path, f"data/{demo}/obs/{key}", obs_g[key][()], width)
    raise InputError(f"{path}: data/{demo}/obs: expected a dataset 'flat' of shape (n, {width}) (robomimic's gym "
                     f"observations); found {', '.join(obs_g) or 'none'}.")


def _env_spec(path: Path, f: h5py.File) -> dict | None:
    data = f["data"] if "data" in f and isinstance(f["data"], h5py.Group) else None
    return None if data is None else env_spec(data.attrs.get("env_args"))


def read(path: Path, *, source_keys: tuple[str, ...] | None = None, foreign: Foreign | None = None) -> Imported:
    """The points per source of a robomimic file (see the module docstring); ``foreign``: of that env, whose
    observations are ``obs/flat`` (robomimic's EnvGym) or ``obs/z`` (n, d)."""
    path = Path(path)
    d_obs, d_act = widths(foreign)
    with open_h5(path, "a robomimic file") as f:
        if "data" not in f or not isinstance(f["data"], h5py.Group):
            raise InputError(f"{path}: no 'data' group; expected a robomimic file (data/demo_N) or a Minari dataset directory.")
        spec = _env_spec(path, f)
        check_env_name(spec.get("env_name") if spec else None, path, "data.attrs['env_args'] env_name", "robomimic files",
                       foreign)
        demos = sorted((k for k in f["data"] if re.fullmatch(r"demo_\d+", k)), key=lambda k: int(k[5:]))
        if not demos:
            raise InputError(f"{path}: 'data' has no demo_N groups; expected a robomimic file.")
        kinds = source_kinds(f["data"].attrs.get("dwl_sources"))
        by_mask = _masks(path, f, source_keys)
        groups = SourceGroups(kinds)
        for demo in demos:
            d = f["data"][demo]
            if "actions" not in d or "obs" not in d:
                raise InputError(f"{path}: data/{demo}: expected datasets 'actions' and 'obs/...'.")
            act = rows(path, f"data/{demo}/actions", d["actions"][()], d_act)
            obs = _obs(path, demo, d["obs"], len(act)) if foreign is None else _flat(path, demo, d["obs"], d_obs)
            if len(obs) != len(act):
                raise InputError(f"{path}: data/{demo}: {len(obs)} observations for {len(act)} actions; expected as many.")
            name = by_mask.get(demo) or attr_str(d.attrs, "source")
            kind = kinds.get(name) if name else None
            groups.add(name, kind or attr_str(d.attrs, "kind"), obs, act)
        return groups.imported(path, NAME, "demos", "filter keys")


def recorded_env(path: Path, *, track: bool = True,
                 robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
    """The track and robot ``data.attrs['env_args']`` records (as dwl's export writes it), or None."""
    path = Path(path)
    with open_h5(path, "a robomimic file") as f:
        spec = _env_spec(path, f)
    return env_from_spec(spec, path, "data.attrs['env_args']", track=track, robot=robot)


def recorded_env_id(path: Path) -> NamedEnv | None:
    """The env ``data.attrs['env_args']`` names (``env_name``, ``env_kwargs``), or None."""
    path = Path(path)
    try:
        with open_h5(path, "a robomimic file") as f:
            spec = _env_spec(path, f)
    except InputError:
        return None  # read names the problem
    return named_env(spec, path, "data.attrs['env_args'] env_name", "env_name", "env_kwargs")
