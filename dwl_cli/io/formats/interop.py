"""Files of the ecosystem: robomimic HDF5 and Minari datasets, written and read.

These files are not the store, but they are dwl's other HDF5 files, so they live in the store
package, the only one that imports h5py.  Nothing here touches a store; :mod:`dwl_cli.workflows.exports` turns a store into
:class:`Episode` s and :mod:`dwl_cli.workflows.demonstrations` adds what is read to one.

**Episodes.**  A source's points are cut into episodes where they stop being consecutive steps of
one stored run: a demonstration run is one episode, each confirmed or advised stretch of a
practice run is one, and points imported without a run form one episode per block.  An episode
of n points has the points' observations (n, 5) and actions (n, 2) (for advice data, the
corrected actions), the per-step rewards of the run it was taken from (the increments of
:func:`dwl_cli.sim.rewards_so_far`, so a whole run's sum to its reward; 0 without a run), and a
final observation: the run's next one, or, when the episode ends the run (the simulator keeps no
observation after the last step) or has no run, its last observation repeated.  It *terminates*
when it ends a run that succeeded or left the corridor, and is *truncated* otherwise.

**robomimic** (``robomimic/utils/file_utils.py``, ``SequenceDataset``)::

    data            attrs: total (samples), env_args (JSON: env_name "dwl/Racetrack-v0", type 2 =
                    robomimic's EnvType.GYM_TYPE, env_kwargs {track, robot} for gym.make),
                    dwl_sources (JSON [{name, kind}])
    data/demo_N     attrs: num_samples, source, kind, run (-1 = none), start_step (-1 = none)
        obs/z (n,5) f8   next_obs/z (n,5) f8   actions (n,2) f8   rewards (n,) f8   dones (n,) i8
    mask/<source>   (demos,) bytes: the demos of each source; the sources' masks are disjoint

``dones`` is 1 at the last sample of every demo (robomimic's "done at the end of the trajectory"
convention); the Minari export keeps termination and truncation apart.

**Minari** (what ``minari.create_dataset_from_buffers`` of minari 0.5.4 writes, HDF5 format)::

    DIR/data/metadata.json    dataset_id, total_episodes, total_steps, data_format "hdf5",
                              observation_space, action_space (minari's JSON of a Box),
                              env_spec (JSON, so that recover_environment() makes the env),
                              minari_version, author, algorithm_name, description, ...
    DIR/data/main_data.hdf5   episode_N  attrs: id, total_steps, source, kind, run, start_step
        observations (n+1,5) f8  actions (n,2) f8  rewards (n,) f8  terminations (n,) b  truncations (n,) b

``minari.MinariDataset("DIR/data")`` loads it; exported to ``$MINARI_DATASETS_PATH/<dataset_id>``,
``minari.load_dataset(dataset_id)`` does.

**Import** (:func:`read_dataset`): a robomimic file (observations ``obs/z`` (n, 5) or ``obs/lr``,
``cr``, ``rr``, ``ratio``, ``flag``; actions (n, 2)), each demo's source taken from the filter
key that lists it (filter keys must then be disjoint), else its ``source`` attribute; or a Minari
dataset with Box (5,) observations and Box (2,) actions, each episode's source from its
``source`` attribute, the final observation dropped.  Demos without a source are given the
caller's default.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from pydantic import ValidationError

from dwl_cli import __version__
from dwl_cli.core.models import (
    PolicyConfig,
    RobotConfig,
    TrackConfig,
)
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES, action_bounds, obs_bounds
from dwl_cli.errors import InputError
from dwl_cli.io.files import HDF5_SIGNATURE, current_umask, read_signature
from dwl_cli.io.loaders import validation_message

ENV_ID = "dwl/Racetrack-v0"
ROBOMIMIC_GYM_TYPE = 2  # robomimic.envs.env_base.EnvType.GYM_TYPE
MINARI_VERSION = "0.5.4"  # the minari whose on-disk format this writes (checked by the tests)
FORMATS = ("robomimic", "minari")
_DATASET_ID = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?(?:-v\d+)?$")


@dataclass(frozen=True)
class Episode:
    """One exported episode: n consecutive points of one source.

    obs (n, 5) f8, act (n, 2) f8, rewards (n,) f8, final_obs (5,) f8 (the observation after the
    last step); run: the stored run the points were taken from (-1 = none), start_step its step
    of the first point (-1 = none).
    """

    source: str
    kind: str
    run: int
    start_step: int
    obs: np.ndarray
    act: np.ndarray
    rewards: np.ndarray
    final_obs: np.ndarray
    terminated: bool

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])


@dataclass(frozen=True)
class ExportData:
    """Everything an export writes: the episodes in store order and the store's configs.

    sources: (name, kind) of every source in insertion order, including those with no points.
    """

    sources: tuple[tuple[str, str], ...]
    episodes: tuple[Episode, ...]
    track: TrackConfig
    robot: RobotConfig


@dataclass(frozen=True)
class SourcePoints:
    """Points read from a file for one source: obs (n, 5) f8, act (n, 2) f8.

    name None = the caller's default source; kind None = not said by the file (teacher).
    """

    name: str | None
    kind: str | None
    obs: np.ndarray
    act: np.ndarray
    episodes: int


@dataclass(frozen=True)
class Imported:
    """What :func:`read_dataset` found: its format and the points per source, in file order."""

    path: Path
    format: str
    sources: tuple[SourcePoints, ...]


# ---------------------------------------------------------------- cutting a source into episodes
def stretches(origin_run: np.ndarray, origin_step: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` index ranges of consecutive steps of one run, from (n,) origin arrays.

    A new range starts where the run changes or the step is not the previous step + 1; points
    without a run (-1) that follow each other form one range.
    """
    n = len(origin_run)
    if n == 0:
        return []
    run, step = np.asarray(origin_run), np.asarray(origin_step)
    has_step = (run[1:] >= 0) & (step[1:] >= 0)
    cut = (run[1:] != run[:-1]) | (has_step & (step[1:] != step[:-1] + 1))
    starts = np.concatenate([[0], np.flatnonzero(cut) + 1])
    ends = np.concatenate([starts[1:], [n]])
    return [(int(s), int(e)) for s, e in zip(starts, ends)]


