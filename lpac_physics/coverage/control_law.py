"""The CVT control law: go to the goal at up to the speed limit, arriving in one step if close."""

from __future__ import annotations

import math

import numpy as np

# Positions within this distance count as the same (the reference's kLargeEps)...
SAME_POSITION_M = 1e-4
# ...and a goal closer than this needs no motion (the reference's kEps).
AT_GOAL_M = 1e-10
OSCILLATION_WINDOW = 6
# With noisy positions (position_noise_m > 0, module docstring of GoalSeekingLaw):
FREEZE_NOISE_SIGMAS = 2.0  # a goal this many noise sigmas from the fix counts as reached: 86 %
# of the fixes of a robot sitting on its goal are that close (2D Gaussian)
PATH_TOLERANCE_STEPS = 0.5  # commanded-path points closer than this x (v_max dt) coincide at
# most: a robot commanded faster than half the speed limit never looks stopped


class GoalSeekingLaw:
    """u_i = (g_i - p_i) / |g_i - p_i| * min(v_max, |g_i - p_i| / dt), zero at the goal.

    With ``freeze_oscillating`` a robot gets no command once more than two of its last
    ``OSCILLATION_WINDOW`` positions (the current one included) coincide with the current one
    within ``SAME_POSITION_M``: it has stopped or is cycling. As its position then stays put, it
    stays frozen (the reference implementation's oscillation check).

    That test needs exact positions: GPS fixes (white noise ``position_noise_m`` per axis) never
    coincide within 0.1 mm, nor does a flying quadrotor hold still that well, so on the MuJoCo
    backend it never fired, and D-CVT drones chased goals that jump as they move for the whole
    run. With ``position_noise_m`` > 0 the same count (more than two of the last six, the
    current one included) runs on noise-robust signals instead of the measured positions:

    * the goal seen from the fix: within ``deadband_m`` = SAME_POSITION_M + FREEZE_NOISE_SIGMAS
      x noise the fix cannot tell the robot from its goal, so it has stopped as far as its
      sensor can tell;
    * with ``path_cycles`` (D-CVT), the commanded path, the points the law's own displacements
      u dt lead to (the kinematic robot's positions, with no noise in them): a robot that stops
      or cycles revisits them. They coincide within ``path_tolerance_m`` = SAME_POSITION_M +
      min(FREEZE_NOISE_SIGMAS x noise, PATH_TOLERANCE_STEPS x v_max dt); the cap keeps a robot
      commanded at more than half the speed limit, in any steady direction, from looking
      stopped. D-CVT needs it: its goal depends on what the robot itself has sensed and on its
      neighbours, so it moves as the robot moves and the robot cycles, which is what the
      reference's freeze stops. Clairvoyant's and C-CVT's goals settle with the Lloyd descent,
      and there the test would take a drone's braking overshoot (it reverses once) for a cycle:
      measured on px4-demo with the default GPS, Clairvoyant froze short of its goals and ended
      at 0.5055 against 0.4840 without it (0.4838 with the goal test alone).

    A frozen robot is commanded nothing, so its commanded path stays put and it stays frozen, as
    in the reference. With exact positions (0, the kinematic world) only the reference's test
    runs, so kinematic runs are unchanged.
    """

    def __init__(
        self,
        max_speed_mps: float,
        dt_s: float,
        freeze_oscillating: bool = True,
        position_noise_m: float = 0.0,
        path_cycles: bool = False,
    ) -> None:
        if not (math.isfinite(position_noise_m) and position_noise_m >= 0):
            raise ValueError(
                f"position_noise_m must be finite and >= 0 (0 = exact positions), got "
                f"{position_noise_m}"
            )
        self.max_speed_mps = float(max_speed_mps)
        self.dt_s = float(dt_s)
        self.freeze_oscillating = freeze_oscillating
        self.position_noise_m = float(position_noise_m)
        self.path_cycles = path_cycles
        noise = FREEZE_NOISE_SIGMAS * self.position_noise_m
        self.deadband_m = SAME_POSITION_M + noise
        step = PATH_TOLERANCE_STEPS * self.max_speed_mps * self.dt_s
        self.path_tolerance_m = SAME_POSITION_M + min(noise, step)
        self._history: np.ndarray | None = None
        self._path: np.ndarray | None = None
        self._near: np.ndarray | None = None
        self._last_step = np.zeros((0, 2))
        self._seen = 0
        self.moving = np.zeros(0, dtype=bool)

    def __repr__(self) -> str:
        return (
            f"GoalSeekingLaw(max_speed_mps={self.max_speed_mps}, dt_s={self.dt_s}, "
            f"freeze_oscillating={self.freeze_oscillating}, "
            f"position_noise_m={self.position_noise_m}, path_cycles={self.path_cycles})"
        )

    def reset(self, num_robots: int) -> None:
        self._history = np.full((OSCILLATION_WINDOW, num_robots, 2), np.nan)
        self._path = np.full((OSCILLATION_WINDOW, num_robots, 2), np.nan)
        self._near = np.zeros((OSCILLATION_WINDOW, num_robots), dtype=bool)
        self._last_step = np.zeros((num_robots, 2))
        self._seen = 0
        self.moving = np.zeros(num_robots, dtype=bool)

    def frozen(self, positions_m: np.ndarray, goals_m: np.ndarray | None = None) -> np.ndarray:
        """Record ``positions_m`` (and, with noisy positions, ``goals_m`` and the last commanded
        displacement) and return which robots are frozen, (N,) bool."""
        if self._history is None or self._history.shape[1] != len(positions_m):
            self.reset(len(positions_m))
        assert self._history is not None and self._path is not None and self._near is not None
        slot = self._seen % OSCILLATION_WINDOW
        self._history[slot] = positions_m
        noisy = self.position_noise_m > 0 and goals_m is not None
        if noisy:
            previous = self._path[(self._seen - 1) % OSCILLATION_WINDOW]
            start = np.zeros_like(positions_m) if self._seen == 0 else previous
            self._path[slot] = start + self._last_step
            self._near[slot] = np.linalg.norm(goals_m - positions_m, axis=1) <= self.deadband_m
        self._seen += 1
        window = min(OSCILLATION_WINDOW, self._seen - 1)
        if not self.freeze_oscillating or window < 2:
            return np.zeros(len(positions_m), dtype=bool)
        recent = (self._seen - 1 - np.arange(window)) % OSCILLATION_WINDOW
        if not noisy:
            dist = np.linalg.norm(self._history[recent] - positions_m[None], axis=2)
            return (dist < SAME_POSITION_M).sum(axis=0) > 2
        frozen = self._near[recent].sum(axis=0) > 2
        if self.path_cycles:
            path = np.linalg.norm(self._path[recent] - self._path[slot][None], axis=2)
            frozen |= (path < self.path_tolerance_m).sum(axis=0) > 2
        return frozen

    def __call__(self, positions_m: np.ndarray, goals_m: np.ndarray) -> np.ndarray:
        frozen = self.frozen(positions_m, goals_m)
        delta = goals_m - positions_m
        dist = np.linalg.norm(delta, axis=1)
        self.moving = (dist >= AT_GOAL_M) & ~frozen
        safe = np.where(self.moving, dist, 1.0)
        speed = np.minimum(self.max_speed_mps, dist / self.dt_s)
        u = np.where(self.moving[:, None], delta * (speed / safe)[:, None], 0.0)
        self._last_step = u * self.dt_s
        return u
