"""Teleop logs (JSON Lines of ``{"keys": ["up", "left"]}``, an optional ``dwl-teleop`` header first) and recorded
(z, a) pairs (JSON Lines ``{"z": [5], "a": [2]}`` or CSV ``lr,cr,rr,ratio,flag,v_target,omega``); docs/file-formats.md."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dwl_cli.core.models import (
    PolicyConfig,
    RobotConfig,
)
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES, action_bounds, obs_bounds
from dwl_cli.core.teachers import KEYS, TeleopLog
from dwl_cli.errors import InputError
from dwl_cli.files.fs import publish
from dwl_cli.files.loaders import parser_limit, read_text

FORMAT = "dwl-teleop"
"""The header line's ``format``."""


def _lines(path: Path) -> list[str]:
    text = read_text(path, "a JSON Lines or CSV file")
    if not text or text.isspace():  # not text.strip(): no copy of the text
        raise InputError(f"{path}: is empty, expected at least one line.")
    return text.splitlines()


def _json_line(path: Path, n: int, line: str) -> object:
    def refuse(c: str) -> float:
        raise InputError(f"{path}: line {n}: {c} is not allowed, expected finite numbers.")

    try:
        return json.loads(line, parse_constant=refuse)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: line {n}: not valid JSON ({e.msg}).") from None
    except (RecursionError, ValueError) as e:
        if (why := parser_limit(e)) is None:
            raise
        raise InputError(f"{path}: line {n}: {why}.") from None


def _positive(path: Path, n: int, obj: dict, key: str, default: float) -> float:
    v = obj.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 < v <= 10:
        raise InputError(f"{path}: line {n}: field '{key}': expected a number in (0, 10], got {v!r}.")
    return float(v)


def load_teleop_log(path: Path) -> TeleopLog:
    """Parse a teleop log; InputError naming the line for a malformed one."""
    keys: list[tuple[str, ...]] = []
    speed_step, turn_step = 0.05, 0.05
    header = False
    for n, line in enumerate(_lines(path), start=1):
        if not line.strip():
            continue
        obj = _json_line(path, n, line)
        if not isinstance(obj, dict):
            raise InputError(f"{path}: line {n}: expected a JSON object like {{\"keys\": [\"up\"]}}.")
        if "format" in obj:
            if keys or header or obj["format"] != FORMAT:
                raise InputError(f"{path}: line {n}: field 'format': expected \"dwl-teleop\" in one header line, "
                                 "before the first step line.")
            header = True
            unknown = set(obj) - {"format", "speed_step", "turn_step"}
            if unknown:
                raise InputError(f"{path}: line {n}: unknown header field(s) {', '.join(sorted(unknown))}; expected format, speed_step, turn_step.")
            speed_step = _positive(path, n, obj, "speed_step", speed_step)
            turn_step = _positive(path, n, obj, "turn_step", turn_step)
            continue
        ks = obj.get("keys")
        if not isinstance(ks, list) or any(k not in KEYS for k in ks) or set(obj) - {"keys", "t", "step"}:
            raise InputError(
                f"{path}: line {n}: field 'keys': expected a list of {', '.join(KEYS)} "
                f"(and no other fields but 't' or 'step'), got {line.strip()[:60]}."
            )
        keys.append(tuple(ks))
    if not keys:
        raise InputError(f"{path}: has no step lines, expected lines like {{\"keys\": [\"up\"]}}.")
    return TeleopLog(tuple(keys), speed_step, turn_step)


def teleop_log_text(log: TeleopLog) -> str:
    """The JSON Lines of ``log`` (header, then ``{"keys": ["up"], "step": 12}`` a step), read back exactly."""
    head = json.dumps({"format": FORMAT, "speed_step": log.speed_step, "turn_step": log.turn_step})
    return "\n".join([head, *(json.dumps({"keys": list(k), "step": t}) for t, k in enumerate(log.keys))]) + "\n"


def write_teleop_log(path: Path, log: TeleopLog) -> None:
    """Write ``log`` as ``path``, whole or not at all."""
    publish(Path(path), teleop_log_text(log).encode(), "the teleop key log")


_BLOCK = 1 << 16  # pairs converted to an array at a time (a few MB of Python floats at most)
_TEXT_BLOCK = 1 << 20  # characters of a pairs file split into lines at a time


def _split_lines(text: str) -> Iterator[str]:
    """``text.splitlines()`` a block at a time (a block ends after a ``\\n``, so a ``\\r\\n`` is never cut)."""
    pos, size = 0, len(text)
    while pos < size:
        end = text.find("\n", min(pos + _TEXT_BLOCK, size - 1))
        end = size if end < 0 else end + 1
        yield from text[pos:end].splitlines()
        pos = end


