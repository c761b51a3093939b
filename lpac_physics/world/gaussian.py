"""Gaussian importance features and their exact rasterisation onto the grid (the paper's IDF).

A feature k is an isotropic 2-D normal density N(mu_k, sigma_k^2 I) scaled by alpha_k. The value
of a cell is sum_k alpha_k * P_k(cell), where P_k(cell) is the exact probability mass of the cell
(a product of two 1-D normal CDF differences), counted only where the cell midpoint lies within
``truncation_sigmas * sigma_k`` of mu_k. The map is then scaled so that its maximum cell is 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpac_physics import _kernels


@dataclass(frozen=True)
class GaussianFeatures:
    """M Gaussian features: ``means_m`` (M, 2) in metres, ``sigmas_m`` (M,), ``scales`` (M,)."""

    means_m: np.ndarray
    sigmas_m: np.ndarray
    scales: np.ndarray

    def __post_init__(self) -> None:
        means = np.asarray(self.means_m, dtype=np.float64).reshape(-1, 2)
        sigmas = np.asarray(self.sigmas_m, dtype=np.float64).reshape(-1)
        scales = np.asarray(self.scales, dtype=np.float64).reshape(-1)
        if not (len(means) == len(sigmas) == len(scales)):
            raise ValueError(
                f"features need one mean, sigma and scale each; got {len(means)} means, "
                f"{len(sigmas)} sigmas, {len(scales)} scales"
            )
        for name, arr in (("mean", means), ("sigma", sigmas), ("scale", scales)):
            if not np.all(np.isfinite(arr)):
                k = int(np.argmin(np.isfinite(arr).reshape(len(arr), -1).all(axis=1)))
                raise ValueError(f"feature {k}: {name} is not finite")
        if np.any(sigmas <= 0):
            k = int(np.argmin(sigmas > 0))
            raise ValueError(f"feature {k}: sigma must be > 0, got {sigmas[k]:g}")
        if np.any(scales < 0):
            k = int(np.argmin(scales >= 0))
            raise ValueError(f"feature {k}: scale must be >= 0, got {scales[k]:g}")
        object.__setattr__(self, "means_m", means)
        object.__setattr__(self, "sigmas_m", sigmas)
        object.__setattr__(self, "scales", scales)

    def __len__(self) -> int:
        return len(self.sigmas_m)


def random_features(
    rng: np.random.Generator,
    count: int,
    size_m: tuple[float, float],
    sigma_range_m: tuple[float, float],
    scale_range: tuple[float, float],
) -> GaussianFeatures:
    """The paper's random world: means uniform in the world, sigma and scale uniform in ranges."""
    means = rng.uniform((0.0, 0.0), size_m, size=(count, 2))
    return features_at(rng, means, sigma_range_m, scale_range)


def features_at(
    rng: np.random.Generator,
    means_m: np.ndarray,
    sigma_range_m: tuple[float, float],
    scale_range: tuple[float, float],
) -> GaussianFeatures:
    """One Gaussian per point (M, 2) in metres, sigma ~ U[sigma_range_m] and scale ~
    U[scale_range]: the paper's real-world (traffic-light) worlds."""
    means = np.asarray(means_m, dtype=np.float64)
    if means.ndim != 2 or means.shape[1] != 2:
        raise ValueError(f"points_m must have shape (M, 2), got {means.shape}")
    low, high = sigma_range_m
    if not 0 < low <= high:
        raise ValueError(f"sigma_range_m must satisfy 0 < low <= high, got {sigma_range_m!r}")
    low, high = scale_range
    if not 0 <= low <= high:
        raise ValueError(f"scale_range must satisfy 0 <= low <= high, got {scale_range!r}")
    sigmas = rng.uniform(*sigma_range_m, size=len(means))
    scales = rng.uniform(*scale_range, size=len(means))
    return GaussianFeatures(means, sigmas, scales)


def rasterize(
    features: GaussianFeatures,
    shape: tuple[int, int],
    resolution_m: float,
    truncation_sigmas: float = 2.0,
    normalize: bool = True,
) -> np.ndarray:
    """Exact per-cell integrals of the truncated, scaled Gaussians; (W, H) float64.

    With ``normalize`` the result is divided by its maximum (an all-zero map stays zero).
    Cost: one outer product over each feature's (2 t sigma / resolution)^2 bounding box.
    """
    out = np.zeros(shape, dtype=np.float64)
    _kernels.rasterize_gaussians(
        features.means_m, features.sigmas_m, features.scales,
        float(resolution_m), float(truncation_sigmas), out,
    )  # fmt: skip
    if normalize:
        peak = out.max()
        if peak > 0:
            out /= peak
    return out
