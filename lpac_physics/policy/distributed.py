"""The LPAC network executed the way robots would run it: each robot computes its own CNN
features and action, and the graph filters are rounds of message exchange with its neighbours.

Per layer l and hop k = 1..K, robot i broadcasts m_i = d_i^-1/2 (y_i)_{l,k-1} and forms
(y_i)_{lk} = d_i^-1/2 sum_{j in N(i)} m_j = sum_j s_ij (y_j)_{l,k-1}, with (y_i)_{l0} = (x_i)_{l-1}
(the paper's Eq. for the aggregated message; pre-scaling by d^-1/2 means no robot needs its
neighbours' degrees). Robot i then combines (z_i)_l = sum_k (y_i)_{lk} H_lk itself. The test
suite checks this equals the batched forward pass. ``distributed_forward`` is the plain form, one
robot at a time; ``ChannelForward`` the batched one over a lossy, delayed channel
(``comm.channel``), each robot using the last messages it received.

Message size: robot i sends (y_i)_{lk} for k = 0..K-1 and l = 1..L, i.e. sum_l K * F_{l-1}
floats per control step, F_0 the GNN input (34) and F_l the width (256). For L = 5, K = 3 that
is 3 * 34 + 12 * 256 = 3174 floats. The paper counts 14 * 256 + 34 = 3618, i.e. it sizes
(y_i)_{11} and (y_i)_{12} as 256-wide; under its own recursion they are S X_0, 34 wide.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch_geometric.nn import TAGConv

from lpac_physics.comm.channel import Inbox, MessageLog
from lpac_physics.comm.graph import Graph
from lpac_physics.policy.inference import InferenceModel
from lpac_physics.policy.model import LPAC, LPACConfig


def message_floats(config: LPACConfig) -> int:
    """Floats one robot broadcasts per control step: sum over layers of K * F_{l-1}."""
    widths = [config.gnn_input] + [config.gnn_width] * (config.gnn_layers - 1)
    return sum(config.hops * w for w in widths)


@dataclass
class RobotNode:
    """One robot's side of the protocol: its neighbours and what it has sent."""

    index: int
    neighbours: np.ndarray
    floats_sent: int = 0
    outbox: torch.Tensor | None = field(default=None, repr=False)

    @property
    def scale(self) -> float:
        return 1.0 / np.sqrt(len(self.neighbours)) if len(self.neighbours) else 0.0

    def broadcast(self, y: torch.Tensor) -> None:
        self.outbox = self.scale * y
        self.floats_sent += y.numel()

    def aggregate(self, nodes: list[RobotNode], like: torch.Tensor) -> torch.Tensor:
        total = torch.zeros_like(like)
        for j in self.neighbours:
            message = nodes[j].outbox
            assert message is not None, "a neighbour has not broadcast this round"
            total = total + message
        return self.scale * total


def combine(layer: TAGConv, shifted: list[torch.Tensor]) -> torch.Tensor:
    """One robot's output of a graph filter, sum_k shifted[k] H_k + b, from shifted[k] = S^k X
    (its own (y_i)_k), with the layer's weights."""
    out = sum(lin(y) for lin, y in zip(layer.lins, shifted, strict=True))
    return out if layer.bias is None else out + layer.bias


def distributed_forward(
    model: LPAC, maps: torch.Tensor, positions: torch.Tensor, graph: Graph
) -> tuple[torch.Tensor, list[RobotNode]]:
    """Actions (N, 2) computed robot by robot; also the nodes (with ``floats_sent``).

    ``maps`` (N, 4, P, P) and ``positions`` (N, 2, normalised) are each robot's own inputs; a
    robot reads nothing of another robot but its broadcast messages.
    """
    model.eval()
    n = graph.num_nodes
    nodes = [RobotNode(i, graph.neighbours(i)) for i in range(n)]
    with torch.inference_mode():
        x = [model.node_features(maps[i : i + 1], positions[i : i + 1])[0] for i in range(n)]
        for layer in model.gnn:
            shifted = [[x[i]] for i in range(n)]
            for _ in range(layer.K):
                for i in range(n):  # round 1: everyone broadcasts
                    nodes[i].broadcast(shifted[i][-1])
                for i in range(n):  # round 2: everyone aggregates what it received
                    shifted[i].append(nodes[i].aggregate(nodes, shifted[i][-1]))
            x = [torch.relu(combine(layer, shifted[i])) for i in range(n)]
        actions = torch.stack([model.mlp(x[i][None])[0] for i in range(n)])
    return actions, nodes


