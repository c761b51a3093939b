"""The CVT control law: go to the goal at up to the speed limit, arriving in one step if close."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

# Positions within this distance count as the same (the reference's kLargeEps)...
SAME_POSITION_M = 1e-4
# ...and a goal closer than this needs no motion (the reference's kEps).
AT_GOAL_M = 1e-10
OSCILLATION_WINDOW = 6
# The reference's position history per robot (its RobotPosHistorySize, params/
# coverage_control_params.toml); only ``reference_history`` uses it.
REFERENCE_HISTORY_SIZE = 40
# With noisy positions (position_noise_m > 0, see GoalSeekingLaw): commanded-path points closer
# than min(FREEZE_NOISE_SIGMAS x noise, PATH_TOLERANCE_STEPS x v_max dt) coincide. 2 sigma: 86 %
# of the fixes of a robot at rest lie that close to it (2D Gaussian); half a full-speed step: a
# robot commanded faster than half the speed limit, in any steady direction, never looks stopped.
FREEZE_NOISE_SIGMAS = 2.0
PATH_TOLERANCE_STEPS = 0.5


class GoalSeekingLaw:
    """u_i = (g_i - p_i) / |g_i - p_i| * min(v_max, |g_i - p_i| / dt), zero at the goal.

    With ``freeze_oscillating`` a robot gets no command once more than two of its last
    ``OSCILLATION_WINDOW`` positions (the current one included) coincide with the current one
    within ``SAME_POSITION_M``: it has stopped or is cycling. As its position then stays put, it
    stays frozen (the reference implementation's oscillation check).

    That test needs exact positions: GPS fixes (white noise ``position_noise_m`` per axis) never
    coincide within 0.1 mm, nor does a flying quadrotor hold still that well, so on the MuJoCo
    backend it never fired and D-CVT drones chased goals that jump as they move for the whole
    run. With ``position_noise_m`` > 0 the same count runs on the commanded path instead: the
    points the law's own displacements u dt lead to, i.e. the kinematic robot's positions, which
    carry no noise. A robot that stops or cycles revisits them; they coincide within
    ``path_tolerance_m`` = SAME_POSITION_M + min(FREEZE_NOISE_SIGMAS x noise,
    PATH_TOLERANCE_STEPS x v_max dt). A robot resting at its goal is commanded the difference of
    successive fixes' noise, so its path stays within ~1.4 sigma; a frozen one is commanded
    nothing, so its path stays put and it stays frozen, as in the reference. With exact
    positions (0, the kinematic world) only the reference's test runs, so kinematic runs are
    unchanged.

    Measured on MuJoCo, px4-demo, 300 steps (``sim.registry`` gives the noise to D-CVT only):
    D-CVT with the default GPS (0.5 m) froze all 8 drones by step 243 and ended at 0.589
    (0.583 with no freeze; the points' D-CVT, which freezes, 0.609); with 5 m noise all 8 by
    step 114, 0.615 (0.584). On Clairvoyant the path test takes a drone's braking overshoot (it
    reverses once) for a cycle and froze drones short of their goals, 0.506 against 0.484 with
    the default GPS; so Clairvoyant and C-CVT keep the reference's test, which on noisy fixes
    never fires (Clairvoyant then ends at 0.484, the points at 0.481). A deadband test (goal
    within 2 sigma of the fix) was tried and dropped: with 5 m noise it froze robots whose goals
    were still forming near them early on (D-CVT 0.842, C-CVT 0.729 against 0.502).

    ``reference_history`` keeps the positions as the reference implementation does (exact
    positions only): a list of at most ``REFERENCE_HISTORY_SIZE`` that, once full, drops its
    oldest entry instead of recording the new position. After the first 40 steps only every
    second position is recorded, and on the other steps the test compares the previous
    position, so a robot at rest freezes after 4-6 steps instead of 2.
    """

    def __init__(
        self,
        max_speed_mps: float,
        dt_s: float,
        freeze_oscillating: bool = True,
        position_noise_m: float = 0.0,
        reference_history: bool = False,
    ) -> None:
        if not (math.isfinite(position_noise_m) and position_noise_m >= 0):
            raise ValueError(
                f"position_noise_m must be finite and >= 0 (0 = exact positions), got "
                f"{position_noise_m}"
            )
        if reference_history and position_noise_m > 0:
            raise ValueError(
                "reference_history needs exact positions (position_noise_m = 0): the "
                "reference's test compares positions within 0.1 mm"
            )
        self.reference_history = reference_history
        self.max_speed_mps = float(max_speed_mps)
        self.dt_s = float(dt_s)
        self.freeze_oscillating = freeze_oscillating
        self.position_noise_m = float(position_noise_m)
        step = PATH_TOLERANCE_STEPS * self.max_speed_mps * self.dt_s
        self.path_tolerance_m = SAME_POSITION_M + min(
            FREEZE_NOISE_SIGMAS * self.position_noise_m, step
        )
        self._history: np.ndarray | None = None
        self._path: np.ndarray | None = None
        self._last_step = np.zeros((0, 2))
        self._seen = 0
        self._reference: deque[np.ndarray] = deque()
        self.moving = np.zeros(0, dtype=bool)

    def __repr__(self) -> str:
        return (
            f"GoalSeekingLaw(max_speed_mps={self.max_speed_mps}, dt_s={self.dt_s}, "
            f"freeze_oscillating={self.freeze_oscillating}, "
            f"position_noise_m={self.position_noise_m}, "
            f"reference_history={self.reference_history})"
        )

    def reset(self, num_robots: int) -> None:
        self._history = np.full((OSCILLATION_WINDOW, num_robots, 2), np.nan)
        self._path = np.full((OSCILLATION_WINDOW, num_robots, 2), np.nan)
        self._last_step = np.zeros((num_robots, 2))
        self._seen = 0
        self._reference = deque()
        self.moving = np.zeros(num_robots, dtype=bool)

    def frozen(self, positions_m: np.ndarray) -> np.ndarray:
        """Record ``positions_m`` (and the commanded path) and return which robots are frozen,
        (N,) bool."""
        if self._history is None or self._history.shape[1] != len(positions_m):
            self.reset(len(positions_m))
        assert self._history is not None and self._path is not None
        if self.reference_history:
            return self._reference_frozen(positions_m)
        slot = self._seen % OSCILLATION_WINDOW
        self._history[slot] = positions_m
        noisy = self.position_noise_m > 0
        if noisy:
            previous = self._path[(self._seen - 1) % OSCILLATION_WINDOW]
            start = np.zeros_like(positions_m) if self._seen == 0 else previous
            self._path[slot] = start + self._last_step
        self._seen += 1
        window = min(OSCILLATION_WINDOW, self._seen - 1)
        if not self.freeze_oscillating or window < 2:
            return np.zeros(len(positions_m), dtype=bool)
        recent = (self._seen - 1 - np.arange(window)) % OSCILLATION_WINDOW
        if noisy:
            dist = np.linalg.norm(self._path[recent] - self._path[slot][None], axis=2)
            return (dist < self.path_tolerance_m).sum(axis=0) > 2
        dist = np.linalg.norm(self._history[recent] - positions_m[None], axis=2)
        return (dist < SAME_POSITION_M).sum(axis=0) > 2

    def _reference_frozen(self, positions_m: np.ndarray) -> np.ndarray:
        history = self._reference
        if len(history) == REFERENCE_HISTORY_SIZE:
            history.popleft()
        else:
            history.append(np.array(positions_m, dtype=float))
        if not self.freeze_oscillating or len(history) < 3:
            return np.zeros(len(positions_m), dtype=bool)
        window = min(OSCILLATION_WINDOW, len(history) - 1)
        recent = np.stack([history[-1 - k] for k in range(window)])
        dist = np.linalg.norm(recent - history[-1][None], axis=2)
        return (dist < SAME_POSITION_M).sum(axis=0) > 2

    def __call__(self, positions_m: np.ndarray, goals_m: np.ndarray) -> np.ndarray:
        frozen = self.frozen(positions_m)
        delta = goals_m - positions_m
        dist = np.linalg.norm(delta, axis=1)
        self.moving = (dist >= AT_GOAL_M) & ~frozen
        safe = np.where(self.moving, dist, 1.0)
        speed = np.minimum(self.max_speed_mps, dist / self.dt_s)
        u = np.where(self.moving[:, None], delta * (speed / safe)[:, None], 0.0)
        self._last_step = u * self.dt_s
        return u
