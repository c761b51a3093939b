"""LPAC as a controller: maps from what the robots sensed, one network pass, velocity commands."""

from __future__ import annotations

import numpy as np
import torch

from lpac_physics.comm.graph import Graph
from lpac_physics.control.commands import saturate
from lpac_physics.control.observation import Observation
from lpac_physics.policy.distributed import POSITION_FLOATS, ChannelForward, message_floats
from lpac_physics.policy.graph_filter import edge_index_of, shift_operator
from lpac_physics.policy.inference import InferenceModel
from lpac_physics.policy.maps import MapBuilder, MapSpec
from lpac_physics.policy.policy_file import Policy
from lpac_physics.policy.symmetry import group_averaged_velocities
from lpac_physics.policy.threads import start_numba_keeping_torch_threads


def graph_tensors(graph: Graph) -> tuple[torch.Tensor, torch.Tensor]:
    """(2, E) edge_index (src, dst) and the (E,) shift-operator weights of a Graph."""
    edge_index = edge_index_of(graph.edges())
    return edge_index, shift_operator(edge_index, graph.num_nodes)


class LPACController:
    """Runs a trained ``Policy`` centrally on the team's observation (equal, to float rounding,
    to every robot running it on its own maps and its neighbours' messages: see
    ``policy.distributed``). Over an imperfect channel (``Observation.inbox``) it runs in
    that distributed form, each robot on the last messages it received (``ChannelForward``).

    Args:
      policy: the trained network and its normalisation.
      comm_range_m: communication range (scales the neighbour maps).
      max_speed_mps: commands are saturated to this speed; then those slower than the
        policy's ``stop_speed_mps`` are set to 0.
      name: how the controller is reported.
      bf16: run the CNN in bfloat16 (see ``policy.inference``); None = if the CPU is fast at it.
      group_average: average the network over the square's 8 symmetries at every step
        (``symmetry.group_averaged_velocities``): exactly equivariant, 8 x the network's
        cost. A diagnostic (scripts/mirror_probe.py); the shipped policy runs without it.
    """

    def __init__(
        self,
        policy: Policy,
        comm_range_m: float,
        max_speed_mps: float,
        name: str = "lpac",
        bf16: bool | None = None,
        group_average: bool = False,
    ) -> None:
        # OMP_NUM_THREADS holds through the run, if no Numba kernel ran before (as in the CLI)
        start_numba_keeping_torch_threads()
        self.policy = policy
        self.policy.model.eval()
        self.network = InferenceModel(policy.model, bf16)
        self.comm_range_m = float(comm_range_m)
        self.max_speed_mps = float(max_speed_mps)
        self.name = name
        self.group_average = bool(group_average)
        self.message_floats = POSITION_FLOATS + message_floats(policy.model.config)
        self._builder: MapBuilder | None = None
        self._channel: ChannelForward | None = None
        self._world_size = 1.0
        self._converged = False

    def reset(self, observation: Observation) -> None:
        field = observation.sensed.field
        spec = MapSpec(self.policy.window_cells, self.policy.model.config.map_size_px,
                       comm_range_m=self.comm_range_m)  # fmt: skip
        self._builder = MapBuilder(spec, field.shape, field.resolution_m)
        self._world_size = float(max(field.size_m))
        self._converged = False
        self._channel = None
        if observation.inbox is not None:
            if self.group_average:
                raise ValueError("group_average runs the network centrally; it cannot run over "
                                 "an imperfect channel (comm.packet_loss, latency, bandwidth)")
            self._channel = ChannelForward(self.network, observation.num_robots,
                                           observation.inbox)  # fmt: skip

    @property
    def converged(self) -> bool:
        return self._converged

    def actions(self, observation: Observation) -> np.ndarray:
        if self._builder is None:
            self.reset(observation)
        assert self._builder is not None
        p = observation.positions_m
        inbox = observation.inbox
        if inbox is None:
            maps = self._builder.build(observation.sensed, p, observation.graph,
                                       centres_m=observation.map_centres_m)  # fmt: skip
            return self.velocities(maps, p, observation.graph, self._world_size)
        if self._channel is None:
            raise ValueError("the run began on the perfect channel and now has an inbox; "
                             "reset the controller with the run's first observation")
        seen = self._channel.neighbour_positions(inbox, p)
        maps = self._builder.build(observation.sensed, p, inbox.heard, seen,
                                   observation.map_centres_m)  # fmt: skip
        positions = torch.from_numpy((p / self._world_size).astype(np.float32))
        normalised = self._channel(inbox, torch.from_numpy(maps), positions)
        return self._commands(self.policy.to_velocity(normalised).double().numpy())

    def velocities(
        self, maps: np.ndarray, positions_m: np.ndarray, graph: Graph, world_size_m: float
    ) -> np.ndarray:
        """Commands (N, 2) in m/s from the robots' maps (N, 4, S, S), measured positions,
        communication graph and the world's side (positions are normalised by it)."""
        edge_index, edge_weight = graph_tensors(graph)
        positions = torch.from_numpy((positions_m / world_size_m).astype(np.float32))
        inputs = (torch.from_numpy(maps), positions, edge_index, edge_weight)
        if self.group_average:
            v = group_averaged_velocities(self.policy, self.network, *inputs)
        else:
            v = self.policy.to_velocity(self.network(*inputs)).double().numpy()
        return self._commands(v)

    def _commands(self, v: np.ndarray) -> np.ndarray:
        u = saturate(v, self.max_speed_mps)
        u = self.policy.stop_slow(u)
        self._converged = bool(np.all(np.linalg.norm(u, axis=1) < 1e-6))
        return u
