"""One library function per command: load the inputs, run the work, commit it.

Each function here is what a CLI command calls.  It validates every input
before it touches the store, runs the simulation through the pure modules,
and commits the result in one store transaction (practice: one per run).  It
returns plain data (dataclasses, dicts) for the CLI to print.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from dwl_cli import parallel, shards, store
from dwl_cli.config import PolicyConfig, RobotConfig, TrackConfig, load_profile, load_robot, load_track, to_json
from dwl_cli.errors import InputError
from dwl_cli.sim_types import RunTrace
from dwl_cli.teachers import demonstrate_scripted, load_pairs, load_teleop_log, replay_teleop
from dwl_cli.track import Track

Progress = Callable[[int, int], None]
SOURCE_KINDS = ("teacher", "confirmation", "advice")
_BATCH = 32


@dataclass(frozen=True)
class DemoRow:
    """One line of `dwl demonstrate` output."""

    run: int | None
    source: str
    driver: str
    outcome: str
    steps: int
    points: int
    distance: float
    mean_speed: float
    reward: float


def _check_source_name(name: str) -> str:
    if not name or len(name) > 64 or not all(c.isalnum() or c in "-_." for c in name) or name.startswith("."):
        raise InputError(
            f"--source: '{name}' is not a valid source name; expected 1-64 letters, digits, '-', '_' or '.'."
        )
    return name


def _store_track(path: Path, track_arg: str | None) -> tuple[store.StoreSummary | None, TrackConfig]:
    """The store's summary (None if absent) and the track to use, refusing a mismatch."""
    summary = store.read_summary(path) if store.store_exists(path) else None
    if summary is None:
        return None, load_track(track_arg or "paper")
    if track_arg is not None:
        wanted = load_track(track_arg)
        if to_json(wanted) != to_json(summary.track):
            raise InputError(
                f"{path}: this store was made for track '{summary.track.name}', not '{wanted.name}' "
                f"({track_arg}). Use another --store for another track."
            )
    return summary, summary.track


def _ensure_source(tx: store.Transaction, name: str, kind: str, description: str) -> None:
    current = {s.name: s for s in tx.summary.sources}
    if name in current:
        if current[name].kind != kind:
            raise InputError(
                f"--source: source '{name}' in the store is of kind '{current[name].kind}', not '{kind}'. "
                "Pick another source name."
            )
        return
    others = [s.log_weight for s in current.values() if s.n_points > 0]
    tx.add_source(name, kind, description, log_weight=float(np.mean(others)) if others else 0.0)


