"""``lpac_physics.envs``: the coverage task as a PettingZoo ParallelEnv."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test

from lpac_physics.config import ConfigError
from lpac_physics.envs import LPACAgents, parallel_env
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs

SMALL = {
    "robots.count": 5, "world.size_m": 128.0, "world.num_features": 4, "sensor.fov_m": 16.0,
    "comm.range_m": 48.0, "control.local_window_m": 64.0, "run.steps": 12,
}  # fmt: skip


def test_passes_pettingzoos_parallel_api_test():
    parallel_api_test(parallel_env(**SMALL), num_cycles=20)


def rollout(env, seed, policy):
    obs, infos = env.reset(seed=seed)
    rewards, costs = [], [infos["robot_0"]["normalized_cost"]]
    while env.agents:
        obs, r, term, _trunc, infos = env.step(policy(obs))
        rewards.append(r["robot_0"])
        costs.append(infos["robot_0"]["normalized_cost"])
        assert not any(term.values())
    return np.array(rewards), np.array(costs), env.state()


def towards_centre(obs):
    return {a: (64.0 - o["position_m"]) / 10.0 for a, o in obs.items()}


def test_same_seed_same_episode_and_rewards_sum_to_the_cost_decrease():
    env = parallel_env(**SMALL)
    r1, c1, s1 = rollout(env, 3, towards_centre)
    r2, _c2, s2 = rollout(env, 3, towards_centre)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(s1, s2)
    assert len(r1) == SMALL["run.steps"]  # truncated at run.steps
    assert r1.sum() == pytest.approx(1.0 - c1[-1], abs=1e-12)
    _, _, other = rollout(env, 4, towards_centre)
    assert not np.array_equal(other, s1)


def test_the_env_is_the_run_loop():
    # D-CVT's commands computed from the env's team observation give run_controller's curve
    env = parallel_env(**SMALL)
    env.reset(seed=2)
    scenario = env.scenario.replace(seed=2)
    world_rng, robots_rng = scenario_rngs(2)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    reference = run_controller(make_controller("decentralized-cvt", scenario, field), scenario,
                               field, starts, SMALL["run.steps"])  # fmt: skip
    controller = make_controller("decentralized-cvt", scenario, field)
    controller.reset(env.episode.observation)
    while env.agents:
        u = controller.actions(env.episode.observation)
        env.step({a: u[i] for i, a in enumerate(env.possible_agents)})
    np.testing.assert_array_equal(env.episode.normalized_cost, reference.normalized_cost)
    np.testing.assert_array_equal(env.state(), reference.final_positions_m)


def test_cost_shares_add_up_and_observations_fit_their_spaces():
    env = parallel_env(**SMALL)
    obs, infos = env.reset(seed=1)
    total = sum(i["cost_share"] for i in infos.values())
    assert total == pytest.approx(infos["robot_0"]["normalized_cost"], rel=1e-9)
    for agent, o in obs.items():
        assert env.observation_space(agent).contains(o)
        mask = o["neighbours"].astype(bool)
        assert not mask[env.possible_agents.index(agent)]
        assert (o["offsets_m"][~mask] == 0).all()


NOISY_FIXES_IDEAL_MAP = {"run.backend": "kinematic-gps", "physics.gps_noise_sigma_m": 10.0,
                         "physics.camera_mapped_at": "true"}  # fmt: skip


@pytest.mark.parametrize("noise", [{}, NOISY_FIXES_IDEAL_MAP], ids=["exact", "noisy-fixes"])
def test_shipped_policy_acts_from_the_observations_alone(noise: dict):
    """Also with noisy fixes and images mapped at the truth, where the maps are centred on the
    truth and the positions are the fixes: the observations carry what the controller uses."""
    env = parallel_env(**{**SMALL, "robots.count": 8, "world.size_m": 256.0, "run.steps": 3,
                          **noise})  # fmt: skip
    agents = LPACAgents(env)
    obs, _ = env.reset(seed=0)
    from_obs = agents(obs)
    # the same network on the team's observation (float64 positions there, float32 here)
    team = agents.controller
    team.reset(env.episode.observation)
    direct = team.actions(env.episode.observation)
    got = np.stack([from_obs[a] for a in env.possible_agents])
    np.testing.assert_allclose(got, direct, atol=1e-3)
    rewards, _, _ = rollout(env, 0, agents)
    assert len(rewards) == 3


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(3), r"actions\['robot_0'\]: shape \(3,\)"),
        (np.array([np.nan, 0.0]), r"actions\['robot_0'\] = \[nan, 0.0\]: not finite"),
    ],
)
def test_bad_actions_name_the_agent(action, message):
    env = parallel_env(**SMALL)
    obs, _ = env.reset(seed=0)
    actions = {a: np.zeros(2) for a in obs}
    actions["robot_0"] = action
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    with pytest.raises(ValueError, match="no entry for 'robot_1'"):
        env.step({"robot_0": np.zeros(2)})
    with pytest.raises(ValueError, match="robot_9"):
        env.step({**{a: np.zeros(2) for a in obs}, "robot_9": np.zeros(2)})


def test_step_before_reset_and_bad_seed():
    env = parallel_env(**SMALL)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({})
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)


def test_speed_is_limited_like_every_controllers():
    env = parallel_env(**SMALL)
    env.reset(seed=0)
    before = env.state()
    env.step({a: np.array([100.0, 0.0]) for a in env.agents})
    moved = np.linalg.norm(env.state() - before, axis=1)
    dt, v = env.scenario.control.dt_s, env.scenario.control.max_speed_mps
    assert moved.max() <= v * dt + 1e-9


def test_on_mujoco_quadrotors():
    env = parallel_env(backend="mujoco", **{**SMALL, "robots.count": 3, "sensor.fov_m": 32.0,
                                            "comm.range_m": 200.0, "run.steps": 3})  # fmt: skip
    parallel_api_test(env, num_cycles=3)
    _obs, _ = env.reset(seed=0)
    assert env.episode.backend.name == "mujoco"
    env.close()


def test_the_guide_example_runs(capsys):
    from pathlib import Path

    guide = (Path(__file__).resolve().parents[1] / "docs" / "GUIDE.md").read_text(encoding="utf-8")
    code = guide.split("from lpac_physics.envs import LPACAgents", 1)[1].split("```", 1)[0]
    code = "import numpy as np\nfrom lpac_physics.envs import LPACAgents" + code
    # the guide's world, for 20 steps instead of 900
    code = code.replace('"world.size_m": 724.0}', '"world.size_m": 724.0, "run.steps": 20}')
    exec(compile(code, "docs/GUIDE.md", "exec"), {})
    lpac_cost, random_cost = (float(v) for v in capsys.readouterr().out.split())
    assert 0 < lpac_cost < random_cost  # random flying barely changes the cost (1.004 here)


def test_a_stopped_robot_leaves_the_agents_and_a_lossy_channel_is_refused():
    env = parallel_env(None, **SMALL, faults=[{"robot": 1, "step": 2, "kind": "stop"}])
    env.reset(seed=0)
    for t in range(2):  # the fault takes effect at step 2, after the second env step
        _, _, terminations, _, _ = env.step({a: np.zeros(2) for a in env.agents})
        assert terminations["robot_1"] == (t == 1)
    env.step({a: np.zeros(2) for a in env.agents})
    assert "robot_1" not in env.agents and len(env.agents) == len(env.possible_agents) - 1
    env = parallel_env(None, **SMALL, faults=[{"robot": 3, "step": 0, "kind": "vanish"}])
    env.reset(seed=0)
    assert "robot_3" not in env.agents and len(env.agents) == len(env.possible_agents) - 1
    with pytest.raises(ConfigError, match=r"set comm\.packet_loss"):
        parallel_env(None, **SMALL, **{"comm.packet_loss": 0.1})
