"""ENU (inside) <-> NED (on the wire), body FLU <-> FRD, and geodetic coordinates.

The world frame is ENU (x east, y north, z up) with its origin at the world's corner; PX4's local
frame is NED about each vehicle's local origin and its body frame FRD. Geodetic positions use
PX4's azimuthal equidistant projection (``map_projection``) about the world origin's latitude
and longitude, as PX4 SITL places its simulated world at PX4_HOME_LAT/LON/ALT.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH
_H = np.sqrt(0.5)
# ENU -> NED rotation (pi about (1, 1, 0)/sqrt 2) and FRD -> FLU (pi about x), w x y z
Q_NED_ENU = np.array([0.0, _H, _H, 0.0])
Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """(..., 3) ENU vectors as NED (also NED -> ENU: the map is its own inverse)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


ned_to_enu = enu_to_ned


def yaw_enu_to_ned(yaw_rad: np.ndarray) -> np.ndarray:
    """ENU heading (from east towards north) -> NED yaw (from north towards east), in (-pi, pi]."""
    return wrap_pi(0.5 * np.pi - np.asarray(yaw_rad, dtype=np.float64))


yaw_ned_to_enu = yaw_enu_to_ned


def wrap_pi(a: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (..., 4) w x y z quaternions."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)  # fmt: skip


def attitude_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """(N, 4) body-FLU-in-ENU attitudes (MuJoCo) -> body-FRD-in-NED (PX4), w >= 0.

    Q_NED_ENU * q * Q_FLU_FRD multiplied out (``quat_multiply`` is the reference in tests)."""
    w, x, y, z = np.asarray(q_enu_flu, dtype=np.float64).T
    q = np.empty((len(w), 4))
    q[:, 0], q[:, 1], q[:, 2], q[:, 3] = -(w + z), -(x + y), y - x, z - w
    q /= np.sqrt((q * q).sum(axis=1, keepdims=True))
    return np.where(q[:, :1] < 0, -q, q)


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of unit w x y z quaternions (body -> parent)."""
    w, x, y, z = np.asarray(q, dtype=np.float64).T
    r = np.empty((len(w), 3, 3))
    r[:, 0, 0], r[:, 0, 1] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z)
    r[:, 0, 2], r[:, 1, 0] = 2 * (x * z + w * y), 2 * (x * y + w * z)
    r[:, 1, 1], r[:, 1, 2] = 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r[:, 2, 0], r[:, 2, 1] = 2 * (x * z - w * y), 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def euler_zyx(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (rad) of (N, 4) w x y z quaternions, ZYX convention (PX4's Eulerf)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def rates_flu_to_frd(w: np.ndarray) -> np.ndarray:
    """(N, 3) body rates FLU -> FRD (and back)."""
    w = np.asarray(w, dtype=np.float64)
    return np.stack([w[..., 0], -w[..., 1], -w[..., 2]], axis=-1)


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the world origin (ENU 0, 0, 0): latitude, longitude (deg), AMSL
    altitude (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat_deg < 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(
                f"home {self.lat_deg:g}, {self.lon_deg:g}: need latitude in (-90, 90) and "
                "longitude in [-180, 180] degrees, e.g. --home 47.397742,8.545594,488"
            )
        if not np.isfinite(self.alt_m):
            raise ValueError(f"home altitude {self.alt_m!r} is not a finite number of metres")

    @classmethod
    def parse(cls, text: str) -> GeoOrigin:
        """'LAT,LON,ALT' (degrees, degrees, metres AMSL)."""
        parts = text.split(",")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise ValueError(
                f"home {text!r}: expected LAT,LON,ALT in degrees and metres, e.g. "
                "47.397742,8.545594,488"
            ) from None
        return cls(lat, lon, alt)

    def to_geodetic(self, p_enu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) world ENU positions -> latitude, longitude (deg), AMSL altitude (m)."""
        p = np.asarray(p_enu, dtype=np.float64)
        lat0, lon0 = np.radians(self.lat_deg), np.radians(self.lon_deg)
        x = p[..., 1] / EARTH_RADIUS_M  # north
        y = p[..., 0] / EARTH_RADIUS_M  # east
        c = np.hypot(x, y)
        sin_c, cos_c = np.sin(c), np.cos(c)
        ratio = np.where(c > 0, sin_c / np.where(c > 0, c, 1.0), 1.0)
        lat = np.arcsin(cos_c * np.sin(lat0) + x * ratio * np.cos(lat0))
        lon = lon0 + np.arctan2(y * sin_c, c * np.cos(lat0) * cos_c - x * np.sin(lat0) * sin_c)
        lon = np.where(c > 0, lon, lon0)
        return np.degrees(lat), np.degrees(lon), self.alt_m + p[..., 2]

    def to_enu(self, lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
        """Latitude, longitude (deg), AMSL altitude (m) -> (N, 3) world ENU positions."""
        lat, lon = np.radians(lat_deg), np.radians(lon_deg)
        lat0, lon0 = np.radians(self.lat_deg), np.radians(self.lon_deg)
        cos_dlon = np.cos(lon - lon0)
        arg = np.clip(np.sin(lat0) * np.sin(lat) + np.cos(lat0) * np.cos(lat) * cos_dlon, -1, 1)
        c = np.arccos(arg)
        k = np.where(c > 0, c / np.where(c > 0, np.sin(c), 1.0), 1.0)
        north = k * (np.cos(lat0) * np.sin(lat) - np.sin(lat0) * np.cos(lat) * cos_dlon)
        east = k * np.cos(lat) * np.sin(lon - lon0)
        up = np.asarray(alt_m, dtype=np.float64) - self.alt_m
        return np.stack([east * EARTH_RADIUS_M, north * EARTH_RADIUS_M, up], axis=-1)