def demonstrate(
    path: Path,
    *,
    source: str = "T",
    teacher: Literal["scripted", "file"] = "scripted",
    profile: str = "novice",
    teacher_file: Path | None = None,
    runs: int = 1,
    track: str | None = None,
    seed: int = 0,
    robot_file: str | None = None,
    bandwidth: float | None = None,
    retry_failed: int = 0,
    lock_timeout: float = 30.0,
    progress: Progress | None = None,
) -> list[DemoRow]:
    """Record demonstrations as source ``source`` in the store at ``path`` (created when absent).

    Scripted: ``runs`` runs of the teacher ``profile``.  File: a teleop log
    (replayed ``runs`` times, each with its own noise) or recorded (z, a) pairs
    (imported once, as they are).  Run ``i`` of the store draws its noise from
    (``seed``, ``i``).  With ``retry_failed`` R, up to R runs that fail are
    stored as discarded (their points are not added) and replaced by a new run,
    as a teacher redoes a demonstration that went off the track.
    """
    if retry_failed < 0:
        raise InputError(f"--retry-failed: expected 0 or more, got {retry_failed}.")
    _check_source_name(source)
    if runs < 1:
        raise InputError(f"--runs: expected at least 1, got {runs}.")
    summary, track_cfg = _store_track(path, track)
    if summary is not None and (robot_file is not None or bandwidth is not None):
        raise InputError(f"{path}: --robot and --bandwidth only apply when a store is created; this one exists.")
    robot = summary.robot if summary else load_robot(robot_file)
    policy = summary.policy if summary else PolicyConfig.for_robot(robot, bandwidth)
    geometry = Track(track_cfg)
    kind, loaded = _load_teacher(teacher, profile, teacher_file, policy, robot)
    rows: list[DemoRow] = []
    create = None if summary else (track_cfg, robot, policy)
    with store.transaction(path, create=create, lock_timeout=lock_timeout) as tx:
        _ensure_source(tx, source, "teacher", _describe(kind, profile, teacher_file))
        if kind == "pairs":
            obs, act = loaded
            tx.add_points(source, obs, act)
            tx.put_record("import", {"source": source, "file": str(teacher_file), "points": int(len(obs))})
            rows.append(DemoRow(None, source, f"file:{teacher_file.name}", "imported", 0, len(obs), 0.0, 0.0, 0.0))
            if progress:
                progress(1, 1)
            return rows
        next_index = max((r.run_id for r in tx.summary.runs), default=0) + 1
        kept, retries = 0, retry_failed
        while kept < runs:
            chunk = list(range(next_index, next_index + min(_BATCH, runs - kept)))
            next_index += len(chunk)
            if kind == "scripted":
                demos = demonstrate_scripted(loaded, geometry, robot, seed, chunk)
                driver = f"scripted:{loaded.name}"
            else:
                demos = [replay_teleop(loaded, geometry, robot, seed, i) for i in chunk]
                driver = f"teleop:{teacher_file.name}"
            for d in demos:
                ep = d.episode
                discard = ep.outcome != "success" and retries > 0
                retries -= discard
                trace = RunTrace(
                    kind="demonstration", episode=ep, seed=seed, run_index=d.run_index, track=track_cfg.name,
                    source=source, driver=driver, keys=d.keys, extra={"discarded": "retried"} if discard else {},
                )
                run_id = tx.add_run(trace)
                if not discard:
                    tx.add_points(source, ep.obs, ep.act, run_id=run_id, steps=np.arange(ep.steps))
                    kept += 1
                rows.append(DemoRow(run_id, source, driver, ep.outcome, ep.steps, 0 if discard else ep.steps,
                                    ep.distance, ep.mean_speed, ep.reward))
                if progress:
                    progress(kept, runs)
    return rows


def _describe(kind: str, profile: str, teacher_file: Path | None) -> str:
    if kind == "scripted":
        return f"scripted teleoperating teacher, profile {profile}"
    return f"demonstration from {teacher_file}"


def _load_teacher(teacher: str, profile: str, teacher_file: Path | None, policy: PolicyConfig, robot: RobotConfig):
    """('scripted', TeacherProfile) | ('teleop', TeleopLog) | ('pairs', (obs, act))."""
    if teacher_file is None:
        if teacher != "scripted":
            raise InputError("--teacher file needs --teacher-file PATH.")
        return "scripted", load_profile(profile)
    p = Path(teacher_file)
    if p.suffix.lower() == ".csv":
        return "pairs", load_pairs(p, policy, robot)
    if _looks_like_pairs(p):
        return "pairs", load_pairs(p, policy, robot)
    return "teleop", load_teleop_log(p)


def _looks_like_pairs(p: Path) -> bool:
    """A JSON Lines file whose first object has a 'z' field holds recorded pairs."""
    try:
        with p.open("rb") as fh:
            for raw in fh:
                if raw.strip():
                    obj = json.loads(raw)
                    return isinstance(obj, dict) and "z" in obj
    except (OSError, ValueError):
        return False  # the teleop loader reports what is wrong
    return False


def info(path: Path) -> dict:
    """A summary of the store: track, robot, policy, sources with point counts and weights, runs."""
    s = store.read_summary(path)
    by_kind: dict[str, int] = {}
    for r in s.runs:
        by_kind[r.kind] = by_kind.get(r.kind, 0) + 1
    total = sum(src.n_points for src in s.sources) or 1
    return {
        "store": str(path),
        "schema_version": s.schema_version,
        "dwl_version": s.dwl_version,
        "created": s.created,
        "track": {"name": s.track.name, "length_m": round(s.track.length, 6), "width_m": s.track.width},
        "policy": {"bandwidth": s.policy.bandwidth},
        "sources": [
            {
                "name": src.name,
                "kind": src.kind,
                "points": src.n_points,
                "share": src.n_points / total,
                "log_weight": src.log_weight,
                "introduced_run": src.introduced_run,
                "description": src.description,
            }
            for src in s.sources
        ],
        "runs": {"total": len(s.runs), **by_kind},
    }


