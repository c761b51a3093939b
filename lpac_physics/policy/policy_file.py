"""A trained policy on disk: weights, architecture, map geometry and action normalisation.

One ``torch.save`` file of plain types and tensors, loadable with ``torch.load(path,
weights_only=True)`` (no pickled code): {"format", "version", "architecture", "maps",
"action_mean", "action_std", "stop_speed_mps", "state_dict", "info"}. Files written before
``stop_speed_mps`` existed load with 0 (no stop rule).

Version 2 stores ``action_std`` per axis (2 values) and the architecture's ``head`` and
``position_offset``. Version 1 files (one shared std, the "relu" head, positions p / W) load
as what they are.
"""

from __future__ import annotations

import math
import pickle
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lpac_physics.atomic import atomic_file
from lpac_physics.policy.maps import MapSpec
from lpac_physics.policy.model import LPAC, LPACConfig

FORMAT = "lpac-physics/policy"
VERSION = 2
# what a version-1 file's architecture means in the keys added since
VERSION_1_ARCHITECTURE = {"head": "relu", "position_offset": 0.0}


class PolicyFileError(ValueError):
    """A policy file that cannot be used; the message says why."""


@dataclass
class Policy:
    """A network and what is needed to use it.

    Attributes:
      model: the LPAC network (its ``config`` is the architecture).
      window_cells: side of the local map crop in cells the network was trained with.
      action_mean: (2,) mean of the expert velocities (m/s); the network outputs
        (u - mean) / std.
      action_std: (2,) std of each component (m/s); training on the square's symmetries uses
        one value for both.
      stop_speed_mps: a robot whose command is slower than this is commanded 0 (m/s; 0 = off).
        The CVT baselines' law stops a robot at its goal exactly and freezes it once it stops
        moving (``GoalSeekingLaw``); a regression network has no such fixed point and leaves a
        residual velocity where the expert would rest, which this rule removes. Chosen in closed
        loop on selection worlds, not learned (lpac_physics/assets/lpac-k3/README.md).
      info: free-form training record (dataset, epochs, losses) kept with the weights.
    """

    model: LPAC
    window_cells: int = MapSpec.window_cells
    action_mean: tuple[float, float] = (0.0, 0.0)
    action_std: tuple[float, float] = (1.0, 1.0)
    stop_speed_mps: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_stop_speed(self.stop_speed_mps, "stop_speed_mps")
        self.action_mean = pair(self.action_mean, "action_mean")
        self.action_std = pair(self.action_std, "action_std")
        if min(self.action_std) <= 0:
            raise PolicyFileError(f"action_std must be > 0, got {self.action_std}")

    def stop_slow(self, velocities_mps: np.ndarray) -> np.ndarray:
        """``velocities_mps`` (N, 2) with the rows slower than ``stop_speed_mps`` set to 0."""
        if self.stop_speed_mps <= 0:
            return velocities_mps
        slow = np.linalg.norm(velocities_mps, axis=1) < self.stop_speed_mps
        return np.where(slow[:, None], 0.0, velocities_mps)

    def to_velocity(self, normalised: torch.Tensor) -> torch.Tensor:
        mean = torch.tensor(self.action_mean, dtype=normalised.dtype)
        return normalised * torch.tensor(self.action_std, dtype=normalised.dtype) + mean


def pair(value: Any, name: str) -> tuple[float, float]:
    """(x, y) floats from a pair or one number (used for both); raises PolicyFileError."""
    try:
        values = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        values = np.full(3, np.nan)
    if values.ndim == 0:
        values = np.repeat(values, 2)
    if values.shape != (2,) or not np.isfinite(values).all():
        raise PolicyFileError(f"{name} must be 2 finite numbers (x, y), got {value!r}")
    return float(values[0]), float(values[1])


