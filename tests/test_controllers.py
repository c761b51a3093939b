"""Control law, kinematic backend, CVT controllers and the run loop."""

from __future__ import annotations

import numpy as np
import pytest

from lpac_physics.config import Scenario
from lpac_physics.control.control_law import GoalSeekingLaw
from lpac_physics.sim.experiment import run_scenario
from lpac_physics.sim.kinematic import EDGE_MARGIN_M, KinematicSwarm
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.field import ImportanceField


def small(**changes) -> Scenario:
    base = {
        "world.size_m": 128.0,
        "world.num_features": 4,
        "world.sigma_range_m": (8.0, 12.0),
        "robots.count": 6,
        "sensor.fov_m": 16.0,
        "comm.range_m": 48.0,
        "control.local_window_m": 64.0,
        "run.steps": 60,
    }
    base.update(changes)
    return Scenario().replace(**base)


def test_law_saturates_and_arrives_in_one_step():
    law = GoalSeekingLaw(max_speed_mps=5.0, dt_s=0.2)
    law.reset(2)
    p = np.array([[0.0, 0.0], [10.0, 10.0]])
    g = np.array([[30.0, 40.0], [10.3, 10.4]])
    u = law(p, g)
    assert np.linalg.norm(u[0]) == pytest.approx(5.0)
    np.testing.assert_allclose(u[0] / 5.0, [0.6, 0.8])
    np.testing.assert_allclose(p[1] + u[1] * 0.2, g[1])  # 0.5 m away: one step


def test_law_freezes_a_robot_that_stopped():
    law = GoalSeekingLaw(max_speed_mps=5.0, dt_s=0.2, freeze_oscillating=True)
    law.reset(1)
    p = np.array([[1.0, 1.0]])
    g = np.array([[5.0, 1.0]])
    # the window is the last min(6, seen - 1) positions: 3 equal ones are first seen on call 4
    for _ in range(3):
        assert np.any(law(p, g) != 0)
    assert np.all(law(p, g) == 0)
    free = GoalSeekingLaw(max_speed_mps=5.0, dt_s=0.2, freeze_oscillating=False)
    free.reset(1)
    assert all(np.any(free(p, g) != 0) for _ in range(5))


def test_kinematic_clamps_and_rejects_bad_commands():
    swarm = KinematicSwarm(np.array([[1.0, 1.0], [50.0, 50.0]]), (100.0, 100.0), 0.2, 5.0)
    swarm.step(np.array([[-100.0, 0.0], [0.0, 3.0]]))
    p = swarm.true_positions_m
    assert p[0, 0] == pytest.approx(EDGE_MARGIN_M)  # speed capped to 5 -> 1 m; clamped at 0
    assert p[1, 1] == pytest.approx(50.6)
    with pytest.raises(ValueError, match="robot 1 is not finite"):
        swarm.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        swarm.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(swarm.true_positions_m, p)  # nothing moved


