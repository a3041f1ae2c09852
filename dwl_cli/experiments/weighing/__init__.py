"""Weighting methods from the literature, on the same data as DWL (issue 19): the registry :data:`METHODS`.

Each method computes one weight per source from a store's data, without practising, as a pure function
``fn(WeighInput) -> Weighing`` (:mod:`~dwl_cli.experiments.weighing.base`), one module per family:

=================  ==============  ===================================================================
name               module          needs
=================  ==============  ===================================================================
``uniform``        counts          nothing
``proportional``   counts          nothing (the point counts)
``best-single``    oracle          each source alone on the test runs: an ORACLE (m R runs)
``leave-one-out``  marginal        evaluation runs of all and all-but-each source ((m + 1) R runs)
``shapley``        marginal        evaluation runs of every subset ((2^m - 1) R runs; m <= 4 unless forced)
``sirius``         labels          the sources' kinds (T/C/A)
``noise-em``       noise           nothing (leave-one-out kernel residuals)
``dwbc``           discriminator   a trusted source
=================  ==============  ===================================================================

Each module's docstring gives the equation, the citation, what it needs and how it was adapted to
kernel regression on dwl's data.  To add a method, write a module here with a :class:`Method` and add
it to the import and the tuple below; `dwl weigh`, `dwl reproduce --methods` and the reports read
:data:`METHODS`.
"""

from __future__ import annotations

from dwl_cli.core.values import BadValue
from dwl_cli.experiments.weighing import counts, discriminator, labels, marginal, noise, oracle
from dwl_cli.experiments.weighing.base import Method, Needs, SourceData, Weighing, WeighInput

METHODS: dict[str, Method] = {m.name: m for m in (counts.UNIFORM, counts.PROPORTIONAL, oracle.BEST_SINGLE,
                                                   marginal.LEAVE_ONE_OUT, marginal.SHAPLEY, labels.SIRIUS,
                                                   noise.NOISE_EM, discriminator.DWBC)}

__all__ = ["METHODS", "Method", "Needs", "SourceData", "WeighInput", "Weighing", "get_method"]


def get_method(name: str) -> Method:
    """The method called ``name``; a :class:`BadValue` about the ``weighting method`` for an unknown one."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise BadValue("weighting method", f"expected one of {', '.join(METHODS)}, got '{name}'.") from None
