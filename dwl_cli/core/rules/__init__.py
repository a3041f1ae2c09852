"""The weight rules by name: :data:`RULES` (``--update``'s values, in this order).  A new rule is a
module here with a :class:`~dwl_cli.core.rules.base.Rule` object, added to the tuple below."""

from __future__ import annotations

from dwl_cli.core.rules import bandit, baseline, commit, local, normalized, paper
from dwl_cli.core.rules.base import Rule, RuleInput, RunOutcome
from dwl_cli.core.values import BadValue

RULES: dict[str, Rule] = {r.name: r for r in (paper.RULE, baseline.RULE, normalized.RULE,
                                              bandit.SOFTMAX_MEAN, bandit.EXP3_TASK, commit.RULE, local.RULE)}

RECOMMENDED = bandit.SOFTMAX_MEAN.name
"""The rule the README recommends for learning which source to trust."""

__all__ = ["RECOMMENDED", "RULES", "Rule", "RuleInput", "RunOutcome", "get_rule"]


def get_rule(name: str) -> Rule:
    """The rule called ``name``; a :class:`BadValue` about the ``update rule`` for an unknown one."""
    try:
        return RULES[name]
    except (KeyError, TypeError):
        raise BadValue("update rule", f"expected one of {', '.join(RULES)}, got '{name}'.") from None
