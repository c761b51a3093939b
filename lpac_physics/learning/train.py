"""Imitation training of the LPAC network on expert data, with checkpoints and resume.

Adam (lr 1e-4, weight decay 1e-3, the paper's), MSE between the network's output and the
expert's normalised velocities ((u - mean) / std, one std for both components, as the square's
symmetries need), batches of 64 samples, a linear learning-rate warm-up and a cosine decay, and
an exponential moving average of the weights (``learning.schedule``), which is what is saved and
validated. Worlds are split into training and validation sets; the model with the lowest
validation loss is kept as a policy file, and with ``save_epochs`` every epoch's, to choose in
closed loop. A checkpoint (model, average, optimiser, step, position in the epoch, history) is
written atomically every epoch and every ``checkpoint_minutes``, so an interrupted run resumes
where it stopped and ends as a straight run would.

Four modes (``TrainSpec.mode``): "full" trains everything; "frozen-conv" keeps a trained CNN's
convolutions (``init_policy`` or ``init_cnn``) fixed, BatchNorm statistics included, and trains
its linear read-out (most of its weights) with the rest, so no gradient flows through a
convolution; "frozen-cnn" keeps the whole CNN fixed and skips its backward pass;
"cached-features" computes that CNN's features once (``learning.feature_cache``) and trains the
graph filters and the head on them alone.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from lpac_physics.interrupts import deferred_interrupt, is_interrupt
from lpac_physics.learning.batching import Batch, collate
from lpac_physics.learning.dataset import ExpertData, load_datasets
from lpac_physics.learning.feature_cache import CachedFeatures, FeatureStore
from lpac_physics.learning.schedule import WeightAverage, learning_rate
from lpac_physics.policy.model import LPAC, LPACConfig
from lpac_physics.policy.policy_file import (
    Policy,
    PolicyFileError,
    check_state_dict,
    damaged_member,
    load_policy,
    save_atomic,
    save_policy,
)
from lpac_physics.progress import Progress

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
FEATURES = "features"  # default folder of a "cached-features" run's per-world CNN features
Mode = Literal["full", "frozen-conv", "frozen-cnn", "cached-features"]
MODES: tuple[Mode, ...] = ("full", "frozen-conv", "frozen-cnn", "cached-features")
# Settings a run may resume with changed: they decide how long it runs and what it writes, not
# what it learns.
RESUMABLE_CHANGES = frozenset({"epochs", "checkpoint_minutes", "save_epochs", "device"})
# Training samples whose maps re-estimate a CNN's BatchNorm statistics (``Trainer``'s
# ``recompute_batchnorm``): 512 samples of 32 robots are 16,384 maps.
BATCHNORM_SAMPLES = 512


@dataclass(frozen=True)
class EpochRecord:
    """One finished epoch: mean training loss over its batches, validation loss of the saved
    model (the weights' average), its wall time, rate and last learning rate."""

    epoch: int
    train_loss: float
    val_loss: float
    seconds: float
    samples_per_s: float
    lr: float


@dataclass(frozen=True)
class TrainSpec:
    """Training settings.

    Attributes:
      epochs: passes over the training worlds' samples; also the cosine decay's horizon.
      batch_samples: samples (whole graphs of N robots) per optimiser step (paper: 750).
      lr, weight_decay: Adam's (paper: 1e-4, 1e-3); lr is the peak of the schedule.
      warmup_steps: optimiser steps of linear warm-up to ``lr`` (0: none).
      cosine: decay the learning rate along a half cosine to ``final_lr_fraction`` x lr at
        the last step of ``epochs`` (else constant after the warm-up).
      final_lr_fraction: where the cosine ends, in [0, 1].
      ema_decay: decay of the weights' moving average, saved as the policy (0: off, the raw
        weights are saved).
      mode: "full", "frozen-conv", "frozen-cnn" or "cached-features" (module docstring).
      cached_copies: with "cached-features" and ``symmetries``, symmetries cached per sample
        (1 to 8; each costs one CNN pass over the training data).
      val_fraction: share of the worlds held out for validation.
      symmetries: augment each sample with a random one of the square's 8 symmetries.
      device: where the network trains ("cpu", "cuda", "cuda:1", ...); data are prepared on the
        CPU and each batch is moved there.
      bf16: run forward and backward under bfloat16 autocast (weights and optimiser stay float32).
        Only worth it where the CPU has AMX or AVX512-BF16 (``cpu_has_fast_bf16``): there it was
        2.5x faster than float32; on an AVX2-only CPU it was 7.5x slower (BENCHMARKS.md).
      seed: initialisation, split and shuffling.
      checkpoint_minutes: also checkpoint inside an epoch this often.
      max_samples: use at most this many samples per epoch (0 = all); for quick runs.
      save_epochs: also keep each epoch's model as a policy file ``epoch-NNN.pt``, to compare
        epochs in closed loop (the lowest validation loss need not fly best).
    """

    epochs: int = 10
    batch_samples: int = 64
    lr: float = 1e-4
    weight_decay: float = 1e-3
    warmup_steps: int = 200
    cosine: bool = True
    final_lr_fraction: float = 0.0
    ema_decay: float = 0.999
    mode: Mode = "full"
    cached_copies: int = 1
    val_fraction: float = 0.1
    symmetries: bool = True
    device: str = "cpu"
    bf16: bool = False
    seed: int = 0
    checkpoint_minutes: float = 10.0
    max_samples: int = 0
    save_epochs: bool = False

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_samples < 1:
            raise ValueError("epochs and batch_samples must be >= 1")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if not (self.lr > 0 and self.weight_decay >= 0):
            raise ValueError("lr must be > 0 and weight_decay >= 0")
        if self.warmup_steps < 0 or not 0.0 <= self.final_lr_fraction <= 1.0:
            raise ValueError("warmup_steps must be >= 0 and final_lr_fraction in [0, 1]")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1) (0 = off), got {self.ema_decay}")
        try:
            device = torch.device(self.device)
        except RuntimeError:
            device = None
        if device is None:
            raise ValueError(f"device {self.device!r} is not a torch device (cpu, cuda, ...)")
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {self.device!r}: this machine has no CUDA GPU; use cpu")
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not 1 <= self.cached_copies <= (8 if self.symmetries else 1):
            raise ValueError(
                "cached_copies must be 1 to 8 with symmetries, 1 without; got "
                f"{self.cached_copies}"
            )


