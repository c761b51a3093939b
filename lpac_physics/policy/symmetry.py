"""The 8 symmetries of the square world and what they do to a sample, to velocities, and to a
policy (``group_averaged_velocities``: an exactly equivariant policy).

``g`` bits: 1 = transpose (swap x and y), 2 = flip x, 4 = flip y (applied in that order).
Coverage is invariant under them, so the ideal policy is equivariant: f(g x) = T_g f(x), with
T_g (``symmetry_matrix``) the 2 x 2 orthogonal matrix acting on velocities.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import torch

from lpac_physics.policy.maps import NEIGHBOUR_X, NEIGHBOUR_Y

if TYPE_CHECKING:
    from lpac_physics.policy.policy_file import Policy

SYMMETRIES = tuple(range(8))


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


def to_original_frame(g: int, velocities: np.ndarray) -> np.ndarray:
    """T_g^-1 applied to (M, 2) velocities given in the frame of symmetry ``g``."""
    return np.asarray(velocities, dtype=np.float64) @ symmetry_matrix(g)


def to_symmetry_frame(g: int, velocities: np.ndarray) -> np.ndarray:
    """T_g applied to (M, 2) velocities (the inverse of ``to_original_frame``)."""
    return np.asarray(velocities, dtype=np.float64) @ symmetry_matrix(g).T


def group_average(outputs: np.ndarray) -> np.ndarray:
    """(M, 2) e = (1/8) sum_g T_g^-1 outputs[g], from (8, M, 2) velocities each in the frame of
    its symmetry g (as ``symmetric_outputs`` gives them)."""
    return np.mean([to_original_frame(g, outputs[g]) for g in SYMMETRIES], axis=0)


def group_averaged_velocities(
    policy: Policy,
    network: Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor],
    maps: torch.Tensor,
    positions: torch.Tensor,
    edge_index: torch.Tensor,
    edge_weight: torch.Tensor,
) -> np.ndarray:
    """(N, 2) e(x) = (1/8) sum_g T_g^-1 f(g x) in m/s: the policy's velocities averaged over the
    8 symmetries, an exactly equivariant policy (its constant part b averages to 0).

    ``network`` is ``policy.model`` or its ``InferenceModel`` (same arguments); inputs as the
    controller builds them (maps (N, 4, S, S), positions normalised to [0, 1]). One batched pass
    of 8 copies of the team, so 8 x the cost of f; the graph is the same in every copy, as the
    symmetries keep distances."""
    n = maps.shape[0]
    zero = torch.zeros(n, 2, dtype=positions.dtype)
    copies = [apply_symmetry(g, maps, positions, zero)[:2] for g in SYMMETRIES]
    with torch.inference_mode():
        out = network(
            torch.cat([m for m, _ in copies]),
            torch.cat([q for _, q in copies]).float(),
            torch.cat([edge_index + k * n for k in range(len(SYMMETRIES))], dim=1),
            edge_weight.repeat(len(SYMMETRIES)),
        )
    return group_average(policy.to_velocity(out).double().numpy().reshape(len(SYMMETRIES), n, 2))