def check_dataset_id(dataset_id: str) -> str:
    if not _DATASET_ID.match(dataset_id):
        raise InputError(
            f"--dataset-id: '{dataset_id}' is not a Minari dataset id; expected (namespace/)name(-vN) "
            "of letters, digits, '-' and '_', e.g. dwl/paper-v0."
        )
    return dataset_id


def default_dataset_id(track: TrackConfig) -> str:
    """``dwl/<track name>-v0``, the name made of Minari's allowed characters."""
    return f"dwl/{re.sub(r'[^-_A-Za-z0-9]', '-', track.name).strip('-') or 'track'}-v0"


def box_json(low: np.ndarray, high: np.ndarray) -> str:
    """A float64 Box as minari's ``serialize_space`` writes it."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return json.dumps({"type": "Box", "dtype": "float64", "shape": list(low.shape),
                       "low": low.tolist(), "high": high.tolist()})


def env_spec_json(track: TrackConfig, robot: RobotConfig) -> str:
    """Gymnasium's ``EnvSpec.to_json`` of dwl/Racetrack-v0 on this track and robot."""
    return json.dumps({
        "id": ENV_ID, "entry_point": "dwl_cli.gym:RacetrackEnv", "reward_threshold": None,
        "nondeterministic": False, "max_episode_steps": None, "order_enforce": True,
        "disable_env_checker": False, "kwargs": _env_kwargs(track, robot), "additional_wrappers": [],
        "vector_entry_point": "dwl_cli.gym:RacetrackVectorEnv",
    })


def _env_kwargs(track: TrackConfig, robot: RobotConfig) -> dict[str, Any]:
    return {"track": track.model_dump(mode="json"), "robot": robot.model_dump(mode="json")}


def _spaces(robot: RobotConfig) -> tuple[str, str]:
    policy = PolicyConfig.for_robot(robot)
    return (box_json(np.array(policy.obs_low), np.array(policy.obs_high)),
            box_json(*action_bounds(robot)))


def _next_obs(e: Episode) -> np.ndarray:
    """(n, 5): observation after each step, the final one last."""
    return np.concatenate([e.obs[1:], e.final_obs[None, :]])