def _csv_lines(text: str) -> Iterator[str]:
    """The lines the CSV reader gets: those of ``"\\n".join(text.splitlines()).lstrip("\\ufeff")`` read
    from a StringIO, each with its ``\\n`` but the last, and no empty last one."""
    line = None
    for n, nxt in enumerate(_split_lines(text)):
        if line is not None:
            yield line + "\n"
        line = nxt.lstrip("\ufeff") if n == 0 else nxt
    if line:
        yield line


def _pair_rows(path: Path, text: str) -> Iterator[tuple[int, list[object]]]:
    if path.suffix.lower() == ".csv":
        reader = csv.reader(_csv_lines(text))
        header = [h.strip() for h in next(reader, [])]  # [] for a file of byte-order marks only
        want = list(OBS_NAMES + ACT_NAMES)
        if header != want:
            raise InputError(f"{path}: line 1: expected the CSV header {','.join(want)}, got {','.join(header)}.")
        for n, rec in enumerate(reader, start=2):
            if not any(c.strip() for c in rec):
                continue
            if len(rec) != 7:
                raise InputError(f"{path}: line {n}: expected 7 values, got {len(rec)}.")
            try:
                yield n, [float(v) for v in rec]
            except ValueError:
                raise InputError(f"{path}: line {n}: expected 7 numbers, got {','.join(rec)[:60]}.") from None
    else:
        for n, line in enumerate(_split_lines(text), start=1):
            if not line.strip():
                continue
            obj = _json_line(path, n, line)
            if not isinstance(obj, dict) or set(obj) != {"z", "a"}:
                raise InputError(f"{path}: line {n}: expected an object {{\"z\": [5 numbers], \"a\": [2 numbers]}}.")
            z, a = obj["z"], obj["a"]
            if not (isinstance(z, list) and len(z) == 5 and isinstance(a, list) and len(a) == 2):
                raise InputError(f"{path}: line {n}: fields 'z' and 'a': expected 5 and 2 numbers.")
            yield n, list(z) + list(a)


def _check_values(path: Path, n: int, vals: list[object], low: np.ndarray, high: np.ndarray) -> None:
    for name, v, lo, hi in zip(OBS_NAMES + ACT_NAMES, vals, low, high):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"{path}: line {n}: field '{name}': expected a number, got {v!r}.")
        if not math.isfinite(v):
            raise InputError(f"{path}: line {n}: field '{name}': {v} is not allowed, expected a finite number.")
        if not lo <= v <= hi:
            raise InputError(f"{path}: line {n}: field '{name}': {v} is outside [{lo:g}, {hi:g}].")


def _as_floats(vals: list[object]) -> list[float]:
    out = []
    for v in vals:
        try:
            out.append(math.nan if isinstance(v, bool) or not isinstance(v, (int, float)) else float(v))
        except OverflowError:  # an integer past float's range: its own check says what it is
            out.append(math.nan)
    return out


def load_pairs(path: Path, policy: PolicyConfig, robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """Recorded (z, a) pairs: obs (n, 5), act (n, 2) float64.

    Raises InputError for the first malformed line, else the first value outside the policy's observation
    or the robot's action bounds.
    """
    text = read_text(path, "a JSON Lines or CSV file")
    if not text or text.isspace():
        raise InputError(f"{path}: is empty, expected at least one line.")
    blocks, block = [], []
    numbers = path.suffix.lower() == ".csv"  # a CSV line's values are floats already
    for _, vals in _pair_rows(path, text):
        block.append(vals if numbers else _as_floats(vals))
        if len(block) == _BLOCK:
            blocks.append(np.array(block, dtype=float))
            block = []
    if block:
        blocks.append(np.array(block, dtype=float))
    if not blocks:
        raise InputError(f"{path}: has no data lines.")
    low = np.concatenate([obs_bounds(policy)[0], action_bounds(robot)[0]])
    high = np.concatenate([obs_bounds(policy)[1], action_bounds(robot)[1]])
    for k, b in enumerate(blocks):
        bad = np.flatnonzero(~(np.isfinite(b) & (b >= low) & (b <= high)).all(axis=1))
        if len(bad):  # the first bad pair, checked on its own values (from its line): the first bad value
            first = k * _BLOCK + int(bad[0])
            for r, (n, vals) in enumerate(_pair_rows(path, text)):
                if r == first:
                    _check_values(path, n, vals, low, high)
                    break
    n = sum(len(b) for b in blocks)
    obs, act = np.empty((n, 5)), np.empty((n, 2))
    at = 0
    while blocks:
        b = blocks.pop(0)
        obs[at : at + len(b)], act[at : at + len(b)] = b[:, :5], b[:, 5:]
        at += len(b)
    return obs, act
