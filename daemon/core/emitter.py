"""Indices → sentences: $PTNVA, $PTNVL and $PTNVP per INS per tick (issue 2's interface),
and the fused fix → GGA, RMC, VTG, HDT, THS, GST, in that order within an epoch.

The order and GGA's filled fields are what real consumers take (docs/sentences.md):
gpsd 3.22 writes a GST's values into its ATT report (invalid JSON) when GST comes between
an epoch's position and its heading, and loses the fix mode when RMC precedes GGA; Signal
K's parser drops a GGA with more than four empty fields.

Status letter of $PTNVA/$PTNVL: A valid, P valid but only two INS at this tick (the pair's
difference apportioned by the last three-INS ratio, daemon/core/estimator.py), D doubtful (the
integrity mark, daemon/core/integrity.py), V not valid (not delivering, fewer than min_samples in
the window, or marked invalid by the integrity check).  Numeric fields are shown for A, P
and D, empty for V.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass

from trinav.core.fusion import ellipse
from trinav.core.records import DOUBTFUL, INVALID, FusedFix, InsIndices
from trinav.core.sentences import GGA, GST, HDT, RMC, THS, TNVA, TNVL, TNVP, VTG, ddmmyy, hhmmss

Apriori = tuple[float | None, float | None, float | None]


@dataclass(frozen=True, slots=True)
class Sentence:
    """One emitted line; ``kind`` (e.g. "TNVA") lets each output choose what it takes."""

    kind: str
    text: str
    time: float | None = None  # the data time it describes (the 61162-450 TAG block's c:)


PROPRIETARY_KINDS = frozenset({"TNVA", "TNVL", "TNVP"})
FUSED_KINDS = frozenset({"GGA", "RMC", "VTG", "HDT", "THS", "GST"})
ALERT_KINDS = frozenset({"ALR", "ALF"})

GGA_QUALITY = 6  # estimated (dead reckoning): what an inertial position is, to IEC 61162-1
GGA_SATELLITES = "00"  # satellites in use: none (an inertial fix)
GGA_HDOP = 99.9  # the top of HDOP's range: no satellite geometry (the accuracy is in GST)
RMC_MODE = "E"  # estimated (dead reckoning), RMC's and VTG's mode indicator
KMH_PER_KNOT = 1.852


def status_letter(ix: InsIndices, mark: str | None) -> str:
    """The status of $PTNVA/$PTNVL: A valid, P valid from a pair, D doubtful, V invalid or
    not yet estimated (the module's docstring)."""
    if not ix.valid or mark == INVALID:
        return "V"
    return "D" if mark == DOUBTFUL else "P" if ix.pair else "A"


class Emitter:
    def __init__(self, manufacturer: str, probability: float, min_samples: int, talker: str = "IN") -> None:
        self.manufacturer = manufacturer
        self.probability = f"{probability:g}"
        self.min_samples = min_samples
        self.talker = talker
        self._addresses = (TNVA.address(manufacturer), TNVL.address(manufacturer), TNVP.address(manufacturer))
        self._time: tuple[float, str] | None = None  # the last tick's hhmmss: a tick's sentences share it
        self._date: tuple[int, str] | None = None  # the last UTC day's ddmmyy

    def _hhmmss(self, tick: float) -> str:
        cached = self._time
        if cached is None or cached[0] != tick:
            cached = self._time = (tick, hhmmss(tick))
        return cached[1]

    def _ddmmyy(self, t: float) -> str:
        day = math.floor(t) // 86_400  # what ddmmyy reads of t: the UTC day of its whole second
        cached = self._date
        if cached is None or cached[0] != day:
            cached = self._date = (day, ddmmyy(t))
        return cached[1]

    def render(
        self,
        indices: Sequence[InsIndices],
        apriori: Sequence[Apriori],
        marks: Sequence[str] | None = None,
        kinds: Collection[str] = PROPRIETARY_KINDS,
    ) -> list[Sentence]:
        out: list[Sentence] = []
        both = "TNVA" in kinds or "TNVL" in kinds
        for j, (ix, prior) in enumerate(zip(indices, apriori, strict=True)):
            if both:
                out.extend(self.render_ins(ix, marks[j] if marks is not None else None))
            if "TNVP" in kinds:
                out.append(self.render_apriori(ix.tick, ix.ins, prior))
        return out

    def render_fused(self, fix: FusedFix, kinds: Collection[str] = FUSED_KINDS) -> list[Sentence]:
        """GGA, RMC (position, SOG/COG), VTG (SOG/COG), HDT, THS (heading), then GST (position
        accuracy) of the fused fix, those asked for."""
        t, talker = fix.time, self.talker
        time = self._hhmmss(t)  # the epoch's sentences share it (and a tick's at the same time)
        out: list[Sentence] = []
        if fix.lat is not None:  # GGA before RMC: gpsd 3.22 loses the fix mode the other way round
            if "GGA" in kinds:
                values: dict[str, object] = {
                    "time": time,
                    "lat": fix.lat,
                    "lon": fix.lon,
                    "quality": GGA_QUALITY,
                    "satellites": GGA_SATELLITES,
                    "hdop": GGA_HDOP,
                }
                out.append(Sentence("GGA", GGA.render(talker, values), t))
            if "RMC" in kinds:
                values = {
                    "time": time,
                    "status": "A",
                    "lat": fix.lat,
                    "lon": fix.lon,
                    "sog": fix.sog,
                    "cog": fix.cog,
                    "date": self._ddmmyy(t),
                    "mode": RMC_MODE,
                }
                out.append(Sentence("RMC", RMC.render(talker, values), t))
            if "VTG" in kinds and (fix.sog is not None or fix.cog is not None):
                values = {
                    "cog": fix.cog,
                    "sog": fix.sog,
                    "sog_kmh": None if fix.sog is None else fix.sog * KMH_PER_KNOT,
                    "mode": RMC_MODE,
                }
                out.append(Sentence("VTG", VTG.render(talker, values), t))
        if fix.heading is not None:
            if "HDT" in kinds:
                out.append(Sentence("HDT", HDT.render(talker, {"heading": fix.heading}), t))
            if "THS" in kinds:
                out.append(Sentence("THS", THS.render(talker, {"heading": fix.heading, "mode": "A"}), t))
        # GST last: before the heading, gpsd 3.22 writes GST's values into its ATT report
        if fix.lat is not None and "GST" in kinds and fix.cov_ne is not None:
            major, minor, orientation = ellipse(fix.cov_ne)
            values = {
                "time": time,
                "major": major,
                "minor": minor,
                "orientation": orientation,
                "lat_sd": fix.cov_ne[0] ** 0.5,
                "lon_sd": fix.cov_ne[1] ** 0.5,
            }
            out.append(Sentence("GST", GST.render(talker, values), t))
        return out

    def render_apriori(self, tick: float, ins: int, prior: Apriori) -> Sentence:
        """A when the a priori RMSE of latitude and longitude are known (heading may lag)."""
        known = prior[0] is not None and prior[1] is not None
        row = (
            self._hhmmss(tick),
            ins + 1,
            prior[0] if known else None,
            prior[1] if known else None,
            prior[2] if known else None,
            "A" if known else "V",
        )
        return Sentence("TNVP", TNVP.render_row(self._addresses[2], row), tick)

    def render_ins(self, ix: InsIndices, mark: str | None = None) -> list[Sentence]:
        ok = ix.valid and mark != INVALID
        hdg_ok = ok and ix.hdg.n >= self.min_samples
        status = status_letter(ix, mark)
        time, ins = self._hhmmss(ix.tick), ix.ins + 1
        lat, lon, hdg, n, r = ix.lat, ix.lon, ix.hdg, ix.n, ix.correlation
        if ok:
            a = [time, ins, n, lat.rmse, lon.rmse, None, lat.kurtosis, lon.kurtosis, None, r, status]
            lim = [time, ins, self.probability, lat.limiting_error, lon.limiting_error, None, status]
            if hdg_ok:
                a[5], a[8], lim[5] = hdg.rmse, hdg.kurtosis, hdg.limiting_error
        else:  # V: the numbers left empty
            a = [time, ins, n, None, None, None, None, None, None, None, status]
            lim = [time, ins, self.probability, None, None, None, status]
        return [
            Sentence("TNVA", TNVA.render_row(self._addresses[0], a), ix.tick),
            Sentence("TNVL", TNVL.render_row(self._addresses[1], lim), ix.tick),
        ]
