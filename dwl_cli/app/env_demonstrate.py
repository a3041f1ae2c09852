"""`dwl demonstrate --env ID --teacher policy:MODULE:ATTR` (or ``sb3:[ALGO:]PATH.zip``): a policy's runs in a
Gymnasium env into a store of that env (created when absent, with the env's domain record and a standardized policy)."""

from __future__ import annotations

import json
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from dwl_cli import store, user_module
from dwl_cli.app.common import Progress, check_count, check_source_name, parse_bandwidth
from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.core.bandwidth import CVData, standardized_policy
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.types import RunTrace
from dwl_cli.core.values import naming
from dwl_cli.errors import InputError

POLICY_PREFIX = "policy:"
SB3_PREFIX = "sb3:"
_BATCH = 32
_GRADES = {"noise": float, "lag": int, "corrupt": float}


@dataclass(frozen=True)
class EnvRow:
    """One line of the output: a run, its source and teacher, outcome, steps, points, reward in [0, 1], return."""

    run: int
    source: str
    driver: str
    outcome: str
    steps: int
    points: int
    reward: float
    ret: float


def load_policy(teacher: str) -> Callable[[np.ndarray], Any]:
    """The callable of ``policy:MODULE:ATTR`` (InputError naming what does not import)."""
    module, _, attr = teacher.removeprefix(POLICY_PREFIX).partition(":")
    if not module or not attr:
        raise InputError(f"--teacher: expected policy:MODULE:ATTR (e.g. policy:dwl_cli.envs.experts:pendulum), got '{teacher}'.")
    try:
        found = user_module(module)
    except ImportError as e:
        raise InputError(f"--teacher {teacher}: cannot import the module '{module}' ({e}); put it in the current directory or on PYTHONPATH.") from None
    fn = getattr(found, attr, None)
    if not callable(fn):
        raise InputError(f"--teacher {teacher}: module '{module}' has no callable '{attr}'; give a function obs -> action.")
    return fn


def parse_grade(profile: str) -> dict[str, float | int]:
    """``--profile noise=0.1,lag=2,corrupt=0.1`` (any of the keys) -> the :class:`Graded` fields; a profile
    without "=" (the racetrack's, as the default novice) grades nothing."""
    if "=" not in profile:
        return {}
    out: dict[str, float | int] = {}
    for part in profile.split(","):
        key, _, value = part.strip().partition("=")
        try:
            out[key] = _GRADES[key](value)
            if out[key] < 0 or (key == "corrupt" and out[key] > 1):
                raise ValueError
        except (KeyError, ValueError):
            raise InputError(f"--profile: expected noise=X,lag=N,corrupt=F (X >= 0, N >= 0 steps, F in [0, 1]) "
                             f"with --env, got '{part.strip()}'.") from None
    return out


def _parse_kwargs(text: str | None) -> dict:
    if text is None:
        return {}
    try:
        kwargs = json.loads(text)
    except ValueError as e:
        raise InputError(f"--env-kwargs: expected a JSON object (e.g. '{{\"g\": 9.81}}'), got '{text}' ({e}).") from None
    if not isinstance(kwargs, dict):
        raise InputError(f"--env-kwargs: expected a JSON object (e.g. '{{\"g\": 9.81}}'), got '{text}'.")
    return kwargs


def _parse_bounds(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        lo = hi = float("nan")
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"--return-bounds: expected LO,HI with LO < HI (the returns of a poor and of a good "
                         f"episode, e.g. -1500,0), got '{text}'.")
    return lo, hi


def _refuse_racetrack_options(s: DemonstrateSettings) -> None:
    given = [f"--{n.replace('_', '-')}" for n in ("track", "robot", "teacher_file", "pace", "log", "speed_step",
                                                   "turn_step", "source_keys") if getattr(s, n) is not None]
    if given:
        raise InputError(f"{', '.join(given)}: the racetrack's; they do not apply with --env.")
    if not s.teacher.startswith((POLICY_PREFIX, SB3_PREFIX)):
        raise InputError(f"--teacher {s.teacher}: with --env, give a policy as --teacher policy:MODULE:ATTR "
                         "(e.g. policy:dwl_cli.envs.experts:pendulum) or a stable-baselines3 model as sb3:PATH.zip.")


