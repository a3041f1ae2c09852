"""What every dataset format shares: the episode types, the :class:`Format` protocol, cutting episodes,
what the files record of the env and writing atomically (reading: :mod:`~dwl_cli.formats.reading`).

Nothing here knows a format by name; :mod:`dwl_cli.formats` registers the format modules
(:mod:`~dwl_cli.formats.robomimic`, :mod:`~dwl_cli.formats.minari`) and dispatches to them.
Nothing here touches a store either: :mod:`dwl_cli.app.export` turns a store into
:class:`ExportEpisode` s and :mod:`dwl_cli.app.demonstrations` adds what is read to one.

**Episodes.**  A source's points are cut into episodes where they stop being consecutive steps of
one stored run (:func:`stretches`): a demonstration run is one episode, each confirmed or advised
stretch of a practice run is one, and points imported without a run form one episode per block.
An episode of n points has the points' observations (n, 5) and actions (n, 2) (for advice data,
the corrected actions), the per-step rewards of the run it was taken from (the increments of
:func:`dwl_cli.core.sim.rewards_so_far`, so a whole run's sum to its reward; 0 without a run), and
a final observation: the run's next one, or, when the episode ends the run (the simulator keeps no
observation after the last step) or has no run, its last observation repeated.  It *terminates*
when it ends a run that succeeded or left the corridor, and is *truncated* otherwise.

Beside each of its n + 1 observations an episode keeps what the Gymnasium env's ``info`` says
there (:mod:`dwl_cli.gym`): the progress along the centerline (m), the steps taken in the run and
the execution reward so far, and the outcome: ``running`` until the observation after a run's
last step, which has the run's outcome (``success``, ``out_of_bounds``, ``time_limit``).  Points
without a run have progress and reward NaN, steps -1 and outcome ``unknown``.

An :class:`ExportEpisode` is such a stretch of points, not a simulated run: that is
:class:`dwl_cli.core.types.Episode`, whose run an exported episode may be cut from.
"""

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
from dwl_cli.errors import InputError
from dwl_cli.files.fs import current_umask, fsync_dir, write_failed
from dwl_cli.files.loaders import DEFAULT_TRACK, load_robot, load_track, validation_message

ENV_ID = "dwl/Racetrack-v0"
RUNNING, UNKNOWN = "running", "unknown"
"""The outcome info of an observation before a run's end, and of points without a run."""


