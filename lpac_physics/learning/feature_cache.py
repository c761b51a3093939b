"""CNN features of a dataset's samples, computed once, for training the graph filters and the
action head alone (``TrainSpec.mode = "cached-features"``).

With the CNN frozen, its output for a sample's maps never changes, and it is most of a
training step's cost (the GNN and MLP on cached features run about 15 times faster than a full
step). Augmenting by the square's symmetries changes the maps, so each sample is cached under
``copies`` of its symmetries, drawn once (all 8 for ``copies = 8``); an epoch draws one of a
sample's cached copies.

Features are stored on disk per world, in a folder per CNN (``FeatureStore``): a world is
named by a digest of its samples' content, not by its index in one training's data, so a
later training on more data (a DAgger round next to the expert data) computes only the worlds
it has not seen. A world's symmetry draws depend only on the seed and that digest.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

from lpac_physics.learning.dataset import ExpertData
from lpac_physics.policy.model import LPAC
from lpac_physics.policy.policy_file import damaged_member, save_atomic
from lpac_physics.policy.symmetry import symmetry_maps
from lpac_physics.progress import Progress


def cnn_digest(model: LPAC) -> str:
    """Digest of what a sample's features depend on in the network: the CNN's weights and
    buffers and the channels it reads."""
    key = hashlib.sha256(repr(model.config.neighbour_maps).encode())
    for name, tensor in model.cnn.state_dict().items():
        key.update(name.encode())
        key.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return key.hexdigest()


def world_digest(data: ExpertData, rows: np.ndarray) -> str:
    """Digest of one world's samples (``rows``, in order) as the CNN sees them: map geometry,
    positions, graphs and the first and last sample's importance maps."""
    key = hashlib.sha256(repr(data.builder).encode())
    key.update(np.ascontiguousarray(data.positions[rows]).tobytes())
    key.update(data.edges[data.edge_ptr[rows[0]] : data.edge_ptr[rows[-1] + 1]].tobytes())
    key.update(np.ascontiguousarray(data.importance[[rows[0], rows[-1]]]).tobytes())
    return key.hexdigest()


class FeatureStore:
    """A folder of per-world cached features, one subfolder per CNN (``cnn_digest``)."""

    def __init__(self, root: str | Path, model: LPAC) -> None:
        self.root = Path(root)
        self.folder = self.root / cnn_digest(model)[:24]

    def path(self, world: str, copies: int, symmetries: bool, seed: int) -> Path:
        what = f"c{copies}-seed{seed}" if symmetries else "identity"
        return self.folder / f"{world[:32]}-{what}.pt"

    def __repr__(self) -> str:
        return f"FeatureStore({str(self.folder)!r})"


def _world_rows(data: ExpertData, samples: np.ndarray) -> list[np.ndarray]:
    """All rows of each world that ``samples`` touch, world by world, each in order."""
    worlds = np.unique(data.world[samples])
    order = np.argsort(data.world, kind="stable")
    sorted_worlds = data.world[order]
    lo = np.searchsorted(sorted_worlds, worlds, side="left")
    hi = np.searchsorted(sorted_worlds, worlds, side="right")
    return [np.sort(order[a:b]) for a, b in zip(lo, hi, strict=True)]


