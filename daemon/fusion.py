"""The fused position and heading: the inverse-variance weighted mean of the INS valid at
one epoch, with its covariance.  Pure: fixes, marks and the current indices in, a FusedFix out.

Per channel c (north, east, heading) and INS j used (delivering and not marked invalid):
    w_j = 1 / m_y,jc²                       (m_y the current RMSE estimate of INS j)
    ŷ   = Σ w_j·y_j / Σ w_j                 (longitude and heading as wrapped differences)
    σ²  = 1 / Σ w_j                         (independent INS errors, as the method assumes)
    cov_NE = Σ r_j / (m_N,j·m_E,j) / (Σ w_N · Σ w_E)   (r_j the INS's lat/lon correlation)
Until every INS used has valid estimates, the weights are equal and the covariance unknown.
Fewer than two INS usable: no fused fix (the alerts say why).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from trinav.estimator import wrap180
from trinav.records import INVALID, FusedFix, InsFix, InsIndices

MIN_FUSED = 2  # INS needed for a fused fix: one INS alone is not a cross-checked position


def _weighted_angle(values: Sequence[float], weights: Sequence[float]) -> float:
    """Weighted mean of angles in degrees as differences from the first, wrapped."""
    ref = values[0]
    total = math.fsum(weights)
    mean = ref + math.fsum(w * wrap180(v - ref) for v, w in zip(values, weights, strict=True)) / total
    return mean


def ellipse(cov_ne: tuple[float, float, float]) -> tuple[float, float, float]:
    """(σ semi-major m, σ semi-minor m, orientation of the semi-major axis in degrees from
    true north, clockwise, [0, 180)) of the covariance (σ²_N, σ²_E, cov_NE)."""
    a, b, c = cov_ne
    half_sum, half_diff = (a + b) / 2.0, (a - b) / 2.0
    root = math.hypot(half_diff, c)
    major = math.sqrt(max(half_sum + root, 0.0))
    minor = math.sqrt(max(half_sum - root, 0.0))
    theta = 0.5 * math.degrees(math.atan2(2.0 * c, a - b)) % 180.0
    return major, minor, theta


def fuse(
    t: float,
    fixes: Sequence[InsFix],
    marks: Sequence[str],
    indices: Sequence[InsIndices | None],
    min_samples: int,
) -> FusedFix | None:
    """The fused fix at epoch ``t``, or None when fewer than two INS can be used."""
    pos = [j for j, f in enumerate(fixes) if f.lat is not None and f.lon is not None and marks[j] != INVALID]
    hdg = [j for j, f in enumerate(fixes) if f.heading is not None and marks[j] != INVALID]
    if len(pos) < MIN_FUSED and len(hdg) < MIN_FUSED:
        return None
    lat = lon = heading = var_hdg = None
    cov: tuple[float, float, float] | None = None
    if len(pos) >= MIN_FUSED:
        sigmas: list[tuple[float, float, float]] = []
        for j in pos:
            ix = indices[j]
            if ix is None or not ix.valid or not ix.lat.rmse or not ix.lon.rmse:
                sigmas = []
                break
            sigmas.append((ix.lat.rmse, ix.lon.rmse, ix.correlation or 0.0))
        if sigmas:
            w_n = [1.0 / (s[0] * s[0]) for s in sigmas]
            w_e = [1.0 / (s[1] * s[1]) for s in sigmas]
        else:
            w_n = w_e = [1.0] * len(pos)
        total_n, total_e = math.fsum(w_n), math.fsum(w_e)
        lat = math.fsum(w * fixes[j].lat for w, j in zip(w_n, pos, strict=True)) / total_n  # type: ignore[operator]
        lon = wrap180(_weighted_angle([fixes[j].lon for j in pos], w_e))  # type: ignore[misc]
        if lon == 180.0:
            lon = -180.0
        if sigmas:
            c_ne = math.fsum(r / (sn * se) for sn, se, r in sigmas) / (total_n * total_e)
            cov = (1.0 / total_n, 1.0 / total_e, c_ne)
    else:
        pos = []
    if len(hdg) >= MIN_FUSED:
        s_h: list[float] = []
        for j in hdg:
            ix = indices[j]
            if ix is None or not ix.valid or ix.hdg.n < min_samples or not ix.hdg.rmse:
                s_h = []
                break
            s_h.append(ix.hdg.rmse)
        w_h = [1.0 / (s * s) for s in s_h] if s_h else [1.0] * len(hdg)
        heading = _weighted_angle([fixes[j].heading for j in hdg], w_h) % 360.0  # type: ignore[misc]
        if heading >= 360.0:
            heading = 0.0
        if s_h:
            var_hdg = 1.0 / math.fsum(w_h)
    else:
        hdg = []
    return FusedFix(
        time=t,
        lat=lat,
        lon=lon,
        heading=heading,
        used_position=tuple(pos),
        used_heading=tuple(hdg),
        cov_ne=cov,
        var_hdg=var_hdg,
    )
