"""The protocol every controller implements (CVT baselines, LPAC)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from lpac_physics.control.observation import Observation


@runtime_checkable
class Controller(Protocol):
    """Maps an observation to velocity commands.

    ``reset`` is called once with the first observation of a run; ``actions`` returns (N, 2)
    velocity commands in m/s, world frame; ``converged`` is True when the last ``actions`` asked
    no robot to move. ``message_floats`` is what one robot broadcasts to its neighbours per step
    (0 for a centralised controller, which the channel then leaves alone: ``comm.channel``);
    one that talks reads what it heard from ``Observation.inbox``.
    """

    name: str
    message_floats: int

    def reset(self, observation: Observation) -> None: ...

    def actions(self, observation: Observation) -> np.ndarray: ...

    @property
    def converged(self) -> bool: ...
