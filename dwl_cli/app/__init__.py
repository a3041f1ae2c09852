"""One library function per command: load the inputs, run the work, commit it.

Each function here is what a CLI command calls.  It validates every input
before it touches the store, runs the simulation through the pure modules,
and commits the result in one store transaction (practice: one per run).  It
returns plain data (dataclasses, dicts) for the CLI to print.
"""

from dwl_cli.app.demonstrations import DemoRow, demonstrate, info
from dwl_cli.app.experiments import (
                                     FIGURES,
                                     evaluate,
                                     evaluate_stores,
                                     plot,
                                     practice_history,
                                     relearn_stores,
                                     relearn_weights,
)
from dwl_cli.app.export import ExportRow, export
from dwl_cli.app.learning import PracticeRow, advise, practice

__all__ = ["DemoRow", "ExportRow", "FIGURES", "PracticeRow", "advise", "demonstrate", "evaluate", "export", "info", "plot",
           "practice", "practice_history", "relearn_weights", "evaluate_stores", "relearn_stores"]
