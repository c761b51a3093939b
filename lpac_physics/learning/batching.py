"""Samples -> network inputs: collation of many graphs into one (``symmetries`` applied)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lpac_physics.learning.dataset import ExpertData
from lpac_physics.policy.graph_filter import edge_index_of, shift_operator
from lpac_physics.policy.symmetry import symmetry_maps, symmetry_positions, symmetry_velocities


@dataclass
class Batch:
    """B samples as one graph of B N robots.

    Attributes:
      maps: (B N, 4, P, P) float32 CNN maps; None when ``features`` are given instead.
      positions: (B N, 2) positions divided by the world's side.
      edge_index: (2, E); edge_weight: (E,) the shift operator's weights.
      targets: (B N, 2) normalised actions.
      features: (B N, F) cached CNN features of the maps (``learning.feature_cache``), or None.
    """

    maps: torch.Tensor | None
    positions: torch.Tensor
    edge_index: torch.Tensor
    edge_weight: torch.Tensor
    targets: torch.Tensor
    features: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> Batch:
        """The batch on ``device`` (itself where it is already there)."""
        def move(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.to(device, non_blocking=True)

        return Batch(move(self.maps), self.positions.to(device), self.edge_index.to(device),
                     self.edge_weight.to(device), self.targets.to(device),
                     move(self.features))  # fmt: skip


def collate(
    data: ExpertData,
    samples: np.ndarray,
    action_mean: np.ndarray,
    action_std: np.ndarray | tuple[float, float],
    symmetries: np.ndarray | None = None,
    features: torch.Tensor | None = None,
) -> Batch:
    """Stacks ``samples`` as one disconnected graph; applies ``symmetries[b]`` (0..7) if given.

    With ``features`` (B, N, F), the CNN features of the samples' maps under those symmetries,
    no maps are built.
    """
    n = data.num_robots
    pos = torch.from_numpy(data.positions[samples] / data.world_size[samples, None, None])
    act = torch.from_numpy(data.actions[samples])
    maps = None if features is not None else torch.from_numpy(data.maps(samples))
    if symmetries is not None:
        for b, g in enumerate(symmetries):
            if maps is not None:
                maps[b] = symmetry_maps(int(g), maps[b])
            pos[b], act[b] = symmetry_positions(int(g), pos[b]), symmetry_velocities(int(g), act[b])
    edge_index = edge_index_of(data.batch_edges(samples))
    b = len(samples)
    mean = torch.as_tensor(action_mean, dtype=torch.float32)
    targets = (act.reshape(b * n, 2) - mean) / torch.as_tensor(action_std, dtype=torch.float32)
    return Batch(
        maps=None if maps is None else maps.reshape(b * n, *maps.shape[2:]),
        positions=pos.reshape(b * n, 2).float(),
        edge_index=edge_index,
        edge_weight=shift_operator(edge_index, b * n),
        targets=targets.float(),
        features=None if features is None else features.reshape(b * n, -1).float(),
    )
