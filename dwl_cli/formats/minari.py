"""The Minari format: a dataset directory as ``minari.create_dataset_from_buffers`` 0.5.4 writes it (HDF5).

Import rules and Minari's tools on it: docs/interop.md ("Exports", "Import").  Layout::

    DIR/data/metadata.json    dataset_id, data_format "hdf5", observation_space, action_space, env_spec, ...
    DIR/data/main_data.hdf5   episode_N  attrs: id, total_steps, source, kind, run, start_step
        observations (n+1,5) f8  actions (n,2) f8  rewards (n,) f8  terminations (n,) b  truncations (n,) b
        infos/  (n+1,) each: progress f8, steps i8, execution_reward f8, outcome str, source str, kind str, run i8
"""

from __future__ import annotations

import io
import json
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dwl_cli import DISTRIBUTION, __version__
from dwl_cli.core.models import ObsScaling, RobotConfig, TrackConfig
from dwl_cli.core.spaces import action_bounds
from dwl_cli.errors import InputError
from dwl_cli.files.fs import read_input, write_new
from dwl_cli.formats.common import (
    ExportData,
    Foreign,
    Imported,
    NamedEnv,
    box_json,
    check_env_name,
    env_from_spec,
    env_spec,
    env_spec_json,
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
from dwl_cli.files.loaders import parser_limit

NAME = "minari"
WHAT = "a Minari dataset directory"
DIRECTORY = True
LAYOUT = "metadata.json, main_data.hdf5"
OUT = "the dataset directory (OUT/data/...)"
OPTIONS = ("dataset_id",)
READ_OPTIONS: tuple[str, ...] = ()
MINARI_VERSION = "0.5.4"  # the minari whose on-disk format this writes (checked by the tests)
_DATASET_ID = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?(?:-v\d+)?$")


# ---------------------------------------------------------------- writing
def check_dataset_id(dataset_id: str) -> str:
    if not _DATASET_ID.match(dataset_id):
        raise InputError(
            f"--dataset-id: '{dataset_id}' is not a Minari dataset id; expected (namespace/)name(-vN) "
            "of letters, digits, '-' and '_', e.g. dwl/paper-v0."
        )
    return dataset_id


def check_options(*, dataset_id: str | None = None) -> None:
    """Refuse a dataset id Minari would not take."""
    if dataset_id is not None:
        check_dataset_id(dataset_id)


def default_dataset_id(track: TrackConfig) -> str:
    """``dwl/<track name>-v0``, the name made of Minari's allowed characters."""
    return f"dwl/{re.sub(r'[^-_A-Za-z0-9]', '-', track.name).strip('-') or 'track'}-v0"


def _spaces(robot: RobotConfig) -> tuple[str, str]:
    policy = ObsScaling.for_robot(robot)
    return (box_json(np.array(policy.obs_low), np.array(policy.obs_high)),
            box_json(*action_bounds(robot)))


def write(out: Path, data: ExportData, *, force: bool = False, dataset_id: str | None = None) -> None:
    """Write ``data`` as the dataset directory ``out``; ``dataset_id`` None: :func:`default_dataset_id`."""
    dataset_id = check_dataset_id(dataset_id or default_dataset_id(data.track))
    obs_space, act_space = _spaces(data.robot)
    with replacing(out, force, directory=DIRECTORY) as tmp:
        (tmp / "data").mkdir()
        image = io.BytesIO()
        with h5py.File(image, "w", track_order=True, libver="v108") as f:  # compact headers: HDF5 1.8 and later
            for i, e in enumerate(data.episodes):
                g = f.create_group(f"episode_{i}")
                g.attrs.update(id=i, total_steps=e.steps, source=e.source, kind=e.kind, run=e.run,
                               start_step=e.start_step)
                last = np.arange(e.steps) == e.steps - 1
                never = np.zeros(e.steps, dtype=bool)
                for key, values in (("observations", np.concatenate([e.obs, e.final_obs[None, :]])),
                                    ("actions", e.act), ("rewards", e.rewards),
                                    ("terminations", last if e.terminated else never),
                                    ("truncations", never if e.terminated else last)):
                    g.create_dataset(key, data=values)
                infos = g.create_group("infos")
                for key, values in e.infos().items():
                    infos.create_dataset(key, data=values, dtype=h5py.string_dtype() if values.dtype.kind == "O" else None)
        main = image.getbuffer()
        write_new(tmp / "data" / "main_data.hdf5", main)
        sources = ", ".join(f"{n} ({k})" for n, k in data.sources)
        metadata = {
            "total_episodes": len(data.episodes),
            "total_steps": int(sum(e.steps for e in data.episodes)),
            "data_format": "hdf5",
            "jpeg_encoding": False,
            "observation_space": obs_space,
            "action_space": act_space,
            "env_spec": env_spec_json(data.track, data.robot),
            "dataset_id": dataset_id,
            "algorithm_name": "dwl (Demonstration Weight Learning, Argall et al. 2009)",
            "author": ["dwl"],
            "author_email": [""],
            "code_permalink": "",
            "description": (f"dwl store exported on track {data.track.name}: one episode per stretch of a "
                            f"source's points; episode attribute 'source' names it. Sources: {sources}."),
            "requirements": [f"{DISTRIBUTION}[gym]=={__version__}"],
            "minari_version": MINARI_VERSION,
            "dwl_sources": [{"name": n, "kind": k} for n, k in data.sources],
        }
        metadata["dataset_size"] = round(main.nbytes / 1e6, 1)
        write_new(tmp / "data" / "metadata.json", json.dumps(metadata).encode())


# ---------------------------------------------------------------- reading
def sniff(path: Path) -> bool:
    """A directory (read then names what is missing in it), but a LeRobot dataset's (meta/info.json)."""
    return Path(path).is_dir() and not (Path(path) / "meta" / "info.json").is_file()


def _data_dir(path: Path) -> Path:
    """DIR/data when it holds metadata.json (an exported DIR), else DIR itself (minari's data_path)."""
    return path / "data" if (path / "data" / "metadata.json").is_file() else path


def _box(path: Path, field: str, text: Any, width: int, foreign: Foreign | None = None) -> None:
    try:
        space = json.loads(text) if isinstance(text, str) else text
        ok = space["type"] == "Box" and list(space["shape"]) == [width]
    except (ValueError, TypeError, KeyError, RecursionError):
        ok = False
    if not ok and foreign is not None:
        raise InputError(f"{path}: metadata.json: {field}: expected a Box of shape ({width},) (env "
                         f"'{foreign.env_id}''s), got {str(text)[:80]}.")
    if not ok:
        raise InputError(
            f"{path}: metadata.json: {field}: expected a Box of shape ({width},) (dwl's "
            f"{'observations' if width == 5 else 'actions'}), got {str(text)[:80]}."
        )


def _metadata(path: Path, foreign: Foreign | None = None) -> tuple[Path, dict]:
    data = _data_dir(path)
    meta_file = data / "metadata.json"
    if not meta_file.is_file():
        raise InputError(f"{path}: is a directory without metadata.json or data/metadata.json; expected a Minari "
                         "dataset directory, a robomimic HDF5 file, a teleop log or recorded pairs.")
    try:
        meta = json.loads(read_input(meta_file, "a Minari metadata.json"))
    except (OSError, ValueError, RecursionError) as e:
        raise InputError(f"{meta_file}: {parser_limit(e) or f'not readable JSON ({e})'}.") from None
    if not isinstance(meta, dict) or meta.get("data_format", "hdf5") != "hdf5":
        raise InputError(f"{meta_file}: data_format: expected 'hdf5', got {meta.get('data_format') if isinstance(meta, dict) else meta!r}; "
                         "re-create the dataset with data_format='hdf5'.")
    spec = env_spec(meta.get("env_spec"))
    check_env_name(spec.get("id") if spec else None, meta_file, "env_spec id", "Minari datasets", foreign)
    d, q = widths(foreign)
    _box(meta_file, "observation_space", meta.get("observation_space"), d, foreign)
    _box(meta_file, "action_space", meta.get("action_space"), q, foreign)
    return data, meta


def _named(main: Path, ep: str, g: Any, key: str) -> str | None:
    """An episode's attribute ``key``, else its step infos' one value of ``key``, else None."""
    name = attr_str(g.attrs, key)
    if name is not None or "infos" not in g or key not in g["infos"]:
        return name
    values = {text(v) for v in np.asarray(g["infos"][key][()]).reshape(-1)}
    if len(values) > 1:
        raise InputError(f"{main}: {ep}/infos/{key}: the steps of one episode name {len(values)} different values "
                         f"({', '.join(sorted(values)[:4])}); expected one {key} per episode.")
    return values.pop() if values else None


def read(path: Path, *, foreign: Foreign | None = None) -> Imported:
    """The points per source of a Minari dataset directory (see the module docstring); ``foreign``: of that env."""
    path = Path(path)
    data, meta = _metadata(path, foreign)
    d, q = widths(foreign)
    kinds = source_kinds(meta.get("dwl_sources"))
    main = data / "main_data.hdf5"
    if not main.is_file():
        raise InputError(f"{path}: no main_data.hdf5 beside metadata.json; expected a Minari dataset in HDF5 format.")
    with open_h5(main, "a Minari data file") as f:
        episodes = sorted((k for k in f if re.fullmatch(r"episode_\d+", k)), key=lambda k: int(k[8:]))
        groups = SourceGroups(kinds)
        for ep in episodes:
            g = f[ep]
            if "observations" not in g or "actions" not in g:
                raise InputError(f"{main}: {ep}: expected datasets 'observations' and 'actions'.")
            obs = rows(main, f"{ep}/observations", g["observations"][()], d)
            act = rows(main, f"{ep}/actions", g["actions"][()], q)
            if len(obs) != len(act) + 1:
                raise InputError(f"{main}: {ep}: {len(obs)} observations for {len(act)} actions; expected one more "
                                 "observation than actions (the final one).")
            name = _named(main, ep, g, "source")
            kind = (kinds.get(name) if name else None) or _named(main, ep, g, "kind")
            groups.add(name, kind, obs[:-1], act)
        return groups.imported(path, NAME, "episodes", "episodes")


def recorded_env(path: Path, *, track: bool = True,
                 robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
    """The (track, robot) metadata.json's ``env_spec`` records in its ``kwargs``, or None."""
    where = _data_dir(Path(path)) / "metadata.json"
    try:
        spec = env_spec(json.loads(read_input(where, "a Minari metadata.json")).get("env_spec"))
    except (OSError, ValueError, AttributeError, InputError, RecursionError):
        return None  # read names the problem
    return env_from_spec(spec, where, "env_spec", track=track, robot=robot)


def recorded_env_id(path: Path) -> NamedEnv | None:
    """The env metadata.json's ``env_spec`` names (``id``, ``kwargs``, as ``recover_environment`` makes it), or None."""
    where = _data_dir(Path(path)) / "metadata.json"
    try:
        spec = env_spec(json.loads(read_input(where, "a Minari metadata.json")).get("env_spec"))
    except (OSError, ValueError, AttributeError, InputError, RecursionError):
        return None  # read names the problem
    return named_env(spec, where, "env_spec id", "id", "kwargs")