# ---------------------------------------------------------------- the types
@dataclass(frozen=True)
class ExportEpisode:
    """One exported episode: n consecutive points of one source (a stretch, not a simulated run).

    obs (n, 5) f8, act (n, 2) f8, rewards (n,) f8, final_obs (5,) f8 (the observation after the
    last step); run: the stored run the points were taken from (-1 = none), start_step its step
    of the first point (-1 = none).  At each of the n + 1 observations (the final one last):
    progress (n + 1,) f8 and so_far (n + 1,) f8, the execution reward so far (NaN without a run);
    outcome: the outcome at the final observation (see the module docstring), ``running`` before it.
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
    progress: np.ndarray
    so_far: np.ndarray
    outcome: str

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])

    def infos(self) -> dict[str, np.ndarray]:
        """The env's ``info`` at each of the n + 1 observations, key -> (n + 1,) array (outcome: str),
        with the episode's ``source``, ``kind`` and ``run``, so that tools that keep step infos and
        drop attributes (``minari.combine_datasets``) keep them too."""
        n = self.steps
        steps = np.full(n + 1, -1, np.int64) if self.start_step < 0 else self.start_step + np.arange(n + 1)
        outcome = np.array([UNKNOWN if self.start_step < 0 else RUNNING] * n + [self.outcome], dtype=object)
        return {"progress": self.progress, "steps": steps, "execution_reward": self.so_far, "outcome": outcome,
                "source": np.array([self.source] * (n + 1), dtype=object),
                "kind": np.array([self.kind] * (n + 1), dtype=object), "run": np.full(n + 1, self.run, np.int64)}


@dataclass(frozen=True)
class ExportData:
    """Everything an export writes: the episodes in store order and the store's configs.

    sources: (name, kind) of every source in insertion order, including those with no points.
    """

    sources: tuple[tuple[str, str], ...]
    episodes: tuple[ExportEpisode, ...]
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
    """What a format's ``read`` found: its format and the points per source, in file order.

    named_by: where the file names each episode's source ('filter keys', 'episodes'), for messages.
    """

    path: Path
    format: str
    sources: tuple[SourcePoints, ...]
    named_by: str


class Format(Protocol):
    """A dataset format: one module under ``formats/`` with these names, registered in
    :data:`dwl_cli.formats.REGISTRY`.

    NAME: the ``--format`` value; WHAT: what a file of it is, for messages ('a robomimic HDF5
    file'); DIRECTORY: whether it is written as a directory (else one file); LAYOUT: a few words
    of its layout, for help texts; OUT: what ``OUT`` is for it, for help texts; OPTIONS: the
    keyword options its ``write`` takes beyond ``out``, ``data`` and ``force`` (``dataset_id``
    -> ``--dataset-id``); READ_OPTIONS: the keyword options its ``read`` takes beyond ``path``
    (``source_keys`` -> ``--source-keys``).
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
        """Whether ``path`` is in this format (cheap: a signature, a directory); InputError when it
        claims to be (by its name) but is not."""

    def read(self, path: Path, **options: Any) -> Imported:
        """The points per source of ``path`` (not yet range-checked: see :func:`check_ranges`); a file
        recorded in another environment is refused (:func:`check_env_name`)."""

    def recorded_env(self, path: Path, *, track: bool = True,
                     robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
        """The track and robot ``path`` records (see :func:`env_from_spec`), or None."""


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


# ---------------------------------------------------------------- what the files record of the env
def box_json(low: np.ndarray, high: np.ndarray) -> str:
    """A float64 Box as minari's ``serialize_space`` writes it."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return json.dumps({"type": "Box", "dtype": "float64", "shape": list(low.shape),
                       "low": low.tolist(), "high": high.tolist()})


def env_kwargs(track: TrackConfig, robot: RobotConfig) -> dict[str, Any]:
    """The keyword arguments of ``gym.make(ENV_ID, ...)`` for this track and robot."""
    return {"track": track.model_dump(mode="json"), "robot": robot.model_dump(mode="json")}


def env_spec_json(track: TrackConfig, robot: RobotConfig) -> str:
    """Gymnasium's ``EnvSpec.to_json`` of dwl/Racetrack-v0 on this track and robot."""
    return json.dumps({
        "id": ENV_ID, "entry_point": "dwl_cli.gym:RacetrackEnv", "reward_threshold": None,
        "nondeterministic": False, "max_episode_steps": robot.max_steps, "order_enforce": True,
        "disable_env_checker": False, "kwargs": env_kwargs(track, robot), "additional_wrappers": [],
        "vector_entry_point": "dwl_cli.gym:RacetrackVectorEnv",
    })


def env_spec(text: Any) -> dict | None:
    """A recorded env as a dict: JSON ``text`` (robomimic's ``env_args``, Gymnasium's ``EnvSpec.to_json``),
    None when absent or not a JSON object."""
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    try:
        spec = json.loads(text) if isinstance(text, str) else None
    except (ValueError, RecursionError):  # RecursionError: nested past Python's limit (io.loaders.parser_limit)
        spec = None
    return spec if isinstance(spec, dict) else None


def check_env_name(name: Any, where: Path, field_name: str, what: str) -> None:
    """Refuse a file recorded in another environment than dwl's (``name`` not empty and not ENV_ID)."""
    if name not in (None, "", ENV_ID):
        raise InputError(
            f"{where}: {field_name}: the file was recorded in the environment '{str(name)[:80]}', not {ENV_ID}, so its "
            f"observations and actions are not dwl's. Import {what} recorded on dwl's racetrack, or write the (z, a) "
            "pairs as CSV and import them as recorded pairs."
        )


def env_from_spec(spec: dict | None, where: Path, field_name: str, *, track: bool = True,
                  robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
    """The track and robot of a recorded env (:func:`env_spec`): ``env_kwargs`` (robomimic) or ``kwargs``
    (Gymnasium's EnvSpec) holding ``track`` and ``robot`` as ``gym.make(ENV_ID, ...)`` takes them (a dict,
    a shipped name or a path; absent: the env's defaults, track paper).  None when the spec records no
    dwl env (no env name and no track).  ``track`` / ``robot`` False: that part is not wanted (the
    caller has --track / --robot), so it is neither read nor checked (None in its place)."""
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
    """A recorded track or robot: a dict validated as ``model``, a name or path loaded by ``load``, None = defaults."""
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
    """A temporary path beside ``out``, put in its place when the block ends normally.

    ``out`` existing (a symlink too, even a dangling one) is refused unless ``force``; with it, ``out``
    is replaced, a symlink itself (never written through).  Missing parent directories are created
    (as ``mkdir -p``: Minari's datasets live in ``$MINARI_DATASETS_PATH/<namespace>/<name>``, which a
    fresh machine does not have).  A failure (an OSError becomes one :class:`~dwl_cli.errors.WorkError`
    line: a full disk, a read-only directory) removes the temporary path and leaves ``out`` as it was.

    A format builds each HDF5 file in memory (``h5py.File(io.BytesIO(), "w")``) and writes its bytes into
    the temporary path with :func:`~dwl_cli.files.fs.write_new` (checked for space, fsynced), so that a
    failing disk is a plain OSError there, not an HDF5 error in a half-written file.
    """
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
    """Rename the directory ``new`` to ``out``; an old directory ``out`` is moved aside first (and put
    back if the rename fails) and removed after; a symlink ``out`` is removed."""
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
