"""`dwl reproduce`: the paper's Section V end to end, with its claims as a table (over :mod:`dwl_cli.app.reproduce`)."""

from __future__ import annotations

from pathlib import Path

import typer

from dwl_cli.app.settings import ReproduceSettings
from dwl_cli.cli.common import (
    GammaOpt,
    JsonOpt,
    QuietOpt,
    SchedulerOpt,
    SeedOpt,
    SelectOpt,
    ShardOpt,
    UpdateOpt,
    WorkersOpt,
    emit_rows,
    option,
    show_shard,
    takes,
)
from dwl_cli.cli.plot import ErrorBarsOpt

OPTIONS = {
    "seed": SeedOpt,
    "seeds": option("--seeds", help="Repeat the whole experiment over this many seeds (seed, seed+1, ...)."),
    "update": UpdateOpt,
    "select": SelectOpt,
    "gamma": GammaOpt,
    "scenario": option("--scenario", metavar="paper|teachers|corrupted|regional|complement|all", show_default=False,
                       help="paper: Section V; teachers: several teacher profiles as sources; corrupted: a good "
                            "source and a corrupted copy; regional: a source bad in one region and a clean slower "
                            "one; complement: two sources each bad where the other is good; all: every one (or "
                            "several, comma-separated). Every scenario compares the --rules. (default: paper; with "
                            "--env, all)"),
    "rules": option("--rules", metavar="RULE,...|all", show_default=False,
                    help="The update rules compared in each scenario (all: every rule) (default: all; with --scenario paper alone, the --update rule and the recommended softmax-mean)."),
    "methods": option("--methods", metavar="METHOD,...|all", show_default=False,
                      help="Weighting methods from the literature (`dwl weigh`) compared beside the rules in each scenario, on the same data and test runs (all: every method) (default: none)."),
    "force_methods": option("--force-methods", help="Let shapley run on more than 4 sources (its runs double with each source)."),
    "teachers": option("--teachers", metavar="PROFILE,...", help="The teachers scenario's profiles (names in teachers/ or paths), one source each."),
    "good_teacher": option("--good-teacher", metavar="PROFILE", help="The good teacher whose demonstration the corrupted, regional and complement sources copy."),
    "scenario_evaluate_runs": option("--scenario-evaluate-runs", min=2, help="Test runs per condition (and per source for the ground truth) in the scenarios but paper."),
    "profile": option("--profile", help="Teacher profile of the demonstration."),
    "track": option("--track", help="Track (a name in tracks/ or a path)."),
    "practice_runs": option("--practice-runs", min=1, help="Practice runs (paper: 23)."),
    "evaluate_runs": option("--evaluate-runs", min=2, help="Test runs per condition (paper: 20)."),
    "relearn_runs": option("--relearn-runs", min=1, help="Relearning executions (paper: 50)."),
    "relearn_repeats": option("--relearn-repeats", min=1, help="Relearning repeats."),
    "bandwidth": option("--bandwidth", metavar="auto|H", help="Kernel bandwidth h of each seed's store: auto (cross-validation on its demonstration) or a number."),
    "error_bars": ErrorBarsOpt,
    "workers": WorkersOpt,
    "scheduler": SchedulerOpt,
    "shard": ShardOpt,
    "shard_out": option("--shard-out", help="The shard file to write (default: <out>/shard-I-of-N.json)."),
    "force": option("--force", help="Replace an experiment already in --out: its stores, figures, report.md and summary.json are deleted first."),
    "env": option("--env", metavar="ID", show_default=False, help="Run the scenarios (all but paper) in a Gymnasium env: Pendulum-v1, LunarLanderContinuous-v3 and InvertedPendulum-v5 come with an expert; for another env (an id, or module:Class of your own) give --expert and --return-bounds."),
    "env_kwargs": option("--env-kwargs", metavar="JSON", show_default=False, help="--env: its kwargs as a JSON object."),
    "expert": option("--expert", metavar="policy:MODULE:ATTR", show_default=False, help="--env: the expert the scenarios' sources are made from, a Python function obs -> action."),
    "return_bounds": option("--return-bounds", metavar="LO,HI", show_default=False, help="--env: the returns of a poor and a good run, scaling a return to a reward in [0, 1]."),
    "success_return": option("--success-return", metavar="X", show_default=False, help="--env: a run succeeds where its return reaches X (default the spec's reward_threshold)."),
}
OutOpt = typer.Option(Path("results"), "--out", help="Directory for the store(s), figures, report.md and summary.json.")


