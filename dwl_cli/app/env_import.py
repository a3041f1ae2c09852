"""`dwl demonstrate --teacher-file FILE` of a Gymnasium env other than the racetrack (named by the file's
metadata or by ``--env``): its points into a store of that env, created as `dwl demonstrate --env` creates one."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

import dwl_cli.formats as formats
from dwl_cli import store
from dwl_cli.app.common import Progress, check_source_name, parse_bandwidth
from dwl_cli.app.demo_rows import DemoRow, import_points, parse_source_keys
from dwl_cli.app.env_demonstrate import _check_same, _parse_kwargs, domain_for
from dwl_cli.app.settings import DemonstrateSettings
from dwl_cli.app.teachers.dataset import source_points
from dwl_cli.core.bandwidth import CVData, standardized_policy
from dwl_cli.core.models import PolicyConfig
from dwl_cli.core.spaces import box_centre
from dwl_cli.core.values import naming
from dwl_cli.errors import InputError
from dwl_cli.files.loaders import ENV_ID


def foreign_file(s: DemonstrateSettings) -> bool:
    """Whether ``s`` imports a file into a store of another env than the racetrack: ``--env`` given with
    ``--teacher-file``, or the file's metadata names another env."""
    if s.teacher_file is None:
        return False
    if s.env is not None:
        return True
    named = formats.recorded_env_id(Path(s.teacher_file))
    return named is not None and named.env_id != ENV_ID


def _env_of(s: DemonstrateSettings, file: Path) -> tuple[str, dict, formats.NamedEnv | None]:
    """The env id and kwargs to import ``file`` in: the file's, checked against ``--env`` / ``--env-kwargs``."""
    if formats.recorded_env_id(file) is None and formats.detect(file) is None:
        raise InputError(f"--env: {file} is recorded pairs or a teleop log, whose columns are the racetrack's; "
                         "import it without --env, into a racetrack store.")
    named = formats.recorded_env_id(file)
    if s.env is not None and named is not None and named.env_id != s.env:
        raise InputError(f"{named.where}: the file was recorded in the environment '{named.env_id[:80]}', not "
                         f"'{s.env}' (--env); give --env {named.env_id[:80]} or leave --env out.")
    env_id = s.env or (named.env_id if named else None)
    if env_id is None:
        raise InputError(f"--env: {file} names no env (a LeRobot dataset's info.json records none); "
                         "give --env ID, the Gymnasium env it was recorded in.")
    if env_id == ENV_ID:
        raise InputError(f"--env {ENV_ID}: the racetrack's files are imported without --env.")
    kwargs = _parse_kwargs(s.env_kwargs) if s.env_kwargs is not None else (named.kwargs if named else {})
    if named is not None and s.env_kwargs is not None and named.kwargs and kwargs != named.kwargs:
        raise InputError(f"--env-kwargs: {named.where} records the kwargs {json.dumps(named.kwargs)[:120]}, not "
                         f"{json.dumps(kwargs)[:120]}; leave --env-kwargs out to use the file's.")
    return env_id, kwargs, named


def _refuse_options(s: DemonstrateSettings) -> None:
    given = [f"--{n.replace('_', '-')}" for n in ("track", "robot", "pace", "log", "speed_step", "turn_step")
             if getattr(s, n) is not None]
    if given:
        raise InputError(f"{', '.join(given)}: the racetrack's; they do not apply to a file of another env.")
    if s.teacher not in ("scripted", "file"):  # scripted: --teacher's default
        raise InputError(f"--teacher {s.teacher}: a --teacher-file is imported with --teacher file (or no --teacher).")


def _probe(domain: Any, seed: int) -> bool:
    """Whether the env gives info["is_success"], from one step with the middle of the action bounds (0 where
    a bound is infinite)."""
    from dwl_cli.envs.gym_domain import gives_is_success  # lazy: start-up time (gymnasium)

    mid = box_centre(domain.action.low, domain.action.high)
    return gives_is_success(domain.env_id, domain.kwargs, lambda obs: mid, seed)


def env_import(path: Path, s: DemonstrateSettings, progress: Progress | None = None) -> list[DemoRow]:
    """The points of ``s.teacher_file`` per source into a store of the env the file was recorded in (created
    with that env's record and a standardized policy, h ``s.bandwidth`` or cross-validated on the points)."""
    _refuse_options(s)
    check_source_name(s.source)
    fixed = parse_bandwidth(s.bandwidth)
    file = Path(s.teacher_file)  # type: ignore[arg-type]
    keys = parse_source_keys(s.source_keys)
    env_id, kwargs, named = _env_of(s, file)
    formats.check_read_options(file, source_keys=keys)
    if store.store_exists(path) and (store.read_summary(path).domain or {}).get("kind") != "gym":
        said = f"{named.where}: the file was recorded in" if named else f"--env {env_id}: the file is of"
        raise InputError(f"{said} the environment '{env_id[:80]}', not {ENV_ID}, and {path} is a racetrack store; "
                         "import it into another --store (a new one of that env).")
    hint = (f"{named.where}: the file was recorded in the environment '{env_id[:80]}', not {ENV_ID}"
            if named else f"--env {env_id}: a store of that env is created")
    s = dataclasses.replace(s, env=env_id)
    domain, record = domain_for(path, s, kwargs, lambda d: _probe(d, s.seed),
                                f"{hint}; to import it into a store of that env give --return-bounds LO,HI, the "
                                "returns of a poor and of a good episode (e.g. -1500,0 for Pendulum-v1).")
    d, q = domain.observation.dim, domain.action.dim
    data = formats.read_dataset(file, formats.Foreign(env_id, d, q), source_keys=keys)
    formats.check_bounds(data, np.concatenate([domain.observation.low, domain.action.low]),
                         np.concatenate([domain.observation.high, domain.action.high]),
                         domain.observation.names + domain.action.names)
    taught = [source_points(data, x, s.source) for x in data.sources]

    def change(tx: store.Transaction) -> list[DemoRow]:
        if not tx.created:
            _check_same(path, tx.summary.domain or {"kind": "racetrack"}, record, {})
        recorded: dict[str, list[CVData]] = {}
        rows = import_points(tx, taught, recorded, None, {"env_id": env_id})
        if tx.created:
            tx.set_policy(_policy(recorded, domain.act_scale, fixed))
        if progress:
            progress(1, 1)
        return rows

    return store.transaction(path, change, create=(record, PolicyConfig(bandwidth=1.0)), timeout=s.lock_timeout)


def _policy(recorded: dict[str, list[CVData]], act_scale: np.ndarray, fixed: float | None) -> PolicyConfig:
    """The new store's standardized policy on all the points imported: h ``fixed`` or by leave-one-out CV."""
    data = {k: CVData(np.concatenate([d.obs for d in v]), np.concatenate([d.act for d in v])) for k, v in recorded.items()}
    with naming({"bandwidth": "--bandwidth"}):
        return standardized_policy(data, act_scale, fixed)
