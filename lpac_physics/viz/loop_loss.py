"""How much time the live view's frames take from the run loop, measured on the loop's own steps.

A frame is drawn outside the loop (a drawing process, a browser), but on a small machine that
work shares the loop's cores and caches, so the loop's steps can take longer while a frame is
being drawn, and for a while after (a browser's work on a frame outlasts its answer).
``LoopLossMeter`` is told the time of every step and when each frame is sent and seen drawn,
and sorts the steps of each frame's cycle into three phases:

- *busy*: from the step that sent the frame to the step that saw it drawn;
- *settling*: after that, for as long again as the busy phase took;
- *clean*: the rest, until the next frame is sent.

A frame's loss is its busy and settling time less what as many clean steps take::

    loss = (B + S) - (n_B + n_S) * C / m

with B, S the busy and settling phases' times, n_B, n_S their steps, and C, m the time and
steps of the clean phase before the frame (for the run's first frame, which has none before
it, the first ``MIN_CLEAN_STEPS`` of the one after it; at least that many steps). The baseline
is taken seconds from the frame in the same run, so the machine's drift over minutes cancels.
It does not see a cost that weighs on every step alike (a browser page's idle use) or work that
outlasts the settling phase. Where steps vary in cost, or the machine's speed changes within
seconds, the estimates are noisy, and a single frame's loss can come
out negative: ``lost_s`` sums them signed.
"""

from __future__ import annotations

MIN_CLEAN_STEPS = 10  # the clean steps a baseline needs; a shorter clean phase gives none


class LoopLossMeter:
    """Estimates each live frame's loss of loop time (see the module docstring).

    Call ``step(now_s)`` once per loop step, ``sent()`` in the step that sends a frame (after
    its ``step``), ``drawn()`` in the step that sees it drawn, and ``finish()`` when the loop
    ends. Frames may overlap (the run's last frame is sent even while one is in flight): a busy
    phase lasts until none is in flight and counts as one frame. A frame sent before its
    predecessor's settling phase is over ends that phase. A frame still busy or settling at
    ``finish`` is not estimated.
    """

    def __init__(self) -> None:
        self.lost_s = 0.0  # the estimated losses, summed (signed)
        self.estimated = 0  # frames estimated so far
        self.last_loss_s: float | None = None  # the latest estimate
        self.loop_s = 0.0  # the loop's time from its first step to its last
        self._in_flight = 0
        self._last_s: float | None = None
        self._finished = False
        self._busy_s = self._cost_s = self._clean_s = 0.0
        self._cost_steps = self._clean_steps = 0  # busy + settling, and clean, steps
        self._settle_until_s: float | None = None  # while a frame's settling phase runs
        self._baseline_s: float | None = None  # the last clean phase's mean step time
        self._waiting = False  # a frame's busy and settling phases, awaiting a baseline

    @property
    def in_flight(self) -> bool:
        """Whether a frame is in flight: the current step is a busy one."""
        return self._in_flight > 0

    @property
    def clean_steps(self) -> int:
        """The steps of the clean phase so far (0 while a frame is busy or settling)."""
        return self._clean_steps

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
            if self._in_flight or self._settle_until_s is not None:
                self._cost_s += dt
                self._cost_steps += 1
                self._busy_s += dt if self._in_flight else 0.0
            else:
                self._clean_s += dt
                self._clean_steps += 1
                if self._waiting and self._clean_steps == MIN_CLEAN_STEPS:
                    self._baseline_s = self._clean_s / self._clean_steps
                    self._count()  # the first frame's, as soon as a baseline is known
            if self._settle_until_s is not None and now_s >= self._settle_until_s:
                self._end_settling()
        self._last_s = now_s

    def sent(self) -> None:
        """A frame was sent in the current step."""
        if self._finished:
            return
        if self._settle_until_s is not None:  # the last frame's settling ends here
            self._end_settling()
        if not self._in_flight:
            self._end_clean_phase()
            self._busy_s = 0.0
        self._in_flight += 1

    def drawn(self) -> None:
        """A frame was seen drawn in the current step: the busy phase ends when none is left
        in flight, and its settling phase begins."""
        if self._finished or not self._in_flight:
            return
        self._in_flight -= 1
        if not self._in_flight:
            assert self._last_s is not None
            self._settle_until_s = self._last_s + self._busy_s

    def finish(self) -> None:
        """The loop has ended; later calls are ignored."""
        self._finished = True

    def _end_settling(self) -> None:
        self._settle_until_s = None
        if self._baseline_s is None:
            self._waiting = True
        else:
            self._count()

    def _end_clean_phase(self) -> None:
        # a frame awaiting a baseline was counted at its clean phase's MIN_CLEAN_STEPS-th step
        if self._clean_steps >= MIN_CLEAN_STEPS:
            self._baseline_s = self._clean_s / self._clean_steps
        self._clean_s, self._clean_steps = 0.0, 0

    def _count(self) -> None:
        assert self._baseline_s is not None
        loss = self._cost_s - self._cost_steps * self._baseline_s
        self.lost_s += loss
        self.estimated += 1
        self.last_loss_s = loss
        self._cost_s, self._cost_steps = 0.0, 0
        self._waiting = False

    def __repr__(self) -> str:
        share = self.fraction
        shown = "none yet" if share is None else f"{100 * share:+.1f} %"
        return f"LoopLossMeter(estimated={self.estimated}, lost_s={self.lost_s:.3f}, {shown})"
