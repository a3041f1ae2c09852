"""What every command's library call shares: the progress types, option checks and store look-ups.

The core raises errors about values; this module names the options.  Each check
here refuses a bad option value with an :class:`~dwl_cli.errors.InputError` that
starts with the option (``--update: ...``) before the core is called:

* :func:`check_source_name` (``--source``, ``--confirm-source``, ``--advice-source``);
* :func:`check_update` (``--update``, ``--eta``, ``--entry-weight``, ``--select``, ``--gamma``) -> a core :class:`Update`;
* :func:`check_sources` (``--sources``: known sources with data);
* :func:`parallel_options` and :func:`shard_plan` (``--workers``, ``--scheduler``, ``--shard``, ``--shard-out``).

And the store look-ups more than one command makes: :func:`store_track`,
:func:`same_domain`, :func:`source_data`, :func:`store_trusted`, and a weights record of `dwl weigh`
(:func:`weights_record`, :func:`record_log_weights`).  A look-up that is part of a bigger answer reads
from the command's :func:`~dwl_cli.store.snapshot` of the store (a :class:`~dwl_cli.store.Snapshot`), so
that every part of the answer comes from one version of the store, whatever another process commits
meanwhile.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, TypeVar, get_args, get_type_hints

import numpy as np

from dwl_cli import store
from dwl_cli.app import parallel
from dwl_cli.app.settings import RENAMED, LearnerSettings
from dwl_cli.app.learning import last_learning  # noqa: F401 - re-exported: the commands import it from here
from dwl_cli.experiments.evaluation import check_sources as core_check_sources
from dwl_cli.core.domain import RacetrackDomain
from dwl_cli.core.models import BANDWIDTH_MAX, BANDWIDTH_MIN, TrackConfig, to_json
from dwl_cli.core.practice import Update, trace_steps, trust_of
from dwl_cli.core.progress import Progress  # noqa: F401 - re-exported: the commands' progress callbacks
from dwl_cli.core.rules import get_rule
from dwl_cli.core.rules.local import PlaceTrust
from dwl_cli.core.selection import SourceSelection, parse_hold
from dwl_cli.core.sim import MAX_RUNS
from dwl_cli.core.track import Track
from dwl_cli.experiments.weighing import METHODS, SourceData
from dwl_cli.core.values import naming
from dwl_cli.errors import InputError
from dwl_cli.files import shards
from dwl_cli.files.loaders import DEFAULT_TRACK, load_track
from dwl_cli.store.schema import SOURCE_NAME_RULE, WEIGHTS_RECORD, valid_source_name

Phases = Callable[[str], Progress | None]
"""``phases(message)``: a long command's next phase begins (`dwl reproduce`: "seed 0: 23 practice runs");
returns the phase's :data:`~dwl_cli.core.progress.Progress` callback, or None if nobody draws it."""

S = TypeVar("S")
ENTRY_WEIGHTS: tuple[str, ...] = get_args(get_type_hints(Update)["entry"])
"""``--entry-weight`` (the core's :class:`Update` names them): how a source entering the data is weighted."""


AUTO = "auto"
"""``--bandwidth auto``: h by cross-validation on the data the creating command records (the default)."""


def parse_bandwidth(value: str | float | None) -> float | None:
    """``--bandwidth``: None (not given) or "auto" -> None (cross-validation); else h in [BANDWIDTH_MIN, BANDWIDTH_MAX]."""
    if value is None or (isinstance(value, str) and value.strip().lower() == AUTO):
        return None
    try:
        h = float(value)
    except (TypeError, ValueError):
        h = math.nan
    if not (math.isfinite(h) and BANDWIDTH_MIN <= h <= BANDWIDTH_MAX):
        raise InputError(f"--bandwidth: expected 'auto' or a number in [{BANDWIDTH_MIN:g}, {BANDWIDTH_MAX:g}] (below "
                         f"{BANDWIDTH_MIN:g} the kernel's h^2 underflows), got '{value}'.")
    return h