# ---------------------------------------------------------------- practice and advice
@dataclass(frozen=True)
class PracticeRow:
    """One line of `dwl practice` / `dwl advise` output."""

    run: int
    outcome: str
    steps: int
    distance: float
    mean_speed: float
    reward: float
    weights: dict[str, float]
    share: dict[str, float]
    new_points: dict[str, int]


def _learner_inputs(tx: store.Transaction, path: Path) -> tuple[store.StoreSummary, dict, dict[str, float]]:
    s = tx.summary
    points = tx.points()
    if not any(len(o) for o, _ in points.values()):
        raise InputError(f"{path}: the store has no demonstration data yet. Add some with `dwl demonstrate --store {path}`.")
    return s, points, s.log_weights


def _check_kind(s: store.StoreSummary, name: str, kind: str, option: str) -> None:
    for src in s.sources:
        if src.name == name and src.kind != kind:
            raise InputError(f"{option}: source '{name}' is of kind '{src.kind}' in the store, not '{kind}'. Pick another name.")


def _commit_feedback(tx: store.Transaction, run_id: int, new_data: dict, kinds: dict[str, str], weights: dict[str, float]) -> dict[str, int]:
    """Add the feedback points (creating sources as they are introduced) and the weights."""
    present = set(tx.summary.source_names)
    for name, (obs, act, steps) in new_data.items():
        if name not in present:
            tx.add_source(name, kinds[name], _KIND_TEXT[kinds[name]], introduced_run=run_id, log_weight=weights[name])
        tx.add_points(name, obs, act, run_id=run_id, steps=steps)
    tx.set_log_weights({k: v for k, v in weights.items() if k in set(tx.summary.source_names)})
    return {name: int(len(v[0])) for name, v in new_data.items()}


_KIND_TEXT = {
    "confirmation": "teacher-confirmed stretches of the learner's executions",
    "advice": "learner executions corrected by advice operators",
    "teacher": "teacher demonstrations",
}


def _row(tx: store.Transaction, run_id: int, ep, new_points: dict[str, int]) -> PracticeRow:
    from dwl_cli.weights import normalized_weights

    s = tx.summary
    names = s.source_names
    w = normalized_weights(np.array([s.log_weights[n] for n in names]))
    total = sum(x.n_points for x in s.sources) or 1
    return PracticeRow(
        run_id, ep.outcome, ep.steps, ep.distance, ep.mean_speed, ep.reward,
        dict(zip(names, map(float, w))), {x.name: x.n_points / total for x in s.sources}, new_points,
    )


