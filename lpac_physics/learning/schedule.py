"""The training recipe's schedule: learning-rate warm-up and cosine decay, and an exponential
moving average (EMA) of the weights, which is what a run saves as its policy.

Both are functions of the optimiser step alone, so a run resumed from a checkpoint (which holds
the step and the average) continues exactly as a straight run.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn


def learning_rate(
    base: float, step: int, total_steps: int, warmup_steps: int, cosine: bool,
    final_fraction: float,
) -> float:  # fmt: skip
    r"""The learning rate of optimiser step ``step`` (0-based) of ``total_steps``:

    .. math::
        \eta_s = \eta \, \min\!\left(1, \frac{s + 1}{W}\right)
                 \left[f + (1 - f) \frac{1 + \cos(\pi \min(s, T) / T)}{2}\right]

    with W = ``warmup_steps`` (no warm-up for 0), T = ``total_steps``, f = ``final_fraction``;
    without ``cosine`` the bracket is 1.
    """
    warm = min(1.0, (step + 1) / warmup_steps) if warmup_steps > 0 else 1.0
    if not cosine or total_steps <= 0:
        return base * warm
    progress = min(step, total_steps) / total_steps
    return base * warm * (final_fraction + (1 - final_fraction) * 0.5 * (1 + math.cos(
        math.pi * progress)))  # fmt: skip


class WeightAverage:
    r"""An exponential moving average of a model's parameters; buffers (BatchNorm statistics)
    are copied from the model.

    After optimiser step t (1-based): :math:`\bar\theta \leftarrow d_t \bar\theta + (1 - d_t)
    \theta` with :math:`d_t = \min(d, (1 + t) / (10 + t))`, so early steps, whose average would
    be mostly the initial weights, count more.

    Args:
      model: the model being trained (not modified).
      decay: d, in [0, 1).
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"the weight average's decay must be in [0, 1), got {decay}")
        self.decay = float(decay)
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.updates = 0

    def __repr__(self) -> str:
        return f"{type(self).__name__}(decay={self.decay}, updates={self.updates})"

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        for mine, theirs in zip(self.model.parameters(), model.parameters(), strict=True):
            mine.lerp_(theirs.detach(), 1.0 - d)
        for mine, theirs in zip(self.model.buffers(), model.buffers(), strict=True):
            mine.copy_(theirs)

    def state_dict(self) -> dict:
        return {"decay": self.decay, "updates": self.updates, "model": self.model.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.decay = float(state["decay"])
        self.updates = int(state["updates"])
        self.model.load_state_dict(state["model"])
