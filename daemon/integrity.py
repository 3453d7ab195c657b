"""Integrity marks of each INS: valid, doubtful, invalid (IEC 61924-2's marking).

Pure: one tick's sample and indices in, one mark per INS out; no I/O, no clock.

At each accuracy tick, for the INS that delivered a position:

* The trusted set R is the delivering INS not marked invalid.  Their deviations are taken
  from the mean of R, and each INS's exceedance is q_j = max over lat, lon, hdg of
  |deviation| / (doubtful_factor · L), with L the limiting error of the last tick at which
  the INS was valid: a deviation must not widen its own limit first, and a persistent fault,
  which the window's L slowly absorbs, is held against the accuracy the INS had before it.
  While L is unknown, q = 0.
* Isolation: while R holds three or more INS and its worst q exceeds 1, that INS is
  doubtful and leaves R, and the mean is taken again without it.  Three INS can isolate one
  fault: a fault D on one INS moves the mean of three by D/3, which would otherwise make
  the two good INS look doubtful too.  When two INS are left and disagree, both are
  doubtful (which one is right cannot be told).
* An INS doubtful ``fail_after`` ticks in a row, or not delivering a position (once it has
  delivered one: at start-up an INS not heard from yet is only not estimated), is invalid.
  An invalid INS is compared with the mean of the final R (of the invalid INS themselves when R
  is empty, e.g. all came back from a gap); it is valid again after ``recover_after``
  consistent ticks in a row (q ≤ 1).

The marks select the INS of the fused position (daemon/fusion.py) and the status letter of
$PTNVA/$PTNVL (A valid, D doubtful, V invalid or not yet estimated).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from trinav.config import IntegrityConfig
from trinav.estimator import DEG, radii, wrap180
from trinav.records import DOUBTFUL, INVALID, VALID, InsFix, InsIndices

Limits = tuple[float | None, float | None, float | None]  # L_lat m, L_lon m, L_hdg deg


def deviations_from(
    fixes: Sequence[InsFix], reference: Sequence[int]
) -> list[tuple[float | None, float | None, float | None]]:
    """(north m, east m, heading deg) of every INS from the mean of the ``reference`` INS;
    None where the INS or the reference lacks the channel."""
    out: list[tuple[float | None, float | None, float | None]] = [(None, None, None)] * len(fixes)
    pos = [i for i in reference if fixes[i].lat is not None and fixes[i].lon is not None]
    hdg = [i for i in reference if fixes[i].heading is not None]
    lat_mean = lon_mean = hdg_mean = None
    if pos:
        lat_mean = math.fsum(fixes[i].lat for i in pos) / len(pos)  # type: ignore[misc]
        lon_ref = fixes[pos[0]].lon
        lon_mean = lon_ref + math.fsum(wrap180(fixes[i].lon - lon_ref) for i in pos) / len(pos)  # type: ignore[operator]
    if hdg:
        h_ref = fixes[hdg[0]].heading
        hdg_mean = h_ref + math.fsum(wrap180(fixes[i].heading - h_ref) for i in hdg) / len(hdg)  # type: ignore[operator]
    m_radius = east_scale = 0.0
    if lat_mean is not None:
        m_radius, n_radius = radii(lat_mean)
        m_radius *= DEG
        east_scale = n_radius * math.cos(lat_mean * DEG) * DEG
    for i, f in enumerate(fixes):
        north = east = head = None
        if lat_mean is not None and f.lat is not None and f.lon is not None:
            north = (f.lat - lat_mean) * m_radius
            east = wrap180(f.lon - lon_mean) * east_scale  # type: ignore[operator]
        if hdg_mean is not None and f.heading is not None:
            head = wrap180(f.heading - hdg_mean)
        out[i] = (north, east, head)
    return out


def exceedance(
    deviation: tuple[float | None, float | None, float | None], limits: Limits, factor: float
) -> float:
    """max over channels of |deviation| / (factor · L); 0 where either is unknown."""
    q = 0.0
    for d, lim in zip(deviation, limits, strict=True):
        if d is not None and lim is not None and lim > 0.0:
            q = max(q, abs(d) / (factor * lim))
    return q


class Integrity:
    """The marks of N INS, updated once per accuracy tick."""

    def __init__(self, n_ins: int, config: IntegrityConfig) -> None:
        self.cfg = config
        self.marks: list[str] = [VALID] * n_ins
        self.doubtful_run = [0] * n_ins  # doubtful ticks in a row
        self.consistent_run = [0] * n_ins  # consistent ticks in a row while invalid
        self.limits: list[Limits] = [(None, None, None)] * n_ins  # L of the last tick marked valid
        self.exceedance: list[float] = [0.0] * n_ins  # q_j of the last tick (for status)
        self.seen = [False] * n_ins  # has delivered a position since start
        self.failed = [False] * n_ins  # invalid through doubtful marks (not merely silent)

    def update(self, fixes: Sequence[InsFix], indices: Sequence[InsIndices]) -> list[str]:
        cfg = self.cfg
        n = len(fixes)
        delivering = [f.lat is not None and f.lon is not None for f in fixes]
        trusted = [j for j in range(n) if delivering[j] and self.marks[j] != INVALID]
        doubtful: set[int] = set()
        q = [0.0] * n
        while len(trusted) >= 2:
            dev = deviations_from(fixes, trusted)
            for j in trusted:
                q[j] = exceedance(dev[j], self.limits[j], cfg.doubtful_factor)
            over = [j for j in trusted if q[j] > 1.0]
            if not over:
                break
            if len(trusted) >= 3:
                worst = max(over, key=lambda j: q[j])
                doubtful.add(worst)
                trusted.remove(worst)
                continue
            doubtful.update(over)
            break
        candidates = [j for j in range(n) if delivering[j] and self.marks[j] == INVALID]
        # nobody trusted (e.g. every INS came back from a gap): the candidates vouch for each other
        reference = trusted or (candidates if len(candidates) >= 2 else [])
        if candidates and reference:
            dev = deviations_from(fixes, reference)
            for j in candidates:
                q[j] = exceedance(dev[j], self.limits[j], cfg.doubtful_factor)
        for j in range(n):
            self._step(j, delivering[j], j in doubtful, q[j])
        self.exceedance = q
        for j, ix in enumerate(indices):  # what the next tick's deviations are held against
            if self.marks[j] == VALID and delivering[j]:
                self.limits[j] = (ix.lat.limiting_error, ix.lon.limiting_error, ix.hdg.limiting_error)
        return list(self.marks)

    def _step(self, j: int, delivering: bool, doubtful: bool, q: float) -> None:
        cfg = self.cfg
        self.seen[j] = self.seen[j] or delivering
        if not delivering:
            if not self.seen[j]:
                return
            self.marks[j] = INVALID
            self.doubtful_run[j] = 0
            self.consistent_run[j] = 0
            return
        if self.marks[j] == INVALID:
            self.consistent_run[j] = self.consistent_run[j] + 1 if q <= 1.0 else 0
            # an INS that was only silent (unplugged, a gap) is back at its first consistent
            # tick; one that failed through doubtful marks must stay consistent for a while
            needed = cfg.recover_after if self.failed[j] else 1
            if self.consistent_run[j] >= needed:
                self.failed[j] = False
                self.marks[j] = VALID
                self.consistent_run[j] = 0
                self.doubtful_run[j] = 0
            return
        if doubtful:
            self.doubtful_run[j] += 1
            self.marks[j] = INVALID if self.doubtful_run[j] >= cfg.fail_after else DOUBTFUL
            if self.marks[j] == INVALID:
                self.failed[j] = True
                self.doubtful_run[j] = 0
                self.consistent_run[j] = 0
        else:
            self.doubtful_run[j] = 0
            self.marks[j] = VALID
