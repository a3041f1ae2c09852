"""What every dataset format shares: the episode types, the :class:`Format` protocol, cutting episodes, the
recorded env and atomic writing.  What an exported episode holds: docs/interop.md, "Exports"."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from pydantic import ValidationError

from dwl_cli.core.models import RobotConfig, TrackConfig
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES
from dwl_cli.errors import InputError
from dwl_cli.files.fs import current_umask, fsync_dir, write_failed
from dwl_cli.files.loaders import DEFAULT_TRACK, ENV_ID, env_kwargs, load_robot, load_track, validation_message

RUNNING, UNKNOWN = "running", "unknown"
"""The outcome info of an observation before a run's end, and of points without a run."""


# ---------------------------------------------------------------- the types
@dataclass(frozen=True)
class ExportEpisode:
    """n consecutive points of one source (a stretch, not a simulated run: that is ``core.types.Episode``).

    obs (n, 5), act (n, 2), rewards (n,), final_obs (5,), progress and so_far (n + 1,) float64 (NaN without a
    run); run, start_step: where the points were taken from (-1 = none); outcome: at final_obs."""

    source: str
    kind: str
    run: int
    start_step: int
    obs: np.ndarray
    act: np.ndarray
    rewards: np.ndarray
    final_obs: np.ndarray
    terminated: bool
    progress: np.ndarray
    so_far: np.ndarray
    outcome: str

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])

    def infos(self) -> dict[str, np.ndarray]:
        """The env's ``info`` at each of the n + 1 observations, key -> (n + 1,) array, plus source, kind, run."""
        n = self.steps
        steps = np.full(n + 1, -1, np.int64) if self.start_step < 0 else self.start_step + np.arange(n + 1)
        outcome = np.array([UNKNOWN if self.start_step < 0 else RUNNING] * n + [self.outcome], dtype=object)
        return {"progress": self.progress, "steps": steps, "execution_reward": self.so_far, "outcome": outcome,
                "source": np.array([self.source] * (n + 1), dtype=object),
                "kind": np.array([self.kind] * (n + 1), dtype=object), "run": np.full(n + 1, self.run, np.int64)}


@dataclass(frozen=True)
class ExportData:
    """Everything an export writes; sources: (name, kind) of every source in insertion order, even empty ones."""

    sources: tuple[tuple[str, str], ...]
    episodes: tuple[ExportEpisode, ...]
    track: TrackConfig
    robot: RobotConfig


@dataclass(frozen=True)
class SourcePoints:
    """Points read for one source: obs (n, 5), act (n, 2) float64; name / kind None: not said by the file."""

    name: str | None
    kind: str | None
    obs: np.ndarray
    act: np.ndarray
    episodes: int


@dataclass(frozen=True)
class Foreign:
    """A Gymnasium env other than dwl's racetrack that a file is read in: its id, observation width d and
    action width q (the file's points are then (n, d) and (n, q))."""

    env_id: str
    obs_dim: int
    act_dim: int


@dataclass(frozen=True)
class NamedEnv:
    """The env a file's metadata names: its id, kwargs ({} when none) and where (file: field) it says so."""

    env_id: str
    kwargs: dict
    where: str


def widths(foreign: Foreign | None) -> tuple[int, int]:
    """(d, q): the racetrack's (5, 2), or the foreign env's."""
    return (len(OBS_NAMES), len(ACT_NAMES)) if foreign is None else (foreign.obs_dim, foreign.act_dim)


def named_env(spec: dict | None, where: Path, field_name: str, id_key: str, kwargs_key: str) -> NamedEnv | None:
    """The env id and kwargs a recorded spec names, or None when it names none."""
    name = spec.get(id_key) if spec else None
    if not isinstance(name, str) or not name:
        return None
    kwargs = spec.get(kwargs_key) if spec else None  # type: ignore[union-attr]
    kwargs = {k: v for k, v in kwargs.items() if k != "render_mode"} if isinstance(kwargs, dict) else {}
    return NamedEnv(name, kwargs, f"{where}: {field_name}")


@dataclass(frozen=True)
class Imported:
    """What a format's ``read`` found, per source in file order; named_by: where the file names sources."""

    path: Path
    format: str
    sources: tuple[SourcePoints, ...]
    named_by: str


