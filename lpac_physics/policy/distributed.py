"""The LPAC network executed the way robots would run it: each robot computes its own CNN
features and action, and the graph filters are rounds of message exchange with its neighbours.

Per layer l and hop k = 1..K, robot i broadcasts m_i = d_i^-1/2 (y_i)_{l,k-1} and forms
(y_i)_{lk} = d_i^-1/2 sum_{j in N(i)} m_j = sum_j s_ij (y_j)_{l,k-1}, with (y_i)_{l0} = (x_i)_{l-1}
(the paper's Eq. for the aggregated message; pre-scaling by d^-1/2 means no robot needs its
neighbours' degrees). Robot i then combines (z_i)_l = sum_k (y_i)_{lk} H_lk itself. The test
suite checks this equals the batched forward pass.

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

from lpac_physics.comm.graph import Graph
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
