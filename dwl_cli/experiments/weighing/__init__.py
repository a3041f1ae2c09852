"""Weighting methods from the literature on the same data as DWL, pure functions ``fn(WeighInput) -> Weighing``
(one module per family); a new method is a module with a :class:`Method` added to :data:`METHODS`."""

from __future__ import annotations

from dwl_cli.core.values import BadValue
from dwl_cli.experiments.weighing import counts, discriminator, labels, marginal, noise, oracle
from dwl_cli.experiments.weighing.base import Method, Needs, SourceData, Weighing, WeighInput

METHODS: dict[str, Method] = {m.name: m for m in (counts.UNIFORM, counts.PROPORTIONAL, oracle.BEST_SINGLE,
                                                   marginal.LEAVE_ONE_OUT, marginal.SHAPLEY, labels.SIRIUS,
                                                   noise.NOISE_EM, discriminator.DWBC)}

__all__ = ["METHODS", "Method", "Needs", "SourceData", "WeighInput", "Weighing", "get_method"]


def get_method(name: str) -> Method:
    """The method called ``name``; a :class:`BadValue` for an unknown one."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise BadValue("weighting method", f"expected one of {', '.join(METHODS)}, got '{name}'.") from None