def practice(
    path: Path,
    *,
    runs: int = 23,
    advisor: Literal["scripted", "none"] = "scripted",
    judge: str = "expert",
    seed: int = 0,
    rule: str = "paper",
    eta: float = 1.0,
    entry: Literal["mean", "one"] = "mean",
    confirm_source: str = "C",
    advice_source: str = "A",
    lock_timeout: float = 30.0,
    progress: Progress | None = None,
    on_run: Callable[[PracticeRow], None] | None = None,
) -> list[PracticeRow]:
    """Practice ``runs`` times (paper Fig. 1), committing each run as it finishes.

    An interrupted practice keeps its finished runs; running it again continues
    the numbering.  Run ``i`` of the store draws its numbers from (``seed``, ``i``).
    """
    from dwl_cli.practice import Update, practice_run
    from dwl_cli.weights import RULES

    if runs < 1:
        raise InputError(f"--runs: expected at least 1, got {runs}.")
    if rule not in RULES:
        raise InputError(f"--update: expected one of {', '.join(RULES)}, got '{rule}'.")
    if not (eta > 0 and np.isfinite(eta)):
        raise InputError(f"--eta: expected a positive finite number, got {eta}.")
    for name, option in ((confirm_source, "--confirm-source"), (advice_source, "--advice-source")):
        _check_source_name(name)
    if confirm_source == advice_source:
        raise InputError("--confirm-source and --advice-source must differ.")
    s0 = store.read_summary(path)
    _check_kind(s0, confirm_source, "confirmation", "--confirm-source")
    _check_kind(s0, advice_source, "advice", "--advice-source")
    judge_profile = load_profile(judge) if advisor == "scripted" else None
    geometry = Track(s0.track)
    update = Update(rule=rule, eta=eta, entry=entry)  # type: ignore[arg-type]
    kinds = {confirm_source: "confirmation", advice_source: "advice"}
    rows: list[PracticeRow] = []
    for _ in range(runs):
        with store.transaction(path, lock_timeout=lock_timeout) as tx:
            s, points, log_w = _learner_inputs(tx, path)
            run_id = max((r.run_id for r in s.runs), default=0) + 1
            previous = [r.reward for r in s.runs if r.kind == "practice"]
            res = practice_run(
                s.policy, points, log_w, geometry, s.robot, seed=seed, run_index=run_id, judge=judge_profile,
                previous_rewards=previous, update=update, confirm_source=confirm_source, advice_source=advice_source,
            )
            got = tx.add_run(res.trace)
            assert got == run_id
            new_points = _commit_feedback(tx, run_id, res.new_data, kinds, res.log_weights)
            tx.put_record("feedback", {"run": run_id, "advisor": advisor, "stretches": [_stretch_json(x) for x in res.feedback.stretches]})
            row = _row(tx, run_id, res.trace.episode, new_points)
        rows.append(row)
        if on_run:
            on_run(row)
        if progress:
            progress(len(rows), runs)
    return rows


def _stretch_json(x) -> dict:
    d = {"start": int(x.start), "end": int(x.end)}
    if x.kind == "confirm":
        d["confirm"] = True
    else:
        d.update(operator=x.operator, direction=x.direction)
    return d


def advise(
    path: Path,
    *,
    run_id: int,
    advice_file: Path | None = None,
    judge: str = "expert",
    confirm_source: str = "C",
    advice_source: str = "A",
    lock_timeout: float = 30.0,
) -> PracticeRow:
    """Apply a person's advice file (or the scripted advisor) to stored practice run ``run_id``.

    Adds the resulting C and A data; the weights were already adapted when the
    run was practised, so only sources entering the data get a weight.
    """
    from dwl_cli.advice import Feedback, check_against_run, load_advice, scripted_advice
    from dwl_cli.practice import Update, feedback_data, incorporate

    for name in (confirm_source, advice_source):
        _check_source_name(name)
    s0 = store.read_summary(path)
    _check_kind(s0, confirm_source, "confirmation", "--confirm-source")
    _check_kind(s0, advice_source, "advice", "--advice-source")
    stretches = load_advice(Path(advice_file), run_id)[run_id] if advice_file is not None else None
    judge_profile = load_profile(judge) if advice_file is None else None
    kinds = {confirm_source: "confirmation", advice_source: "advice"}
    with store.transaction(path, lock_timeout=lock_timeout) as tx:
        trace = tx.run(run_id)
        if trace.kind != "practice":
            raise InputError(f"--run: run {run_id} is a {trace.kind} run; advice applies to the learner's practice runs.")
        done = [r for r in tx.records("feedback") if r["run"] == run_id and r["stretches"]]
        if done:
            raise InputError(f"--run: run {run_id} already has feedback ({len(done[0]['stretches'])} stretches); advising it again would add its data twice.")
        ep = trace.episode
        s = tx.summary
        if stretches is not None:
            check_against_run(stretches, run_id, ep.steps, Path(advice_file))
            feedback = Feedback(tuple(stretches))
        else:
            feedback = scripted_advice(ep.obs, ep.act, ep.pose, ep.speed, ep.outcome, Track(s.track), s.robot, judge_profile)
        new_data = feedback_data(feedback, ep, s.robot, confirm_source, advice_source)
        points = tx.points()
        names = s.source_names
        lw = np.array([s.log_weights[n] for n in names])
        weights, _ = incorporate(names, lw, points, new_data, kinds, Update())
        new_points = _commit_feedback(tx, run_id, new_data, kinds, weights)
        tx.put_record("feedback", {"run": run_id, "advisor": "file" if advice_file else "scripted", "stretches": [_stretch_json(x) for x in feedback.stretches]})
        return _row(tx, run_id, ep, new_points)


