"""``ExpertMix``: an expert and a learner both answer every observation; one answer is executed.

DAgger's mixture: with probability ``expert_probability`` (beta) the expert's commands are
executed at a step, else the learner's, so the robots visit the states the learner leads them
to while the expert labels every one of them. Both answers of the last step are kept
(``expert_actions``, ``learner_actions``) for whoever records them. Without a learner it is the
expert alone. ``expert_view`` can show the expert more than the learner sees (the true
positions where the learner gets GPS fixes: a privileged expert whose labels are right for where
the robots are).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lpac_physics.control.controller import Controller
from lpac_physics.control.observation import Observation


class ExpertMix:
    """A ``Controller`` executing ``expert``'s or ``learner``'s commands, drawn per step.

    Args:
      expert: labels every step; executed with probability ``expert_probability``.
      learner: executed otherwise; None: the expert is always executed.
      expert_probability: beta in [0, 1].
      rng: one uniform draw per step with a learner (none without), so a run is reproducible.
      expert_view: what the expert is given in place of each observation (None: the
        observation itself); the learner always gets the observation.
    """

    def __init__(
        self,
        expert: Controller,
        learner: Controller | None = None,
        expert_probability: float = 0.0,
        rng: np.random.Generator | None = None,
        expert_view: Callable[[Observation], Observation] | None = None,
    ) -> None:
        if not 0.0 <= expert_probability <= 1.0:
            raise ValueError(f"expert_probability must be in [0, 1], got {expert_probability}")
        if learner is not None and rng is None:
            raise ValueError("a learner needs rng, the draws that choose whose command flies")
        self.expert = expert
        self.learner = learner
        self.expert_probability = float(expert_probability)
        self.rng = rng
        self.expert_view = expert_view
        self.name = expert.name if learner is None else f"{learner.name}+{expert.name}"
        self.message_floats = max(expert.message_floats,
                                  0 if learner is None else learner.message_floats)  # fmt: skip
        self.expert_actions: np.ndarray | None = None
        self.learner_actions: np.ndarray | None = None
        self._expert_executed = True

    def __repr__(self) -> str:
        return (
            f"ExpertMix(expert={self.expert.name!r}, learner="
            f"{None if self.learner is None else self.learner.name!r}, "
            f"expert_probability={self.expert_probability})"
        )

    def _expert_sees(self, observation: Observation) -> Observation:
        return observation if self.expert_view is None else self.expert_view(observation)

    def reset(self, observation: Observation) -> None:
        self.expert.reset(self._expert_sees(observation))
        if self.learner is not None:
            self.learner.reset(observation)

    def actions(self, observation: Observation) -> np.ndarray:
        self.expert_actions = self.expert.actions(self._expert_sees(observation))
        if self.learner is None:
            return self.expert_actions
        self.learner_actions = self.learner.actions(observation)
        assert self.rng is not None
        self._expert_executed = bool(self.rng.random() < self.expert_probability)
        return self.expert_actions if self._expert_executed else self.learner_actions

    @property
    def converged(self) -> bool:
        """Whether the executed commands ask no robot to move."""
        if self._expert_executed or self.learner is None:
            return self.expert.converged
        return self.learner.converged