# ---------------------------------------------------------------- option checks
def check_count(n: int, option: str, least: int = 1, most: int = MAX_RUNS) -> int:
    """A count of runs, repeats or seeds in [least, most]; an InputError naming ``option`` otherwise."""
    if n < least:
        raise InputError(f"{option}: expected at least {least}, got {n}.")
    if n > most:
        raise InputError(f"{option}: expected at most {most}, got {n}; split a bigger experiment with --shard or "
                         "over several commands.")
    return n


def check_source_name(name: str, option: str = "--source") -> str:
    """Refuse a source name that the store does not take (:func:`dwl_cli.store.schema.valid_source_name`)."""
    if not valid_source_name(name):
        raise InputError(f"{option}: '{name}' is not a valid source name; expected {SOURCE_NAME_RULE}.")
    return name


def settings_of(kind: type[S], settings: S | None, options: Mapping[str, Any]) -> S:
    """A command's settings: ``settings``, or a ``kind`` built from ``options`` (its field names, or their old
    names in :data:`~dwl_cli.app.settings.RENAMED`; another name is a TypeError, as for any Python call)."""
    if settings is None:
        return kind(**{RENAMED.get(k, k): v for k, v in options.items()})
    if options:
        raise TypeError(f"give {kind.__name__} or its fields as keywords, not both (got {sorted(options)})")
    return settings


def learner_update(s: LearnerSettings) -> Update:
    """The core's :class:`Update` of ``--update``, ``--eta``, ``--entry-weight``, ``--select``, ``--gamma``."""
    return check_update(s.update, s.eta, s.entry_weight, s.select, s.gamma)


def check_update(rule: str = "paper", eta: float | None = None, entry: str = "mean", select: str | None = None,
                 gamma: float | None = None) -> Update:
    """``--update``, ``--eta``, ``--entry-weight``, ``--select`` and ``--gamma`` as the core's
    :class:`Update` (its checks, said of the options).  ``eta``, ``select`` or ``gamma`` left at None
    are the rule's own."""
    names = {"update rule": "--update", "eta": "--eta", "entry weight": "--entry-weight",
             "source selection": "--select", "gamma": "--gamma"}
    with naming(names):
        selection = None
        if select is not None or gamma is not None:
            own = get_rule(rule).selection
            hold = own.hold if select is None else parse_hold(select)
            selection = SourceSelection(hold, own.gamma if gamma is None else float(gamma))
        return Update(rule=rule, eta=eta, entry=entry, selection=selection)  # type: ignore[arg-type]


def check_sources(points: Mapping[str, tuple[np.ndarray, np.ndarray]], names: Sequence[str],
                  option: str = "--sources") -> None:
    """Refuse a source the store does not have, or one without data points (the core's check, said of ``option``)."""
    with naming({"sources": option}):
        core_check_sources(points, names)


def parallel_options(workers: int, scheduler: str | None, shard: str | None,
                     shard_out: Path | None) -> shards.Shard | None:
    """Check ``--workers``, ``--scheduler``, ``--shard`` and ``--shard-out``; the shard to run (None: all of it)."""
    parallel.check_workers(workers)
    if scheduler is not None:
        parallel.check_scheduler(scheduler)
    if shard is not None and shard != shards.NONE:
        try:
            shards.parse(shard)
        except InputError:
            raise InputError(f"--shard: expected I/N with 0 <= I < N (e.g. 0/4 is the first of 4 shards), "
                             f"got '{shard}'.") from None
    sh = shards.resolve(shard)
    if shard_out is not None and sh is None:
        raise InputError("--shard-out: needs --shard I/N (or a Slurm array's SLURM_ARRAY_TASK_ID and _COUNT).")
    return sh


def shard_items(sh: shards.Shard, items: Sequence, what: str) -> list:
    """The shard's share of ``items``; refuses (naming ``--shard``) a split that would leave a shard empty."""
    if sh.count > len(items):
        raise InputError(f"--shard {sh.label}: {sh.count} shards for {len(items)} {what} would leave "
                         f"some empty; use at most {len(items)} shards.")
    return sh.take(items, what)


