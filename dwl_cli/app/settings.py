"""What each command takes: one frozen dataclass per command.

The command line (:mod:`dwl_cli.cli`) builds it from the options, the library call (:mod:`dwl_cli.app`)
takes it, and a Python user or a test constructs it directly.  A field is named as its option
(``--entry-weight`` is ``entry_weight``) and its default is the option's default.  The values are
checked by the command that runs them, each error naming the option.  This module imports only the
standard library, so that the command line reads the fields at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class LearnerSettings:
    """How the learner weighs its sources: the weight update, its selection and a new source's weight.

    ``eta``, ``select`` and ``gamma`` left at None are the rule's own (:mod:`dwl_cli.core.rules`).
    """

    update: str = "paper"
    eta: float | None = None
    select: str | None = None
    gamma: float | None = None
    entry_weight: str = "mean"


@dataclass(frozen=True)
class PracticeSettings(LearnerSettings):
    """`dwl practice`: ``runs`` practice runs (paper Fig. 1), each committed as it finishes; ``teacher``
    (policy:MODULE:ATTR) relabels for the relabel advisor, ``confirm_reward`` is the confirm advisor's criterion."""

    runs: int = 23
    advisor: str = "scripted"
    judge: str = "expert"
    teacher: str | None = None
    confirm_reward: float | None = None
    confirm_source: str = "C"
    advice_source: str = "A"
    seed: int = 0
    lock_timeout: float = 30.0


@dataclass(frozen=True)
class ParallelSettings:
    """Where a command's independent runs go: ``workers`` local processes or a Dask ``scheduler``; ``shard``
    ("I/N", or "none" to ignore $SLURM_ARRAY_TASK_ID) runs one part and writes a shard file (``shard_out``)."""

    workers: int = 1
    scheduler: str | None = None
    shard: str | None = None
    shard_out: Path | None = None


@dataclass(frozen=True)
class ReproduceSettings(ParallelSettings):
    """`dwl reproduce`: the paper's Section V and the ``scenario`` benchmarks, for seeds ``seed .. seed + seeds - 1``.

    ``rules``, ``methods`` and ``teachers`` are comma-separated names (``all``: every rule or method); ``rules``
    left at None is every rule, or for the paper scenario alone ``update`` and the recommended rule.  ``scenario``
    None is paper, or with ``env`` (a Gymnasium env id, run with ``expert``) every scenario but paper.
    """

    seed: int = 0
    seeds: int = 1
    update: str = "paper"
    select: str | None = None
    gamma: float | None = None
    scenario: str | None = None
    rules: str | None = None
    methods: str | None = None
    force_methods: bool = False
    teachers: str = "expert,novice,sloppy"
    good_teacher: str = "expert"
    scenario_evaluate_runs: int = 50
    profile: str = "novice"
    track: str = "paper"
    practice_runs: int = 23
    evaluate_runs: int = 20
    relearn_runs: int = 50
    relearn_repeats: int = 10
    bandwidth: str = "auto"
    error_bars: str = "std"
    force: bool = False
    env: str | None = None
    env_kwargs: str | None = None
    expert: str | None = None
    return_bounds: str | None = None
    success_return: float | None = None


RENAMED: dict[str, str] = {"eval_runs": "evaluate_runs", "scenario_eval_runs": "scenario_evaluate_runs"}
"""Fields (and options) renamed so that reproduce's counts are named as their commands' (``--evaluate-runs``
is `dwl evaluate`'s ``--runs``): old name -> new.  The old names are still taken, as keywords of the library
calls and as hidden options of the command line."""


@dataclass(frozen=True)
class EvaluateSettings(ParallelSettings):
    """`dwl evaluate`: test executions per condition (paper Fig. 5), adding no data."""

    sources: str | None = None
    weights: str = "learned"
    conditions: str | None = None
    runs: int = 20
    track: str | None = None
    seed: int = 0
    select: str | None = None
    deploy: str = "sampled"
    lock_timeout: float = 30.0
    record: bool = True


@dataclass(frozen=True)
class RelearnSettings(ParallelSettings):
    """`dwl relearn-weights`: weights relearned from equal ones, ``repeats`` times over ``runs`` runs (Fig. 6)."""

    runs: int = 50
    repeats: int = 10
    update: str = "paper"
    eta: float | None = None
    select: str | None = None
    gamma: float | None = None
    save: bool = False
    seed: int = 0
    lock_timeout: float = 30.0


@dataclass(frozen=True)
class WeighSettings:
    """`dwl weigh`: source weights by a weighting ``method`` of the literature."""

    method: str
    runs: int = 20
    seed: int = 0
    trusted: str | None = None
    force: bool = False
    lock_timeout: float = 30.0


@dataclass(frozen=True)
class AdviseSettings:
    """`dwl advise`: advice on practice run ``run``, from a ``file``, marked ``interactive``ly or by the ``advisor``."""

    run: int
    file: Path | None = None
    advisor: str | None = None
    interactive: bool = False
    save: Path | None = None
    judge: str = "expert"
    confirm_source: str = "C"
    advice_source: str = "A"
    lock_timeout: float = 30.0


@dataclass(frozen=True)
class ExportSettings:
    """`dwl export`: the store's sources written to ``out`` in ``format``."""

    out: Path
    format: str
    dataset_id: str | None = None
    valid_fraction: float | None = None
    seed: int | None = None
    force: bool = False
    weights: str | None = None


@dataclass(frozen=True)
class PlotSettings:
    """`dwl plot`: ``figure`` drawn into ``out``."""

    figure: str
    out: Path
    run: int | None = None
    record: int | None = None
    error_bars: str = "std"
    force: bool = False


@dataclass(frozen=True)
class MergeSettings:
    """`dwl merge`: the shard ``files`` of one sharded command combined."""

    files: list[Path]
    out: Path | None = None
    force: bool = False
    lock_timeout: float = 30.0


@dataclass(frozen=True)
class InfoSettings:
    """`dwl info`: it has no options beyond the store."""


@dataclass(frozen=True)
class CheckSettings:
    """`dwl check`: verify a store (``repair``: remove what killed writers left)."""

    repair: bool = False


@dataclass(frozen=True)
class DemonstrateSettings:
    """`dwl demonstrate`: demonstrations of ``teacher`` as source ``source``, the store created when absent.

    ``robot`` and ``bandwidth`` ("auto" or h; a float also does) apply to a new store only; ``pace``,
    ``log``, ``speed_step`` and ``turn_step`` to the keyboard teacher; ``source_keys`` to a robomimic file;
    ``env`` (with ``env_kwargs`` JSON, ``success_return``, ``return_bounds`` "LO,HI", ``max_steps``) to a policy:MODULE:ATTR or sb3:PATH.zip teacher.
    """

    source: str = "T"
    teacher: str = "scripted"
    profile: str = "novice"
    teacher_file: Path | None = None
    runs: int = 1
    track: str | None = None
    seed: int = 0
    robot: str | None = None
    bandwidth: str | None = None
    retry_failed: int = 0
    pace: float | None = None
    log: Path | None = None
    speed_step: float | None = None
    turn_step: float | None = None
    source_keys: str | None = None
    env: str | None = None
    env_kwargs: str | None = None
    success_return: float | None = None
    return_bounds: str | None = None
    max_steps: int | None = None
    lock_timeout: float = 30.0
