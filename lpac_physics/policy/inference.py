"""A fast CPU copy of a trained network for control: BatchNorm folded into the convolutions and,
where the CPU has native bfloat16 (AVX512-BF16 / AMX), the CNN run in bfloat16, channels-last.
The graph filters and the MLP stay float32; each filter is one matmul of the stacked powers
[X, SX, ..., S^K X] with the stacked H_k, S dense for swarms of up to 256 robots. The tests
bound its difference to the plain model.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from lpac_physics.policy.model import LPAC


def fold_batch_norm(sequential: nn.Sequential) -> nn.Sequential:
    """A copy with every Conv2d -> BatchNorm2d (eval statistics) pair merged into one Conv2d:
    w' = w g / sqrt(v + eps), b' = (b - m) g / sqrt(v + eps) + beta."""
    layers: list[nn.Module] = []
    modules = list(sequential)
    i = 0
    while i < len(modules):
        layer = modules[i]
        nxt = modules[i + 1] if i + 1 < len(modules) else None
        if isinstance(layer, nn.Conv2d) and isinstance(nxt, nn.BatchNorm2d):
            assert nxt.running_var is not None and nxt.running_mean is not None
            scale = nxt.weight.detach() / torch.sqrt(nxt.running_var + nxt.eps)
            conv = copy.deepcopy(layer)
            with torch.no_grad():
                conv.weight.mul_(scale[:, None, None, None])
                bias = layer.bias.detach() if layer.bias is not None else torch.zeros_like(scale)
                conv.bias = nn.Parameter((bias - nxt.running_mean) * scale + nxt.bias.detach())
            layers.append(conv)
            i += 2
        else:
            layers.append(copy.deepcopy(layer))
            i += 1
    return nn.Sequential(*layers)


def cpu_has_fast_bf16() -> bool:
    mkldnn = torch.backends.mkldnn.is_available()
    return bool(mkldnn and torch.ops.mkldnn._is_mkldnn_bf16_supported())


# Up to this many robots S is applied as a dense matrix (faster than gathers at swarm sizes).
DENSE_SHIFT_MAX_NODES = 256


class InferenceModel:
    """Callable like ``LPAC.forward`` (inference only).

    Args:
      model: the trained network (not modified).
      bf16: run the CNN in bfloat16; None = when the CPU supports it natively.
    """

    def __init__(self, model: LPAC, bf16: bool | None = None) -> None:
        self.model = copy.deepcopy(model).eval()
        self.bf16 = cpu_has_fast_bf16() if bf16 is None else bool(bf16)
        cnn = nn.Sequential(fold_batch_norm(self.model.cnn.features), self.model.cnn.head)
        self.dtype = torch.bfloat16 if self.bf16 else torch.float32
        self.cnn = cnn.to(self.dtype).to(memory_format=torch.channels_last)
        # Each graph filter as one matmul: [X, SX, ..., S^K X] (N, (K+1) F) @ stacked H_k.
        self.stacked = [
            (torch.cat([lin.weight.detach().T for lin in layer.lins]).contiguous(),
             None if layer.bias is None else layer.bias.detach())
            for layer in self.model.gnn
        ]  # fmt: skip

    def __repr__(self) -> str:
        return f"InferenceModel(bf16={self.bf16}, config={self.model.config})"

    def node_features(self, maps: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """(N, F_0) float32 GNN inputs: each robot's CNN features of its own maps (N, C, S, S),
        and its normalised position (N, 2) where the model takes it."""
        m = self.model
        with torch.inference_mode():
            x = self.cnn(
                m.select_channels(maps).to(self.dtype).contiguous(memory_format=torch.channels_last)
            ).float()
            if m.config.positions:
                x = torch.cat([x, m.gnn_positions(positions, torch.float32)], dim=1)
        return x

    def __call__(
        self,
        maps: torch.Tensor,
        positions: torch.Tensor,
        edge_index: torch.Tensor,
        edge_weight: torch.Tensor,
    ) -> torch.Tensor:
        m = self.model
        with torch.inference_mode():
            x = self.node_features(maps, positions)
            n = x.shape[0]
            if n > DENSE_SHIFT_MAX_NODES:
                return m.act(x, edge_index, edge_weight)
            shift = torch.zeros(n, n)
            shift.index_put_((edge_index[1], edge_index[0]), edge_weight.float(), accumulate=True)
            for weight, bias in self.stacked:
                powers = [x]
                for _ in range(m.config.hops):
                    powers.append(shift @ powers[-1])
                x = torch.cat(powers, dim=1) @ weight
                x = torch.relu(x if bias is None else x + bias)
            return m.mlp(x)
