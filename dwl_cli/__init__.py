"""dwl: Demonstration Weight Learning (Argall, Browning and Veloso, ICRA 2009).

A simulated unicycle robot learns to drive a racetrack from demonstration data
of several sources of unequal reliability, and learns how much to trust each
source from its own practice runs.
"""

__version__ = "0.1.0"

DISTRIBUTION = "dwl-lfd"
"""The distribution's name (pyproject.toml, ``importlib.metadata``); ``dwl`` on the package index is
another project.  The command is ``dwl``, the import package ``dwl_cli``."""


def install_extra(extra: str) -> str:
    """How to install one of the distribution's optional extras (``gym``, ``dask``, ...)."""
    return f"pip install '.[{extra}]' in a clone of dwl (the extra {extra!r} of {DISTRIBUTION})"
