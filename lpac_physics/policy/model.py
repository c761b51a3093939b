"""The LPAC network: CNN (perception) -> graph filters (communication) -> MLP (action).

For robot i with maps M_i (C x S x S) and position p_i in a world of side W:
  x_i^0 = [CNN(M_i), p_i / W]                      (34 = 32 + 2 by default)
  X^l   = ReLU(sum_{k=0..K} S^k X^{l-1} H_lk + b_l),  l = 1..L   (GraphFilter, width 256)
  u_i   = MLP(x_i^L)                                (normalised velocity, 2)
S = D^-1/2 A D^-1/2 of the communication graph (``shift_operator``). Shapes are flat over robots
of any number of graphs: a batch of B graphs is one graph of sum N_b nodes with offset edges.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import torch
from torch import nn

from lpac_physics.policy.graph_filter import GraphFilter
from lpac_physics.policy.maps import MapSpec


@dataclass(frozen=True)
class LPACConfig:
    """Architecture of the LPAC network (defaults: the paper's LPAC-K3, 1.8 M parameters).

    Attributes:
      map_size_px: side S of the CNN input maps.
      neighbour_maps: use the two neighbour channels (False: the paper's ablation, 2 channels).
      positions: append the normalised position to the CNN features (False: ablation).
      cnn_channels, cnn_layers, cnn_kernel: [Conv k x k (no padding), BatchNorm, LeakyReLU] x n.
      cnn_features: output of the CNN's final Linear.
      gnn_layers (L), hops (K), gnn_width: the graph filters.
      mlp_hidden: hidden widths of the action MLP (ReLU), then Linear -> 2.
    """

    map_size_px: int = MapSpec.size_px
    neighbour_maps: bool = True
    positions: bool = True
    cnn_channels: int = 32
    cnn_layers: int = 3
    cnn_kernel: int = 3
    cnn_features: int = 32
    gnn_layers: int = 5
    hops: int = 3
    gnn_width: int = 256
    mlp_hidden: tuple[int, ...] = (32, 32)

    def __post_init__(self) -> None:
        reduced = self.map_size_px - self.cnn_layers * (self.cnn_kernel - 1)
        if reduced < 1:
            raise ValueError(
                f"{self.cnn_layers} unpadded {self.cnn_kernel}x{self.cnn_kernel} convolutions "
                f"leave nothing of a {self.map_size_px}px map; use fewer layers or bigger maps"
            )
        for name in ("cnn_channels", "cnn_layers", "cnn_features", "gnn_layers", "gnn_width"):
            if getattr(self, name) < 1:
                raise ValueError(f"LPACConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.hops < 0:
            raise ValueError(f"LPACConfig.hops must be >= 0, got {self.hops}")
        object.__setattr__(self, "mlp_hidden", tuple(int(h) for h in self.mlp_hidden))

    @property
    def in_channels(self) -> int:
        return 4 if self.neighbour_maps else 2

    @property
    def gnn_input(self) -> int:
        return self.cnn_features + (2 if self.positions else 0)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["mlp_hidden"] = list(self.mlp_hidden)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> LPACConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown LPAC architecture keys {unknown}; known: {sorted(names)}")
        return cls(**data)


class PerceptionCNN(nn.Module):
    """(N, C, S, S) maps -> (N, F) features."""

    def __init__(self, config: LPACConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = config.in_channels
        for _ in range(config.cnn_layers):
            layers += [
                nn.Conv2d(channels, config.cnn_channels, config.cnn_kernel),
                nn.BatchNorm2d(config.cnn_channels),
                nn.LeakyReLU(),
            ]
            channels = config.cnn_channels
        side = config.map_size_px - config.cnn_layers * (config.cnn_kernel - 1)
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(channels * side * side, config.cnn_features), nn.LeakyReLU()
        )

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(maps))


class LPAC(nn.Module):
    """The whole policy network; ``forward`` returns normalised actions (N, 2)."""

    def __init__(self, config: LPACConfig | None = None) -> None:
        super().__init__()
        self.config = config or LPACConfig()
        c = self.config
        self.cnn = PerceptionCNN(c)
        widths = [c.gnn_input] + [c.gnn_width] * c.gnn_layers
        self.gnn = nn.ModuleList(
            GraphFilter(a, b, c.hops) for a, b in itertools.pairwise(widths)
        )
        mlp: list[nn.Module] = []
        width = c.gnn_width
        for hidden in c.mlp_hidden:
            mlp += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        mlp.append(nn.Linear(width, 2))
        self.mlp = nn.Sequential(*mlp)

    def select_channels(self, maps: torch.Tensor) -> torch.Tensor:
        """The channels this architecture reads from full 4-channel maps."""
        return maps if self.config.neighbour_maps else maps[:, :2]

    def node_features(self, maps: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """x^0: CNN features of (N, 4, S, S) maps, with (N, 2) normalised positions appended."""
        features = self.cnn(self.select_channels(maps))
        if self.config.positions:
            features = torch.cat([features, positions.to(features.dtype)], dim=1)
        return features

    def forward(
        self,
        maps: torch.Tensor,
        positions: torch.Tensor,
        edge_index: torch.Tensor,
        edge_weight: torch.Tensor,
    ) -> torch.Tensor:
        return self.act(self.node_features(maps, positions), edge_index, edge_weight)

    def act(
        self, x: torch.Tensor, edge_index: torch.Tensor, edge_weight: torch.Tensor
    ) -> torch.Tensor:
        """Graph filters and MLP on given node features x^0 (N, F_0)."""
        for layer in self.gnn:
            x = torch.relu(layer(x, edge_index, edge_weight))
        return self.mlp(x)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