# ---------------------------------------------------------------- writing (atomically)
@contextmanager
def _replacing(out: Path, force: bool, directory: bool) -> Iterator[Path]:
    """A temporary path beside ``out``, put in its place when the block ends normally."""
    out = Path(out)
    if out.exists() and not force:
        raise InputError(f"{out}: already exists; pass --force to replace it, or choose another path.")
    if out.exists() and out.is_dir() != directory:
        raise InputError(f"{out}: exists and is {'a file' if directory else 'a directory'}; "
                         f"expected {'a directory' if directory else 'a file'} path.")
    if not out.parent.is_dir():
        raise InputError(f"{out}: the directory {out.parent} does not exist; create it first.")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    target = tmp if directory else tmp / out.name
    try:
        yield target
        if directory:
            os.chmod(tmp, 0o777 & ~current_umask())
        if out.exists():
            shutil.rmtree(out) if directory else out.unlink()
        os.replace(target, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def write_robomimic(out: Path, data: ExportData, *, force: bool = False) -> None:
    """Write ``data`` to ``out`` in robomimic's layout (see the module docstring)."""
    env_args = {"env_name": ENV_ID, "type": ROBOMIMIC_GYM_TYPE, "env_kwargs": _env_kwargs(data.track, data.robot)}
    with _replacing(out, force, directory=False) as tmp, h5py.File(tmp, "w", locking=False) as f:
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


def write_minari(out: Path, data: ExportData, dataset_id: str, *, force: bool = False) -> None:
    """Write ``data`` as the Minari dataset directory ``out`` (``out/data/...``)."""
    check_dataset_id(dataset_id)
    obs_space, act_space = _spaces(data.robot)
    with _replacing(out, force, directory=True) as tmp:
        (tmp / "data").mkdir()
        with h5py.File(tmp / "data" / "main_data.hdf5", "w", locking=False, track_order=True) as f:
            for i, e in enumerate(data.episodes):
                g = f.create_group(f"episode_{i}")
                g.attrs.update(id=i, total_steps=e.steps, source=e.source, kind=e.kind, run=e.run,
                               start_step=e.start_step)
                g.create_dataset("observations", data=np.concatenate([e.obs, e.final_obs[None, :]]))
                g.create_dataset("actions", data=e.act)
                g.create_dataset("rewards", data=e.rewards)
                g.create_dataset("terminations", data=np.arange(e.steps) == e.steps - 1 if e.terminated
                                 else np.zeros(e.steps, dtype=bool))
                g.create_dataset("truncations", data=np.zeros(e.steps, dtype=bool) if e.terminated
                                 else np.arange(e.steps) == e.steps - 1)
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
            "requirements": [f"dwl[gym]=={__version__}"],
            "minari_version": MINARI_VERSION,
            "dwl_sources": [{"name": n, "kind": k} for n, k in data.sources],
        }
        size = (tmp / "data" / "main_data.hdf5").stat().st_size
        metadata["dataset_size"] = round(size / 1e6, 1)
        (tmp / "data" / "metadata.json").write_text(json.dumps(metadata))


# ---------------------------------------------------------------- reading
def detect(path: Path) -> str | None:
    """'minari' for a Minari dataset directory, 'robomimic' for an HDF5 file, else None."""
    path = Path(path)
    if path.is_dir():
        return "minari"
    try:
        head = read_signature(path)
    except OSError:
        return None
    if head == HDF5_SIGNATURE:
        return "robomimic"
    if path.suffix.lower() in (".hdf5", ".h5", ".he5"):
        raise InputError(f"{path}: not an HDF5 file (its first bytes are not HDF5's signature); expected a "
                         "robomimic file (data/demo_N), a Minari dataset directory, a teleop log or recorded pairs.")
    return None


def read_dataset(path: Path) -> Imported:
    """The points per source of a robomimic file or a Minari dataset directory (not yet range-checked)."""
    path = Path(path)
    fmt = detect(path)
    if fmt == "minari":
        return _read_minari(path)
    if fmt == "robomimic":
        return _read_robomimic(path)
    raise InputError(f"{path}: not a robomimic HDF5 file or a Minari dataset directory.")


@contextmanager
def _h5(path: Path, what: str) -> Iterator[h5py.File]:
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as e:
        raise InputError(f"{path}: cannot be read as {what} ({e}).") from None
    with f:
        try:
            yield f
        except (KeyError, ValueError, TypeError, OSError) as e:
            raise InputError(f"{path}: damaged {what} ({e}); expected the layout in `dwl export --help`.") from None


def _rows(path: Path, where: str, a: Any, width: int) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 2 or arr.shape[1] != width or not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"{path}: {where}: expected numbers of shape (n, {width}), got {arr.dtype} {arr.shape}.")
    return arr.astype(np.float64)


