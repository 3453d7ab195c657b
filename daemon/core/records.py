"""The values on the pipeline's arrows.

drivers → Reading → sampler → Sample → estimator → InsIndices → emitter → sentence text → outputs
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

CHANNELS = ("lat", "lon", "hdg")


@dataclass(frozen=True, slots=True)
class Reading:
    """What one INS said at one time.

    A position sentence gives lat/lon and no heading, a heading sentence the opposite;
    the sampler tracks position and heading separately.  ``time`` is UTC seconds since the
    UNIX epoch taken from the sentence (see docs/nmea0183.md, the time rule), ``received`` the
    monotonic clock at reception (used only for timeouts in live mode).
    """

    ins: int  # 0-based index of the [[ins]] entry
    time: float
    lat: float | None = None  # degrees, north positive
    lon: float | None = None  # degrees, east positive
    heading: float | None = None  # degrees true, [0, 360)
    received: float = 0.0
    sog: float | None = None  # speed over ground, knots
    cog: float | None = None  # course over ground, degrees true, [0, 360)


@dataclass(frozen=True, slots=True)
class InsFix:
    """One INS at one tick time: interpolated position and heading, the latest speed and
    course over ground (None = missing)."""

    lat: float | None
    lon: float | None
    heading: float | None
    sog: float | None = None  # knots
    cog: float | None = None  # degrees true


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
    dof: float | None = None  # ν, the effective degrees of freedom of rmse (L's and GST's widening)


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
    # only two INS at this tick: their difference apportioned by the last three-INS ratio
    pair: bool = False


# Integrity marks (IEC 61924-2 asks an INS for valid / doubtful / invalid marking)
VALID = "valid"
DOUBTFUL = "doubtful"
INVALID = "invalid"


@dataclass(frozen=True, slots=True)
class FusedFix:
    """The combined position and heading of the INS valid at one epoch (daemon/core/fusion.py).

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
    sog: float | None = None  # knots, of the INS used for the position that give it
    cog: float | None = None  # degrees true


# A frozen dataclass of numpy columns rather than one Reading per line: building 777,600
# Reading objects a day costs more than parsing them columnar (docs/performance.md).
# The arrays are never written after construction, so the block is a value like Reading.
@dataclass(frozen=True, slots=True)
class ReadingBlock:
    """Readings in time order of arrival, as columns: one row per reading, NaN where a
    Reading has None (a position row has no heading, a heading row no position).  The
    speed and course columns may be left out (None): a block of rows without them."""

    ins: np.ndarray  # int64, 0-based [[ins]] index
    time: np.ndarray  # float64, UTC seconds
    lat: np.ndarray  # float64, degrees north, NaN = none
    lon: np.ndarray  # float64, degrees east, NaN = none
    heading: np.ndarray  # float64, degrees true, NaN = none
    received: np.ndarray  # float64, monotonic reception time
    # float64, knots / degrees true, NaN = none; None only until __post_init__ fills NaN
    sog: np.ndarray = None  # type: ignore[assignment]  # a block of rows without them
    cog: np.ndarray = None  # type: ignore[assignment]  # a block of rows without them

    def __post_init__(self) -> None:
        for name in ("sog", "cog"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(self.time.size, math.nan))

    def __len__(self) -> int:
        return int(self.time.size)

    @staticmethod
    def empty() -> ReadingBlock:
        f = np.empty(0, np.float64)
        return ReadingBlock(np.empty(0, np.int64), f, f, f, f, f)

    @staticmethod
    def of(readings: Sequence[Reading]) -> ReadingBlock:
        """The block of these readings (a block of one for a single live reading)."""
        if not readings:
            return ReadingBlock.empty()
        nan = math.nan
        return ReadingBlock(
            np.array([r.ins for r in readings], np.int64),
            np.array([r.time for r in readings], np.float64),
            np.array([nan if r.lat is None else r.lat for r in readings], np.float64),
            np.array([nan if r.lon is None else r.lon for r in readings], np.float64),
            np.array([nan if r.heading is None else r.heading for r in readings], np.float64),
            np.array([r.received for r in readings], np.float64),
            np.array([nan if r.sog is None else r.sog for r in readings], np.float64),
            np.array([nan if r.cog is None else r.cog for r in readings], np.float64),
        )

    @staticmethod
    def concat(blocks: Sequence[ReadingBlock]) -> ReadingBlock:
        blocks = [b for b in blocks if len(b)]
        if not blocks:
            return ReadingBlock.empty()
        if len(blocks) == 1:
            return blocks[0]
        return ReadingBlock(*(np.concatenate([getattr(b, f) for b in blocks]) for f in _BLOCK_FIELDS))

    def take(self, rows: np.ndarray | slice) -> ReadingBlock:
        return ReadingBlock(*(getattr(self, f)[rows] for f in _BLOCK_FIELDS))

    def last_rows(self) -> dict[int, int]:
        """The row of each INS's last reading in the block, by INS."""
        if self.ins.size > 64:  # a long block: each INS's last row, found in numpy
            ins, at = np.unique(self.ins[::-1], return_index=True)
            return dict(zip(ins.tolist(), (self.ins.size - 1 - at).tolist(), strict=True))
        return {j: row for row, j in enumerate(self.ins.tolist())}  # the last row of each wins

    def reading(self, row: int) -> Reading:
        """The reading of one row."""
        return self.take(slice(row, row + 1)).readings()[0]

    def readings(self) -> list[Reading]:
        """The same readings one by one (live outputs, tests, per-reading consumers)."""

        def opt(values: np.ndarray) -> list[float | None]:
            return [None if v != v else v for v in values.tolist()]  # NaN → None

        return [
            Reading(i, t, la, lo, h, rc, sg, cg)
            for i, t, la, lo, h, rc, sg, cg in zip(
                self.ins.tolist(),
                self.time.tolist(),
                opt(self.lat),
                opt(self.lon),
                opt(self.heading),
                self.received.tolist(),
                opt(self.sog),
                opt(self.cog),
                strict=True,
            )
        ]


_BLOCK_FIELDS = ("ins", "time", "lat", "lon", "heading", "received", "sog", "cog")
