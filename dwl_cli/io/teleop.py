"""File-supplied demonstrations: teleop logs (JSON Lines) and recorded (z, a) pairs (JSON Lines or CSV).

* a *teleop log*: an optional header line
  ``{"format": "dwl-teleop", "speed_step": 0.05, "turn_step": 0.05}`` and then
  one line per step, ``{"keys": ["up", "left"]}``, replayed in the simulator;
* *recorded pairs*: JSON Lines ``{"z": [5 numbers], "a": [2 numbers]}`` or CSV
  with the header ``lr,cr,rr,ratio,flag,v_target,omega``, imported as they are.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from dwl_cli.core.models import (
    PolicyConfig,
    RobotConfig,
)
from dwl_cli.core.spaces import ACT_NAMES, OBS_NAMES, action_bounds, obs_bounds
from dwl_cli.core.teachers import KEYS, TeleopLog
from dwl_cli.errors import InputError
from dwl_cli.io.loaders import parser_limit, read_text


def _lines(path: Path) -> list[str]:
    text = read_text(path, "a JSON Lines or CSV file")
    if not text.strip():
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
    """Parse a teleop log (JSON Lines); see the module docstring for the format."""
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
            if keys or header or obj["format"] != "dwl-teleop":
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



def load_pairs(path: Path, policy: PolicyConfig, robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """Recorded (z, a) pairs from JSON Lines or CSV: obs (n, 5) float64, act (n, 2) float64.

    Observations must lie within the policy's observation bounds and actions
    within the robot's action bounds.
    """
    lines = _lines(path)
    rows: list[tuple[int, list[object]]] = []
    if path.suffix.lower() == ".csv":
        reader = csv.reader(io.StringIO("\n".join(lines).lstrip("\ufeff")))
        header = [h.strip() for h in next(reader)]
        want = list(OBS_NAMES + ACT_NAMES)
        if header != want:
            raise InputError(f"{path}: line 1: expected the CSV header {','.join(want)}, got {','.join(header)}.")
        for n, rec in enumerate(reader, start=2):
            if not any(c.strip() for c in rec):
                continue
            if len(rec) != 7:
                raise InputError(f"{path}: line {n}: expected 7 values, got {len(rec)}.")
            try:
                rows.append((n, [float(v) for v in rec]))
            except ValueError:
                raise InputError(f"{path}: line {n}: expected 7 numbers, got {','.join(rec)[:60]}.") from None
    else:
        for n, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            obj = _json_line(path, n, line)
            if not isinstance(obj, dict) or set(obj) != {"z", "a"}:
                raise InputError(f"{path}: line {n}: expected an object {{\"z\": [5 numbers], \"a\": [2 numbers]}}.")
            z, a = obj["z"], obj["a"]
            if not (isinstance(z, list) and len(z) == 5 and isinstance(a, list) and len(a) == 2):
                raise InputError(f"{path}: line {n}: fields 'z' and 'a': expected 5 and 2 numbers.")
            rows.append((n, list(z) + list(a)))
    if not rows:
        raise InputError(f"{path}: has no data lines.")
    names = OBS_NAMES + ACT_NAMES
    low = np.concatenate([obs_bounds(policy)[0], action_bounds(robot)[0]])
    high = np.concatenate([obs_bounds(policy)[1], action_bounds(robot)[1]])
    for n, vals in rows:
        for name, v, lo, hi in zip(names, vals, low, high):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(f"{path}: line {n}: field '{name}': expected a number, got {v!r}.")
            if not math.isfinite(v):
                raise InputError(f"{path}: line {n}: field '{name}': {v} is not allowed, expected a finite number.")
            if not lo <= v <= hi:
                raise InputError(f"{path}: line {n}: field '{name}': {v} is outside [{lo:g}, {hi:g}].")
    data = np.array([vals for _, vals in rows], dtype=float)
    return data[:, :5].copy(), data[:, 5:].copy()
