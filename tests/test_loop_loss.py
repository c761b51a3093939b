"""``viz.loop_loss``: a frame's loss of loop time, from the loop's own step times."""

from __future__ import annotations

import pytest

from lpac_physics.viz.loop_loss import MIN_QUIET_STEPS, LoopLossMeter


def steps(meter: LoopLossMeter, clock: list[float], count: int, each_s: float) -> None:
    """``count`` steps of ``each_s`` each; ``clock`` holds the time of the last."""
    for _ in range(count):
        clock[0] += each_s
        meter.step(clock[0])


def test_a_frame_costs_its_busy_steps_less_as_many_quiet_steps() -> None:
    """Quiet steps of 2 ms, then 5 steps of 5 ms while a frame is in flight: 15 ms lost; the
    next frame, after 20 quiet steps of 4 ms, 3 steps of 4 ms: nothing lost."""
    meter, clock = LoopLossMeter(), [0.0]
    steps(meter, clock, 1 + 20, 0.002)  # the first step only starts the clock
    meter.sent()
    steps(meter, clock, 5, 0.005)
    assert meter.in_flight
    assert meter.drawn() == pytest.approx(0.015)
    assert not meter.in_flight
    steps(meter, clock, 20, 0.004)
    assert meter.quiet_steps == 20
    meter.sent()
    assert meter.quiet_steps == 0
    steps(meter, clock, 3, 0.004)
    assert meter.drawn() == pytest.approx(0.0, abs=1e-12)
    meter.finish()
    assert meter.estimated == 2 and meter.lost_s == pytest.approx(0.015)
    assert meter.loop_s == pytest.approx(20 * 0.002 + 5 * 0.005 + 23 * 0.004)
    assert meter.fraction == pytest.approx(0.015 / meter.loop_s)
    assert "estimated=2" in repr(meter)


def test_a_frame_without_a_baseline_is_not_estimated() -> None:
    """The run's first frame, sent at its first step: no quiet phase before it, no estimate,
    and no fraction yet. A quiet phase shorter than MIN_QUIET_STEPS gives no baseline."""
    meter, clock = LoopLossMeter(), [0.0]
    meter.step(clock[0])
    meter.sent()
    steps(meter, clock, 4, 0.010)
    assert meter.drawn() is None
    steps(meter, clock, MIN_QUIET_STEPS - 1, 0.001)
    meter.sent()
    steps(meter, clock, 2, 0.010)
    assert meter.drawn() is None
    assert meter.estimated == 0 and meter.lost_s == 0.0 and meter.fraction is None
    assert "none yet" in repr(meter)


def test_a_short_quiet_phase_keeps_the_last_baseline() -> None:
    meter, clock = LoopLossMeter(), [0.0]
    steps(meter, clock, 1 + MIN_QUIET_STEPS, 0.001)
    meter.sent()
    steps(meter, clock, 2, 0.003)
    assert meter.drawn() == pytest.approx(0.004)
    steps(meter, clock, 2, 0.009)  # too few to be a baseline: 1 ms still is
    meter.sent()
    steps(meter, clock, 1, 0.002)
    assert meter.drawn() == pytest.approx(0.001)


def test_overlapping_frames_are_one_busy_phase_and_one_in_flight_at_the_end_is_not_counted():
    """The run's last frame is sent while another is in flight: the phase lasts until both are
    drawn. At ``finish`` a frame still in flight is not estimated, and later calls change
    nothing."""
    meter, clock = LoopLossMeter(), [0.0]
    steps(meter, clock, 1 + MIN_QUIET_STEPS, 0.001)
    meter.sent()
    steps(meter, clock, 2, 0.002)
    meter.sent()
    steps(meter, clock, 2, 0.002)
    assert meter.drawn() is None and meter.in_flight  # one still in flight
    steps(meter, clock, 1, 0.002)
    assert meter.drawn() == pytest.approx(5 * 0.001)
    steps(meter, clock, MIN_QUIET_STEPS, 0.001)
    meter.sent()
    steps(meter, clock, 3, 0.010)
    meter.finish()
    loop_s = meter.loop_s
    assert meter.drawn() is None and meter.estimated == 1
    meter.step(clock[0] + 1.0)
    meter.sent()
    assert meter.loop_s == loop_s and meter.estimated == 1
