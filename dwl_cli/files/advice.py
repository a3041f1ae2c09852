"""Advice files (docs/file-formats.md): a JSON list of non-overlapping stretches of stored runs, ``end``
exclusive, e.g. ``[{"run": 2, "start": 0, "end": 120, "confirm": true}, {"run": 2, "start": 150, "end": 200,
"operator": "curve", "direction": "less"}, {"run": 3, "start": 0, "end": 50, "relabel": "policy:MODULE:ATTR"}]``
(a relabel entry: the stretch's states relabelled by that teacher, obs -> action, on any domain); entries are
counted from 1 in messages."""

from __future__ import annotations

import json
from pathlib import Path
from dataclasses import dataclass, field
from typing import Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from dwl_cli.core.advice import _VALID, OPERATORS, RELABEL, Stretch
from dwl_cli.core.values import listing
from dwl_cli.errors import InputError
from dwl_cli.files.fs import publish
from dwl_cli.files.loaders import parser_limit, read_text, validation_message


# ---------------------------------------------------------------- advice files
class AdviceEntry(BaseModel):
    """One entry of an advice file: a confirmation or an operator over steps [start, end) of a run."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    run: int = Field(ge=0)
    start: int = Field(ge=0)
    end: int = Field(ge=1)
    operator: Optional[Literal["turn", "speed", "curve"]] = None
    direction: Optional[Literal["less", "more", "none"]] = None
    confirm: Optional[bool] = None  # strict: only true or false; false is refused
    relabel: Optional[str] = None  # a teacher, policy:MODULE:ATTR


@dataclass(frozen=True)
class Relabel:
    """A relabel entry: steps ``start <= t < end`` of a run to relabel by ``teacher`` (policy:MODULE:ATTR), made a
    :data:`~dwl_cli.core.advice.RELABEL` stretch once the run's states are read; ``entry`` as a :class:`Stretch`'s."""

    start: int
    end: int
    teacher: str
    entry: Optional[int] = field(default=None, compare=False)
    kind: Literal["advice"] = "advice"


Entry = Union[Stretch, Relabel]
"""What an advice file's entry gives: a stretch, or a stretch to relabel."""


FIX = "Fix the file and run again."
"""What an advice file's refusal says to do."""


def _entry_stretch(path: Path | str, i: int, obj: object, fix: str = FIX) -> tuple[int, Entry]:
    """(run, stretch) of entry ``i`` (1-based) of an advice file, or an InputError naming it."""
    where = f"{path}: entry {i}"

    def refuse(text: str) -> InputError:
        return InputError(f"{where}: {text} {fix}")

    if not isinstance(obj, dict):
        raise refuse('expected an object like {"run": 2, "start": 0, "end": 40, "confirm": true}.')
    try:
        m = AdviceEntry.model_validate(obj)
    except ValidationError as exc:
        raise InputError(validation_message(where, exc)) from None
    if m.start >= m.end:
        raise refuse(f"field 'end': expected more than start ({m.start}), got {m.end}.")
    if m.confirm is False:
        raise refuse("field 'confirm': expected true (leave it out for advice), got false.")
    if m.confirm and (m.operator is not None or m.direction is not None):
        raise refuse('expected either "confirm": true or an operator and a direction, not both.')
    if m.relabel is not None:
        if m.confirm or m.operator is not None or m.direction is not None:
            raise refuse('field \'relabel\': expected it alone, without "confirm", an operator or a direction.')
        return m.run, Relabel(m.start, m.end, m.relabel, entry=i)
    if m.confirm:
        return m.run, Stretch(m.start, m.end, "confirm", entry=i)
    for key in ("operator", "direction"):
        if getattr(m, key) is None:
            raise refuse(f"field '{key}': missing; expected \"confirm\": true or an operator ({_VALID}).")
    dirs = OPERATORS[m.operator]  # type: ignore[index]
    if m.direction not in dirs:
        raise refuse(f"field 'direction': {m.operator} takes {' or '.join(dirs)}, got '{m.direction}'.")
    return m.run, Stretch(m.start, m.end, "advice", m.operator, m.direction, entry=i)