@takes(ReproduceSettings, OPTIONS, out=(Path, OutOpt), quiet=(bool, QuietOpt), as_json=(bool, JsonOpt))
def command(settings: ReproduceSettings, out: Path, quiet: bool, as_json: bool) -> None:
    """The paper's Section V end to end on the embedded defaults: store, figures and report.md."""
    from dwl_cli.app.reproduce import reproduce  # lazy: start-up time
    from dwl_cli.cli.progress import progress_bar  # lazy: start-up time

    with progress_bar(None, quiet, log="dwl reproduce") as bar:
        summary = reproduce(out, settings, progress=bar.phase)
    if "shard_file" in summary:
        show_shard(summary, as_json)
    else:
        show_results(summary, out, as_json)


def show_results(summary: dict, out: Path, as_json: bool) -> None:
    """The claims (the paper scenario) and the rules' table per scenario (of `dwl reproduce` or `dwl merge`)."""
    if all("claims" in r for r in summary["results"]):
        show_claims(summary, out, as_json)
    if summary.get("rules"):
        show_rules(summary, out, as_json)
    if summary.get("methods"):
        show_rules(summary, out, as_json, "methods")


def show_rules(summary: dict, out: Path, as_json: bool, group: str = "rules") -> None:
    """Per scenario and rule (or method, ``group`` "methods"): the weights' scores against the paper's policy."""
    from dwl_cli.experiments.stats import count_text, with_interval  # lazy: start-up time (`dwl --help` imports no scipy)

    rows = []
    for rule, by_scenario in summary[group].items():
        for scenario, st in by_scenario.items():
            if "skipped" in st:
                rows.append({"scenario": scenario, "rule": rule, "select": "skipped: " + st["skipped"]})
                continue
            d = st["d_reward"]
            ds, dg = st.get("deployed_sampled"), st.get("deployed_greedy")
            row = {"scenario": scenario, "rule": rule, "select": st["select"],
                   "vs_paper": with_interval(ds["vs_step_equal"], 3, signed=True) if ds else "-",
                   "greedy_vs_paper": with_interval(dg["vs_step_equal"], 3, signed=True) if dg else "-",
                   "success": f"{ds['success']['mean']:.2f} / {dg['success']['mean']:.2f}" if ds and dg else "-",
                   "rho": ", ".join(f"{v}: {k}" for v, k in st.get("rho_values", {}).items()),
                   "worst_lowest": count_text(st["worst_lowest"], st["n_seeds"]), "d_reward": with_interval(d, 3, signed=True),
                   "gap": round(st["gap"]["mean"], 3)}
            if "ranking_agreement" in st:
                row["agreement"] = f"{st['ranking_agreement']['mean']:.2f} (chance {st['chance']:.2f})"
            if "cost" in st:
                runs = st["cost"]["evaluation_runs"]
                row["evaluation_runs"] = int(runs) if float(runs).is_integer() else runs
                row["seconds"] = st["cost"]["seconds"]
            if st.get("oracle"):
                row["rule"] = f"{rule} (oracle)"
            rows.append(row)
    columns = [("scenario", "Scenario"), ("rule", "Rule" if group == "rules" else "Method"), ("select", "Select"),
               ("vs_paper", "Sampled - paper policy [95% CI]"), ("greedy_vs_paper", "Greedy - paper policy"),
               ("success", "Success s/g"), ("rho", "rho (seeds)"), ("worst_lowest", "Worst lowest"),
               ("agreement", "Ranking agreement")]
    if summary.get("methods"):
        columns += [("evaluation_runs", "Evaluation runs"), ("seconds", "Seconds")]
    emit_rows(rows, as_json, f"{group} by scenario ({out / 'report.md'})", columns)


def show_claims(summary: dict, out: Path, as_json: bool) -> None:
    """The paper's claims (of `dwl reproduce` or `dwl merge`): whether each held, over the seeds."""
    rows, across = [], summary.get("statistics", {})
    for i, c in enumerate(summary["results"][0]["claims"]):
        held = sum(r["claims"][i]["held"] for r in summary["results"])
        verdict = across.get(c["claim"], {}).get("held")
        rows.append({"claim": c["claim"], "text": c["text"], "held": f"{held}/{len(summary['results'])}",
                     "across": "n/a" if verdict is None else "yes" if verdict else "no", "numbers": c["numbers"]})
    emit_rows(rows, as_json, f"claims ({out / 'report.md'})", [("claim", "Claim"), ("text", "What"), ("held", "Held per seed"),
                                                              ("across", "Held across seeds"), ("numbers", "Numbers (first seed)")])
