"""Weights to and from CoverageControl, the paper's reference implementation.

CoverageControl's ``LPAC`` module has the same layers as ``policy.model.LPAC`` with the
"reference" head; a ``state_dict`` of it maps onto ours tensor by tensor, with these input
conventions, read from its source:

- **Channels.** Its maps are [local importance, neighbour x, neighbour y, obstacle (1 outside
  the world)]; ours are [importance, boundary, neighbour x, neighbour y] (``policy.maps``). The
  first convolution's input channels are permuted (``OURS_FROM_REFERENCE``). With 2 channels
  (its maps without communication) both orders are [importance, boundary].
- **Positions.** Its GNN reads (p + W/2) / W, i.e. our p / W plus 0.5: an imported network
  has ``position_offset = 0.5`` (``REFERENCE_POSITION_OFFSET``), as our default architecture.
- **Actions.** Its ``forward`` returns normalised actions; its buffers ``actions_mean`` and
  ``actions_std`` (per axis) undo that, and become the policy's ``action_mean`` and
  ``action_std``.
- **Graph.** It calls TAGConv with the default normalisation and no edge weights: the same S
  as ours (``policy.graph_filter``).

The architecture (layers, widths, hops, kernel, map size) is read from the tensors' shapes.
Map geometry that the weights do not hold (the local window's side in cells) is the caller's.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import torch

from lpac_physics.policy.maps import MapSpec
from lpac_physics.policy.model import LPAC, REFERENCE_POSITION_OFFSET, LPACConfig
from lpac_physics.policy.policy_file import Policy, PolicyFileError

# our channel c is the reference's channel OURS_FROM_REFERENCE[c] (4-channel maps)
OURS_FROM_REFERENCE = (0, 3, 1, 2)
BUFFERS = ("actions_mean", "actions_std")
COMPILED_PREFIX = "_orig_mod."  # torch.compile's wrapper, as in state_dicts of compiled models


def reference_key(key: str) -> str:
    """The reference's name of one of our state_dict keys."""
    if m := re.fullmatch(r"cnn\.features\.(\d+)\.(.+)", key):
        layer, kind = divmod(int(m[1]), 3)  # [Conv, BatchNorm, LeakyReLU] per layer
        return f"cnn_backbone.{('conv', 'batch_norm')[kind]}{layer}.{m[2]}"
    if m := re.fullmatch(r"cnn\.head\.1\.(.+)", key):
        return f"cnn_backbone.linear_1.{m[1]}"
    if m := re.fullmatch(r"gnn\.(\d+)\.(.+)", key):
        return f"gnn_backbone.graph_conv_{m[1]}.{m[2]}"
    if m := re.fullmatch(r"mlp\.hidden\.(.+)", key):
        return f"gnn_mlp.{m[1]}"
    if m := re.fullmatch(r"mlp\.output\.(.+)", key):
        return f"output_linear.{m[1]}"
    raise KeyError(f"no CoverageControl name for {key!r}")


def _need(state: dict[str, torch.Tensor], key: str, source: str) -> torch.Tensor:
    if key not in state:
        raise PolicyFileError(
            f"{source} is not a CoverageControl LPAC state_dict: it has no {key!r} "
            f"(first keys: {sorted(state)[:3]})"
        )
    return state[key]


def _count(state: dict[str, torch.Tensor], pattern: str) -> int:
    return len({m[1] for k in state if (m := re.fullmatch(pattern, k))})


