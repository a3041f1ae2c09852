"""``dwl reproduce --env ID``: the env's :class:`~dwl_cli.envs.benchmarks.EnvBenchmark`, a standard env's
(:data:`~dwl_cli.envs.benchmarks.BENCHMARKS`) or one of the user's own env with ``--expert policy:MODULE:ATTR``."""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from typing import Any

from dwl_cli.app.env_demonstrate import POLICY_PREFIX, _parse_bounds, _parse_kwargs, _probe, checked, load_policy
from dwl_cli.errors import InputError


@lru_cache(maxsize=8)
def benchmark_of(env: str, env_kwargs: str | None, expert: str | None, return_bounds: str | None,
                 success_return: float | None) -> Any:
    """The :class:`~dwl_cli.envs.benchmarks.EnvBenchmark` of ``--env`` with its options (None: the standard env's
    own); the env made once to check it."""
    from dwl_cli.envs.benchmarks import BENCHMARKS, EnvBenchmark  # lazy: start-up time (gymnasium)

    kwargs, bounds = _parse_kwargs(env_kwargs), _parse_bounds(return_bounds)
    known = BENCHMARKS.get(env)
    if known is None and (expert is None or bounds is None):
        raise InputError(f"--env {env}: dwl ships an expert for {', '.join(BENCHMARKS)}; for another env give "
                         "--expert policy:MODULE:ATTR (a function obs -> action) and --return-bounds LO,HI.")
    if expert is not None and not expert.startswith(POLICY_PREFIX):
        raise InputError(f"--expert: expected policy:MODULE:ATTR (e.g. policy:dwl_cli.envs.experts:pendulum), got '{expert}'.")
    base = known or EnvBenchmark(env, lambda obs: obs, bounds)  # type: ignore[arg-type]
    changes: dict = {"kwargs": kwargs}
    if bounds is not None:
        changes["reward_bounds"] = bounds
    if success_return is not None:
        changes["threshold"] = float(success_return)
    bench = dataclasses.replace(base, **changes)
    try:
        domain = bench.domain()
    except InputError as e:
        if "has no step limit" not in str(e):
            raise
        raise InputError(f"--env {env}: it has no step limit; register it with gymnasium.register(id, entry_point, "
                         "max_episode_steps=N) in your module and give --env MODULE:ID.") from None
    if expert is not None:
        bench = dataclasses.replace(bench, expert=checked(load_policy(expert), expert, domain.action.dim),
                                    expert_name=expert.removeprefix(POLICY_PREFIX))
    if domain.threshold is not None:
        bench = dataclasses.replace(bench, threshold=float(domain.threshold))
    elif not _probe(env, kwargs, bench.expert, expert or env, domain.action.dim, 0):
        raise InputError(f"--success-return: env '{env}' gives no info['is_success'] and its spec no reward_threshold; "
                         "give --success-return X, the return of a successful episode.")
    if not 0 <= bench.region_dim < domain.observation.dim:
        bench = dataclasses.replace(bench, region_dim=0)
    return bench
