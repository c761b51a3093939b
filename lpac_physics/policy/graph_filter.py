"""Graph convolution filter on the communication graph, and its shift operator."""

from __future__ import annotations

import torch
from torch import nn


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


def propagate(x: torch.Tensor, edge_index: torch.Tensor, edge_weight: torch.Tensor) -> torch.Tensor:
    """S x: out_i = sum over edges (j -> i) of s_ij x_j; x (N, F)."""
    out = torch.zeros_like(x)
    return out.index_add_(0, edge_index[1], x[edge_index[0]] * edge_weight[:, None].to(x.dtype))


class GraphFilter(nn.Module):
    r"""A polynomial graph filter of order K (as TAGConv, with the shift operator given):

    .. math::
        Z = \sum_{k=0}^{K} S^k X H_k + b

    Args:
      in_features: F_in.
      out_features: F_out.
      hops: K (>= 0); K + 1 weight matrices H_k of shape (F_in, F_out).
      bias: learn b (F_out,).

    Shapes: x (N, F_in), edge_index (2, E), edge_weight (E,) -> (N, F_out). S is applied to X
    (not to X H_k), so a distributed robot exchanges K vectors of F_in floats per layer. The
    weights of S are the caller's choice (see ``shift_operator``); no normalisation is added here.
    """

    def __init__(self, in_features: int, out_features: int, hops: int, bias: bool = True) -> None:
        super().__init__()
        if hops < 0:
            raise ValueError(f"hops must be >= 0, got {hops}")
        self.in_features = in_features
        self.out_features = out_features
        self.hops = hops
        self.lins = nn.ModuleList(
            nn.Linear(in_features, out_features, bias=False) for _ in range(hops + 1)
        )
        self.bias = nn.Parameter(torch.empty(out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for lin in self.lins:
            lin.reset_parameters()
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def combine(self, shifted: list[torch.Tensor]) -> torch.Tensor:
        """sum_k shifted[k] H_k + b, given shifted[k] = S^k X (used by the distributed form)."""
        out = self.lins[0](shifted[0])
        for lin, y in zip(self.lins[1:], shifted[1:], strict=True):
            out = out + lin(y)
        return out if self.bias is None else out + self.bias

    def forward(
        self, x: torch.Tensor, edge_index: torch.Tensor, edge_weight: torch.Tensor
    ) -> torch.Tensor:
        shifted = [x]
        for _ in range(self.hops):
            shifted.append(propagate(shifted[-1], edge_index, edge_weight))
        return self.combine(shifted)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.in_features}, {self.out_features}, "
            f"hops={self.hops}, bias={self.bias is not None})"
        )
