"""The weight rules, by name: the registry :data:`RULES` (``--update``'s values, in this order).

A rule adapts the source log-weights after one execution (:class:`~dwl_cli.core.rules.base.Rule`:
``update(log_weights (m,), run: RuleInput) -> (m,)``).  To add one, write a module here with a
rule object that has a ``name``, a ``summary`` and ``update`` (subclass
:class:`~dwl_cli.core.rules.base.CreditedRewardRule` if it only changes the credited reward), and
add it to the import and the tuple below.  A rule also names its default ``eta`` and source
``selection`` (:mod:`dwl_cli.core.selection`), and ``per_run`` if it needs one source per run.  The CLI's choices, ``dwl check`` and the stores'
records all read :data:`RULES`.
"""

from __future__ import annotations

from dwl_cli.core.rules import bandit, baseline, commit, local, normalized, paper
from dwl_cli.core.rules.base import Rule, RuleInput, RunOutcome
from dwl_cli.core.values import BadValue

RULES: dict[str, Rule] = {r.name: r for r in (paper.RULE, baseline.RULE, normalized.RULE,
                                              bandit.SOFTMAX_MEAN, bandit.EXP3_TASK, commit.RULE, local.RULE)}

RECOMMENDED = bandit.SOFTMAX_MEAN.name
"""The rule the README recommends for learning which source to trust (issue 14)."""

__all__ = ["RECOMMENDED", "RULES", "Rule", "RuleInput", "RunOutcome", "get_rule"]


def get_rule(name: str) -> Rule:
    """The rule called ``name``; a :class:`BadValue` about the ``update rule`` for an unknown one."""
    try:
        return RULES[name]
    except (KeyError, TypeError):
        raise BadValue("update rule", f"expected one of {', '.join(RULES)}, got '{name}'.") from None