class CachedFeatures:
    """(copies, N, F) CNN features per sample of ``samples``, and the symmetry of each copy.

    Args:
      model: the network whose (frozen, eval-mode) CNN computes the features.
      data: the dataset.
      samples: the sample indices to cache (whole worlds are computed and stored).
      copies: symmetries per sample, 1 to 8; without ``symmetries`` only 1 (the identity).
      symmetries: draw each sample's copies among the 8 symmetries (else the identity).
      seed: of that draw.
      store: where worlds already computed are read from and new ones written (None: kept in
        memory only).
      batch_samples: samples per CNN pass.
    """

    def __init__(
        self, model: LPAC, data: ExpertData, samples: np.ndarray, copies: int, symmetries: bool,
        seed: int, store: FeatureStore | None = None, batch_samples: int = 16,
        progress: bool | None = False,
    ) -> None:  # fmt: skip
        if not 1 <= copies <= 8 or (copies > 1 and not symmetries):
            raise ValueError(
                f"cached copies must be 1 to 8 (1 without symmetries), got {copies}"
            )
        samples = np.asarray(samples, dtype=np.int64)
        self.samples = samples
        self.row = {int(s): i for i, s in enumerate(samples)}
        n, f = data.num_robots, model.config.cnn_features
        self.features = torch.zeros(len(samples), copies, n, f)
        self.symmetry = np.zeros((len(samples), copies), dtype=np.int64)
        todo = []
        for rows in _world_rows(data, samples):
            world = world_digest(data, rows)
            path = None if store is None else store.path(world, copies, symmetries, seed)
            stored = _read_world(path, world, len(rows), (copies, n, f))
            if stored is None:
                todo.append((rows, world, path))
            else:
                self._keep(rows, *stored)
        cnn = model.cnn.eval()
        with Progress(sum(len(rows) for rows, _, _ in todo) * copies, "CNN features",
                      unit="sample", enabled=progress) as bar:  # fmt: skip
            for rows, world, path in todo:
                rng = np.random.default_rng([seed, 8, int(world[:16], 16)])
                draws = [rng.permutation(8)[:copies] if symmetries else [0] for _ in rows]
                symmetry = np.array(draws, dtype=np.int64).reshape(len(rows), copies)
                features = _compute(model, cnn, data, rows, symmetry, batch_samples, bar)
                if path is not None:
                    save_atomic({"world": world, "features": features,
                                 "symmetry": torch.from_numpy(symmetry)}, path)  # fmt: skip
                self._keep(rows, features, symmetry)

    def _keep(self, rows: np.ndarray, features: torch.Tensor, symmetry: np.ndarray) -> None:
        """Copies a world's rows that are among ``samples`` into place."""
        mine = [(i, self.row[int(r)]) for i, r in enumerate(rows) if int(r) in self.row]
        if not mine:
            return
        src, dst = (np.array(column, dtype=np.int64) for column in zip(*mine, strict=True))
        self.features[dst] = features[src]
        self.symmetry[dst] = symmetry[src]

    @property
    def copies(self) -> int:
        return self.symmetry.shape[1]

    def take(self, samples: np.ndarray, copy: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        """(B, N, F) features and (B,) symmetries of copy ``copy[b]`` of each sample."""
        rows = np.array([self.row[int(s)] for s in samples], dtype=np.int64)
        copy = np.asarray(copy, dtype=np.int64)
        return self.features[rows, copy], self.symmetry[rows, copy]


def _read_world(
    path: Path | None, world: str, rows: int, shape: tuple[int, int, int]
) -> tuple[torch.Tensor, np.ndarray] | None:
    """A stored world's (features, symmetry), or None where it is absent or does not match
    (a truncated or foreign file is recomputed, not trusted)."""
    if path is None or not path.exists():
        return None
    try:
        if damaged_member(path) is not None:  # flipped bits torch.load would not notice
            return None
        stored = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # a damaged file: computed again and replaced
        return None
    features = stored.get("features")
    if stored.get("world") != world or features is None or tuple(features.shape) != (rows, *shape):
        return None
    return features, stored["symmetry"].numpy()


@torch.inference_mode()
def _compute(
    model: LPAC, cnn: torch.nn.Module, data: ExpertData, rows: np.ndarray,
    symmetry: np.ndarray, batch_samples: int, bar: Progress,
) -> torch.Tensor:  # fmt: skip
    """(rows, copies, N, F) features of ``rows`` under their symmetries."""
    copies = symmetry.shape[1]
    n, f = data.num_robots, model.config.cnn_features
    device = next(cnn.parameters()).device  # features are kept in host memory
    out = torch.zeros(len(rows), copies, n, f)
    for start in range(0, len(rows), batch_samples):
        chunk = rows[start : start + batch_samples]
        maps = torch.from_numpy(data.maps(chunk))  # (B, N, 4, P, P)
        for c in range(copies):
            transformed = torch.stack([
                symmetry_maps(int(g), m)
                for g, m in zip(symmetry[start : start + len(chunk), c], maps, strict=True)
            ])  # fmt: skip
            flat = transformed.reshape(-1, *transformed.shape[2:])
            flat = model.select_channels(flat).to(device).contiguous(
                memory_format=torch.channels_last)
            out[start : start + len(chunk), c] = cnn(flat).reshape(len(chunk), n, f).float().cpu()
            bar.advance(len(chunk))
    return out
