"""Indices → sentences: $PTNVA and $PTNVL per INS per tick (issue 2's interface)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from trinav.records import InsIndices
from trinav.sentences import TNVA, TNVL, TNVP

Apriori = tuple[float | None, float | None, float | None]


@dataclass(frozen=True, slots=True)
class Sentence:
    """One emitted line; ``kind`` (e.g. "TNVA") lets each output choose what it takes."""

    kind: str
    text: str


class Emitter:
    def __init__(self, manufacturer: str, probability: float, min_samples: int) -> None:
        self.manufacturer = manufacturer
        self.probability = f"{probability:g}"
        self.min_samples = min_samples

    def render(self, indices: Sequence[InsIndices], apriori: Sequence[Apriori]) -> list[Sentence]:
        out: list[Sentence] = []
        for ix, prior in zip(indices, apriori, strict=True):
            out.extend(self.render_ins(ix))
            out.append(self.render_apriori(ix.tick, ix.ins, prior))
        return out

    def render_apriori(self, tick: float, ins: int, prior: Apriori) -> Sentence:
        """A when the a priori RMSE of latitude and longitude are known (heading may lag)."""
        known = prior[0] is not None and prior[1] is not None
        values = {
            "time": tick,
            "ins": ins + 1,
            "m_lat": prior[0] if known else None,
            "m_lon": prior[1] if known else None,
            "m_hdg": prior[2] if known else None,
            "status": "A" if known else "V",
        }
        return Sentence("TNVP", TNVP.render(self.manufacturer, values))

    def render_ins(self, ix: InsIndices) -> list[Sentence]:
        ok = ix.valid
        hdg_ok = ok and ix.hdg.n >= self.min_samples

        def pick(value: float | None, show: bool) -> float | None:
            return value if show else None

        status = "A" if ok else "V"
        a = TNVA.render(
            self.manufacturer,
            {
                "time": ix.tick,
                "ins": ix.ins + 1,
                "n": ix.n,
                "m_lat": pick(ix.lat.rmse, ok),
                "m_lon": pick(ix.lon.rmse, ok),
                "m_hdg": pick(ix.hdg.rmse, hdg_ok),
                "E_lat": pick(ix.lat.kurtosis, ok),
                "E_lon": pick(ix.lon.kurtosis, ok),
                "E_hdg": pick(ix.hdg.kurtosis, hdg_ok),
                "r": pick(ix.correlation, ok),
                "status": status,
            },
        )
        lim = TNVL.render(
            self.manufacturer,
            {
                "time": ix.tick,
                "ins": ix.ins + 1,
                "P": self.probability,
                "L_lat": pick(ix.lat.limiting_error, ok),
                "L_lon": pick(ix.lon.limiting_error, ok),
                "L_hdg": pick(ix.hdg.limiting_error, hdg_ok),
                "status": status,
            },
        )
        return [Sentence("TNVA", a), Sentence("TNVL", lim)]
