"""The values on the pipeline's arrows.

drivers → Reading → sampler → Sample → estimator → InsIndices → emitter → sentence text → outputs
"""

from __future__ import annotations

from dataclasses import dataclass, field

CHANNELS = ("lat", "lon", "hdg")


@dataclass(frozen=True, slots=True)
class Reading:
    """What one INS said at one time.

    A position sentence gives lat/lon and no heading, a heading sentence the opposite;
    the sampler tracks position and heading separately.  ``time`` is UTC seconds since the
    UNIX epoch taken from the sentence (see the README's time rule), ``received`` the
    monotonic clock at reception (used only for timeouts in live mode).
    """

    ins: int  # 0-based index of the [[ins]] entry
    time: float
    lat: float | None = None  # degrees, north positive
    lon: float | None = None  # degrees, east positive
    heading: float | None = None  # degrees true, [0, 360)
    received: float = 0.0


@dataclass(frozen=True, slots=True)
class InsFix:
    """One INS at one tick time: interpolated position and heading (None = missing)."""

    lat: float | None
    lon: float | None
    heading: float | None


@dataclass(frozen=True, slots=True)
class Sample:
    """The sampler's output for one tick: one fix per INS, in configuration order."""

    tick: float
    fixes: tuple[InsFix, ...]


@dataclass(frozen=True, slots=True)
class ChannelIndices:
    """Accuracy indices of one INS in one channel (lat and lon in metres, hdg in degrees)."""

    n: int
    rmse: float | None  # m_y = k·m_u
    kurtosis: float | None  # excess kurtosis E of the window
    kurtosis_bound: float | None  # E_h, max E over the kurtosis horizon
    limiting_error: float | None  # L at probability P
    clamped: bool = False  # Grubbs: the variance estimate came out below the floor and was raised to it


@dataclass(frozen=True, slots=True)
class InsIndices:
    """All indices of one INS at one tick."""

    ins: int
    tick: float
    n: int
    valid: bool  # status A (True) or V (False)
    lat: ChannelIndices
    lon: ChannelIndices
    hdg: ChannelIndices
    correlation: float | None  # r of lat/lon deviations
    deviation: tuple[float | None, float | None, float | None] = field(default=(None, None, None))


# Integrity marks (IEC 61924-2 asks an INS for valid / doubtful / invalid marking)
VALID = "valid"
DOUBTFUL = "doubtful"
INVALID = "invalid"


@dataclass(frozen=True, slots=True)
class FusedFix:
    """The combined position and heading of the INS valid at one epoch (daemon/fusion.py).

    ``cov_ne`` is the fused covariance (σ²_north, σ²_east, cov_north_east) in m², None until
    every INS used has valid estimates (equal weights meanwhile); ``var_hdg`` likewise, deg²."""

    time: float
    lat: float | None
    lon: float | None
    heading: float | None
    used_position: tuple[int, ...]
    used_heading: tuple[int, ...]
    cov_ne: tuple[float, float, float] | None = None
    var_hdg: float | None = None