def test_gps_points_measure_by_the_gps_and_map_at_the_fix():
    from lpac_physics.config import ConfigError
    from lpac_physics.physics.gps import GpsParams, GpsReceivers
    from lpac_physics.sensing.sensed import SensedMaps
    from lpac_physics.sim.swarms import make_backend

    field = ImportanceField(np.ones((100, 100)))
    starts = np.array([[30.0, 30.0], [60.0, 70.0]])

    def swarm(mapped_at: str = "gps", noise: float = 3.0) -> KinematicSwarm:
        gps = GpsReceivers(GpsParams(noise_sigma_m=noise, bias_sigma_m=0.0), 2,
                           np.random.default_rng(1))  # fmt: skip
        return KinematicSwarm(starts, field.size_m, 0.2, 5.0, gps=gps, gps_fixes_per_step=2,
                              mapped_at=mapped_at)  # fmt: skip

    def sensed_centre(points: KinematicSwarm, robot: int) -> np.ndarray:
        maps = SensedMaps(field, points.num_robots)
        points.sense(maps, 10.0)
        cells = np.argwhere(maps.robots.dense(robot))
        return (cells.min(axis=0) + cells.max(axis=0) + 1) / 2.0

    points = swarm()
    assert points.name == "kinematic-gps" and "noise_sigma_m=3.0" in repr(points)
    points.step(np.array([[5.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(points.true_positions_m, [[31.0, 30.0], [60.0, 70.0]])
    assert points.gps.fixes == 3  # the start's fix, then two per step
    fix = points.measured_positions_m
    assert 0.1 < np.abs(fix - points.true_positions_m).max() < 15.0
    for robot in (0, 1):  # squares on the fix (to the cell), or on the truth
        np.testing.assert_allclose(sensed_centre(points, robot), fix[robot], atol=1.0)
    np.testing.assert_array_equal(points.mapped_positions_m, fix)
    at_truth = swarm("true")
    np.testing.assert_allclose(sensed_centre(at_truth, 1), starts[1], atol=0.5)
    np.testing.assert_array_equal(at_truth.mapped_positions_m, at_truth.true_positions_m)
    exact = swarm(noise=0.0)  # no bias, no noise: the fix is the position
    np.testing.assert_array_equal(exact.measured_positions_m, exact.true_positions_m)
    with pytest.raises(ValueError, match="mapped_at must be one of gps, true"):
        swarm("camera")
    s = small(**{"run.backend": "kinematic-gps"})
    built = [make_backend(s, field, starts).measured_positions_m for _ in range(2)]
    np.testing.assert_array_equal(built[0], built[1])  # the physics stream of the seed
    assert not np.array_equal(built[0], starts)
    with pytest.raises(ConfigError, match=r"kinematic-gps.*physics\.gps_rate_hz.*5 Hz"):
        small(**{"run.backend": "kinematic-gps", "physics.gps_rate_hz": 3.0})


def test_same_seed_same_curves_bit_for_bit():
    a = run_scenario(small(seed=7))
    b = run_scenario(small(seed=7))
    c = run_scenario(small(seed=8))
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.normalized_cost, rb.normalized_cost)
        np.testing.assert_array_equal(ra.final_positions_m, rb.final_positions_m)
    assert not np.array_equal(a[0].normalized_cost, c[0].normalized_cost)


@pytest.mark.parametrize("name", ["clairvoyant", "centralized-cvt", "decentralized-cvt"])
def test_cost_decreases_and_robots_stay_inside(name):
    s = small()
    (result,) = run_scenario(s.replace(**{"run.controllers": (name,)}))
    assert result.normalized_cost[0] == 1.0
    assert result.normalized_cost[-1] < 1.0
    p = result.final_positions_m
    assert np.all((p >= 0) & (p <= 128.0))
    if name == "clairvoyant":  # the expert never increases the cost (Lloyd descent)
        assert np.all(np.diff(result.normalized_cost) <= 1e-9)


@pytest.mark.parametrize("name", ["clairvoyant", "centralized-cvt", "decentralized-cvt"])
def test_degenerate_worlds_give_no_nan(name):
    s = small(**{"run.steps": 20, "robots.count": 4})
    zero = ImportanceField(np.zeros((128, 128)))
    same = np.full((4, 2), 64.0)
    for field, starts in [
        (zero, np.random.default_rng(0).uniform(0, 128, (4, 2))),
        (ImportanceField(np.random.default_rng(1).random((128, 128))), same),
        (ImportanceField(np.ones((128, 128))), np.array([[3.0, 5.0]])),
    ]:
        scenario = s.replace(**{"robots.count": len(starts)})
        r = run_controller(make_controller(name, scenario, field), scenario, field, starts, 20)
        assert np.all(np.isfinite(r.normalized_cost))
        assert np.all(np.isfinite(r.final_positions_m))


def test_one_robot_on_uniform_field_goes_to_the_centre():
    s = small(**{"robots.count": 1, "run.steps": 200})
    field = ImportanceField(np.ones((128, 128)))
    ctrl = make_controller("clairvoyant", s, field)
    r = run_controller(ctrl, s, field, np.array([[10.0, 20.0]]), 200)
    np.testing.assert_allclose(r.final_positions_m[0], [64.0, 64.0], atol=1e-9)
    assert r.converged_step is not None


def test_initial_positions_outside_the_world_are_rejected():
    s = small()
    field = ImportanceField(np.ones((128, 128)))
    with pytest.raises(ValueError, match=r"initial positions\[1\].*outside the world"):
        run_controller(
            make_controller("clairvoyant", s, field), s, field, np.array([[1, 1], [200, 5]]), 5
        )


@pytest.mark.parametrize("mapped_at", ["gps", "true"])
def test_observations_say_where_the_images_were_mapped(mapped_at: str):
    s = small(**{"run.backend": "kinematic-gps", "physics.gps_noise_sigma_m": 5.0,
                 "physics.camera_mapped_at": mapped_at})  # fmt: skip
    field, starts = small_world(s)
    seen = []

    class Check(Recorder):
        def on_step(self, state) -> None:
            obs, backend = state.observation, state.backend
            where = backend.measured_positions_m if mapped_at == "gps" else backend.true_positions_m
            np.testing.assert_array_equal(obs.mapped_positions_m, np.clip(where, 0.0, 128.0))
            seen.append(np.abs(obs.map_centres_m - obs.positions_m).max())

    run_controller(make_controller("decentralized-cvt", s, field), s, field, starts, 5,
                   observers=(Check(),))  # fmt: skip
    assert len(seen) == 6 and (max(seen) > 0) == (mapped_at == "true")


class Recorder:
    """A StepObserver that keeps every step's observed positions and commands."""

    def __init__(self) -> None:
        self.positions: list[np.ndarray] = []
        self.commands: list[np.ndarray | None] = []

    def on_start(self, run) -> None:
        pass

    def on_step(self, state) -> None:
        self.positions.append(state.observation.positions_m.copy())
        self.commands.append(None if state.commands is None else state.commands.copy())

    def on_end(self, result) -> None:
        pass


def small_world(s: Scenario) -> tuple[ImportanceField, np.ndarray]:
    field = ImportanceField(np.random.default_rng(2).random((128, 128)))
    return field, np.random.default_rng(3).uniform(10, 118, (s.robots.count, 2))


def test_observers_see_the_commands_that_move_the_robots_and_stop_when_asked():
    s = small()
    field, starts = small_world(s)
    seen = Recorder()
    r = run_controller(make_controller("centralized-cvt", s, field), s, field, starts, 30,
                       observers=(seen,), stop_when=lambda state: state.step == 7)  # fmt: skip
    assert len(seen.positions) == 8 and len(r.normalized_cost) == 8
    for t in range(7):
        moved = seen.positions[t] + seen.commands[t] * s.control.dt_s
        np.testing.assert_allclose(seen.positions[t + 1], moved, atol=1e-9)
    full = Recorder()
    run_controller(make_controller("centralized-cvt", s, field), s, field, starts, 30,
                   observers=(full,))  # fmt: skip
    assert len(full.commands) == 31 and full.commands[-1] is None
    np.testing.assert_array_equal(np.array(full.positions[:8]), np.array(seen.positions))


def test_an_unscored_run_moves_the_same_and_reports_no_cost():
    s = small()
    field, starts = small_world(s)
    runs = [run_controller(make_controller("clairvoyant", s, field), s, field, starts, 25,
                           scored=scored) for scored in (True, False)]  # fmt: skip
    np.testing.assert_array_equal(runs[0].final_positions_m, runs[1].final_positions_m)
    assert np.isfinite(runs[0].normalized_cost).all() and np.isfinite(runs[0].initial_cost)
    assert np.isnan(runs[1].normalized_cost).all() and np.isnan(runs[1].initial_cost)
    np.testing.assert_array_equal(runs[0].observed_fraction, runs[1].observed_fraction)


def test_an_injected_backend_is_driven_and_positions_come_from_one_place():
    s = small()
    field, starts = small_world(s)
    points = KinematicSwarm(starts, field.size_m, s.control.dt_s, s.control.max_speed_mps)
    injected = run_controller(make_controller("clairvoyant", s, field), s, field, None, 20,
                              backend=points)  # fmt: skip
    built = run_controller(make_controller("clairvoyant", s, field), s, field, starts, 20)
    np.testing.assert_array_equal(injected.final_positions_m, built.final_positions_m)
    np.testing.assert_array_equal(points.true_positions_m, built.final_positions_m)
    assert injected.backend == "kinematic"
    for positions, backend in ((starts, points), (None, None)):
        with pytest.raises(ValueError, match="either positions_m or a backend"):
            run_controller(make_controller("clairvoyant", s, field), s, field, positions, 5,
                           backend=backend)  # fmt: skip


class InterruptedAt:
    """A controller whose ``actions`` raises KeyboardInterrupt at step ``at`` (a Ctrl-C)."""

    def __init__(self, inner, at: int) -> None:
        self.inner, self.at, self.name = inner, at, inner.name
        self.message_floats = inner.message_floats

    def reset(self, observation) -> None:
        self.inner.reset(observation)

    def actions(self, observation) -> np.ndarray:
        if observation.step == self.at:
            raise KeyboardInterrupt
        return self.inner.actions(observation)

    @property
    def converged(self) -> bool:
        return self.inner.converged


def test_ctrl_c_ends_an_interruptible_run_with_the_steps_done_and_raises_otherwise():
    s = small()
    field, starts = small_world(s)
    r = run_controller(InterruptedAt(make_controller("clairvoyant", s, field), 6), s, field,
                       starts, 20, interruptible=True)  # fmt: skip
    assert r.interrupted and len(r.normalized_cost) == 7 and r.to_json()["interrupted"]
    assert np.isfinite(r.normalized_cost).all()
    with pytest.raises(KeyboardInterrupt):
        run_controller(InterruptedAt(make_controller("clairvoyant", s, field), 6), s, field,
                       starts, 20)  # fmt: skip
    assert not run_controller(make_controller("clairvoyant", s, field), s, field, starts,
                              3).interrupted  # fmt: skip


def test_the_expert_mix_executes_one_answer_per_step_and_keeps_both():
    from lpac_physics.control.mixing import ExpertMix

    s = small()
    field, starts = small_world(s)

    def mixed(beta: float, seed: int = 0) -> tuple:
        mix = ExpertMix(make_controller("clairvoyant", s, field),
                        make_controller("decentralized-cvt", s, field), beta,
                        np.random.default_rng(seed))  # fmt: skip
        answers = []

        class Keep(Recorder):
            def on_step(self, state) -> None:
                super().on_step(state)
                if state.commands is not None:
                    answers.append((mix.expert_actions.copy(), mix.learner_actions.copy()))

        seen = Keep()
        r = run_controller(mix, s, field, starts, 15, observers=(seen,))
        return r, seen, answers

    for beta, who in ((1.0, 0), (0.0, 1)):
        r, seen, answers = mixed(beta)
        for executed, pair in zip(seen.commands[:-1], answers, strict=True):
            np.testing.assert_array_equal(executed, pair[who])
        alone = run_controller(make_controller(("clairvoyant", "decentralized-cvt")[who], s,
                                               field), s, field, starts, 15)  # fmt: skip
        np.testing.assert_array_equal(r.final_positions_m, alone.final_positions_m)
    r, seen, answers = mixed(0.5)
    chose = [int(np.array_equal(c, a[1]) and not np.array_equal(a[0], a[1]))
             for c, a in zip(seen.commands[:-1], answers, strict=True)]  # fmt: skip
    assert 0 < sum(chose) < len(chose)  # both flew some steps
    np.testing.assert_array_equal(mixed(0.5)[0].final_positions_m, r.final_positions_m)
    with pytest.raises(ValueError, match="expert_probability"):
        ExpertMix(make_controller("clairvoyant", s, field), None, 1.5)
    with pytest.raises(ValueError, match="needs rng"):
        ExpertMix(make_controller("clairvoyant", s, field),
                  make_controller("decentralized-cvt", s, field), 0.5)  # fmt: skip