class Format(Protocol):
    """A dataset format: a module under ``formats/`` with these names, registered in ``formats.REGISTRY``.

    NAME: the ``--format`` value; WHAT: what a file of it is ('a robomimic HDF5 file'); DIRECTORY: written
    as a directory; LAYOUT, OUT: help texts; OPTIONS / READ_OPTIONS: extra keywords of ``write`` / ``read``.
    """

    NAME: str
    WHAT: str
    DIRECTORY: bool
    LAYOUT: str
    OUT: str
    OPTIONS: tuple[str, ...]
    READ_OPTIONS: tuple[str, ...]

    def check_options(self, **options: Any) -> None:
        """Refuse bad option values before anything is read (the options given, None left out)."""

    def write(self, out: Path, data: ExportData, *, force: bool = False, **options: Any) -> None:
        """Write ``data`` to ``out`` atomically (see :func:`replacing`); ``out`` exists: refused unless ``force``."""

    def sniff(self, path: Path) -> bool:
        """Whether ``path`` is in this format; InputError when its name claims it but it is not."""

    def read(self, path: Path, **options: Any) -> Imported:
        """The points per source of ``path``, not yet range-checked; InputError for another env's file
        (``foreign``: a :class:`Foreign` env's file, read at its widths)."""

    def recorded_env(self, path: Path, *, track: bool = True,
                     robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
        """The track and robot ``path`` records (see :func:`env_from_spec`), or None."""

    def recorded_env_id(self, path: Path) -> NamedEnv | None:
        """The env id and kwargs ``path``'s metadata names, or None (read then names any problem)."""


# ---------------------------------------------------------------- cutting a source into episodes
def stretches(origin_run: np.ndarray, origin_step: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` ranges of consecutive steps of one run, from (n,) origin arrays (run -1: one range)."""
    n = len(origin_run)
    if n == 0:
        return []
    run, step = np.asarray(origin_run), np.asarray(origin_step)
    has_step = (run[1:] >= 0) & (step[1:] >= 0)
    cut = (run[1:] != run[:-1]) | (has_step & (step[1:] != step[:-1] + 1))
    starts = np.concatenate([[0], np.flatnonzero(cut) + 1])
    ends = np.concatenate([starts[1:], [n]])
    return [(int(s), int(e)) for s, e in zip(starts, ends)]


# ---------------------------------------------------------------- what the files record of the env
def box_json(low: np.ndarray, high: np.ndarray) -> str:
    """A float64 Box as minari's ``serialize_space`` writes it."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return json.dumps({"type": "Box", "dtype": "float64", "shape": list(low.shape),
                       "low": low.tolist(), "high": high.tolist()})


def env_spec_json(track: TrackConfig, robot: RobotConfig) -> str:
    """Gymnasium's ``EnvSpec.to_json`` of dwl/Racetrack-v0 on this track and robot."""
    return json.dumps({
        "id": ENV_ID, "entry_point": "dwl_cli.gym:RacetrackEnv", "reward_threshold": None,
        "nondeterministic": False, "max_episode_steps": robot.max_steps, "order_enforce": True,
        "disable_env_checker": False, "kwargs": env_kwargs(track, robot), "additional_wrappers": [],
        "vector_entry_point": "dwl_cli.gym:RacetrackVectorEnv",
    })


def env_spec(text: Any) -> dict | None:
    """A recorded env's JSON ``text`` (``env_args``, ``EnvSpec.to_json``) as a dict, None if not a JSON object."""
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    try:
        spec = json.loads(text) if isinstance(text, str) else None
    except (ValueError, RecursionError):  # RecursionError: nested past Python's limit (io.loaders.parser_limit)
        spec = None
    return spec if isinstance(spec, dict) else None


def check_env_name(name: Any, where: Path, field_name: str, what: str, foreign: Foreign | None = None) -> None:
    """Refuse a file recorded in another environment than dwl's (``name`` not empty and not ENV_ID), or than
    ``foreign``'s when given."""
    if foreign is not None:
        if name not in (None, "", foreign.env_id):
            raise InputError(f"{where}: {field_name}: the file was recorded in the environment '{str(name)[:80]}', "
                             f"not '{foreign.env_id}' (--env); give --env {str(name)[:80]} or leave --env out.")
        return
    if name not in (None, "", ENV_ID):
        raise InputError(
            f"{where}: {field_name}: the file was recorded in the environment '{str(name)[:80]}', not {ENV_ID}, so its "
            f"observations and actions are not dwl's. Import {what} recorded on dwl's racetrack, or write the (z, a) "
            "pairs as CSV and import them as recorded pairs."
        )


def env_from_spec(spec: dict | None, where: Path, field_name: str, *, track: bool = True,
                  robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
    """The (track, robot) in a spec's ``env_kwargs`` / ``kwargs``, as ``gym.make(ENV_ID, ...)`` takes them.

    None when the spec records no dwl env; ``track`` / ``robot`` False: not read (None); InputError if invalid."""
    if spec is None:
        return None
    named = (spec.get("env_name") or spec.get("id")) == ENV_ID
    kwargs = spec.get("env_kwargs") if "env_kwargs" in spec else spec.get("kwargs")
    kwargs = kwargs if isinstance(kwargs, dict) else {}
    if not named and "track" not in kwargs:
        return None
    hint = " Or pass --track (and --robot) to choose them."
    try:
        got_track = _recorded(TrackConfig, load_track, kwargs.get("track", DEFAULT_TRACK)) if track else None
        got_robot = _recorded(RobotConfig, load_robot, kwargs.get("robot")) if robot else None
    except ValidationError as e:
        raise InputError(validation_message(f"{where}: {field_name}: the recorded track or robot", e) + hint) from None
    except InputError as e:
        raise InputError(f"{where}: {field_name}: the recorded track or robot: {e}{hint}") from None
    return got_track, got_robot


def _recorded(model: type, load: Any, value: Any) -> Any:
    if isinstance(value, dict):
        return model.model_validate(value)
    if value is None and model is RobotConfig:
        return RobotConfig()
    if isinstance(value, str):
        return load(value)
    raise InputError(f"expected a {model.__name__} dict, a name or a path, got {type(value).__name__}")


# ---------------------------------------------------------------- writing (atomically)
@contextmanager
def replacing(out: Path, force: bool, directory: bool) -> Iterator[Path]:
    """A temporary path beside ``out``, put in its place (never written through a symlink) when the block ends.

    InputError for an existing ``out`` without ``force``; missing parents are made; WorkError on an OSError."""
    out = Path(out)
    exists, link = os.path.lexists(out), out.is_symlink()
    if exists and not force:
        raise InputError(f"{out}: already exists; pass --force to replace it, or choose another path.")
    if exists and not link and out.is_dir() != directory:
        raise InputError(f"{out}: exists and is {'a file' if directory else 'a directory'}; "
                         f"expected {'a directory' if directory else 'a file'} path.")
    what = "the dataset directory" if directory else "the dataset file"
    if not out.parent.is_dir():
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            raise InputError(f"{out}: a part of {out.parent} is a file, not a directory; check the path.") from None
        except OSError as e:
            raise write_failed(out, e, what) from None
    tmp: Path | None = None
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
        target = tmp if directory else tmp / out.name
        yield target
        if directory:
            os.chmod(tmp, 0o777 & ~current_umask())
            _swap_directory(tmp, out, exists and not link)
        else:
            os.replace(target, out)  # over a file or a symlink: atomic
        fsync_dir(out.parent)
    except OSError as e:
        raise write_failed(out, e, what) from None
    finally:
        if tmp is not None and tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _swap_directory(new: Path, out: Path, old_is_dir: bool) -> None:
    """Rename the directory ``new`` to ``out``, an old ``out`` moved aside (and back if the rename fails)."""
    if not os.path.lexists(out):
        os.rename(new, out)
        return
    if not old_is_dir:
        os.unlink(out)
        os.rename(new, out)
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        os.rename(out, aside / "old")
        try:
            os.rename(new, out)
        except OSError:
            os.rename(aside / "old", out)
            raise
    finally:
        shutil.rmtree(aside, ignore_errors=True)
