"""How far a trained network is from the square's symmetry, and removing its constant part.

Coverage is invariant under the 8 symmetries g of the square world (``policy.symmetry``),
so the ideal policy is equivariant: f(g x) = T_g f(x), with T_g the 2 x 2 orthogonal matrix
acting on velocities. Training sees a random g per sample, but a finite run leaves the network
f = h + b + r: an equivariant part h, a constant b in the network's own frame, and a remainder
r. The constant is the harmful part in closed loop: every robot, everywhere, gets the same push,
which a behaviour-cloned policy of this project (a push of (-0.130, -0.030) m/s) turned into a
drift of 50-110 m to the west over 900 steps.

``symmetry_bias`` estimates b as the mean over samples x and symmetries g of
f(g x) - T_g e(x), where e(x) = (1/8) sum_g' T_g'^-1 f(g' x) is the group average. For
f = h + b exactly, each term equals b, since the group average of T_g'^-1 b over the 8
symmetries is 0. ``remove_bias`` subtracts it from the last layer's bias, so the corrected
network costs nothing more to run (averaging the 8 outputs at run time would cost 8 passes).
"""

from __future__ import annotations

import numpy as np
import torch

from lpac_physics.learning.batching import collate
from lpac_physics.learning.dataset import ExpertData
from lpac_physics.policy.policy_file import Policy
from lpac_physics.policy.symmetry import SYMMETRIES, group_average, to_symmetry_frame


def symmetric_outputs(
    policy: Policy, data: ExpertData, samples: np.ndarray, batch: int = 16
) -> np.ndarray:
    """(8, len(samples) x N, 2) velocities (m/s): f(g x) for every symmetry g, each in g's frame.

    The network runs in eval mode in float32, as the controller runs it."""
    from lpac_physics.learning.train import training_forward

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
