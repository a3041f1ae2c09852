"""Which implementation of the inner loops runs: the compiled one (numba) or its numpy twin.

The simulator's step and observation (:mod:`dwl_cli.core.sim`, :class:`dwl_cli.core.track.Track`)
and the kernel sums (:class:`dwl_cli.core.policy.SourceKernel`) each have two implementations of
one specification: compiled loops (:mod:`dwl_cli.core.jit`) and numpy functions beside the public
ones.  They do the same float64 operations in the same order and give the same numbers, bit for bit
(tests/test_compiled.py); the compiled loops are faster (a single robot's step about 10x, the
kernel of a query 2-3x at the default bandwidths).

``DWL_NUMBA=0`` in the environment selects the numpy twins, as does a Python where numba cannot be
imported (numba is a dependency of dwl; the twins are for checking and for platforms numba does not
support).  The choice is made once per process, on the first step or query, so set it before.
"""

from __future__ import annotations

import functools
import os
from types import ModuleType

ENV = "DWL_NUMBA"
"""The environment variable: ``0`` selects the numpy twins; unset, or anything else, the compiled loops."""


@functools.cache
def kernels() -> ModuleType | None:
    """:mod:`dwl_cli.core.jit`, or None for the numpy twins (``DWL_NUMBA=0``, or numba not importable)."""
    if os.environ.get(ENV, "").strip() == "0":
        return None
    try:
        from dwl_cli.core import (
            jit,  # lazy: start-up time (numba takes about 0.5 s to import; dwl --help and dwl info never need it)
        )
    except ImportError:
        return None
    return jit
