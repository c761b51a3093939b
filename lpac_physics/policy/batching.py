"""Samples -> network inputs: collation of many graphs into one, and the square's symmetries."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lpac_physics.policy.dataset import ExpertData
from lpac_physics.policy.graph_filter import shift_operator
from lpac_physics.policy.maps import NEIGHBOUR_X, NEIGHBOUR_Y


def edge_index_of(pairs: np.ndarray) -> torch.Tensor:
    """(2, E) (source j, destination i) from directed (i, j) pairs."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return torch.from_numpy(np.stack([pairs[:, 1], pairs[:, 0]]))


@dataclass
class Batch:
    """B samples as one graph of B N robots.

    Attributes:
      maps: (B N, 4, P, P) float32 CNN maps; None when ``features`` are given instead.
      positions: (B N, 2) positions divided by the world's side.
      edge_index: (2, E); edge_weight: (E,) the shift operator's weights.
      targets: (B N, 2) normalised actions.
      features: (B N, F) cached CNN features of the maps (``policy.feature_cache``), or None.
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


def symmetry_matrix(g: int) -> np.ndarray:
    """T_g: the (2, 2) orthogonal matrix by which symmetry ``g`` (see ``apply_symmetry``) acts on
    velocities, v -> T_g v; T_g^-1 = T_g^T."""
    if not 0 <= g < 8:
        raise ValueError(f"symmetry index must be in 0..7, got {g}")
    t = np.eye(2)
    if g & 1:
        t = t[[1, 0]]
    for axis, bit in ((0, 2), (1, 4)):
        if g & bit:
            t[axis] = -t[axis]
    return t


def apply_symmetry(
    g: int, maps: torch.Tensor, positions: torch.Tensor, actions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One of the 8 symmetries of the square world applied to a whole sample (all robots).

    ``g`` bits: 1 = transpose (swap x and y), 2 = flip x, 4 = flip y (applied in that order).
    Coverage is invariant under them, so they multiply the data eightfold. Maps (N, 4, P, P) are
    indexed [x, y]; positions are normalised to [0, 1]; actions are velocities. Distances are
    kept, so the communication graph is the same.
    """
    return symmetry_maps(g, maps), symmetry_positions(g, positions), symmetry_velocities(g, actions)


def symmetry_velocities(g: int, velocities: torch.Tensor) -> torch.Tensor:
    """(N, 2) velocities (rows) under symmetry ``g``: v -> T_g v (entries 0 and +-1: exact)."""
    return velocities @ torch.as_tensor(symmetry_matrix(g).T, dtype=velocities.dtype)


def symmetry_positions(g: int, positions: torch.Tensor) -> torch.Tensor:
    """(N, 2) positions normalised to [0, 1] under symmetry ``g``."""
    positions = positions.clone()
    if g & 1:
        positions = positions[:, [1, 0]]
    for axis, bit in ((0, 2), (1, 4)):
        if g & bit:
            positions[:, axis] = 1.0 - positions[:, axis]
    return positions


def symmetry_maps(g: int, maps: torch.Tensor) -> torch.Tensor:
    """(N, 4, P, P) CNN maps under symmetry ``g``: the grid transposed and flipped, and the
    neighbour channels' components swapped and negated with it."""
    maps = maps.clone()
    if g & 1:
        maps = maps.transpose(2, 3)[:, [0, 1, NEIGHBOUR_Y, NEIGHBOUR_X]]
    for axis, bit in ((0, 2), (1, 4)):
        if g & bit:
            maps = maps.flip(2 + axis)
            maps[:, NEIGHBOUR_X + axis] = -maps[:, NEIGHBOUR_X + axis]
    return maps.contiguous()