def architecture_of(state: dict[str, torch.Tensor], source: str = "the state_dict") -> LPACConfig:
    """The architecture a CoverageControl LPAC state_dict holds, read from its shapes."""
    conv0 = _need(state, "cnn_backbone.conv0.weight", source)
    linear = _need(state, "cnn_backbone.linear_1.weight", source)
    gnn0 = _need(state, "gnn_backbone.graph_conv_0.lins.0.weight", source)
    _need(state, "output_linear.weight", source)
    channels, in_channels, kernel = conv0.shape[0], conv0.shape[1], conv0.shape[2]
    if in_channels not in (2, 4):
        raise PolicyFileError(
            f"{source}: cnn_backbone.conv0.weight has {in_channels} input channels; "
            "CoverageControl's LPAC reads 4 (or 2 without communication maps)"
        )
    cnn_layers = _count(state, r"cnn_backbone\.conv(\d+)\.weight")
    side = math.isqrt(linear.shape[1] // channels)
    mlp_layers = _count(state, r"gnn_mlp\.lins\.(\d+)\.weight")
    features = linear.shape[0]
    if gnn0.shape[1] != features + 2:
        raise PolicyFileError(
            f"{source}: gnn_backbone.graph_conv_0 reads {gnn0.shape[1]} features, not the CNN's "
            f"{features} plus a position (2)"
        )
    return LPACConfig(
        map_size_px=side + cnn_layers * (kernel - 1),
        neighbour_maps=in_channels == 4,
        positions=True,
        cnn_channels=channels,
        cnn_layers=cnn_layers,
        cnn_kernel=kernel,
        cnn_features=features,
        gnn_layers=_count(state, r"gnn_backbone\.graph_conv_(\d+)\.bias"),
        hops=_count(state, r"gnn_backbone\.graph_conv_0\.lins\.(\d+)\.weight") - 1,
        gnn_width=gnn0.shape[0],
        mlp_hidden=tuple(
            int(_need(state, f"gnn_mlp.lins.{j}.weight", source).shape[0])
            for j in range(mlp_layers)
        ),
        head="reference",
        position_offset=REFERENCE_POSITION_OFFSET,
    )


def _channel_order(config: LPACConfig) -> list[int]:
    return list(OURS_FROM_REFERENCE) if config.neighbour_maps else [0, 1]


def from_coveragecontrol(
    state: dict[str, torch.Tensor],
    window_cells: int = MapSpec.window_cells,
    source: str = "the state_dict",
) -> Policy:
    """A policy of ours with the weights of a CoverageControl LPAC ``state_dict``.

    Raises PolicyFileError naming the first key that is missing, unexpected or of another
    shape than the architecture read from the state_dict's first layers.
    """
    state = {k.removeprefix(COMPILED_PREFIX): v for k, v in state.items()}
    config = architecture_of(state, source)
    model = LPAC(config)
    ours = model.state_dict()
    names = {reference_key(k): k for k in ours}
    expected = [*names, *BUFFERS]
    missing = [key for key in expected if key not in state]
    if missing:
        raise PolicyFileError(
            f"{source} has no {missing[0]!r}, which the architecture read from its first layers "
            f"({config.gnn_layers} graph filters, K = {config.hops}) has"
        )
    unexpected = sorted(set(state) - set(expected))
    if unexpected:
        raise PolicyFileError(
            f"{source} has keys that an LPAC of {config.gnn_layers} layers, K = {config.hops}, "
            f"does not: {unexpected[:5]}"
        )
    converted: dict[str, torch.Tensor] = {}
    for ref, key in names.items():
        tensor = state[ref]
        if key == "cnn.features.0.weight":
            tensor = tensor[:, _channel_order(config)]
        if tuple(tensor.shape) != tuple(ours[key].shape):
            raise PolicyFileError(
                f"{source}: {ref} has shape {tuple(state[ref].shape)}, but the architecture read "
                f"from its first layers needs {tuple(ours[key].shape)}"
            )
        converted[key] = tensor.detach().clone().to(ours[key].dtype)
    for name in BUFFERS:
        if tuple(state[name].shape) != (2,):
            shape = tuple(state[name].shape)
            raise PolicyFileError(f"{source}: {name} has shape {shape}, not (2,)")
    model.load_state_dict(converted)
    return Policy(
        model=model.eval(),
        window_cells=window_cells,
        action_mean=tuple(state["actions_mean"].double().tolist()),
        action_std=tuple(state["actions_std"].double().tolist()),
        info={"imported_from": {"format": "coveragecontrol", "source": source}},
    )


def to_coveragecontrol(policy: Policy) -> dict[str, torch.Tensor]:
    """A CoverageControl LPAC ``state_dict`` with this policy's weights and normalisation.

    Only networks of the reference's kind have one: the "reference" head, positions read as
    (p + W/2) / W. Raises PolicyFileError otherwise.
    """
    c = policy.model.config
    wrong = {
        "head": (c.head, "reference"),
        "positions": (c.positions, True),
        "position_offset": (c.position_offset, REFERENCE_POSITION_OFFSET),
    }
    for name, (have, need) in wrong.items():
        if have != need:
            raise PolicyFileError(
                f"this policy's architecture has {name} = {have!r}; CoverageControl's LPAC needs "
                f"{need!r}, so it has no exact CoverageControl equivalent"
            )
    state: dict[str, torch.Tensor] = {}
    inverse = list(np.argsort(_channel_order(c)))
    for key, tensor in policy.model.state_dict().items():
        if key == "cnn.features.0.weight":
            tensor = tensor[:, inverse]
        state[reference_key(key)] = tensor.detach().clone()
    state["actions_mean"] = torch.tensor(policy.action_mean, dtype=torch.float32)
    state["actions_std"] = torch.tensor(policy.action_std, dtype=torch.float32)
    return state


def inputs_from_coveragecontrol(
    maps: torch.Tensor, positions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """CoverageControl's network inputs as ours: (N, C, S, S) maps in its channel order and
    (N, 2) positions (p + W/2) / W -> maps in our order and positions p / W."""
    order = list(OURS_FROM_REFERENCE) if maps.shape[1] == 4 else [0, 1]
    return maps[:, order], positions - REFERENCE_POSITION_OFFSET


def load_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """A state_dict file (weights only: no pickled code runs)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"state_dict file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for foreign or unsafe files
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise PolicyFileError(
            f"{path} is not a weights-only state_dict: {type(exc).__name__}: {first_line}"
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise PolicyFileError(f"{path} holds no state_dict (a dict of tensors)")
    return state
