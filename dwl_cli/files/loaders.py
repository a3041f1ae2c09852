"""Loading tracks, teacher profiles and robot settings (TOML), shipped by name (``paper``, ``expert``) or a user's
by path; a parse or validation failure is one InputError line naming the file and the field."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from dwl_cli.errors import InputError
from dwl_cli.files.fs import read_input

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib
from dwl_cli.core.models import RobotConfig, TeacherProfile, TrackConfig
from dwl_cli.core.pieces import PIECES
from dwl_cli.core.track import Track


# ---------------------------------------------------------------- loading
def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in PIECES:  # a piece's discriminator tag
            continue
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def validation_message(source: str, exc: ValidationError) -> str:
    """One line: ``source: field: what was wrong``, for the first error."""
    err = exc.errors()[0]
    field = _format_loc(tuple(err.get("loc", ())))
    msg = err.get("msg", "invalid value")
    got = err.get("input")
    got_s = ""
    if err.get("type") not in ("missing",) and not isinstance(got, (dict, list)):
        got_s = f" (got {got!r})"
    more = len(exc.errors()) - 1
    tail = f"; and {more} more problem(s)" if more > 0 else ""
    return f"{source}: field '{field}': {msg}{got_s}{tail}. Fix the file and run again."


def read_text(path: Path, expected: str = "a text file") -> str:
    """The UTF-8 text of a user's input file; InputError if missing, unreadable, not text, not regular or too big."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected {expected}.")
    try:
        return read_input(path, expected).decode("utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file. Check the path.") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: is not UTF-8 text, expected {expected}.") from None
    except OSError as e:
        raise InputError(f"{path}: cannot be read ({e.strerror}).") from None


def parser_limit(err: BaseException) -> str | None:
    """For a user, a parser's RecursionError or integer-digit-limit ValueError; None for another error."""
    if isinstance(err, RecursionError):
        return "is nested too deeply to parse (no dwl file nests more than a few levels)"
    if isinstance(err, ValueError) and "digits" in str(err) and "limit" in str(err):
        return f"holds an integer of more than {sys.get_int_max_str_digits()} digits"
    return None


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning every failure into an InputError naming it."""
    text = read_text(path, "a TOML file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML: {e}. Fix the file and run again.") from None
    except (RecursionError, ValueError) as e:
        if (why := parser_limit(e)) is None:
            raise
        raise InputError(f"{path}: {why}. Fix the file and run again.") from None


def _data_dirs(kind: str) -> list[Path]:
    here = Path(__file__).resolve().parent.parent  # the dwl_cli package
    return [here / "_data" / kind, here.parent / kind]


def shipped_names(kind: str, suffix: str = ".toml") -> list[str]:
    """Names of the shipped files of ``kind`` (``tracks`` or ``teachers``)."""
    for d in _data_dirs(kind):
        if d.is_dir():
            return sorted(p.name[: -len(suffix)] for p in d.glob(f"*{suffix}"))
    return []


def resolve(kind: str, name_or_path: str, suffix: str = ".toml", what: str | None = None) -> Path:
    """A user's file by path (an existing file, or a value with a separator or suffix), else a shipped one of ``kind``."""
    p = Path(name_or_path)
    if p.is_file() or "/" in name_or_path or "\\" in name_or_path or p.suffix:
        if not p.exists():
            raise InputError(f"{name_or_path}: no such file. Check the path.")
        return p
    for d in _data_dirs(kind):
        cand = d / f"{name_or_path}{suffix}"
        if cand.is_file():
            return cand
    names = ", ".join(shipped_names(kind, suffix)) or "none"
    raise InputError(
        f"unknown {what or kind.rstrip('s')} '{name_or_path}': expected one of the shipped {kind} ({names}) "
        f"or a path to a {suffix} file."
    )


def _load_model(model: type[BaseModel], path: Path, data: dict[str, Any]) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise InputError(validation_message(str(path), e)) from None


DEFAULT_TRACK = "paper"
"""The track of a new store, and of ``gym.make("dwl/Racetrack-v0")``, when none is named."""
ENV_ID = "dwl/Racetrack-v0"  # dwl's Gymnasium environment (dwl_cli.gym), as exported datasets record it


def env_kwargs(track: TrackConfig, robot: RobotConfig) -> dict[str, Any]:
    """JSON-able ``gym.make(ENV_ID, ...)`` keyword arguments that rebuild exactly this track and robot."""
    return {"track": track.model_dump(mode="json"), "robot": robot.model_dump(mode="json")}


def load_track(name_or_path: str) -> TrackConfig:
    """Load and validate a track by shipped name or path (geometry is checked by ``track.Track``)."""
    path = resolve("tracks", name_or_path)
    data = read_toml(path)
    data.setdefault("name", path.stem)
    cfg = _load_model(TrackConfig, path, data)
    Track(cfg, source=str(path))  # the geometry check
    return cfg


def load_profile(name_or_path: str) -> TeacherProfile:
    """Load and validate a teacher profile by shipped name or path."""
    path = resolve("teachers", name_or_path, what="teacher profile")
    data = read_toml(path)
    data.setdefault("name", path.stem)
    return _load_model(TeacherProfile, path, data)


def load_robot(path_str: str | None) -> RobotConfig:
    """The robot settings from a TOML file, or the defaults when ``None``."""
    if path_str is None:
        return RobotConfig()
    path = Path(path_str)
    return _load_model(RobotConfig, path, read_toml(path))
