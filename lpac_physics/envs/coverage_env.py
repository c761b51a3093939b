"""The coverage task as a PettingZoo ``ParallelEnv``: one agent per robot, stepped together.

Each step every live agent gives a velocity; the swarm moves one control period on the
scenario's backend (kinematic points, GPS-measured points or MuJoCo quadrotors) through the
same ``sim.runner.Episode`` the run loop uses, senses, and every agent gets the same reward: the
decrease of the normalised coverage cost, (J_t - J_{t+1}) / J_0. The episode is truncated
after ``run.steps`` steps; a robot the backend loses (a crash, a flip) or a fault stops or
removes (``[[faults]]``: stop, vanish, motor) leaves ``agents`` with ``terminations`` true.
The agents observe their neighbours over the perfect channel: a scenario with lost, late or
rate-limited messages (``comm.packet_loss``, ``latency_steps``, ``bandwidth_floats``) is refused.

Observation of agent i (``observation_space``), everything it can know on its own:
  maps: (4, 32, 32) float32, the LPAC policy's input (its sensed importance and the boundary
    in a 256-cell window, and its neighbours' relative positions, ``policy.maps``).
  position_m: (2,) float32, its measured position (a GPS fix on the noisy backends).
  neighbours: (N,) int8, 1 for the robots within communication range (never itself).
  offsets_m: (N, 2) float32, p_j - p_i of those robots, 0 for the others.
Action of agent i: (2,) float32 velocity in m/s; a faster command is scaled down to
``control.max_speed_mps``, as every controller's is.
``infos[agent]``: ``cost_share``, the agent's Voronoi share of J / J_0 at the true positions,
and ``normalized_cost``, J / J_0 of the team.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from lpac_physics.comm.graph import Graph
from lpac_physics.config import ConfigError, Scenario, load_scenario
from lpac_physics.control.commands import saturate
from lpac_physics.policy.maps import MapBuilder, MapSpec
from lpac_physics.sim.runner import Episode
from lpac_physics.sim.swarms import make_backend
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs

MAP_PX = 32


class CoverageParallelEnv(ParallelEnv):
    """The scenario's coverage task for ``robots.count`` agents (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "lpac_coverage_v0", "render_modes": [], "is_parallelizable": True,
    }  # fmt: skip

    def __init__(self, scenario: Scenario) -> None:
        if not scenario.comm.channel().perfect:
            raise ConfigError(
                "the environment's agents observe their neighbours over the perfect channel; "
                "set comm.packet_loss, comm.latency_steps and comm.bandwidth_floats to 0 (run "
                "and eval apply them to the controllers)"
            )
        self.scenario = scenario
        n = scenario.robots.count
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.render_mode = None
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        self._next_seed = scenario.seed
        self.episode: Episode | None = None
        self._builder: MapBuilder | None = None
        self._last_cost = 1.0
        c = scenario.control
        self._max_speed = c.max_speed_mps
        self._observation_space, self._action_space = self._spaces()

    def __repr__(self) -> str:
        return (f"CoverageParallelEnv({self.scenario.name!r}, robots={len(self.possible_agents)}, "
                f"backend={self.scenario.run.backend!r})")  # fmt: skip

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Dict:
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_space

    def _spaces(self) -> tuple[spaces.Dict, spaces.Box]:
        n = len(self.possible_agents)
        r = self.scenario.comm.range_m
        observation = spaces.Dict({
            "maps": spaces.Box(-np.inf, np.inf, (4, MAP_PX, MAP_PX), np.float32),
            "position_m": spaces.Box(0.0, self.world_size_m, (2,), np.float32),
            "neighbours": spaces.MultiBinary(n),
            "offsets_m": spaces.Box(-r, r, (n, 2), np.float32),
        })  # fmt: skip
        v = self._max_speed
        return observation, spaces.Box(-v, v, (2,), np.float32)

    @property
    def world_size_m(self) -> float:
        """The side of the scenario's world (its grid's longer side for a grid file)."""
        w = self.scenario.world
        if w.idf_file:
            from lpac_physics.world.loaders import grid_shape

            return float(max(grid_shape(Path(w.idf_file)))) * w.resolution_m
        return float(w.size_m)

    # ------------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, float]]]:
        """A new world: the scenario's field and starts for ``seed`` (None: the scenario's seed
        at the first reset, then the previous seed + 1)."""
        if seed is not None and (not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"reset(seed=...) must be an integer >= 0, got {seed!r}")
        seed = self._next_seed if seed is None else int(seed)
        self._next_seed = seed + 1
        self.close()
        scenario = self.scenario.replace(seed=seed)
        world_rng, robots_rng = scenario_rngs(seed)
        field = build_field(scenario, world_rng)
        starts = initial_positions(scenario, field, robots_rng)
        backend = make_backend(scenario, field, starts)
        self.episode = Episode(scenario, field, backend, scenario.run.steps)
        spec = MapSpec(size_px=MAP_PX, comm_range_m=scenario.comm.range_m)  # the paper's 256 cells
        self._builder = MapBuilder(spec, field.shape, field.resolution_m)
        self._last_cost = 1.0
        failed = self.episode.failed  # a fault at step 0
        self.agents = [a for a in self.possible_agents if not failed[self._index[a]]]
        return self._observations(), self._infos()

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self.episode is None or not self.agents:
            raise RuntimeError("call reset() before step() (and again after the episode ends)")
        episode = self.episode
        commands = np.zeros((len(self.possible_agents), 2))
        for agent in self.agents:
            if agent not in actions:
                raise ValueError(f"actions has no entry for {agent!r}; give one for every "
                                 "agent in env.agents")  # fmt: skip
            a = np.asarray(actions[agent], dtype=np.float64)
            if a.shape != (2,):
                raise ValueError(f"actions[{agent!r}]: shape {a.shape}, expected (2,) (vx, vy)")
            if not np.isfinite(a).all():
                raise ValueError(f"actions[{agent!r}] = {a.tolist()}: not finite")
            commands[self._index[agent]] = a
        extra = sorted(set(actions) - set(self.agents))
        if extra:
            raise ValueError(f"actions for {extra[0]!r}, which is not in env.agents")
        episode.step(saturate(commands, self._max_speed))
        cost = episode.latest_normalized_cost
        reward = self._last_cost - cost
        self._last_cost = cost
        failed = episode.failed
        ending = episode.t >= episode.steps
        previous = self.agents
        observations = self._observations()  # of every agent of this step, as are infos
        infos = self._infos()
        rewards = {a: reward for a in previous}
        terminations = {a: bool(failed[self._index[a]]) for a in previous}
        truncations = {a: ending and not terminations[a] for a in previous}
        self.agents = [] if ending else [a for a in previous if not terminations[a]]
        return observations, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        assert self.episode is not None and self._builder is not None
        obs = self.episode.observation
        p = obs.positions_m
        maps = self._builder.build(obs.sensed, p, obs.graph, centres_m=obs.map_centres_m)
        adjacency = obs.graph.adjacency().astype(np.int8)
        offsets = (p[None, :, :] - p[:, None, :]) * adjacency[:, :, None]
        out = {}
        for agent in self.agents:
            i = self._index[agent]
            out[agent] = {
                "maps": maps[i],
                "position_m": p[i].astype(np.float32),
                "neighbours": adjacency[i],
                "offsets_m": offsets[i].astype(np.float32),
            }
        return out

    def _infos(self) -> dict[str, dict[str, float]]:
        assert self.episode is not None
        episode = self.episode
        j0 = episode.initial_cost
        active = episode.backend.active
        share = np.zeros(len(active))
        if active.any() and j0 > 0:  # the episode's cost, robot by robot (the active ones)
            share[active] = episode.cell_costs / j0
        cost = episode.latest_normalized_cost
        return {a: {"cost_share": float(share[self._index[a]]), "normalized_cost": cost}
                for a in self.agents}  # fmt: skip

    def state(self) -> np.ndarray:
        """The true positions (N, 2) of all robots."""
        if self.episode is None:
            raise RuntimeError("call reset() first")
        return self.episode.backend.true_positions_m.copy()

    def close(self) -> None:
        if self.episode is not None:
            close = getattr(self.episode.backend, "close", None)
            if callable(close):
                close()
        self.episode = None


