"""``viz.loop_loss``: a frame's loss of loop time, from the loop's own step times."""

from __future__ import annotations

import pytest

from lpac_physics.viz.loop_loss import MIN_CLEAN_STEPS, LoopLossMeter


class Loop:
    """A meter fed steps of given lengths on a made-up clock."""

    def __init__(self) -> None:
        self.meter, self.now_s = LoopLossMeter(), 0.0
        self.meter.step(self.now_s)  # the first step only starts the clock

    def steps(self, count: int, each_s: float) -> None:
        for _ in range(count):
            self.now_s += each_s
            self.meter.step(self.now_s)


def test_a_frame_costs_its_busy_and_settling_steps_less_as_many_clean_steps() -> None:
    """Clean steps of 2 ms; a frame in flight for 5 steps of 5 ms (25 ms), then settling for
    as long: the 5th step of 6 ms is the first past 25 ms and ends it. 10 steps of 55 ms
    against 20 ms clean: 35 ms lost. The next frame, after 20 clean steps of 4 ms: 3 busy
    steps of 4 ms, then settling 3 steps of 5 ms (15 ms >= 12 ms): 27 ms against 24 ms."""
    loop, meter = Loop(), None
    loop.steps(20, 0.002)
    meter = loop.meter
    meter.sent()
    assert meter.clean_steps == 0 and meter.in_flight
    loop.steps(5, 0.005)
    meter.drawn()
    assert not meter.in_flight
    loop.steps(4, 0.006)
    assert meter.estimated == 0 and meter.clean_steps == 0  # settling: 24 of 25 ms
    loop.steps(1, 0.006)
    assert meter.estimated == 1 and meter.last_loss_s == pytest.approx(0.035)
    loop.steps(20, 0.004)
    assert meter.clean_steps == 20
    meter.sent()
    loop.steps(3, 0.004)
    meter.drawn()
    loop.steps(3, 0.005)
    assert meter.estimated == 2 and meter.last_loss_s == pytest.approx(0.003)
    meter.finish()
    assert meter.lost_s == pytest.approx(0.038)
    assert meter.loop_s == pytest.approx(0.040 + 0.055 + 0.080 + 0.027)
    assert meter.fraction == pytest.approx(0.038 / meter.loop_s)
    assert repr(meter) == "LoopLossMeter(estimated=2, lost_s=0.038, +18.8 %)"


def test_the_first_frame_is_measured_against_the_clean_steps_after_it() -> None:
    """The run's first frame, sent at its first step, has no clean phase before it: it is
    measured against the clean steps after it, as soon as there are ``MIN_CLEAN_STEPS``; a
    frame sent before that waits with it."""
    loop = Loop()
    meter = loop.meter
    meter.sent()
    loop.steps(2, 0.010)
    meter.drawn()
    loop.steps(2, 0.010)  # settling
    loop.steps(MIN_CLEAN_STEPS - 1, 0.001)
    meter.sent()  # too few clean steps: the two frames wait together
    assert meter.estimated == 0 and meter.fraction is None and "none yet" in repr(meter)
    loop.steps(1, 0.010)
    meter.drawn()
    loop.steps(1, 0.010)
    loop.steps(MIN_CLEAN_STEPS - 1, 0.001)
    assert meter.estimated == 0
    loop.steps(1, 0.001)
    assert meter.estimated == 1
    meter.finish()
    assert meter.estimated == 1
    # 2 + 2 + 1 + 1 steps of 10 ms, and the 9 short clean steps between, against 1 ms each
    assert meter.lost_s == pytest.approx(0.060 + 0.009 - 15 * 0.001)


def test_a_short_clean_phase_keeps_the_last_baseline() -> None:
    loop = Loop()
    meter = loop.meter
    loop.steps(MIN_CLEAN_STEPS, 0.001)
    meter.sent()
    loop.steps(2, 0.003)
    meter.drawn()
    loop.steps(2, 0.003)
    assert meter.last_loss_s == pytest.approx(0.008)
    loop.steps(2, 0.009)  # too few to be a baseline: 1 ms still is
    meter.sent()
    loop.steps(1, 0.002)
    meter.drawn()
    loop.steps(1, 0.002)
    assert meter.estimated == 2 and meter.last_loss_s == pytest.approx(0.002)


def test_overlapping_frames_are_one_and_a_frame_sent_while_settling_ends_the_settling():
    """The run's last frame is sent while another is in flight: the busy phase lasts until both
    are drawn. A frame sent while the last one settles ends its settling phase. At ``finish``
    a frame in flight is not estimated, and later calls change nothing."""
    loop = Loop()
    meter = loop.meter
    loop.steps(MIN_CLEAN_STEPS, 0.001)
    meter.sent()
    loop.steps(2, 0.002)
    meter.sent()
    loop.steps(2, 0.002)
    meter.drawn()
    assert meter.in_flight  # one still in flight
    loop.steps(1, 0.002)
    meter.drawn()
    loop.steps(1, 0.002)  # settling, for up to 10 ms
    meter.sent()
    assert meter.estimated == 1 and meter.last_loss_s == pytest.approx(6 * 0.001)
    loop.steps(3, 0.010)
    meter.finish()
    loop_s = meter.loop_s
    meter.drawn()
    meter.step(loop.now_s + 1.0)
    meter.sent()
    assert meter.loop_s == loop_s and meter.estimated == 1 and meter.in_flight
