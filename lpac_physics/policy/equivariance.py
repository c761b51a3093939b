"""How far a trained network is from the square's symmetry, and removing its constant part.

Coverage is invariant under the 8 symmetries g of the square world (``batching.apply_symmetry``),
so the ideal policy is equivariant: f(g x) = T_g f(x), with T_g the 2 x 2 orthogonal matrix
acting on velocities. Training sees a random g per sample, but a finite run leaves the network
f = h + b + r: an equivariant part h, a constant b in the network's own frame, and a remainder
r. The constant is the harmful part in closed loop: every robot, everywhere, gets the same push,
which the shipped behaviour-cloned policy turned into a drift of 50-110 m to the west over 900
steps (lpac_physics/assets/lpac-k3/README.md).

``symmetry_bias`` estimates b as the mean over samples x and symmetries g of
f(g x) - T_g e(x), where e(x) = (1/8) sum_g' T_g'^-1 f(g' x) is the group average. For
f = h + b exactly, each term equals b, since the group average of T_g'^-1 b over the 8
symmetries is 0. ``remove_bias`` subtracts it from the last layer's bias, so the corrected
network costs nothing more to run (averaging the 8 outputs at run time would cost 8 passes).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from lpac_physics.policy.batching import apply_symmetry, collate, symmetry_matrix
from lpac_physics.policy.dataset import ExpertData
from lpac_physics.policy.policy_file import Policy

SYMMETRIES = tuple(range(8))


def to_original_frame(g: int, velocities: np.ndarray) -> np.ndarray:
    """T_g^-1 applied to (M, 2) velocities given in the frame of symmetry ``g``."""
    return np.asarray(velocities, dtype=np.float64) @ symmetry_matrix(g)


def to_symmetry_frame(g: int, velocities: np.ndarray) -> np.ndarray:
    """T_g applied to (M, 2) velocities (the inverse of ``to_original_frame``)."""
    return np.asarray(velocities, dtype=np.float64) @ symmetry_matrix(g).T


def symmetric_outputs(
    policy: Policy, data: ExpertData, samples: np.ndarray, batch: int = 16
) -> np.ndarray:
    """(8, len(samples) x N, 2) velocities (m/s): f(g x) for every symmetry g, each in g's frame.

    The network runs in eval mode in float32, as the controller runs it."""
    from lpac_physics.policy.train import training_forward

    model = policy.model.eval()
    samples = np.asarray(samples)
    outputs = []
    with torch.inference_mode():
        for g in SYMMETRIES:
            parts = []
            for start in range(0, len(samples), batch):
                chunk = samples[start : start + batch]
                b = collate(data, chunk, np.asarray(policy.action_mean), policy.action_std,
                            np.full(len(chunk), g))  # fmt: skip
                parts.append(policy.to_velocity(training_forward(model, b, False)).double())
            outputs.append(torch.cat(parts).numpy())
    return np.stack(outputs)


def group_average(outputs: np.ndarray) -> np.ndarray:
    """(M, 2) e = (1/8) sum_g T_g^-1 outputs[g], from (8, M, 2) velocities each in the frame of
    its symmetry g (as ``symmetric_outputs`` gives them)."""
    return np.mean([to_original_frame(g, outputs[g]) for g in SYMMETRIES], axis=0)


def symmetry_bias(outputs: np.ndarray) -> np.ndarray:
    """(2,) the constant b of ``symmetric_outputs``' (8, M, 2) (see the module docstring), m/s,
    in the network's frame."""
    if outputs.ndim != 3 or outputs.shape[0] != len(SYMMETRIES) or outputs.shape[2] != 2:
        raise ValueError(f"need (8, M, 2) outputs of symmetric_outputs, got {outputs.shape}")
    average = group_average(outputs)
    residual = [outputs[g] - to_symmetry_frame(g, average) for g in SYMMETRIES]
    return np.mean(residual, axis=(0, 1))


def remove_bias(policy: Policy, bias_mps: np.ndarray) -> None:
    """Subtracts ``bias_mps`` (2,) from the network's output, in place, through the bias of its
    last linear layer (the output is normalised by ``action_std``)."""
    bias_mps = np.asarray(bias_mps, dtype=np.float64)
    if bias_mps.shape != (2,) or not np.isfinite(bias_mps).all():
        raise ValueError(f"bias must be 2 finite velocities in m/s, got {bias_mps!r}")
    last = policy.model.mlp[-1]
    if not isinstance(last, torch.nn.Linear) or last.bias is None or last.out_features != 2:
        raise ValueError("the network's last layer is not a Linear with a bias and 2 outputs")
    with torch.no_grad():
        std = np.asarray(policy.action_std)
        last.bias -= torch.as_tensor(bias_mps / std, dtype=last.bias.dtype)


def remove_bias_measured_on(
    policy: Policy, data: ExpertData, max_samples: int, seed: int = 0
) -> tuple[np.ndarray, int]:
    """Measures the constant on up to ``max_samples`` random samples of ``data`` (use the
    policy's training data), removes it in place and records it in ``policy.info``. Returns the
    bias (m/s) and the number of samples used."""
    if max_samples < 1:
        raise ValueError(f"the bias needs at least 1 sample, got {max_samples}")
    count = min(max_samples, len(data))
    samples = np.sort(np.random.default_rng(seed).choice(len(data), count, replace=False))
    bias = symmetry_bias(symmetric_outputs(policy, data, samples))
    remove_bias(policy, bias)
    record = {"bias_mps": [float(v) for v in bias], "samples": int(count), "seed": seed}
    policy.info = {**policy.info, "symmetry_bias_removed": record}
    return bias, count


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
