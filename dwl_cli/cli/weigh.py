"""`dwl weigh`: source weights by a weighting method of the literature, as a table or JSON Lines (over :mod:`dwl_cli.app.weigh`)."""

from __future__ import annotations

from pathlib import Path

from dwl_cli.app.settings import WeighSettings
from dwl_cli.cli.common import (
    JsonOpt,
    LockOpt,
    QuietOpt,
    SeedOpt,
    StoreOpt,
    choice,
    emit_rows,
    option,
    takes,
)


def _methods() -> tuple[str, ...]:
    from dwl_cli.experiments.weighing import METHODS  # lazy: start-up time

    return tuple(METHODS)


OPTIONS = {
    "method": choice(..., "--method", names=_methods, metavar="METHOD",
                     help="uniform, proportional, best-single (an ORACLE: reads the test runs), leave-one-out, shapley, "
                          "sirius, noise-em or dwbc (each one's equation, citation and needs: dwl_cli/experiments/weighing)."),
    "runs": option("--runs", help="Evaluation runs per condition, for the methods that execute (best-single, leave-one-out, shapley)."),
    "seed": SeedOpt,
    "trusted": option("--trusted", metavar="SOURCE", show_default=False,
                      help="The trusted source of dwbc (default: the store's only teacher-kind source)."),
    "force": option("--force", help="Let shapley run on more than 4 sources (its runs double with each source)."),
    "lock_timeout": LockOpt,
}


@takes(WeighSettings, OPTIONS, ("method", "store", *list(OPTIONS)[1:], "as_json", "quiet"), store=(Path, StoreOpt),
       as_json=(bool, JsonOpt), quiet=(bool, QuietOpt))
def command(settings: WeighSettings, store: Path, as_json: bool, quiet: bool) -> None:
    """Weigh the sources by a method from the literature; kept as a weights record (`dwl evaluate --weights N`)."""
    from dwl_cli.app.weigh import weigh  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar("weighing", quiet) as bar:
        rec = weigh(store, settings, progress=bar.progress)
    show_weighing(rec, as_json)


def show_weighing(rec: dict, as_json: bool) -> None:
    """A weights record: one row per source."""
    cost = rec["cost"]
    rows = [{"source": n, "weight": w, "points": rec["points"][n], "method": rec["method"], "oracle": rec["oracle"],
             "record": rec["record"], "evaluation_runs": cost["evaluation_runs"], "seconds": cost["seconds"]}
            for n, w in ((n, rec["weights"][n]) for n in rec["sources"])]
    oracle = " -- an ORACLE (it reads the test runs)" if rec["oracle"] else ""
    emit_rows(rows, as_json, f"weights record {rec['record']}: {rec['method']}{oracle}; needs {rec['needs']}; "
              f"{cost['evaluation_runs']} evaluation runs, {cost['seconds']:.2f} s. `dwl evaluate --weights {rec['record']}` executes them.",
              [("source", "Source"), ("weight", "Weight"), ("points", "Points")])
