"""The shift operator of the graph filters: S = D^-1/2 A D^-1/2 of the communication graph.

The network's graph filters are ``torch_geometric.nn.TAGConv`` layers built with
``normalize=False``, so that S is chosen here, once, and given to them as edge weights: the
batched forward, the fast inference copy and the distributed form (``policy.distributed``)
all exchange exactly these weights. TAGConv's own normalisation (``gcn_norm`` without self
loops on unit weights), which the reference implementation uses, gives the same S.
"""

from __future__ import annotations

import numpy as np
import torch


def shift_operator(edge_index: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Edge weights of S = D^-1/2 A D^-1/2 (symmetric normalised adjacency, no self loops).

    Args:
      edge_index: (2, E) int64, directed edges (src j, dst i), both directions of each link.
      num_nodes: N.
    Returns:
      (E,) weights s_ij = 1 / sqrt(d_i d_j). An isolated robot has no edges, so its row of S is 0.
    """
    deg = torch.zeros(num_nodes, dtype=torch.float32, device=edge_index.device)
    deg.index_add_(0, edge_index[1], torch.ones(edge_index.shape[1], device=edge_index.device))
    inv_sqrt = deg.clamp(min=1.0).rsqrt()
    return inv_sqrt[edge_index[0]] * inv_sqrt[edge_index[1]]


def edge_index_of(pairs: np.ndarray) -> torch.Tensor:
    """(2, E) (source j, destination i) from directed (i, j) pairs."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return torch.from_numpy(np.stack([pairs[:, 1], pairs[:, 0]]))