def _attr_str(attrs: h5py.AttributeManager, key: str) -> str | None:
    v = attrs.get(key)
    if v is None:
        return None
    return v.decode() if isinstance(v, bytes) else str(v)


def _group(sources: dict, order: list, name: str | None, kind: str | None, obs: np.ndarray, act: np.ndarray) -> None:
    if name not in sources:
        sources[name] = {"kind": kind, "obs": [], "act": []}
        order.append(name)
    sources[name]["obs"].append(obs)
    sources[name]["act"].append(act)


def _collect(path: Path, fmt: str, sources: dict, order: list) -> Imported:
    out = []
    for name in order:
        s = sources[name]
        if not s["obs"]:
            continue
        out.append(SourcePoints(name, s["kind"], np.concatenate(s["obs"]), np.concatenate(s["act"]), len(s["obs"])))
    if not out:
        raise InputError(f"{path}: has no {'demos' if fmt == 'robomimic' else 'episodes'} with data.")
    return Imported(path, fmt, tuple(out))


def _kinds(text: Any) -> dict[str, str]:
    try:
        return {d["name"]: d["kind"] for d in (json.loads(text) if isinstance(text, (str, bytes)) else text or [])}
    except (ValueError, TypeError, KeyError):
        return {}


def _read_robomimic(path: Path) -> Imported:
    with _h5(path, "a robomimic file") as f:
        if "data" not in f or not isinstance(f["data"], h5py.Group):
            raise InputError(f"{path}: no 'data' group; expected a robomimic file (data/demo_N) or a Minari dataset directory.")
        demos = sorted((k for k in f["data"] if re.fullmatch(r"demo_\d+", k)), key=lambda k: int(k[5:]))
        if not demos:
            raise InputError(f"{path}: 'data' has no demo_N groups; expected a robomimic file.")
        kinds = _kinds(f["data"].attrs.get("dwl_sources"))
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
        sources: dict = {}
        order: list = [n for n in kinds]
        for n in order:
            sources[n] = {"kind": kinds[n], "obs": [], "act": []}
        for demo in demos:
            d = f["data"][demo]
            if "actions" not in d or "obs" not in d:
                raise InputError(f"{path}: data/{demo}: expected datasets 'actions' and 'obs/...'.")
            act = _rows(path, f"data/{demo}/actions", d["actions"][()], 2)
            obs_g = d["obs"]
            if "z" in obs_g:
                obs = _rows(path, f"data/{demo}/obs/z", obs_g["z"][()], 5)
            elif all(k in obs_g for k in OBS_NAMES):
                cols = [np.asarray(obs_g[k][()]).reshape(len(act), -1) if np.asarray(obs_g[k][()]).size == len(act)
                        else None for k in OBS_NAMES]
                if any(c is None for c in cols):
                    raise InputError(f"{path}: data/{demo}/obs: each of {', '.join(OBS_NAMES)} must have one value per action.")
                obs = _rows(path, f"data/{demo}/obs", np.column_stack(cols), 5)
            else:
                raise InputError(
                    f"{path}: data/{demo}/obs: expected a dataset 'z' of shape (n, 5) or datasets "
                    f"{', '.join(OBS_NAMES)}; found {', '.join(obs_g) or 'none'}."
                )
            if len(obs) != len(act):
                raise InputError(f"{path}: data/{demo}: {len(obs)} observations for {len(act)} actions; expected as many.")
            name = by_mask.get(demo) or _attr_str(d.attrs, "source")
            kind = kinds.get(name) if name else None
            _group(sources, order, name, kind or _attr_str(d.attrs, "kind"), obs, act)
        return _collect(path, "robomimic", sources, order)


def _box(path: Path, field: str, text: Any, width: int) -> None:
    try:
        space = json.loads(text) if isinstance(text, str) else text
        ok = space["type"] == "Box" and list(space["shape"]) == [width]
    except (ValueError, TypeError, KeyError):
        ok = False
    if not ok:
        raise InputError(
            f"{path}: metadata.json: {field}: expected a Box of shape ({width},) (dwl's "
            f"{'observations' if width == 5 else 'actions'}), got {str(text)[:80]}."
        )


