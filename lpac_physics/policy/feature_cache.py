"""CNN features of a dataset's samples, computed once, for training the graph filters and the
action head alone (``TrainSpec.mode = "cached-features"``).

With the CNN frozen, its output for a sample's maps never changes, and it is most of a
training step's cost (the GNN and MLP on cached features run about 15 times faster than a full
step). Augmenting by the square's symmetries changes the maps, so each sample is cached under
``copies`` of its symmetries, drawn once (all 8 for ``copies = 8``); an epoch draws one of a
sample's cached copies.
"""

from __future__ import annotations

import numpy as np
import torch

from lpac_physics.policy.batching import symmetry_maps
from lpac_physics.policy.dataset import ExpertData
from lpac_physics.policy.model import LPAC
from lpac_physics.progress import Progress


class CachedFeatures:
    """(copies, N, F) CNN features per sample of ``samples``, and the symmetry of each copy.

    Args:
      model: the network whose (frozen, eval-mode) CNN computes the features.
      data: the dataset.
      samples: the sample indices to cache.
      copies: symmetries per sample, 1 to 8; without ``symmetries`` only 1 (the identity).
      symmetries: draw each sample's copies among the 8 symmetries (else the identity).
      seed: of that draw.
      batch_samples: samples per CNN pass.
    """

    def __init__(
        self, model: LPAC, data: ExpertData, samples: np.ndarray, copies: int, symmetries: bool,
        seed: int, batch_samples: int = 16, progress: bool | None = False,
    ) -> None:  # fmt: skip
        if not 1 <= copies <= 8 or (copies > 1 and not symmetries):
            raise ValueError(
                f"cached copies must be 1 to 8 (1 without symmetries), got {copies}"
            )
        samples = np.asarray(samples, dtype=np.int64)
        self.samples = samples
        self.row = {int(s): i for i, s in enumerate(samples)}
        rng = np.random.default_rng([seed, 8])
        draws = [rng.permutation(8)[:copies] if symmetries else [0] for _ in samples]
        self.symmetry = np.array(draws, dtype=np.int64).reshape(len(samples), copies)
        n, f = data.num_robots, model.config.cnn_features
        self.features = torch.zeros(len(samples), copies, n, f)
        cnn = model.cnn.eval()
        device = next(cnn.parameters()).device  # features are kept in host memory
        with torch.inference_mode(), Progress(
            len(samples) * copies, "CNN features", unit="sample", enabled=progress
        ) as bar:
            for start in range(0, len(samples), batch_samples):
                chunk = samples[start : start + batch_samples]
                maps = torch.from_numpy(data.maps(chunk))  # (B, N, 4, P, P)
                for c in range(copies):
                    transformed = torch.stack([
                        symmetry_maps(int(g), m)
                        for g, m in zip(self.symmetry[start : start + len(chunk), c], maps,
                                        strict=True)
                    ])  # fmt: skip
                    flat = transformed.reshape(-1, *transformed.shape[2:])
                    flat = model.select_channels(flat).to(device).contiguous(
                        memory_format=torch.channels_last)
                    self.features[start : start + len(chunk), c] = cnn(flat).reshape(
                        len(chunk), n, f).float().cpu()  # fmt: skip
                    bar.advance(len(chunk))

    @classmethod
    def from_state(cls, state: dict) -> CachedFeatures:
        """Back from ``state()`` (plain tensors: loads with ``weights_only=True``)."""
        self = cls.__new__(cls)
        self.samples = state["samples"].numpy()
        self.row = {int(s): i for i, s in enumerate(self.samples)}
        self.symmetry = state["symmetry"].numpy()
        self.features = state["features"]
        return self

    def state(self) -> dict[str, torch.Tensor]:
        return {"samples": torch.from_numpy(self.samples), "features": self.features,
                "symmetry": torch.from_numpy(self.symmetry)}  # fmt: skip

    @property
    def copies(self) -> int:
        return self.symmetry.shape[1]

    def take(self, samples: np.ndarray, copy: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        """(B, N, F) features and (B,) symmetries of copy ``copy[b]`` of each sample."""
        rows = np.array([self.row[int(s)] for s in samples], dtype=np.int64)
        copy = np.asarray(copy, dtype=np.int64)
        return self.features[rows, copy], self.symmetry[rows, copy]