def shard_plan(sh: shards.Shard | None, n: int, what: str, path: Path,
               shard_out: Path | None) -> tuple[list[int], Path | None]:
    """The indices 0..n-1 this process runs (a shard's share, or all) and the shard file to write (or None)."""
    if sh is None:
        return list(range(n)), None
    return shard_items(sh, range(n), what), shards.check_out(shard_out or shards.default_out(path, sh))


# ---------------------------------------------------------------- store look-ups
def store_track(path: Path, track_arg: str | None) -> tuple[store.StoreSummary | None, TrackConfig]:
    """The store's summary (None if absent) and the track to use, refusing a mismatch."""
    summary = store.read_summary(path) if store.store_exists(path) else None
    if summary is None:
        return None, load_track(track_arg or DEFAULT_TRACK)
    if track_arg is not None:
        wanted = load_track(track_arg)
        if to_json(wanted) != to_json(summary.track):
            raise InputError(
                f"{path}: this store was made for track '{summary.track.name}', not '{wanted.name}' "
                f"({track_arg}). Use another --store for another track."
            )
    return summary, summary.track


def domain_of(s: store.StoreSummary) -> Any:
    """The domain a store's runs step in: the racetrack of its track and robot, or the Gymnasium env its
    domain record names (id, kwargs, step limit, success rule and return bounds)."""
    d = s.domain
    if d is None or d.get("kind") == "racetrack":
        return RacetrackDomain(Track(s.track), s.robot)
    from dwl_cli.envs.gym_domain import GymDomain  # lazy: start-up time (gymnasium)
    return GymDomain(d["env_id"], d["kwargs"], threshold=d["success"].get("threshold"),
                     reward_bounds=tuple(d["reward_bounds"]), max_steps=d["max_steps"])


def env_refusal(s: store.StoreSummary, path: Path, command: str) -> None:
    """Refuse ``command`` on a store of a Gymnasium env (it runs on the racetrack only)."""
    d = s.domain
    if d is not None and d.get("kind") == "gym":
        raise InputError(f"{path}: this store is of env '{d['env_id']}', and `dwl {command}` runs on a racetrack store "
                         f"only; on this store use demonstrate --env, practice --advisor none|relabel|confirm, advise --file, evaluate, "
                         f"relearn-weights, weigh, info, check or plot --figure weights|performance|relearn.")


def last_run_id(s: store.StoreSummary) -> int:
    """The store's newest run id (0 with no run)."""
    return max((r.run_id for r in s.runs), default=0)


def same_domain(snaps: Sequence[store.Snapshot]) -> list[tuple[store.StoreSummary, dict]]:
    """Each store's summary and points (from its snapshot); refuses stores of different tracks or robots (they
    cannot step together)."""
    out = [(snap.summary(), snap.all_points()) for snap in snaps]
    for snap, (s, _) in zip(snaps, out):
        if (s.track, s.robot) != (out[0][0].track, out[0][0].robot):
            raise InputError(f"{snap.path}: its track or robot differs from {snaps[0].path}'s; evaluate them separately.")
    return out


def source_data(snap: store.Snapshot, points: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, SourceData]:
    """A store's sources with data (``points``, read from ``snap``) as the weighting methods read them
    (:mod:`dwl_cli.experiments.weighing`): their points, kind and where each point came from (origin run and step)."""
    origins = snap.point_origins()
    kinds = {src.name: src.kind for src in snap.summary().sources}
    return {n: SourceData(o, a, kinds[n], origins[n][0], origins[n][1]) for n, (o, a) in points.items() if len(o)}


def store_trusted(kinds: Mapping[str, str]) -> str | None:
    """A store's trusted source by default: its only ``teacher``-kind source with data (None: none or several)."""
    teachers = [n for n, k in kinds.items() if k == "teacher"]
    return teachers[0] if len(teachers) == 1 else None