def _read_json(path: Path) -> object:
    text = read_text(path, "a JSON advice file")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON (line {e.lineno}: {e.msg}). Fix the file and run again.") from None
    except (RecursionError, ValueError) as e:
        if (why := parser_limit(e)) is None:
            raise
        raise InputError(f"{path}: {why}. Fix the file and run again.") from None


def load_advice(path: Path, run_id: int | None = None) -> dict[int, list[Entry]]:
    """The stretches of an advice file by run, sorted by start; with ``run_id``, only that run's (InputError if none)."""
    path = Path(path)
    return advice_from_json(_read_json(path), path, run_id)


def advice_from_json(data: object, path: Path | str, run_id: int | None = None, fix: str = FIX) -> dict[int, list[Entry]]:
    """:func:`load_advice` of the parsed JSON ``data``; ``path`` names it in messages, which end with ``fix``."""
    if not isinstance(data, list):
        raise InputError(
            f"{path}: expected a JSON list of advice entries, got a {type(data).__name__}. See teachers/example-advice.json."
        )
    runs: dict[int, list[Entry]] = {}
    for i, obj in enumerate(data, start=1):
        run, s = _entry_stretch(path, i, obj, fix)
        runs.setdefault(run, []).append(s)
    for run, stretches in runs.items():
        stretches.sort(key=lambda s: s.start)
        for a, b in zip(stretches, stretches[1:]):
            if b.start < a.end:
                raise InputError(
                    f"{path}: entry {b.entry}: field 'start': steps {b.start}-{b.end} of run {run} overlap "
                    f"entry {a.entry} ({a.start}-{a.end}); expected the stretches of a run not to overlap. {fix}"
                )
    if run_id is None:
        return runs
    if run_id not in runs:
        have = listing(sorted(runs)) or "none"
        raise InputError(f"{path}: has no entries for run {run_id} (it has runs: {have}). Pick one of those runs.")
    return {run_id: runs[run_id]}


def check_against_run(stretches: list[Entry], run_id: int, steps: int, path: Path | str,
                      fix: str = "Check the run number and the steps.") -> None:
    """Refuse a stretch of an advice file that ends after run ``run_id``'s ``steps`` steps."""
    for s in stretches:
        if s.end > steps:
            raise InputError(
                f"{path}: entry {s.entry}: field 'end': end {s.end} is past the end of run {run_id} ({steps} steps). {fix}"
            )


def stretch_json(x: Stretch, teacher: str | None = None) -> dict:
    """An advice entry's fields of a stretch: start, end and confirm, or operator and direction, or (a relabel
    stretch) the ``teacher`` whose actions it carries as ``relabel``."""
    d: dict = {"start": int(x.start), "end": int(x.end)}
    if x.kind == "confirm":
        d["confirm"] = True
    elif x.operator == RELABEL:
        d["relabel"] = teacher
    else:
        d.update(operator=x.operator, direction=x.direction)
    return d


def advice_entries(run_id: int, stretches: list[Stretch]) -> list[dict]:
    return [{"run": int(run_id), **stretch_json(x)} for x in stretches]


def advice_text(run_id: int, stretches: list[Stretch]) -> str:
    """The advice file of run ``run_id``'s ``stretches``, one entry a line."""
    rows = [json.dumps(e) for e in advice_entries(run_id, stretches)]
    return "[\n" + ",\n".join(f"  {r}" for r in rows) + "\n]\n" if rows else "[]\n"


def write_advice(path: Path, run_id: int, stretches: list[Stretch]) -> None:
    """Write :func:`advice_text` as ``path``, whole or not at all."""
    publish(Path(path), advice_text(run_id, stretches).encode(), "the advice file")
