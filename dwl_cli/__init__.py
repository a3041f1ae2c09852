"""dwl: Demonstration Weight Learning (Argall, Browning and Veloso, ICRA 2009): a simulated robot learns a
racetrack from demonstrations by sources of unequal reliability, and how much to trust each from practice."""

__version__ = "0.1.0"

DISTRIBUTION = "dwl-lfd"
"""The distribution's name (``dwl`` on the package index is another project); the command is ``dwl``."""


def install_extra(extra: str) -> str:
    """How to install one of the distribution's optional extras (``gym``, ``dask``, ...)."""
    return f"pip install '.[{extra}]' in a clone of dwl (the extra {extra!r} of {DISTRIBUTION})"