def weights_record(snap: store.Snapshot, text: str) -> tuple[int, dict]:
    """``--weights RECORD``: a weights record of the store by its number (as `dwl weigh` printed it) or by method
    name (its latest record) -> (number, record)."""
    path, records = snap.path, {n: r for n, k, r in snap.numbered() if k == WEIGHTS_RECORD}
    if text.strip().isdigit():
        n = int(text)
        if n not in records:
            have = (f"weights record{'s' if len(records) > 1 else ''} {', '.join(map(str, records))}" if records
                    else "no weights record")
            raise InputError(f"--weights {text}: {path} has {have}{record_is(snap, n)}; make one with "
                             "`dwl weigh --method NAME`.")
        return n, records[n]
    if text in METHODS:
        mine = [n for n, r in records.items() if r.get("method") == text]
        if not mine:
            raise InputError(f"--weights {text}: {path} has no weights record of method {text}; make one with "
                             f"`dwl weigh --method {text}`.")
        return mine[-1], records[mine[-1]]
    raise InputError(f"--weights: expected learned, equal, a weights record's number or a method of `dwl weigh` "
                     f"({', '.join(METHODS)}), got '{text}'.")


def record_is(snap: store.Snapshot, n: int) -> str:
    """`` (record N is an evaluation record)`` if record ``n`` of the store is of some kind, else ``""``."""
    kind = next((k for i, k, _ in snap.numbered() if i == n), None)
    return "" if kind is None else f" (record {n} is {'an' if kind[0] in 'aeiou' else 'a'} {kind} record)"


def record_log_weights(n: int, record: dict, sources: tuple[str, ...]) -> tuple[tuple[str, float], ...]:
    """The (source, log w) pairs record ``n`` gives ``sources`` (-inf for weight 0); refuses a source it did not weigh,
    or sources it gave no weight at all."""
    w = record.get("weights", {})
    missing = [s for s in sources if s not in w]
    if missing:
        raise InputError(f"--weights {n}: weights record {n} ({record.get('method')}) weighs {', '.join(w)}, not "
                         f"{', '.join(missing)}; give --sources among those, or weigh again with `dwl weigh`.")
    if not any(w[s] > 0 for s in sources):
        raise InputError(f"--weights {n}: weights record {n} ({record.get('method')}) gives {', '.join(sources)} no weight; "
                         "give --sources with some weight.")
    with np.errstate(divide="ignore"):
        return tuple((s, float(np.log(w[s]))) for s in sources)


# ---------------------------------------------------------------- output paths a command writes
def replaces(out: Path, keep: Path) -> bool:
    """Whether writing ``out`` would replace or remove ``keep`` or part of it: the same file by any path (a
    symlink, a hard link, ``./``), a directory holding it, or a path inside it (a store is a directory)."""
    try:
        if os.path.exists(out) and os.path.exists(keep) and os.path.samefile(out, keep):
            return True
        real_out, real_keep = Path(out).resolve(), Path(keep).resolve()
    except (OSError, RuntimeError):  # a symlink loop: nothing to replace there
        return False
    return real_out == real_keep or real_out in real_keep.parents or real_keep in real_out.parents


def check_new_file(out: Path, option: str, what: str, keep: Path) -> None:
    """Refuse ``out`` (given as ``option``) as the path of a new file ``what`` that a person's session
    writes: an existing path (such a file is never replaced), a missing directory, or the store ``keep``."""
    if os.path.lexists(out):
        raise InputError(f"{option}: {out} already exists; {what} is never replaced. Choose another path or delete it.")
    if not Path(out).parent.is_dir():
        raise InputError(f"{option}: {Path(out).parent} is not a directory; {what} is written in an existing directory.")
    if replaces(out, keep):
        raise InputError(f"{option}: {out} is the store {keep}. Choose another path.")


def store_trust(snap, summary: store.StoreSummary, update: Update, names: Sequence[str]) -> PlaceTrust | None:
    """The state-dependent trust ``update``'s rule has learned from a store's practice runs (``snap``: a snapshot
    or transaction that reads runs; ``summary`` its summary), over the sources ``names``; None for a rule whose
    weights do not depend on the state (:func:`dwl_cli.core.practice.trust_of`)."""
    if not getattr(get_rule(update.rule), "by_state", False):
        return None
    runs = [r.run_id for r in summary.runs if r.kind == "practice"]
    domain = domain_of(summary)
    steps = [trace_steps(snap.run(i), names, summary.policy, domain) for i in runs]
    return trust_of(update, names, steps)
