"""The dataset formats: :data:`REGISTRY`, ``--format`` name -> module; nothing else tests a name.  A new format
is a module ``formats/<name>.py`` with the names of :class:`~dwl_cli.formats.common.Format` and a line here."""

from __future__ import annotations

from pathlib import Path

from dwl_cli.core.models import RobotConfig, TrackConfig
from dwl_cli.errors import InputError
from dwl_cli.formats import lerobot, minari, robomimic
from dwl_cli.formats.common import (
    ExportData,
    ExportEpisode,
    Foreign,
    Format,
    Imported,
    NamedEnv,
    SourcePoints,
    stretches,
)
from dwl_cli.formats.reading import (
    check_bounds,
    check_ranges,
)

REGISTRY: dict[str, Format] = {
    robomimic.NAME: robomimic,
    lerobot.NAME: lerobot,  # before minari, which takes any directory
    minari.NAME: minari,
}
"""name -> format, in the order :func:`detect` tries them (the first whose ``sniff`` says yes)."""

FORMATS: tuple[str, ...] = tuple(REGISTRY)

__all__ = ["FORMATS", "REGISTRY", "ExportData", "ExportEpisode", "Foreign", "Format", "Imported", "NamedEnv",
           "SourcePoints", "check_bounds", "check_ranges", "check_read_options", "recorded_env_id", "detect", "format_help", "out_help", "read_dataset", "recorded_env", "stretches",
           "taking", "writer"]


def _either(words: list[str]) -> str:
    return " or ".join([", ".join(words[:-1]), words[-1]] if len(words) > 1 else words)


def writer(name: str) -> Format:
    """The format called ``name``; an unknown name is refused."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise InputError(f"'{name}' is not one of {', '.join(FORMATS)}.") from None


def taking(option: str, reading: bool = False) -> list[str]:
    """The names of the formats whose ``write`` (``reading``: ``read``) takes ``option``."""
    return [name for name, f in REGISTRY.items() if option in (f.READ_OPTIONS if reading else f.OPTIONS)]


def format_help() -> str:
    """Each format with its layout, for ``--format``'s help: 'robomimic (data/demo_N, ...) or minari (...)'."""
    return _either([f"{name} ({f.LAYOUT})" for name, f in REGISTRY.items()]) + "."


def out_help() -> str:
    return "; ".join(f"{name}: {f.OUT}" for name, f in REGISTRY.items()) + "."


# ---------------------------------------------------------------- reading
def detect(path: Path) -> str | None:
    """The name of the first format whose ``sniff`` takes ``path``, else None; InputError from ``sniff``."""
    path = Path(path)
    return next((name for name, f in REGISTRY.items() if f.sniff(path)), None)


def check_read_options(path: Path, **options: object) -> tuple[Format, dict[str, object]]:
    """The format of ``path`` and the read ``options`` given (None left out); InputError for a file of no
    format or an option its format does not take."""
    name = detect(path)
    if name is None:
        raise InputError(f"{path}: not {_either([f.WHAT for f in REGISTRY.values()])}.")
    fmt = REGISTRY[name]
    given = {key: value for key, value in options.items() if value is not None}
    for key in given:
        if key not in fmt.READ_OPTIONS:
            takers = [REGISTRY[t].WHAT for t in taking(key, reading=True)]
            raise InputError(f"--{key.replace('_', '-')}: only applies to {_either(takers) if takers else 'no file'}; "
                             f"{path} is {fmt.WHAT}.")
    return fmt, given


def read_dataset(path: Path, foreign: Foreign | None = None, **options: object) -> Imported:
    """The points per source of a dataset file, not yet range-checked (:func:`check_ranges`).

    ``foreign``: read as a file of that env; ``options``: the format's read options, None = not given;
    InputError for one the format does not take."""
    path = Path(path)
    fmt, given = check_read_options(path, **options)
    return fmt.read(path, **given) if foreign is None else fmt.read(path, foreign=foreign, **given)


def recorded_env(path: Path, *, track: bool = True,
                 robot: bool = True) -> tuple[TrackConfig | None, RobotConfig | None] | None:
    """The (track, robot) a dataset file records, or None; ``track`` / ``robot`` False: not read (None)."""
    name = detect(Path(path))
    return None if name is None else REGISTRY[name].recorded_env(Path(path), track=track, robot=robot)


def recorded_env_id(path: Path) -> NamedEnv | None:
    """The env a dataset file's metadata names (id, kwargs), or None: not a dataset file, or it names none."""
    try:
        name = detect(Path(path))
    except InputError:
        return None  # read names the problem
    return None if name is None else REGISTRY[name].recorded_env_id(Path(path))
