"""The LPAC network: CNN (perception) -> graph filters (communication) -> MLP (action).

For robot i with maps M_i (C x S x S) and position p_i in a world of side W:
  x_i^0 = [CNN(M_i), p_i / W + o]                  (34 = 32 + 2 by default; o = position_offset)
  X^l   = ReLU(sum_{k=0..K} S^k X^{l-1} H_lk + b_l),  l = 1..L   (TAGConv, width 256)
  u_i   = Linear(MLP(x_i^L))                        (normalised velocity, 2)
S = D^-1/2 A D^-1/2 of the communication graph (``shift_operator``), given to each
``torch_geometric.nn.TAGConv`` as edge weights with its own normalisation off, so the shift
operator is chosen here and is the one the distributed form exchanges. The action head is the
reference implementation's: ``torch_geometric.nn.MLP([256, 32, 32])`` (Linear, BatchNorm, ReLU,
then a plain Linear) and ``Linear(32, 2)``; files of the first format have ``head = "relu"``
(Linear and ReLU per hidden layer, no BatchNorm). Shapes are flat over robots of any number of
graphs: a batch of B graphs is one graph of sum N_b nodes with offset edges.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections import OrderedDict
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn
from torch_geometric.nn import MLP, TAGConv

from lpac_physics.policy.maps import MapSpec

HEADS = ("reference", "relu")
# The reference implementation's position input, (p + W/2) / W: p / W plus this.
REFERENCE_POSITION_OFFSET = 0.5


MAX_PARAMETERS = 100_000_000  # 400 MB of float32 weights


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
      mlp_hidden: hidden widths of the action MLP, then Linear -> 2.
      head: "reference": ``torch_geometric.nn.MLP([gnn_width, *mlp_hidden])`` (BatchNorm and
        ReLU between its layers, none after the last), then Linear -> 2; "relu": Linear and
        ReLU per hidden width, then Linear -> 2 (the first policy files).
      position_offset: added to the normalised position p / W (in [0, 1]) before the GNN;
        0.5 is the reference's (p + W/2) / W, 0 the first policy files'.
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
    head: Literal["reference", "relu"] = "reference"
    position_offset: float = REFERENCE_POSITION_OFFSET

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
        if self.head not in HEADS:
            raise ValueError(f"LPACConfig.head must be one of {HEADS}, got {self.head!r}")
        object.__setattr__(self, "mlp_hidden", tuple(int(h) for h in self.mlp_hidden))
        if self.head == "reference" and not self.mlp_hidden:
            raise ValueError("the reference head needs at least one hidden width (mlp_hidden)")
        object.__setattr__(self, "position_offset", float(self.position_offset))
        if self.parameter_count > MAX_PARAMETERS:
            raise ValueError(
                f"LPACConfig: {self.parameter_count:,} parameters, more than {MAX_PARAMETERS:,} "
                "(the paper's LPAC-K3 has 1.8 M); a network this size does not fit a run"
            )

    @property
    def parameter_count(self) -> int:
        """Trainable parameters of ``LPAC(self)``, counted from the architecture alone (so a
        policy file's is checked before anything is allocated)."""
        k, c = self.cnn_kernel, self.cnn_channels
        reduced = self.map_size_px - self.cnn_layers * (k - 1)
        cnn = sum(k * k * cin * c + c + 2 * c
                  for cin in [self.in_channels] + [c] * (self.cnn_layers - 1))  # fmt: skip
        cnn += reduced * reduced * c * self.cnn_features + self.cnn_features
        widths = [self.gnn_input] + [self.gnn_width] * self.gnn_layers
        gnn = sum((self.hops + 1) * a * b + b for a, b in itertools.pairwise(widths))
        hidden = [self.gnn_width, *self.mlp_hidden]
        head = sum(a * b + b for a, b in itertools.pairwise(hidden))
        if self.head == "reference":  # BatchNorm between the MLP's layers
            head += sum(2 * b for b in self.mlp_hidden[:-1])
        return cnn + gnn + head + hidden[-1] * 2 + 2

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


def action_head(config: LPACConfig) -> nn.Sequential:
    """The MLP from the last graph filter's output to the 2 normalised velocity components."""
    if config.head == "reference":
        return nn.Sequential(OrderedDict(
            hidden=MLP([config.gnn_width, *config.mlp_hidden]),
            output=nn.Linear(config.mlp_hidden[-1], 2),
        ))  # fmt: skip
    layers: list[nn.Module] = []
    width = config.gnn_width
    for hidden in config.mlp_hidden:
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    return nn.Sequential(*layers, nn.Linear(width, 2))


class LPAC(nn.Module):
    """The whole policy network; ``forward`` returns normalised actions (N, 2).

    ``gnn`` holds ``TAGConv`` layers without normalisation: the caller gives S's weights
    (``shift_operator``), as ``forward``'s ``edge_weight``.
    """

    def __init__(self, config: LPACConfig | None = None) -> None:
        super().__init__()
        self.config = config or LPACConfig()
        c = self.config
        self.cnn = PerceptionCNN(c)
        widths = [c.gnn_input] + [c.gnn_width] * c.gnn_layers
        self.gnn = nn.ModuleList(
            TAGConv(a, b, K=c.hops, normalize=False) for a, b in itertools.pairwise(widths)
        )
        self.mlp = action_head(c)

    def select_channels(self, maps: torch.Tensor) -> torch.Tensor:
        """The channels this architecture reads from full 4-channel maps."""
        return maps if self.config.neighbour_maps else maps[:, :2]

    def gnn_positions(self, positions: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """(N, 2) positions p / W as the GNN reads them (``position_offset`` added)."""
        return positions.to(dtype) + self.config.position_offset

    def node_features(self, maps: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """x^0: CNN features of (N, 4, S, S) maps, with (N, 2) positions p / W appended."""
        return self.with_positions(self.cnn(self.select_channels(maps)), positions)

    def with_positions(self, features: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """x^0 from (N, F) CNN features (computed now or cached) and (N, 2) positions p / W."""
        if not self.config.positions:
            return features
        return torch.cat([features, self.gnn_positions(positions, features.dtype)], 1)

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
            x = torch.relu(layer(x, edge_index, edge_weight.to(x.dtype)))
        return self.mlp(x)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