# ---------------------------------------------------------------- experiments (paper Section V)
def _parse_sources(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names:
        raise InputError(f"--sources: expected a comma-separated list of source names, got '{text}'.")
    return names


def evaluate(
    path: Path,
    *,
    sources: str | None = None,
    weights: str = "learned",
    conditions: str | None = None,
    runs: int = 20,
    track: str | None = None,
    seed: int = 0,
    workers: int = 1,
    scheduler: str | None = None,
    shard: str | None = None,
    shard_out: Path | None = None,
    lock_timeout: float = 30.0,
) -> dict:
    """Test executions (no data added) per condition; the evaluation is kept as a store record.

    ``conditions='paper'`` runs Fig. 5's conditions; otherwise one condition of
    ``sources`` (default: all) with ``weights`` learned or equal.  The run indices
    are spread over ``workers`` processes or a Dask ``scheduler``; with ``shard``
    ("I/N", or a Slurm array's environment) only runs ``i % N == I`` run and a
    shard file is written instead of the record (:mod:`dwl_cli.shards`).
    """
    from dwl_cli.experiments import Condition, check_sources, evaluate_chunk, merge_evaluations, paper_conditions

    if runs < 1:
        raise InputError(f"--runs: expected at least 1, got {runs}.")
    if weights not in ("learned", "equal"):
        raise InputError(f"--weights: expected learned or equal, got '{weights}'.")
    sh = shards.options(workers, scheduler, shard, shard_out)
    s = store.read_summary(path)
    points = store.read_all_points(path)
    with_data = [n for n, (o, _) in points.items() if len(o)]
    if not with_data:
        raise InputError(f"{path}: the store has no data points to evaluate. Run `dwl demonstrate` first.")
    if conditions is not None:
        if conditions != "paper":
            raise InputError(f"--conditions: the only named set is 'paper', got '{conditions}'.")
        conds = paper_conditions(with_data)
    else:
        names = _parse_sources(sources) if sources else tuple(with_data)
        label = ",".join(names) + ("" if len(names) == 1 else f" ({weights})")
        conds = [Condition(label, names, weights)]  # type: ignore[arg-type]
    test_track = load_track(track) if track else s.track
    check_sources(points, tuple(dict.fromkeys(n for c in conds for n in c.sources)))
    indices = sh.take(range(runs), "runs") if sh else list(range(runs))
    if sh:
        out = shards.check_out(shard_out or shards.default_out(path, sh))
    job = (s.policy, points, s.log_weights, Track(test_track), s.robot, seed, conds)
    results = merge_evaluations(parallel.run_chunks(evaluate_chunk, indices, workers, scheduler, args=job))
    if sh:
        params = {"seed": seed, "runs": runs, "track": to_json(test_track), "track_name": test_track.name,
                  "conditions": [{"name": c.name, "sources": list(c.sources), "weights": c.weights} for c in conds],
                  "learned_log_weights": s.log_weights}
        per_run = [{k: c[k] for k in ("name", "sources", "weights", "per_run")} for c in results]
        return shards.write(out, "evaluation", sh, shards.store_identity(s, points), params, per_run)
    record = {"track": test_track.name, "seed": seed, "runs": runs, "conditions": results,
              "learned_log_weights": s.log_weights}
    with store.transaction(path, lock_timeout=lock_timeout) as tx:
        record["record"] = tx.put_record("evaluation", record)
    return record


def relearn_weights(
    path: Path,
    *,
    runs: int = 50,
    repeats: int = 10,
    seed: int = 0,
    rule: str = "paper",
    eta: float = 1.0,
    save: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
    shard: str | None = None,
    shard_out: Path | None = None,
    lock_timeout: float = 30.0,
) -> dict:
    """Relearn the weights from the store's data with equal initial weights and no new data.

    Kept as a store record; with ``save`` the mean relearned weights become the
    store's weights.  The repeats are spread over ``workers`` / a Dask
    ``scheduler``; with ``shard`` only repeats ``r % N == I`` run, into a shard
    file (``save`` then happens at `dwl merge`).
    """
    from dwl_cli.experiments import merge_relearn, relearn_chunk
    from dwl_cli.practice import Update
    from dwl_cli.weights import RULES

    if runs < 1 or repeats < 1:
        raise InputError(f"--runs and --repeats: expected at least 1, got {runs} and {repeats}.")
    if not (eta > 0 and np.isfinite(eta)):
        raise InputError(f"--eta: expected a positive finite number, got {eta}.")
    if rule not in RULES:
        raise InputError(f"--update: expected one of {', '.join(RULES)}, got '{rule}'.")
    sh = shards.options(workers, scheduler, shard, shard_out)
    s = store.read_summary(path)
    points = store.read_all_points(path)
    if not any(len(o) for o, _ in points.values()):
        raise InputError("relearn-weights: the store has no data points.")
    indices = sh.take(range(repeats), "repeats") if sh else list(range(repeats))
    if sh:
        out = shards.check_out(shard_out or shards.default_out(path, sh))
    job = (s.policy, points, Track(s.track), s.robot, seed, runs, Update(rule=rule, eta=eta))  # type: ignore[arg-type]
    record = merge_relearn(parallel.run_chunks(relearn_chunk, indices, workers, scheduler, args=job))
    if sh:
        params = {"seed": seed, "runs": runs, "repeats": repeats, "rule": rule, "eta": eta, "save": save}
        results = {k: record[k] for k in ("sources", "repeats", "final_weights", "rewards", "trajectory")}
        return shards.write(out, "relearn", sh, shards.store_identity(s, points), params, results)
    with store.transaction(path, lock_timeout=lock_timeout) as tx:
        if save:
            tx.set_log_weights({n: float(np.log(max(w, 1e-300))) for n, w in zip(record["sources"], record["mean"])})
        record["saved"] = save
        record["record"] = tx.put_record("relearn", record)
    return record


# ---------------------------------------------------------------- figures
def practice_history(path: Path) -> list[dict]:
    """Per practice run: weights after it (normalized), each source's data share, distance, mean speed."""
    from dwl_cli.weights import normalized_weights

    s = store.read_summary(path)
    origins = store.read_origins(path)
    practice_runs = [r for r in s.runs if r.kind == "practice"]
    out = []
    for r in practice_runs:
        t = store.read_run(path, r.run_id)
        w = normalized_weights(np.asarray(t.log_weights_after))
        counts = {n: int(np.sum(o <= r.run_id)) for n, o in origins.items()}
        total = sum(counts.values()) or 1
        out.append({"run": r.run_id, "weights": dict(zip(t.source_names, map(float, w))),
                    "share": {n: c / total for n, c in counts.items() if c}, "distance": r.distance,
                    "mean_speed": r.mean_speed, "outcome": r.outcome})
    return out


FIGURES = ("weights", "performance", "evaluation", "relearn", "run")


def plot(path: Path, *, figure: str, out: Path, run_id: int | None = None) -> Path:
    """Draw one of the paper's figures (or one run on the track) from the store into ``out``."""
    from dwl_cli import plots

    if figure not in FIGURES:
        raise InputError(f"--figure: expected one of {', '.join(FIGURES)}, got '{figure}'.")
    plots.check_out(Path(out))
    if figure in ("weights", "performance"):
        history = practice_history(path)
        if not history:
            raise InputError(f"{path}: no practice runs yet; figure '{figure}' needs `dwl practice` first.")
        (plots.plot_weights if figure == "weights" else plots.plot_performance)(history, Path(out))
    elif figure in ("evaluation", "relearn"):
        records = store.read_records(path, figure)
        if not records:
            cmd = "evaluate" if figure == "evaluation" else "relearn-weights"
            raise InputError(f"{path}: no {figure} record yet; figure '{figure}' needs `dwl {cmd}` first.")
        (plots.plot_evaluation if figure == "evaluation" else plots.plot_relearn)(records[-1], Path(out))
    else:
        if run_id is None:
            raise InputError("--figure run needs --run ID.")
        trace = store.read_run(path, run_id)
        plots.plot_run(Track(store.read_summary(path).track), trace, Path(out))
    return Path(out)
