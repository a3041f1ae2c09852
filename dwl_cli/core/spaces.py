"""The observation and action spaces: names, bounds and the one clip of an action."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # models imports nothing from here; the hint only
    from dwl_cli.core.models import PolicyConfig, RobotConfig

OBS_NAMES = ("lr", "cr", "rr", "ratio", "flag")
ACT_NAMES = ("v_target", "omega")


def action_bounds(robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of an action, each (2,) float64: ``(0, -omega_max)`` and ``(v_max, omega_max)``."""
    return np.array([0.0, -robot.omega_max]), np.array([robot.v_max, robot.omega_max])


def obs_bounds(policy: PolicyConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of an observation, each (5,) float64, from the policy's scaling bounds."""
    return np.array(policy.obs_low, dtype=float), np.array(policy.obs_high, dtype=float)


def clip_action(action: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """Actions (..., 2) clipped to the robot's bounds, as a new float64 array of the same shape."""
    low, high = action_bounds(robot)
    return np.asarray(action, dtype=float).clip(low, high)


def box_centre(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(n,) the middle of each dimension of a box (n,); where a bound is infinite, 0 clipped into the bounds."""
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    return np.where(np.isfinite(low) & np.isfinite(high), (low + high) / 2, np.clip(0.0, low, high))


def box_scale(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(n,) half the range of each dimension of a box (n,) where it is finite and positive, else 1."""
    half = (np.asarray(high, dtype=float) - np.asarray(low, dtype=float)) / 2
    return np.where(np.isfinite(half) & (half > 0), half, 1.0)