def _read_minari(path: Path) -> Imported:
    data = path / "data" if (path / "data" / "metadata.json").is_file() else path
    meta_file = data / "metadata.json"
    if not meta_file.is_file():
        raise InputError(f"{path}: is a directory without metadata.json or data/metadata.json; expected a Minari "
                         "dataset directory, a robomimic HDF5 file, a teleop log or recorded pairs.")
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{meta_file}: not readable JSON ({e}).") from None
    if not isinstance(meta, dict) or meta.get("data_format", "hdf5") != "hdf5":
        raise InputError(f"{meta_file}: data_format: expected 'hdf5', got {meta.get('data_format') if isinstance(meta, dict) else meta!r}; "
                         "re-create the dataset with data_format='hdf5'.")
    _box(meta_file, "observation_space", meta.get("observation_space"), 5)
    _box(meta_file, "action_space", meta.get("action_space"), 2)
    kinds = _kinds(meta.get("dwl_sources"))
    main = data / "main_data.hdf5"
    if not main.is_file():
        raise InputError(f"{path}: no main_data.hdf5 beside metadata.json; expected a Minari dataset in HDF5 format.")
    with _h5(main, "a Minari data file") as f:
        episodes = sorted((k for k in f if re.fullmatch(r"episode_\d+", k)), key=lambda k: int(k[8:]))
        sources: dict = {n: {"kind": k, "obs": [], "act": []} for n, k in kinds.items()}
        order: list = list(kinds)
        for ep in episodes:
            g = f[ep]
            if "observations" not in g or "actions" not in g:
                raise InputError(f"{main}: {ep}: expected datasets 'observations' and 'actions'.")
            obs = _rows(main, f"{ep}/observations", g["observations"][()], 5)
            act = _rows(main, f"{ep}/actions", g["actions"][()], 2)
            if len(obs) != len(act) + 1:
                raise InputError(f"{main}: {ep}: {len(obs)} observations for {len(act)} actions; expected one more "
                                 "observation than actions (the final one).")
            name = _attr_str(g.attrs, "source")
            kind = (kinds.get(name) if name else None) or _attr_str(g.attrs, "kind")
            _group(sources, order, name, kind, obs[:-1], act)
        return _collect(path, "minari", sources, order)


def recorded_env(path: Path) -> tuple[TrackConfig, RobotConfig] | None:
    """The track and robot a robomimic file's ``env_args`` or a Minari dataset's ``env_spec`` records
    (as dwl's exports write them), or None when it records none."""
    path = Path(path)
    if detect(path) == "minari":
        data = path / "data" if (path / "data" / "metadata.json").is_file() else path
        where = data / "metadata.json"
        try:
            text = json.loads(where.read_text()).get("env_spec")
        except (OSError, ValueError, AttributeError):
            return None  # read_dataset names the problem
        field_name = "env_spec"
    else:
        where, field_name = path, "data.attrs['env_args']"
        with _h5(path, "a robomimic file") as f:
            text = f["data"].attrs.get("env_args") if "data" in f and isinstance(f["data"], h5py.Group) else None
    if isinstance(text, bytes):
        text = text.decode()
    try:
        spec = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        spec = None
    kwargs = (spec.get("env_kwargs") or spec.get("kwargs")) if isinstance(spec, dict) else None
    if not isinstance(kwargs, dict) or "track" not in kwargs:
        return None
    try:
        return TrackConfig.model_validate(kwargs["track"]), RobotConfig.model_validate(kwargs.get("robot") or {})
    except ValidationError as e:
        raise InputError(validation_message(f"{where}: {field_name}: the recorded track or robot", e)
                         + " Or pass --track (and --robot) to choose them.") from None


def check_ranges(imported: Imported, policy: PolicyConfig, robot: RobotConfig) -> None:
    """Refuse (naming the file, source, row and field) values that are not finite or out of bounds."""
    low = np.concatenate([obs_bounds(policy)[0], action_bounds(robot)[0]])
    high = np.concatenate([obs_bounds(policy)[1], action_bounds(robot)[1]])
    names = OBS_NAMES + ACT_NAMES
    for s in imported.sources:
        rows = np.column_stack([s.obs, s.act])
        bad = ~np.isfinite(rows) | (rows < low) | (rows > high)
        if bad.any():
            i, j = (int(x) for x in np.argwhere(bad)[0])
            raise InputError(
                f"{imported.path}: source {s.name or '(default)'}, point {i}: field '{names[j]}': {rows[i, j]} is "
                f"outside [{low[j]:g}, {high[j]:g}]; nothing was stored."
            )
