"""GPS-like horizontal positions: fixes at a fixed rate, white noise, a slow bias, dropouts.

At fix k (time k / rate) every receiver reports

    z_k = p_k + b_k + n_k,   n_k ~ N(0, sigma_n^2 I),
    b_{k+1} = phi b_k + sigma_b sqrt(1 - phi^2) w_k,   phi = exp(-dt / tau_b),   w_k ~ N(0, I),

a first-order Gauss-Markov bias: a random walk that slowly forgets (correlation time tau_b), with
stationary standard deviation sigma_b per axis; b_0 is drawn from that stationary law. A fix is
lost with probability p_drop (independently per receiver and fix; the first fix is never lost);
a lost fix leaves the last one in place. The random draws per fix are always the same three
arrays (noise, bias innovation, dropout uniforms), so a seed gives the same noise whatever the
dropout probability.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GpsParams:
    """Receiver model. Defaults: a u-blox M8/M9-class receiver (the Holybro X500's GPS modules)."""

    rate_hz: float = 10.0  # Hz; u-blox NEO-M8N/M9N navigation update rate (up to 10/25 Hz)
    noise_sigma_m: float = 0.5  # m per axis, white; fix-to-fix scatter of a single-band receiver
    bias_sigma_m: float = 2.0  # m per axis, stationary std; with the white part ~2.5 m CEP
    # (u-blox NEO-M8N datasheet: horizontal accuracy 2.5 m CEP)
    bias_time_constant_s: float = 300.0  # s; multipath/ionosphere errors drift over minutes
    dropout_probability: float = 0.0  # per fix; 0 = never lost

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"GpsParams.rate_hz must be a positive number, got {self.rate_hz}")
        for name in ("noise_sigma_m", "bias_sigma_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"GpsParams.{name} must be >= 0 (0 disables it), got {value}")
        if not self.bias_time_constant_s > 0:
            raise ValueError(
                f"GpsParams.bias_time_constant_s must be > 0, got {self.bias_time_constant_s}"
            )
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ValueError(
                f"GpsParams.dropout_probability must be in [0, 1), got {self.dropout_probability}"
            )

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


class GpsReceivers:
    """N receivers; call :meth:`fix` once per GPS period with the true positions (N, D)."""

    def __init__(
        self, params: GpsParams, num_robots: int, rng: np.random.Generator, dims: int = 2
    ) -> None:
        self.params = params
        self.rng = rng
        self.shape = (num_robots, dims)
        self.bias_m = params.bias_sigma_m * rng.standard_normal(self.shape)
        self.measured_m: np.ndarray | None = None
        self.fixes = 0
        self.dropped = np.zeros(num_robots, dtype=np.int64)
        self.age_s = np.zeros(num_robots)
        self._phi = math.exp(-params.period_s / params.bias_time_constant_s)

    def fix(self, true_positions_m: np.ndarray) -> np.ndarray:
        """Take one fix of every receiver; returns the measured positions (N, D) (a copy)."""
        p = self.params
        noise = self.rng.standard_normal(self.shape)
        innovation = self.rng.standard_normal(self.shape)
        lost = self.rng.random(self.shape[0]) < p.dropout_probability
        reading = true_positions_m + self.bias_m + p.noise_sigma_m * noise
        if self.measured_m is None:
            self.measured_m = reading
        else:
            self.measured_m = np.where(lost[:, None], self.measured_m, reading)
            self.dropped += lost
            self.age_s = np.where(lost, self.age_s + p.period_s, 0.0)
        self.bias_m = self._phi * self.bias_m + (
            p.bias_sigma_m * math.sqrt(1.0 - self._phi**2) * innovation
        )
        self.fixes += 1
        return self.measured_m.copy()
