"""NMEA 0183 framing and the proprietary sentences trinav emits, declared as data.

One sentence writer: every emitted line goes through :func:`frame`; every proprietary
sentence is a :class:`SentenceSpec` whose ``render`` and ``parse`` round-trip.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import reduce
from operator import xor

MAX_SENTENCE = 82  # characters including '$' and CRLF (IEC 61162-1)


class SentenceError(ValueError):
    """A line that is not a valid sentence of the expected type."""


def checksum(body: str | bytes) -> int:
    """XOR of the characters between '$' (or '!') and '*'."""
    data = body.encode("ascii") if isinstance(body, str) else body
    return reduce(xor, data, 0)


def frame(body: str) -> str:
    """'$' + body + '*hh' + CRLF; body is the text between '$' and '*'."""
    return f"${body}*{checksum(body):02X}\r\n"


def unframe(line: str) -> str:
    """Body of a framed line after verifying its checksum; raises SentenceError."""
    line = line.rstrip("\r\n")
    if not line.startswith(("$", "!")) or len(line) < 4 or line[-3] != "*":
        raise SentenceError(f"not a checksummed sentence: {line!r}")
    body = line[1:-3]
    try:
        given = int(line[-2:], 16)
    except ValueError as err:
        raise SentenceError(f"bad checksum field: {line!r}") from err
    if given != checksum(body):
        raise SentenceError(f"checksum mismatch: {line!r}")
    return body


def hhmmss(t: float) -> str:
    """UTC time of day as hhmmss.ss (centiseconds rounded, never '60.00')."""
    cs = round(t * 100.0)
    tod = cs % 8_640_000
    h, rem = divmod(tod, 360_000)
    m, rem = divmod(rem, 6_000)
    return f"{h:02d}{m:02d}{rem / 100:05.2f}"


def ddmmyy(t: float) -> str:
    return time.strftime("%d%m%y", time.gmtime(math.floor(t)))


# --- field kinds: (render, parse); None renders as an empty field -----------------------------

def _fmt(decimals: int):  # type: ignore[no-untyped-def]
    def render(v: float | None) -> str:
        if v is None or not math.isfinite(v):
            return ""
        text = f"{v:.{decimals}f}"
        return "0." + "0" * decimals if text == "-0." + "0" * decimals else text

    return render


def _parse_float(s: str) -> float | None:
    return float(s) if s else None


@dataclass(frozen=True, slots=True)
class Field:
    name: str
    kind: str  # 'time' | 'int' | 'str' | 'f1'..'f4' (fixed decimals)

    def render(self, value: object) -> str:
        if self.kind == "time":
            return hhmmss(float(value))  # type: ignore[arg-type]
        if self.kind == "int":
            return "" if value is None else str(int(value))  # type: ignore[call-overload]
        if self.kind == "str":
            return "" if value is None else str(value)
        return _fmt(int(self.kind[1]))(value)  # type: ignore[arg-type]

    def parse(self, text: str) -> object:
        if self.kind in ("time", "str"):
            return text
        if self.kind == "int":
            return int(text) if text else None
        return _parse_float(text)


@dataclass(frozen=True, slots=True)
class SentenceSpec:
    """A proprietary sentence: P + manufacturer + suffix, then the fields in order."""

    suffix: str  # e.g. "A" for $PTNVA
    fields: tuple[Field, ...]

    def render(self, manufacturer: str, values: dict[str, object]) -> str:
        parts = [f"P{manufacturer}{self.suffix}"]
        parts.extend(f.render(values.get(f.name)) for f in self.fields)
        line = frame(",".join(parts))
        if len(line) > MAX_SENTENCE:
            raise SentenceError(f"rendered sentence longer than {MAX_SENTENCE}: {line!r}")
        return line

    def parse(self, line: str, manufacturer: str) -> dict[str, object]:
        parts = unframe(line).split(",")
        if parts[0] != f"P{manufacturer}{self.suffix}" or len(parts) != len(self.fields) + 1:
            raise SentenceError(f"not a P{manufacturer}{self.suffix} sentence: {line!r}")
        return {f.name: f.parse(text) for f, text in zip(self.fields, parts[1:], strict=True)}


# $PTNVA,hhmmss.ss,j,n,m_lat,m_lon,m_hdg,E_lat,E_lon,E_hdg,r,s*hh
TNVA = SentenceSpec(
    "A",
    (
        Field("time", "time"),
        Field("ins", "int"),
        Field("n", "int"),
        Field("m_lat", "f2"),
        Field("m_lon", "f2"),
        Field("m_hdg", "f3"),
        Field("E_lat", "f2"),
        Field("E_lon", "f2"),
        Field("E_hdg", "f2"),
        Field("r", "f3"),
        Field("status", "str"),
    ),
)

# $PTNVL,hhmmss.ss,j,P,L_lat,L_lon,L_hdg,s*hh
TNVL = SentenceSpec(
    "L",
    (
        Field("time", "time"),
        Field("ins", "int"),
        Field("P", "str"),
        Field("L_lat", "f2"),
        Field("L_lon", "f2"),
        Field("L_hdg", "f3"),
        Field("status", "str"),
    ),
)

# $PTNVP,hhmmss.ss,j,m_lat,m_lon,m_hdg,s*hh — the a priori RMSE (issue 5, the seed's conclusion)
TNVP = SentenceSpec(
    "P",
    (
        Field("time", "time"),
        Field("ins", "int"),
        Field("m_lat", "f2"),
        Field("m_lon", "f2"),
        Field("m_hdg", "f3"),
        Field("status", "str"),
    ),
)

SPECS = {"TNVA": TNVA, "TNVL": TNVL, "TNVP": TNVP}