def check_same_cnn(source: LPACConfig, target: LPACConfig, name: str) -> None:
    """Raises ValueError unless a CNN of ``source`` fits the architecture ``target`` (one that
    reads neighbour maps fits one that does not: ``cnn_state_for``)."""
    fields = ("map_size_px", "cnn_channels", "cnn_layers", "cnn_kernel", "cnn_features")
    differ = [f"{f} {getattr(source, f)} vs {getattr(target, f)}" for f in fields
              if getattr(source, f) != getattr(target, f)]  # fmt: skip
    if target.neighbour_maps and not source.neighbour_maps:
        differ.append("neighbour_maps False vs True")
    if differ:
        raise ValueError(f"the CNN of {name} does not fit the architecture: {', '.join(differ)}")


def cnn_state_for(source: LPAC, target: LPACConfig) -> dict[str, torch.Tensor]:
    """The CNN weights of ``source`` for a CNN of ``target``: equal, except that for a target
    without neighbour maps the first convolution keeps only its importance and boundary
    channels' weights (the paper's ablation, started from a trained CNN; ``Trainer`` then
    re-estimates its BatchNorm statistics, ``recompute_cnn_batchnorm``)."""
    state = dict(source.cnn.state_dict())
    if source.config.neighbour_maps and not target.neighbour_maps:
        first = "features.0.weight"
        state[first] = state[first][:, : target.in_channels].clone()
    return state


def cnn_map_batches(data: ExpertData, samples: np.ndarray, batch_samples: int
                    ) -> Iterator[torch.Tensor]:  # fmt: skip
    """The (B N, 4, P, P) CNN maps of ``samples``, ``batch_samples`` samples at a time."""
    for start in range(0, len(samples), batch_samples):
        yield torch.from_numpy(data.maps(samples[start : start + batch_samples])).flatten(0, 1)