def check_stop_speed(value: float, source: str) -> None:
    """Raises PolicyFileError unless ``value`` is a finite speed >= 0."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise PolicyFileError(
            f"{source} must be a finite speed >= 0 in m/s (0 turns the stop rule off), "
            f"got {value!r}"
        )


def with_stop_speed(policy: Policy, stop_speed_mps: float) -> Policy:
    """A copy of ``policy`` (sharing its network) with another stop speed."""
    return replace(policy, stop_speed_mps=float(stop_speed_mps))


def save_atomic(obj: dict, path: Path) -> None:
    """``torch.save`` through ``atomic.atomic_file``: an interrupted save never leaves half a
    file in place of the old one."""
    with atomic_file(path) as f:
        torch.save(obj, f)


def save_policy(policy: Policy, path: str | Path) -> None:
    """Writes atomically (see ``save_atomic``)."""
    save_atomic(
        {
            "format": FORMAT,
            "version": VERSION,
            "architecture": policy.model.config.to_dict(),
            "maps": {"window_cells": int(policy.window_cells)},
            "action_mean": [float(v) for v in policy.action_mean],
            "action_std": [float(v) for v in policy.action_std],
            "stop_speed_mps": float(policy.stop_speed_mps),
            "state_dict": {
                k: v.detach().cpu().clone() for k, v in policy.model.state_dict().items()
            },
            "info": policy.info,
        },
        Path(path),
    )


def damaged_member(path: str | Path) -> str | None:
    """The first member of a torch.save zip archive whose CRC-32 does not match its bytes, or
    None: ``torch.load`` does not check them, so flipped bits in a weight would load."""
    with zipfile.ZipFile(path) as archive:
        return archive.testzip()


def load_policy(path: str | Path) -> Policy:
    """Loads a policy saved by ``save_policy``; errors name what is wrong with the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy file not found: {path}")
    if not zipfile.is_zipfile(path):  # torch.save's format; torch's own error would advise
        # loading it with weights_only=False, which runs whatever code it holds
        raise PolicyFileError(f"{path} is not a PyTorch zip archive (another format, or corrupted "
                              "or truncated); pass a policy file written by `lpac-physics "
                              "train` or `policy import`")  # fmt: skip
    try:
        damaged = damaged_member(path)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise PolicyFileError(f"{path} is not a readable policy file (corrupted or truncated?): "
                              f"{type(exc).__name__}: {exc}") from None  # fmt: skip
    if damaged is not None:
        raise PolicyFileError(f"{path} is damaged: {damaged} does not match its checksum; "
                              "restore the file from a copy or train it again")  # fmt: skip
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise PolicyFileError(
            f"{path} needs pickled code to load; it is not a weights-only policy file"
        ) from None
    except Exception as exc:  # torch raises several types for truncated or foreign files
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise PolicyFileError(
            f"{path} is not a readable policy file (corrupted or truncated?): "
            f"{type(exc).__name__}: {first_line}"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise PolicyFileError(f"{path} is not an lpac-physics policy (no {FORMAT!r} marker)")
    version = payload.get("version")
    if version not in (1, VERSION):
        raise PolicyFileError(
            f"{path} has policy format version {version}, this code reads 1 to {VERSION}"
        )
    try:
        architecture = dict(payload["architecture"])
        if version == 1:
            architecture = {**VERSION_1_ARCHITECTURE, **architecture}
        try:
            config = LPACConfig.from_dict(architecture)
        except (TypeError, ValueError) as exc:  # checked before the network is allocated
            raise PolicyFileError(f"{path}: its architecture: {exc}") from None
        model = LPAC(config)
        state = payload["state_dict"]
        check_state_dict(model, state, str(path))
        model.load_state_dict(state)
        stop_speed = payload.get("stop_speed_mps", 0.0)
        check_stop_speed(stop_speed, f"{path}: stop_speed_mps")
        return Policy(
            model=model.eval(),
            window_cells=int(payload["maps"]["window_cells"]),
            action_mean=pair(payload["action_mean"], f"{path}: action_mean"),
            action_std=pair(payload["action_std"], f"{path}: action_std"),
            stop_speed_mps=float(stop_speed),
            info=dict(payload.get("info", {})),
        )
    except KeyError as exc:
        raise PolicyFileError(f"{path} lacks the entry {exc}") from None


def check_state_dict(model: torch.nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    """Raises PolicyFileError listing missing, unexpected and wrongly shaped tensors."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [
        f"{k}: file {tuple(state[k].shape)} vs model {tuple(expected[k].shape)}"
        for k in sorted(set(expected) & set(state))
        if tuple(state[k].shape) != tuple(expected[k].shape)
    ]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if shapes:
            parts.append("shape mismatch " + "; ".join(shapes[:5]))
        raise PolicyFileError(
            f"weights in {source} do not match the architecture they declare: " + ", ".join(parts)
        )
