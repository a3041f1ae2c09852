"""The weight rules, by name: the registry :data:`RULES` (``--update``'s values, in this order).

A rule adapts the source log-weights after one execution (:class:`~dwl_cli.core.rules.base.Rule`:
``update(log_weights (m,), run: RuleInput) -> (m,)``).  To add one, write a module here with a
``RULE`` object that has a ``name``, a ``summary`` and ``update`` (subclass
:class:`~dwl_cli.core.rules.base.CreditedRewardRule` if it only changes the credited reward), and
add it to the import and the tuple below.  The CLI's choices, ``dwl check`` and the stores'
records all read :data:`RULES`.
"""

from __future__ import annotations

from dwl_cli.core.rules import baseline, normalized, paper
from dwl_cli.core.rules.base import Rule, RuleInput
from dwl_cli.core.values import BadValue

RULES: dict[str, Rule] = {m.RULE.name: m.RULE for m in (paper, baseline, normalized)}

__all__ = ["RULES", "Rule", "RuleInput", "get_rule"]


def get_rule(name: str) -> Rule:
    """The rule called ``name``; a :class:`BadValue` about the ``update rule`` for an unknown one."""
    try:
        return RULES[name]
    except (KeyError, TypeError):
        raise BadValue("update rule", f"expected one of {', '.join(RULES)}, got '{name}'.") from None
