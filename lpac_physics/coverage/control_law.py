"""The CVT control law: go to the goal at up to the speed limit, arriving in one step if close."""

from __future__ import annotations

import numpy as np

# Positions within this distance count as the same (the reference's kLargeEps)...
SAME_POSITION_M = 1e-4
# ...and a goal closer than this needs no motion (the reference's kEps).
AT_GOAL_M = 1e-10
OSCILLATION_WINDOW = 6


class GoalSeekingLaw:
    """u_i = (g_i - p_i) / |g_i - p_i| * min(v_max, |g_i - p_i| / dt), zero at the goal.

    With ``freeze_oscillating`` a robot gets no command once more than two of its last
    ``OSCILLATION_WINDOW`` positions (the current one included) coincide with the current one
    within ``SAME_POSITION_M``: it has stopped or is cycling. As its position then stays put, it
    stays frozen (the reference implementation's oscillation check).
    """

    def __init__(self, max_speed_mps: float, dt_s: float, freeze_oscillating: bool = True) -> None:
        self.max_speed_mps = float(max_speed_mps)
        self.dt_s = float(dt_s)
        self.freeze_oscillating = freeze_oscillating
        self._history: np.ndarray | None = None
        self._seen = 0
        self.moving = np.zeros(0, dtype=bool)

    def __repr__(self) -> str:
        return (
            f"GoalSeekingLaw(max_speed_mps={self.max_speed_mps}, dt_s={self.dt_s}, "
            f"freeze_oscillating={self.freeze_oscillating})"
        )

    def reset(self, num_robots: int) -> None:
        self._history = np.full((OSCILLATION_WINDOW, num_robots, 2), np.nan)
        self._seen = 0
        self.moving = np.zeros(num_robots, dtype=bool)

    def frozen(self, positions_m: np.ndarray) -> np.ndarray:
        """Record ``positions_m`` and return which robots are frozen, (N,) bool."""
        if self._history is None or self._history.shape[1] != len(positions_m):
            self.reset(len(positions_m))
        assert self._history is not None
        self._history[self._seen % OSCILLATION_WINDOW] = positions_m
        self._seen += 1
        window = min(OSCILLATION_WINDOW, self._seen - 1)
        if not self.freeze_oscillating or window < 2:
            return np.zeros(len(positions_m), dtype=bool)
        recent = (self._seen - 1 - np.arange(window)) % OSCILLATION_WINDOW
        dist = np.linalg.norm(self._history[recent] - positions_m[None], axis=2)
        return (dist < SAME_POSITION_M).sum(axis=0) > 2

    def __call__(self, positions_m: np.ndarray, goals_m: np.ndarray) -> np.ndarray:
        frozen = self.frozen(positions_m)
        delta = goals_m - positions_m
        dist = np.linalg.norm(delta, axis=1)
        self.moving = (dist >= AT_GOAL_M) & ~frozen
        safe = np.where(self.moving, dist, 1.0)
        speed = np.minimum(self.max_speed_mps, dist / self.dt_s)
        return np.where(self.moving[:, None], delta * (speed / safe)[:, None], 0.0)
