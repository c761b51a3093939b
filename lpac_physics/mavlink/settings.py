"""Settings of the bridge (``serve``) and of the offboard driver (``fly``), checked when built."""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass, field

from lpac_physics.mavlink import px4
from lpac_physics.mavlink.coordinates import GeoOrigin


def _check_bind(bind: str) -> None:
    try:
        ipaddress.IPv4Address(bind)
    except ValueError:
        raise ValueError(f"bind address {bind!r} is not an IPv4 address; e.g. 127.0.0.1 "
                         "(loopback only, the default) or 0.0.0.0 (every interface)") from None


def _check_offset(offset: int) -> None:
    if not 0 <= offset <= 65535 - px4.GCS_LOCAL_PORT - 256:
        raise ValueError(f"port offset {offset} would put ports outside 1-65535; use 0-"
                         f"{65535 - px4.GCS_LOCAL_PORT - 256}")  # fmt: skip


@dataclass(frozen=True)
class ServeConfig:
    """How ``serve`` exposes the drones.

    Vehicle i is PX4 SITL instance j = first_instance + i: system id j + 1, its ports
    ``px4.ports_of_instance(j)`` plus ``port_offset`` (PX4's for j < 10: binds 14580 + j, sends
    to 14540 + j on ``remote_host``; a block of their own beyond). It sends there until a
    client announces itself, then to that client (``server.Endpoint``); the same with the GCS
    ports when ``gcs`` is on.
    """

    bind: str = "127.0.0.1"
    remote_host: str = "127.0.0.1"
    port_offset: int = 0
    first_instance: int = 0
    speed: float = 1.0  # simulated seconds per wall second
    home: GeoOrigin = field(default_factory=lambda: GeoOrigin(*px4.DEFAULT_HOME))  # world 0,0,0
    gcs: bool = True
    signing_key: bytes | None = None
    duration_s: float = math.inf  # simulated seconds to serve

    def __post_init__(self) -> None:
        _check_bind(self.bind)
        _check_bind(self.remote_host)
        _check_offset(self.port_offset)
        if not 0 <= self.first_instance <= px4.MAX_INSTANCE:
            raise ValueError(f"--instance {self.first_instance}: need 0-{px4.MAX_INSTANCE} "
                             "(system id = instance + 1)")  # fmt: skip
        if not (math.isfinite(self.speed) and 0.01 <= self.speed <= 1000.0):
            raise ValueError(f"--speed {self.speed!r}: give a factor in [0.01, 1000] "
                             "(1 = real time)")  # fmt: skip
        if not self.duration_s > 0:
            raise ValueError(f"--duration {self.duration_s!r}: give a positive number of seconds")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing key must be 32 bytes")

    def api_ports(self, i: int) -> tuple[int, int]:
        """(bound, sent to) of vehicle i's API link."""
        p = px4.ports_of_instance(self.first_instance + i)
        return p.api_local + self.port_offset, p.api_remote + self.port_offset

    def gcs_ports(self, i: int) -> tuple[int, int]:
        """(bound, sent to) of vehicle i's GCS link."""
        p = px4.ports_of_instance(self.first_instance + i)
        return p.gcs_local + self.port_offset, p.gcs_remote + self.port_offset


@dataclass(frozen=True)
class FlyConfig:
    """How ``fly`` reaches its vehicles: vehicle i (system id i + 1) is listened for on
    ``bind``: the API client port of PX4 instance i plus the offset (14540 + i for i < 10, as
    MAVSDK's udp://:14540 listens; ``px4.ports_of_instance``)."""

    vehicles: int
    bind: str = "127.0.0.1"
    port_offset: int = 0
    home: GeoOrigin = field(default_factory=lambda: GeoOrigin(*px4.DEFAULT_HOME))
    signing_key: bytes | None = None
    ready_timeout_s: float = 60.0  # wall seconds to wait for every vehicle to be ready
    lost_after_s: float = 3.0  # wall seconds without any message: the vehicle is gone
    setpoint_rate_hz: float = 20.0  # wall-clock rate of the proof-of-life stream
    lead_s: float = 0.04  # simulated s before a control boundary that a command is computed

    def __post_init__(self) -> None:
        if not 1 <= self.vehicles <= 255:
            raise ValueError(f"--vehicles {self.vehicles}: need 1 to 255 (system ids 1..N)")
        _check_bind(self.bind)
        _check_offset(self.port_offset)
        for name in ("ready_timeout_s", "lost_after_s", "setpoint_rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not 0 <= self.lead_s < 1:
            raise ValueError(f"lead_s {self.lead_s!r}: need 0 <= lead < 1 s")

    def port(self, i: int) -> int:
        return px4.ports_of_instance(i).api_remote + self.port_offset
