"""How much time the live view's frames take from the run loop, measured on the loop's own steps.

A frame is drawn outside the loop (a drawing process, a browser), but on a small machine that
work shares the loop's cores and caches, so the loop's steps can take longer while a frame is
being drawn. ``LoopLossMeter`` is told the time of every step and when each frame is sent and
seen drawn. It splits the steps into *busy* ones (run while a frame was in flight: from the step
that sent it to the step that saw it drawn) and *quiet* ones (between frames), and counts as a
frame's loss its busy time less what as many quiet steps take::

    loss = B - n * Q / m

with B and n the busy phase's time and steps, and Q and m those of the quiet phase before it
(at least ``MIN_QUIET_STEPS``: the live view sends no frame before). The baseline is taken
seconds from the frame in the same run, so the machine's drift over minutes cancels.
It does not see a cost that weighs on every step alike (a browser page's idle use) or work that
outlasts the frame's answer; its estimates are noisy where steps vary in cost, so a single
frame's loss can come out negative: ``lost_s`` sums them signed.
"""

from __future__ import annotations

MIN_QUIET_STEPS = 10  # the quiet steps a baseline needs; a shorter quiet phase gives none


class LoopLossMeter:
    """Estimates each live frame's loss of loop time (see the module docstring).

    Call ``step(now_s)`` once per loop step, ``sent()`` in the step that sends a frame (after
    its ``step``), ``drawn()`` in the step that sees it drawn, and ``finish()`` when the loop ends.
    Frames may overlap (the run's last frame is sent even while one is in flight): a busy phase
    lasts until none is in flight and counts as one. A busy phase after a quiet phase shorter
    than ``MIN_QUIET_STEPS`` is measured against the last baseline; before any, it is not
    estimated, nor is one still in flight at ``finish``.
    """

    def __init__(self) -> None:
        self.lost_s = 0.0  # the estimated losses, summed (signed)
        self.estimated = 0  # busy phases with an estimate
        self.loop_s = 0.0  # the loop's time from its first step to its last
        self._in_flight = 0
        self._last_s: float | None = None
        self._finished = False
        self._busy_s = self._quiet_s = 0.0
        self._busy_steps = self._quiet_steps = 0
        self._baseline_s: float | None = None  # the last long enough quiet phase's mean step

    @property
    def in_flight(self) -> bool:
        """Whether a frame is in flight: the current step is a busy one."""
        return self._in_flight > 0

    @property
    def quiet_steps(self) -> int:
        """The steps of the quiet phase so far (0 while a frame is in flight)."""
        return self._quiet_steps

    @property
    def fraction(self) -> float | None:
        """The estimated losses as a fraction of the loop's time; None before any estimate."""
        return self.lost_s / self.loop_s if self.estimated and self.loop_s > 0 else None

    def step(self, now_s: float) -> None:
        """A loop step at ``now_s`` (monotonic seconds): the time since the last step is
        counted to the phase it ran in."""
        if self._finished:
            return
        if self._last_s is not None:
            dt = now_s - self._last_s
            self.loop_s += dt
            if self._in_flight:
                self._busy_s += dt
                self._busy_steps += 1
            else:
                self._quiet_s += dt
                self._quiet_steps += 1
        self._last_s = now_s

    def sent(self) -> None:
        """A frame was sent in the current step; a quiet phase that ends here, if long enough,
        sets the baseline."""
        if self._finished:
            return
        if not self._in_flight:
            self._end_quiet_phase()
        self._in_flight += 1

    def drawn(self) -> float | None:
        """A frame was seen drawn in the current step. Returns the busy phase's loss in
        seconds when this ends it and a baseline is known, else None."""
        if self._finished or not self._in_flight:
            return None
        self._in_flight -= 1
        if self._in_flight:
            return None
        busy_s, busy_steps = self._busy_s, self._busy_steps
        self._busy_s, self._busy_steps = 0.0, 0
        if self._baseline_s is None:
            return None
        loss = busy_s - busy_steps * self._baseline_s
        self.lost_s += loss
        self.estimated += 1
        return loss

    def finish(self) -> None:
        """The loop has ended; later calls are ignored (a frame still in flight is not
        counted)."""
        self._finished = True

    def _end_quiet_phase(self) -> None:
        if self._quiet_steps >= MIN_QUIET_STEPS:
            self._baseline_s = self._quiet_s / self._quiet_steps
        self._quiet_s, self._quiet_steps = 0.0, 0

    def __repr__(self) -> str:
        share = self.fraction
        shown = "none yet" if share is None else f"{100 * share:+.1f} %"
        return f"LoopLossMeter(estimated={self.estimated}, lost_s={self.lost_s:.3f}, {shown})"