def recompute_cnn_batchnorm(model: LPAC, maps: Iterable[torch.Tensor]) -> None:
    """Sets the running mean and variance of every BatchNorm of ``model``'s CNN to their
    average over batches of (N, 4, P, P) ``maps`` (each batch weighting equally, PyTorch's
    cumulative average), its weights unchanged; the CNN is left in eval mode.

    A CNN whose first convolution lost the neighbour maps' channels, or that is fed neighbour
    maps of another communication range, sees other activations than its statistics were
    measured on; frozen, it would keep the stale ones.
    """
    norms = [m for m in model.cnn.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.cnn.train()
    with torch.no_grad():
        for batch in maps:
            model.cnn(model.select_channels(batch))
    for m, momentum in zip(norms, momenta, strict=True):
        m.momentum = momentum
    model.cnn.eval()


def frozen_part(model: LPAC, mode: Mode) -> torch.nn.Module | None:
    """The part of ``model`` that ``mode`` keeps fixed (None: nothing)."""
    return {"full": None, "frozen-conv": model.cnn.features}.get(mode, model.cnn)


def epoch_policy_name(epoch: int) -> str:
    """File name of epoch ``epoch``'s policy (1-based) with ``TrainSpec.save_epochs``."""
    return f"epoch-{epoch:03d}.pt"


def split_worlds(worlds: np.ndarray, val_fraction: float, seed: int) -> tuple[list, list]:
    """Disjoint training and validation world indices (at least one of each)."""
    unique = np.unique(worlds)
    if len(unique) < 2:
        raise ValueError("training needs samples of at least 2 worlds (one for validation)")
    order = np.random.default_rng(seed).permutation(unique)
    n_val = min(max(1, round(val_fraction * len(unique))), len(unique) - 1)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def action_normalisation(actions: np.ndarray, symmetric: bool) -> tuple[np.ndarray, np.ndarray]:
    """(2,) mean (zero when training on all symmetries, whose mean it is) and (2,) std, one
    shared value for both components."""
    a = actions.reshape(-1, 2).astype(np.float64)
    mean = np.zeros(2) if symmetric else a.mean(axis=0)
    std = float(np.sqrt(((a - mean) ** 2).mean()))
    return mean, np.full(2, std if std > 0 else 1.0)


def _autocast(enabled: bool, device_type: str) -> contextlib.AbstractContextManager:
    if enabled:
        return torch.autocast(device_type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def training_forward(model: LPAC, batch: Batch, bf16: bool) -> torch.Tensor:
    """The network on a batch as training runs it (channels-last maps, optional bf16; the
    graph filters and head alone on a batch of cached CNN features)."""
    with _autocast(bf16, batch.positions.device.type):
        if batch.features is not None:
            x = model.with_positions(batch.features, batch.positions)
            out = model.act(x, batch.edge_index, batch.edge_weight)
        else:
            assert batch.maps is not None
            maps = batch.maps.contiguous(memory_format=torch.channels_last)
            out = model(maps, batch.positions, batch.edge_index, batch.edge_weight)
    return out.float()


def evaluate_loss(
    model: LPAC, data: ExpertData, samples: np.ndarray, mean: np.ndarray, std: np.ndarray,
    batch_samples: int, bf16: bool, features: CachedFeatures | None = None,
) -> float:  # fmt: skip
    """Mean squared error over ``samples`` (no augmentation; from ``features``' first copy,
    the identity, where given)."""
    model.eval()
    total, count = 0.0, 0
    with torch.inference_mode():
        for start in range(0, len(samples), batch_samples):
            chunk = samples[start : start + batch_samples]
            cached = None
            if features is not None:
                cached, _ = features.take(chunk, np.zeros(len(chunk), dtype=np.int64))
            device = next(model.parameters()).device
            batch = collate(data, chunk, mean, std, features=cached).to(device)
            err = (training_forward(model, batch, bf16) - batch.targets) ** 2
            total += float(err.sum())
            count += err.numel()
    return total / max(count, 1)


class Trainer:
    """Trains ``LPAC(architecture)`` on the datasets in ``data_dir`` (one folder or several, e.g.
    expert data plus DAgger rounds), writing to ``out_dir``: ``checkpoint.pt`` (resume state),
    ``best.pt`` (policy file), ``losses.csv`` (the CLI draws it as ``losses.png``). With
    ``init_policy`` the weights and the action normalisation start from that policy file (its
    architecture is used); with ``init_cnn`` only the CNN's weights come from that file, into
    the given architecture (their CNNs must agree; into one without neighbour maps, the other
    channels' weights). ``recompute_batchnorm`` re-estimates the CNN's BatchNorm statistics on
    ``BATCHNORM_SAMPLES`` training samples' maps before training, for a CNN that stays fixed
    and is fed maps unlike those it was trained on (another communication range); a CNN that
    lost its neighbour channels always is. ``features_dir`` holds the per-world CNN
    features of a "cached-features" run (``feature_cache.FeatureStore``; default ``out_dir /
    FEATURES``): give trainings that share a CNN one folder and each world's features are
    computed once.
    """

    def __init__(
        self,
        data_dir: str | Path | Sequence[str | Path],
        out_dir: str | Path,
        spec: TrainSpec,
        architecture: LPACConfig | None = None,
        init_policy: str | Path | None = None,
        init_cnn: str | Path | None = None,
        features_dir: str | Path | None = None,
        recompute_batchnorm: bool = False,
    ) -> None:
        dirs = [data_dir] if isinstance(data_dir, str | Path) else list(data_dir)
        self.data_dirs = [Path(d) for d in dirs]
        self.data_dir = self.data_dirs[0]
        self.out_dir = Path(out_dir)
        self.features_dir = self.out_dir / FEATURES if features_dir is None else Path(features_dir)
        self.spec = spec
        init = load_policy(init_policy) if init_policy is not None else None
        if init is not None:
            if architecture is not None and architecture != init.model.config:
                raise ValueError(
                    f"{init_policy} has architecture {init.model.config}, not the requested "
                    f"{architecture}; leave the architecture options out when using --init"
                )
            architecture = init.model.config
        self.architecture = architecture or LPACConfig()
        if init is not None and init_cnn is not None:
            raise ValueError("--init and --init-cnn both set the CNN; give one of them")
        if spec.mode != "full" and init is None and init_cnn is None:
            raise ValueError(
                f"mode {spec.mode} keeps the CNN as it starts: give a trained one with --init "
                "POLICY or --init-cnn POLICY"
            )
        cnn_source = load_policy(init_cnn) if init_cnn is not None else None
        if cnn_source is not None:
            check_same_cnn(cnn_source.model.config, self.architecture, str(init_cnn))
        self.data = load_datasets(self.data_dirs)
        self.window_cells = self.data.builder.spec.window_cells
        map_px = self.data.builder.spec.size_px
        if map_px != self.architecture.map_size_px:
            raise ValueError(
                f"{self.data_dir} has {map_px}px maps but the architecture expects "
                f"{self.architecture.map_size_px}px; set map_size_px = {map_px}"
            )
        self.train_worlds, self.val_worlds = split_worlds(
            self.data.world, spec.val_fraction, spec.seed
        )
        in_train = np.isin(self.data.world, self.train_worlds)
        self.train_samples = np.flatnonzero(in_train)
        self.val_samples = np.flatnonzero(~in_train)
        self.action_mean, self.action_std = action_normalisation(
            self.data.actions[self.train_samples], spec.symmetries
        )
        torch.manual_seed(spec.seed)
        self.model = LPAC(self.architecture)
        self.cnn_batchnorm: str | None = None
        if cnn_source is not None:
            self.model.cnn.load_state_dict(cnn_state_for(cnn_source.model, self.architecture))
        if init is not None:
            self.model.load_state_dict(init.model.state_dict())
            self.action_mean = np.asarray(init.action_mean, dtype=np.float64)
            self.action_std = np.asarray(init.action_std, dtype=np.float64)
            if spec.symmetries and self.action_std[0] != self.action_std[1]:
                raise ValueError(
                    f"{init_policy} normalises x and y by different stds {init.action_std}, "
                    "which the square's symmetries do not preserve; train with --no-symmetries"
                )
        truncated = cnn_source is not None and (
            cnn_source.model.config.neighbour_maps and not self.architecture.neighbour_maps)
        if recompute_batchnorm or truncated:
            self._recompute_cnn_batchnorm()
        self.init_policy = None if init_policy is None else str(init_policy)
        self.init_cnn = None if init_cnn is None else str(init_cnn)
        self.out_dir.mkdir(parents=True, exist_ok=True)  # only once the inputs are known good
        frozen = frozen_part(self.model, spec.mode)
        if frozen is not None:
            frozen.requires_grad_(False)
        self.model.to(spec.device)
        self.optimizer = torch.optim.Adam(
            [p for p in self.model.parameters() if p.requires_grad], lr=spec.lr,
            weight_decay=spec.weight_decay,
        )  # fmt: skip
        self.average = WeightAverage(self.model, spec.ema_decay) if spec.ema_decay else None
        self.features: CachedFeatures | None = None
        self.val_features: CachedFeatures | None = None
        self.step = 0
        self.epoch = 0
        self.batch_in_epoch = 0
        self.running = (0.0, 0)
        self.best_val = math.inf
        self.history: list[EpochRecord] = []
        self._resume()

    def _recompute_cnn_batchnorm(self) -> None:
        count = min(BATCHNORM_SAMPLES, len(self.train_samples))
        chosen = np.sort(np.random.default_rng(self.spec.seed).choice(
            self.train_samples, count, replace=False))  # fmt: skip
        recompute_cnn_batchnorm(self.model,
                                cnn_map_batches(self.data, chosen, self.spec.batch_samples))
        self.cnn_batchnorm = f"re-estimated on the maps of {count} training samples"

    # ----------------------------------------------------------------- checkpoints
    def _state(self) -> dict:
        return {
            "format": "lpac-physics/train-checkpoint",
            "spec": asdict(self.spec),
            "architecture": self.architecture.to_dict(),
            "data_dirs": [str(d) for d in self.data_dirs],
            "init_policy": self.init_policy,
            "init_cnn": self.init_cnn,
            "train_worlds": self.train_worlds,
            "model": self.model.state_dict(),
            "average": None if self.average is None else self.average.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "running": list(self.running),
            "best_val": self.best_val,
            "history": [asdict(h) for h in self.history],
            "action_mean": self.action_mean.tolist(),
            "action_std": self.action_std.tolist(),
        }

    def _resume(self) -> None:
        path = self.out_dir / CHECKPOINT
        if not path.exists():
            return
        try:
            damaged = damaged_member(path)
            if damaged is not None:
                raise ValueError(f"{damaged} does not match its checksum")
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise PolicyFileError(
                f"{path} is corrupted ({str(exc).splitlines()[0] if str(exc) else exc!r}); "
                "delete it to start over, or restore a copy"
            ) from None
        spec = asdict(self.spec)
        saved = state.get("spec", {})
        changed = {k for k in spec if k not in RESUMABLE_CHANGES and saved.get(k) != spec[k]}
        if state.get("architecture") != self.architecture.to_dict() or changed:
            what = sorted(changed) + (
                ["architecture"] if state.get("architecture") != self.architecture.to_dict()
                else []
            )  # fmt: skip
            raise ValueError(
                f"{path} was written with other settings ({', '.join(what)}); use the same "
                "settings to resume (only --epochs, --save-epochs and --device may change) or a "
                "new output folder"
            )
        if state["train_worlds"] != self.train_worlds:
            raise ValueError(
                f"{path} was trained on other worlds than the given datasets now split into; "
                "resume with the same dataset or use a new output folder"
            )
        check_state_dict(self.model, state["model"], str(path))
        self.model.load_state_dict(state["model"])
        if self.average is not None:
            self.average.load_state_dict(state["average"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state.get("step", 0))
        self.epoch = int(state["epoch"])
        self.batch_in_epoch = int(state["batch_in_epoch"])
        epochs = max(self.spec.epochs, int(saved.get("epochs", 0)))
        if not (0 <= self.epoch <= epochs and 0 <= self.batch_in_epoch
                <= self.batches_per_epoch() and self.step >= 0):  # fmt: skip
            raise PolicyFileError(
                f"{path} is corrupted (epoch {self.epoch}, batch {self.batch_in_epoch}, step "
                f"{self.step} outside {epochs} epochs of {self.batches_per_epoch()} batches); "
                "delete it to start over"
            )
        self.running = (float(state["running"][0]), int(state["running"][1]))
        self.best_val = float(state["best_val"])
        self.history = [EpochRecord(**h) for h in state["history"]]

    def _checkpoint(self) -> None:
        save_atomic(self._state(), self.out_dir / CHECKPOINT)

    # ----------------------------------------------------------------- training
    def _epoch_order(self, epoch: int) -> tuple[np.ndarray, np.ndarray | None]:
        """The epoch's samples in order and each one's symmetry (with cached features: which
        of its cached copies)."""
        rng = np.random.default_rng([self.spec.seed, epoch])
        order = rng.permutation(self.train_samples)
        if self.spec.max_samples:
            order = order[: self.spec.max_samples]
        if self.spec.mode == "cached-features":
            return order, rng.integers(0, self.spec.cached_copies, len(order))
        symmetries = rng.integers(0, 8, len(order)) if self.spec.symmetries else None
        return order, symmetries

    def batches_per_epoch(self) -> int:
        n = len(self.train_samples)
        if self.spec.max_samples:
            n = min(n, self.spec.max_samples)
        return math.ceil(n / self.spec.batch_samples)

    def learning_rate(self) -> float:
        """The learning rate of the next optimiser step."""
        s = self.spec
        total = s.epochs * self.batches_per_epoch()
        return learning_rate(s.lr, self.step, total, s.warmup_steps, s.cosine,
                             s.final_lr_fraction)  # fmt: skip

    @property
    def saved_model(self) -> LPAC:
        """What is validated and saved: the weights' average, or the weights."""
        if self.average is None:
            return self.model
        assert isinstance(self.average.model, LPAC)
        return self.average.model

    def _cache_features(self, progress: bool | None) -> None:
        """The frozen CNN's features, read from ``features_dir`` where computed before."""
        spec, store = self.spec, FeatureStore(self.features_dir, self.model)
        self.features = CachedFeatures(self.model, self.data, self.train_samples,
                                       spec.cached_copies, spec.symmetries, spec.seed, store,
                                       progress=progress)  # fmt: skip
        self.val_features = CachedFeatures(self.model, self.data, self.val_samples, 1, False,
                                           spec.seed, store, progress=progress)  # fmt: skip

    def policy(self) -> Policy:
        return Policy(
            model=self.saved_model,
            window_cells=self.window_cells,
            action_mean=(float(self.action_mean[0]), float(self.action_mean[1])),
            action_std=(float(self.action_std[0]), float(self.action_std[1])),
            info=self.info(),
        )

    def info(self) -> dict:
        return {
            "datasets": [str(d) for d in self.data_dirs],
            "comm_range_m": self.data.builder.spec.comm_range_m,  # of its neighbour maps and graphs
            "init_policy": self.init_policy,
            "init_cnn": self.init_cnn,
            "cnn_batchnorm": self.cnn_batchnorm,
            "train_worlds": len(self.train_worlds),
            "val_worlds": len(self.val_worlds),
            "train_samples": len(self.train_samples),
            "val_samples": len(self.val_samples),
            "spec": asdict(self.spec),
            "epochs_done": self.epoch,
            "best_val_loss": self.best_val,
            "history": [asdict(h) for h in self.history],
        }

    def run(
        self, progress: bool | None = None, after_epoch: Callable[[Trainer], None] | None = None
    ) -> list[EpochRecord]:
        """Trains to ``spec.epochs``, calling ``after_epoch`` (e.g. to draw ``losses.csv``) once
        each epoch's files are written; on Ctrl-C writes a checkpoint at the last finished batch
        and re-raises, so the next run resumes exactly there."""
        self._consistent = True
        try:
            return self._run(progress, after_epoch)
        except (KeyboardInterrupt, SystemError) as err:
            if is_interrupt(err) and self._consistent:
                self._checkpoint()
            raise

    def _run(
        self, progress: bool | None, after_epoch: Callable[[Trainer], None] | None
    ) -> list[EpochRecord]:
        spec = self.spec
        bs = spec.batch_samples
        if spec.mode == "cached-features" and self.epoch < spec.epochs:
            self._cache_features(progress)
        while self.epoch < spec.epochs:
            order, symmetries = self._epoch_order(self.epoch)
            batches = math.ceil(len(order) / bs)
            start = time.perf_counter()
            last_ckpt = time.monotonic()
            seen = 0
            self.model.train()
            frozen = frozen_part(self.model, spec.mode)
            if frozen is not None:
                frozen.eval()  # its BatchNorm statistics stay fixed too
            label = f"epoch {self.epoch + 1}/{spec.epochs}"
            with Progress(batches, label, unit="batch", enabled=progress) as bar:
                bar.advance(self.batch_in_epoch)
                for b in range(self.batch_in_epoch, batches):
                    idx = slice(b * bs, (b + 1) * bs)
                    sym = None if symmetries is None else symmetries[idx]
                    cached = None
                    if self.features is not None:
                        assert sym is not None
                        cached, sym = self.features.take(order[idx], sym)
                    batch = collate(self.data, order[idx], self.action_mean, self.action_std,
                                    sym, cached).to(spec.device)  # fmt: skip
                    # Forward (BatchNorm statistics), step and counters change together: Ctrl-C
                    # waits, and anything raised in between leaves no checkpoint of half a batch.
                    with deferred_interrupt():
                        self._consistent = False
                        loss = torch.nn.functional.mse_loss(
                            training_forward(self.model, batch, spec.bf16), batch.targets
                        )
                        if not torch.isfinite(loss):
                            raise FloatingPointError(
                                f"training loss became {float(loss)} at epoch {self.epoch + 1}, "
                                f"batch {b}; lower the learning rate"
                            )
                        self.optimizer.zero_grad(set_to_none=True)
                        loss.backward()
                        for group in self.optimizer.param_groups:
                            group["lr"] = self.learning_rate()
                        self.optimizer.step()
                        self.step += 1
                        if self.average is not None:
                            self.average.update(self.model)
                        total, count = self.running
                        size = len(order[idx])
                        self.running = (total + float(loss.detach()) * size, count + size)
                        seen += size
                        self.batch_in_epoch = b + 1
                        self._consistent = True
                    bar.advance()
                    if time.monotonic() - last_ckpt > 60 * spec.checkpoint_minutes:
                        self._checkpoint()
                        last_ckpt = time.monotonic()
            seconds = time.perf_counter() - start
            val = evaluate_loss(
                self.saved_model, self.data, self.val_samples, self.action_mean,
                self.action_std, bs, spec.bf16, self.val_features,
            )  # fmt: skip
            total, count = self.running
            self.history.append(EpochRecord(
                epoch=self.epoch + 1,
                train_loss=total / max(count, 1),
                val_loss=val,
                seconds=seconds,
                samples_per_s=seen / seconds if seconds > 0 else 0.0,
                lr=self.optimizer.param_groups[0]["lr"],
            ))  # fmt: skip
            self.epoch += 1
            self.batch_in_epoch = 0
            self.running = (0.0, 0)
            if val < self.best_val:
                self.best_val = val
                save_policy(self.policy(), self.out_dir / BEST)
            if spec.save_epochs:
                save_policy(self.policy(), self.out_dir / epoch_policy_name(self.epoch))
            self._checkpoint()
            self.write_curves()
            if after_epoch is not None:
                after_epoch(self)
        return self.history

    def write_curves(self) -> None:
        path = self.out_dir / "losses.csv"
        keys = [f.name for f in dataclasses.fields(EpochRecord)]
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(keys)
            for row in self.history:
                w.writerow([getattr(row, k) for k in keys])
