"""A stable-baselines3 model zip as a teacher (``--teacher sb3:[ALGO:]PATH.zip``): its deterministic
``model.predict(obs, deterministic=True)[0]`` as the policy obs (d,) -> action (q,), loaded on the CPU."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dwl_cli import DISTRIBUTION, install_extra
from dwl_cli.core.domain import BoxSpace
from dwl_cli.errors import InputError

PREFIX = "sb3:"
ALGOS = ("PPO", "A2C", "SAC", "TD3", "DDPG")
_FAMILY = {"stable_baselines3.sac.policies": "SAC", "stable_baselines3.td3.policies": "TD3",
           "stable_baselines3.common.policies": "PPO"}
"""The algorithm that loads a zip, by its policy class's module (TD3 loads DDPG's, PPO A2C's: same policies)."""
_SAME = {"PPO": "PPO", "A2C": "PPO", "SAC": "SAC", "TD3": "TD3", "DDPG": "TD3"}


@dataclass(frozen=True)
class Sb3Teacher:
    """A loaded model: its algorithm's name, its observation and action spaces, and ``act`` obs (d,) -> action (q,)."""

    algo: str
    observation_space: Any
    action_space: Any
    act: Callable[[np.ndarray], np.ndarray]


def parse(teacher: str) -> tuple[str | None, Path]:
    """``sb3:PATH.zip`` -> (None, PATH.zip); ``sb3:ALGO:PATH.zip`` -> (ALGO, PATH.zip), ALGO one of :data:`ALGOS`."""
    rest = teacher.removeprefix(PREFIX)
    head, sep, tail = rest.partition(":")
    if sep and head.upper() in ALGOS:
        return head.upper(), Path(tail)
    if not rest:
        raise InputError(f"--teacher: expected sb3:PATH.zip or sb3:ALGO:PATH.zip (ALGO one of {', '.join(ALGOS)}), "
                         f"got '{teacher}'.")
    return None, Path(rest)


def _algo_of(teacher: str, path: Path, named: str | None) -> str:
    """The algorithm of the zip ``path``, from the module of the policy class its data names (read by SB3's
    ``load_from_zip_file``; ``named`` checked against it)."""
    from stable_baselines3.common.save_util import load_from_zip_file  # lazy: start-up time (torch)

    try:
        data, _, _ = load_from_zip_file(path, device="cpu")
    except (OSError, ValueError, KeyError, TypeError, EOFError, RuntimeError):
        data = None
    module = getattr((data or {}).get("policy_class"), "__module__", None)
    if not isinstance(module, str):
        raise InputError(f"--teacher {teacher}: {path} is not a stable-baselines3 model zip (no readable 'data' "
                         "with a policy_class); give a file saved by model.save().")
    found = _FAMILY.get(module)
    if named is None and found is None:
        raise InputError(f"--teacher {teacher}: {path} holds a policy of '{module}', not of a known algorithm; "
                         f"name it as sb3:ALGO:{path} (ALGO one of {', '.join(ALGOS)}).")
    if named is not None and found is not None and _SAME[named] != found:
        raise InputError(f"--teacher {teacher}: {path} holds a {found}-family policy ('{module}'), not a {named} "
                         f"one; give sb3:{found}:{path} or leave ALGO out.")
    if named is None:
        return "A2C" if found == "PPO" and "clip_range" not in data else found  # A2C saves no clip_range
    return named


def load(teacher: str) -> Sb3Teacher:
    """The model of ``sb3:[ALGO:]PATH.zip`` on the CPU (InputError for no SB3, no file, or no model in it)."""
    named, path = parse(teacher)
    if not path.is_file():
        raise InputError(f"--teacher {teacher}: no file {path}; give the zip a stable-baselines3 model.save() wrote.")
    try:
        import stable_baselines3  # lazy: start-up time (torch)
    except ModuleNotFoundError as e:
        if e.name not in ("stable_baselines3", "torch"):
            raise
        raise InputError(f"--teacher {teacher}: a stable-baselines3 model needs stable-baselines3: "
                         f"pip install '{DISTRIBUTION}[sb3]', or {install_extra('sb3')}.") from None
    algo = _algo_of(teacher, path, named)
    try:
        model = getattr(stable_baselines3, algo).load(path, device="cpu")
    except Exception as e:  # noqa: BLE001 - any failure of SB3's loader is this file's
        text = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(f"--teacher {teacher}: stable-baselines3 cannot load {path} as {algo} ({text}); "
                         "give a model zip this version of stable-baselines3 saved, or name its ALGO.") from None

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(model.predict(obs, deterministic=True)[0], dtype=float)

    return Sb3Teacher(algo, model.observation_space, model.action_space, act)


def _text(space: BoxSpace) -> str:
    def text(v: np.ndarray) -> str:
        return np.array2string(v, precision=4, separator=" ")

    return f"Box({text(space.low)}, {text(space.high)}, ({space.dim},))"


def check_spaces(teacher: str, model: Sb3Teacher, env_id: str, observation: BoxSpace, action: BoxSpace) -> None:
    """InputError unless the model's observation and action spaces are Boxes of the env's shape and bounds."""
    for which, space, want in (("observation", model.observation_space, observation),
                               ("action", model.action_space, action)):
        low, high = (np.asarray(getattr(space, k, np.nan), dtype=float) for k in ("low", "high"))
        if low.shape != want.low.shape or not (np.allclose(low, want.low) and np.allclose(high, want.high)):
            raise InputError(f"--teacher {teacher}: the model's {which} space is {space}, env '{env_id}''s is "
                             f"{_text(want)}; give a model trained on this env.")