def _probe(env_id: str, kwargs: dict, fn: Callable, teacher: str, q: int, seed: int) -> bool:
    """Whether the env gives info["is_success"], from one step of the teacher (its action's shape checked)."""
    from dwl_cli.envs.gym_domain import gives_is_success  # lazy: start-up time (gymnasium)

    return gives_is_success(env_id, kwargs, checked(fn, teacher, q), seed)


def checked(fn: Callable, teacher: str, q: int) -> Callable[[np.ndarray], np.ndarray]:
    """``fn`` whose every action must be finite (q,) (InputError otherwise)."""
    def act(obs: np.ndarray) -> np.ndarray:
        a = np.asarray(fn(obs), dtype=float)
        if a.shape != (q,) or not np.all(np.isfinite(a)):
            raise InputError(f"--teacher {teacher}: returned an action of shape {a.shape} ({a.ravel()[:4].tolist()}), "
                             f"expected {q} finite numbers (the env's action space is ({q},)); fix the policy.")
        return a
    return act


def _check_same(path: Path, have: dict, want: dict, option_of: dict[str, str]) -> None:
    if have.get("kind") != "gym" or (have["env_id"], have["kwargs"]) != (want["env_id"], want["kwargs"]):
        made = f"env '{have['env_id']}' {json.dumps(have['kwargs'])}" if have.get("kind") == "gym" else "the racetrack"
        raise InputError(f"{path}: this store was made for {made}, not env '{want['env_id']}' "
                         f"{json.dumps(want['kwargs'])}. Use another --store for another env.")
    for key, option in option_of.items():
        if want[key] is not None and want[key] != have[key]:
            raise InputError(f"{option}: this store records {json.dumps(have[key])}, not {json.dumps(want[key])}; "
                             f"leave {option} out to use the store's.")


def _domain(env_id: str, kwargs: dict, threshold: float | None, bounds: tuple[float, float],
            max_steps: int | None) -> Any:
    from dwl_cli.envs.gym_domain import GymDomain  # lazy: start-up time (gymnasium)

    with make_refusal("--max-steps", "has no step limit"):
        return GymDomain(env_id, kwargs, threshold=threshold, reward_bounds=bounds, max_steps=max_steps)


@contextmanager
def make_refusal(option: str, says: str) -> Iterator[None]:
    """An InputError that ``says`` this restated as one for ``option``."""
    try:
        yield
    except InputError as e:
        if says in str(e):
            raise InputError(f"{option}: {str(e).split(';')[0]}; give {option} N.") from None
        raise


def domain_for(path: Path, s: DemonstrateSettings, kwargs: dict, probe: Callable[[Any], bool],
               no_bounds: str) -> tuple[Any, dict]:
    """Env ``s.env``'s domain and store record: the store's (``s``'s options checked against it), or a new
    store's from ``s.return_bounds`` (InputError ``no_bounds`` without), its success rule by ``probe(domain)``:
    whether the env gives info["is_success"]."""
    bounds = _parse_bounds(s.return_bounds)
    summary = store.read_summary(path) if store.store_exists(path) else None
    have = summary.domain if summary is not None else None
    if summary is not None:
        asked = {"env_id": s.env, "kwargs": kwargs, "reward_bounds": None if bounds is None else list(bounds),
                 "success": None if s.success_return is None else {"by": "return", "threshold": s.success_return}}
        if have is None:
            _check_same(path, {"kind": "racetrack"}, asked, {})
        _check_same(path, have, asked, {"reward_bounds": "--return-bounds", "success": "--success-return"})
        if s.bandwidth is not None:
            raise InputError(f"{path}: --bandwidth only applies when a store is created; this one exists.")
        bounds = tuple(have["reward_bounds"])  # type: ignore[assignment]
        if s.max_steps is not None and s.max_steps != have["max_steps"]:
            raise InputError(f"--max-steps: this store records {have['max_steps']}; leave --max-steps out to use it.")
    elif bounds is None:
        raise InputError(no_bounds)
    threshold = s.success_return if have is None else have["success"].get("threshold")
    steps = s.max_steps if have is None else have["max_steps"]
    domain = _domain(s.env, kwargs, threshold, bounds, steps)  # type: ignore[arg-type]
    by_info = probe(domain)
    if not by_info and domain.threshold is None:
        raise InputError(f"--success-return: env '{s.env}' gives no info['is_success'] and its spec no "
                         "reward_threshold; give --success-return X, the return of a successful episode.")
    record = {k: v for k, v in domain.record().items() if k != "spec"}
    record["success"] = {"by": "is_success"} if by_info else {"by": "return", "threshold": float(domain.threshold)}
    return domain, record


