"""WGS-84 geometry and the angle rules: the one place for the Earth's radii of curvature and
for keeping longitudes and headings in range.  The estimator (deviations in metres), the
sampler (interpolated longitude and heading), fusion, the simulator and the report use them.

Scalars in pure ``math`` (the per-tick paths); arrays with numpy (the simulator, the report).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

WGS84_A = 6_378_137.0  # m, semi-major axis
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared, 6.69437999014e-3
DEG = math.pi / 180.0


def radii(lat_deg: float) -> tuple[float, float]:
    """Meridian (M) and prime-vertical (N) radii of curvature of WGS-84 at a latitude, metres:
    a north offset of d° is M·d·DEG metres, an east one N·cos φ·d·DEG."""
    s = math.sin(lat_deg * DEG)
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A * (1.0 - WGS84_E2) / (w * math.sqrt(w)), WGS84_A / math.sqrt(w)


def meridian_radius(lat_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """M of ``radii`` for an array of latitudes (metres per radian of latitude)."""
    s = np.sin(np.radians(lat_deg))
    return np.asarray(WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s) ** 1.5, dtype=np.float64)


def prime_vertical_radius(lat_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """N of ``radii`` for an array of latitudes (N·cos φ metres per radian of longitude)."""
    s = np.sin(np.radians(lat_deg))
    return np.asarray(WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s), dtype=np.float64)


def wrap180(angle: float) -> float:
    """An angle in degrees wrapped to (−180, 180]: differences of longitudes and headings."""
    a = math.fmod(angle, 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


def heading360(angle: float) -> float:
    """A heading in degrees wrapped to [0, 360)."""
    h = math.fmod(angle, 360.0)
    return h + 360.0 if h < 0 else h


def wrap180_array(angle: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``wrap180`` of each element, with the same operations (the sampler's block of ticks)."""
    a = np.fmod(angle, 360.0)
    return np.asarray(np.where(a <= -180.0, a + 360.0, np.where(a > 180.0, a - 360.0, a)), dtype=np.float64)


def heading360_array(angle: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``heading360`` of each element, with the same operations."""
    h = np.fmod(angle, 360.0)
    return np.asarray(np.where(h < 0, h + 360.0, h), dtype=np.float64)


def wrap_lon(lon: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Longitudes in [−180, 180) (the simulator's tracks)."""
    return np.asarray((np.asarray(lon, dtype=np.float64) + 180.0) % 360.0 - 180.0)


def wrap_hdg(hdg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Headings in [0, 360); a tiny negative value must not come back as 360.0."""
    h = np.asarray(hdg, dtype=np.float64) % 360.0
    return np.asarray(np.where(h >= 360.0, 0.0, h), dtype=np.float64)