def parallel_env(
    scenario: Scenario | str | Path | None = None,
    backend: str = "kinematic",
    **overrides: Any,
) -> CoverageParallelEnv:
    """The coverage task of ``scenario`` (a Scenario, a TOML file, or None for the paper's
    setting) on ``backend`` (``run.backend``: kinematic, kinematic-gps or mujoco), with
    dotted-key ``overrides`` (``parallel_env(**{"robots.count": 8, "run.steps": 200})``)."""
    if scenario is None or isinstance(scenario, (str, Path)):
        scenario = load_scenario(scenario)
    return CoverageParallelEnv(scenario.replace(**{"run.backend": backend, **overrides}))


class LPACAgents:
    """A trained LPAC policy acting for every agent of a ``CoverageParallelEnv`` from the
    agents' observations alone (their maps, positions and neighbour lists), as the robots would
    run it: ``actions = LPACAgents(env)(observations)``.

    Args:
      env: the environment (its scenario gives the speed limit, range and world size).
      path: a policy file (default: the shipped policy).
    """

    def __init__(self, env: CoverageParallelEnv, path: str | Path | None = None) -> None:
        from lpac_physics.sim.registry import SHIPPED_POLICY, lpac_controller

        self.env = env
        self.controller = lpac_controller(path or SHIPPED_POLICY, env.scenario)
        self._world_size = env.world_size_m

    def __call__(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        agents = list(observations)
        index = [self.env.possible_agents.index(a) for a in agents]
        maps = np.stack([observations[a]["maps"] for a in agents])
        positions = np.stack([observations[a]["position_m"] for a in agents]).astype(np.float64)
        adjacency = np.stack([observations[a]["neighbours"] for a in agents])[:, index]
        graph = Graph.from_adjacency(adjacency)
        u = self.controller.velocities(maps, positions, graph, self._world_size)
        return {a: u[k].astype(np.float32) for k, a in enumerate(agents)}
