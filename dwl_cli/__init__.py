"""dwl: Demonstration Weight Learning (Argall, Browning and Veloso, ICRA 2009): a simulated robot learns a
racetrack from demonstrations by sources of unequal reliability, and how much to trust each from practice."""

__version__ = "0.1.0"

DISTRIBUTION = "dwl-lfd"
"""The distribution's name (``dwl`` on the package index is another project); the command is ``dwl``."""


def install_extra(extra: str) -> str:
    """How to install one of the distribution's optional extras (``gym``, ``dask``, ...)."""
    return f"pip install '.[{extra}]' in a clone of dwl (the extra {extra!r} of {DISTRIBUTION})"


def user_module(name: str):  # noqa: ANN201 - a module
    """Import a user's module (``--teacher policy:MODULE:ATTR``, ``--env MODULE:Class``) as Python would from
    the current directory: the directory is searched after the installed packages, so it shadows none of them."""
    import importlib  # lazy: start-up time
    import os  # lazy: start-up time
    import sys  # lazy: start-up time

    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.append(here)
    return importlib.import_module(name)
