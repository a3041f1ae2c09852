"""Checks of values before they are written (finite, of the schema's shape and dtype); InputError if refused."""

from __future__ import annotations

from typing import Any

import numpy as np

from dwl_cli.core.types import RunTrace
from dwl_cli.errors import InputError
from dwl_cli.store.schema import LEARNER_ARRAYS, OUTCOMES, RUN_ARRAYS, RUN_KINDS, Layout

NOTHING_STORED = "; nothing was stored."


def checked_array(field: str, a: Any, shape: tuple[int | None, ...], ints: bool = False,
                  tail: str = NOTHING_STORED) -> np.ndarray:
    """``a`` as a float64 (or int64) array of ``shape`` (None = any length), all values finite."""
    want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
    try:
        arr = np.asarray(a)
    except ValueError:
        raise InputError(f"{field}: expected an array of shape {want}, got a ragged sequence.") from None
    if arr.size and not (np.issubdtype(arr.dtype, np.integer) or (not ints and np.issubdtype(arr.dtype, np.floating))):
        what = "integers" if ints else "numbers"
        got = f"dtype {arr.dtype}" if isinstance(a, np.ndarray) else f"{a!r:.60}"
        raise InputError(f"{field}: expected {what}, got {got}.")
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        raise InputError(f"{field}: expected an array of shape {want}, got shape {arr.shape}.")
    arr = arr.astype(np.int64 if ints else np.float64, copy=False)
    if not np.isfinite(arr).all():
        bad = ~np.isfinite(arr)
        at = f" (first at index {tuple(int(i) for i in np.argwhere(bad)[0])})" if arr.ndim else ""
        raise InputError(f"{field}: contains NaN or infinity{at}{tail}")
    return arr


def checked_finite(field: str, x: Any) -> float:
    return float(checked_array(field, x, ()))


def run_arrays(t: RunTrace, layout: Layout) -> dict[str, np.ndarray]:
    """The checked arrays of a run by dataset name (obs (k, d), act (k, q), and those of ``layout.run_arrays``;
    ``keys`` aside)."""
    f, e, m = f"run ({t.kind}, seed {t.seed}, index {t.run_index})", t.episode, len(t.source_names)
    if t.kind not in RUN_KINDS or e.outcome not in OUTCOMES:
        raise InputError(f"{f}: kind must be one of {RUN_KINDS} and outcome one of {OUTCOMES}.")
    out = {"obs": checked_array(f"{f}: obs", e.obs, RUN_ARRAYS["obs"].shape_for(d=layout.d))}
    k = out["obs"].shape[0]
    for name in layout.run_arrays:
        if name != "obs":
            out[name] = checked_array(f"{f}: {name}", getattr(e, name), RUN_ARRAYS[name].shape_for(k=k, q=layout.q))
    for name, spec in LEARNER_ARRAYS.items():
        if not spec.ints and getattr(t, name) is not None:
            out[name] = checked_array(f"{f}: {name}", getattr(t, name), spec.shape_for(k=k, m=m))
    if t.chosen is not None:
        spec = LEARNER_ARRAYS["chosen"]
        chosen = checked_array(f"{f}: chosen", t.chosen, spec.shape_for(k=k), ints=True)
        if chosen.size and (chosen.min() < -1 or chosen.max() >= m):
            raise InputError(f"{f}: chosen must index source_names (0..{m - 1}) or be -1.")
        out["chosen"] = chosen.astype(np.dtype(spec.dtype))
    if t.keys is not None and len(t.keys) != k:
        raise InputError(f"{f}: keys has {len(t.keys)} entries for {k} steps.")
    return out