def message_layout(config: LPACConfig) -> list[slice]:
    """Where each hop's message lies in a robot's broadcast: after its position (2 floats), for
    every layer l and hop k = 0..K-1 the F_{l-1} floats of d^-1/2 (y)_{lk}."""
    widths = [config.gnn_input] + [config.gnn_width] * (config.gnn_layers - 1)
    slices, start = [], POSITION_FLOATS
    for width in widths:
        for _ in range(config.hops):
            slices.append(slice(start, start + width))
            start += width
    return slices


# A robot's broadcast starts with its position: its neighbours draw it in their neighbour maps.
POSITION_FLOATS = 2


class ChannelForward:
    """The network executed robot by robot over an imperfect channel, batched over robots.

    Every robot computes its own CNN features and MLP; for each graph-filter hop it broadcasts
    d_i^-1/2 (y_i)_{lk} (``d_i``: the number of robots it hears this step, at least 1) and
    aggregates (y_i)_{l,k+1} = d_i^-1/2 sum_j m_j over the messages it holds (``Inbox``), each
    the one its sender sent at ``inbox.sent_step``: this step's when it arrived at once, else an
    older one (``MessageLog``). Its neighbour maps draw each neighbour where its held message
    put it.
    With every message from this step this is the centralised forward pass (tested).

    Args:
      network: the inference copy of the policy's model.
      num_robots: N.
      first: the run's first inbox (sizes the log of past messages).
    """

    def __init__(self, network: InferenceModel, num_robots: int, first: Inbox) -> None:
        self.network = network
        config = network.model.config
        self.layout = message_layout(config)
        width = POSITION_FLOATS + message_floats(config)
        self.log = MessageLog.for_inbox(first, num_robots, width, np.float32)
        # positions kept exact (float64), so the neighbour maps match the centralised ones
        self.positions = MessageLog.for_inbox(first, num_robots, POSITION_FLOATS)

    def neighbour_positions(self, inbox: Inbox, positions_m: np.ndarray) -> np.ndarray:
        """Logs every robot's position for this step; (E, 2) where each held message puts its
        sender (aligned with ``inbox.senders``)."""
        self.positions.write(inbox.step, positions_m)
        return self.positions.read(inbox)

    def __call__(self, inbox: Inbox, maps: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """Normalised actions (N, 2) from each robot's maps (N, 4, S, S) and normalised
        positions (N, 2); call ``neighbour_positions`` first for the step's maps."""
        net = self.network
        receivers = torch.from_numpy(inbox.receivers)
        degree = torch.from_numpy(inbox.heard.degrees()).float()
        # d^-1/2, a robot that hears nobody taking d = 1 (as ``shift_operator`` does): what it
        # sends is then its own features, not zeros, to those that hear it
        scale = degree.clamp(min=1).rsqrt()[:, None]
        hops = iter(self.layout)
        with torch.inference_mode():
            x = net.node_features(maps, positions)
            for weight, bias in net.stacked:
                powers = [x]
                for _ in range(net.model.config.hops):
                    columns = next(hops)
                    self.log.write(inbox.step, (scale * powers[-1]).numpy(), columns)
                    held = torch.from_numpy(self.log.read(inbox, columns))
                    total = torch.zeros_like(powers[-1])
                    total.index_add_(0, receivers, held)
                    powers.append(scale * total)
                x = torch.cat(powers, dim=1) @ weight
                x = torch.relu(x if bias is None else x + bias)
            return net.model.mlp(x)