def env_demonstrate(path: Path, s: DemonstrateSettings, progress: Progress | None = None) -> list[EnvRow]:
    """Runs of ``s.teacher`` (graded by ``s.profile``) in ``s.env`` as source ``s.source``; the store created with
    the env's record and a standardized policy, h ``s.bandwidth`` or cross-validated on the points."""
    from dwl_cli.envs.experts import Graded, graded_runs  # lazy: start-up time (gymnasium)

    _refuse_racetrack_options(s)
    check_source_name(s.source)
    check_count(s.runs, "--runs")
    fixed = parse_bandwidth(s.bandwidth)
    grade = parse_grade(s.profile)
    kwargs = _parse_kwargs(s.env_kwargs)
    _parse_bounds(s.return_bounds)
    model = None
    if s.teacher.startswith(SB3_PREFIX):
        from dwl_cli.envs import sb3  # lazy: start-up time (torch)

        model = sb3.load(s.teacher)
        fn = model.act
    else:
        fn = load_policy(s.teacher)

    def probe(d: Any) -> bool:
        if model is not None:
            sb3.check_spaces(s.teacher, model, s.env, d.observation, d.action)
        return _probe(s.env, kwargs, fn, s.teacher, d.action.dim, s.seed)

    domain, record = domain_for(path, s, kwargs, probe,
                                "--return-bounds: required when a store of an env is created: LO,HI, the returns of a "
                                "poor and of a good episode (e.g. -1500,0 for Pendulum-v1), to scale a return to [0, 1].")
    q = domain.action.dim
    source = Graded(checked(fn, s.teacher, q), domain.action.low, domain.action.high, **grade)  # type: ignore[arg-type]
    description = s.teacher + (f" graded {s.profile}" if grade else "")

    def change(tx: store.Transaction) -> list[EnvRow]:
        if not tx.created:
            _check_same(path, tx.summary.domain or {"kind": "racetrack"}, record, {})
        current = {x.name: x for x in tx.summary.sources}
        if s.source in current and current[s.source].kind != "teacher":
            raise InputError(f"--source: source '{s.source}' in the store is of kind '{current[s.source].kind}', "
                             "not 'teacher'. Pick another source name.")
        if s.source not in current:
            others = [x.log_weight for x in current.values() if x.n_points > 0]
            tx.add_source(s.source, "teacher", description, log_weight=float(np.mean(others)) if others else 0.0)
        rows, recorded, first = [], [], tx.next_run_id()
        if progress:
            progress(0, s.runs)
        for lo in range(0, s.runs, _BATCH):
            ids = list(range(first + lo, first + min(s.runs, lo + _BATCH)))
            episodes, returns = graded_runs(domain, source, s.seed, ids)
            for i, ep, ret in zip(ids, episodes, returns):
                run_id = tx.add_run(RunTrace(kind="demonstration", episode=ep, seed=s.seed, run_index=i,
                                             track=f"gym:{s.env}", source=s.source, driver=s.teacher))
                tx.add_points(s.source, ep.obs, ep.act, run_id=run_id, steps=np.arange(ep.steps))
                recorded.append(CVData(ep.obs, ep.act, np.full(ep.steps, run_id, np.int64), np.arange(ep.steps)))
                rows.append(EnvRow(run_id, s.source, s.teacher, ep.outcome, ep.steps, ep.steps, ep.reward, float(ret)))
            if progress:
                progress(min(s.runs, lo + _BATCH), s.runs)
        if tx.created:
            tx.set_policy(_policy(recorded, domain.act_scale, fixed, s.source))
        return rows

    return store.transaction(path, change, create=(record, PolicyConfig(bandwidth=1.0)), timeout=s.lock_timeout)


def _policy(recorded: list[CVData], act_scale: np.ndarray, fixed: float | None, source: str) -> PolicyConfig:
    """The new store's standardized policy: h ``fixed`` or by leave-one-out CV on the points recorded."""
    data = CVData(np.concatenate([d.obs for d in recorded]), np.concatenate([d.act for d in recorded]),
                  np.concatenate([d.runs for d in recorded]), np.concatenate([d.steps for d in recorded]))
    with naming({"bandwidth": "--bandwidth"}):
        return standardized_policy({source: data}, act_scale, fixed)
