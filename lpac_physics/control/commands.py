"""Velocity commands as every backend takes them: checked, then saturated to the speed limit."""

from __future__ import annotations

import numpy as np


def saturate(velocities_mps: np.ndarray, max_speed_mps: float) -> np.ndarray:
    """Each row scaled down to ``max_speed_mps`` where it is faster (a copy when any is)."""
    v = np.asarray(velocities_mps, dtype=np.float64)
    speed = np.linalg.norm(v, axis=1)
    over = speed > max_speed_mps
    if over.any():
        v = v.copy()
        v[over] *= (max_speed_mps / speed[over])[:, None]
    return v


def checked_commands(
    velocities_mps: np.ndarray, num_robots: int, max_speed_mps: float
) -> np.ndarray:
    """(N, 2) finite commands, saturated; a ValueError naming the shape or the robot otherwise."""
    v = np.asarray(velocities_mps, dtype=np.float64)
    if v.shape != (num_robots, 2):
        raise ValueError(f"velocity commands must have shape {(num_robots, 2)}, got {v.shape}")
    if not np.isfinite(v).all():
        k = int(np.argmin(np.isfinite(v).all(axis=1)))
        raise ValueError(f"velocity command for robot {k} is not finite: {v[k].tolist()}")
    return saturate(v, max_speed_mps)
