"""NMEA 0183 framing and the sentences trinav emits, declared as data.

One sentence writer: every emitted line goes through :func:`frame`; every proprietary
sentence is a :class:`SentenceSpec`, every standard one (GGA, RMC, VTG, HDT, THS, GST, ALR, ALF…)
a :class:`StandardSpec`, and for both ``render`` and ``parse`` round-trip
(``render(parse(line)) == line``).  A field that does not parse raises SentenceError:
a bad field never becomes a number.
"""

from __future__ import annotations

import functools
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

MAX_SENTENCE = 82  # characters including '$' and CRLF (IEC 61162-1)


class SentenceError(ValueError):
    """A line that is not a valid sentence of the expected type."""


_LOW_1024 = (1 << 1024) - 1


def checksum(body: str | bytes) -> int:
    """XOR of the characters between '$' (or '!') and '*': the body read as one integer and
    folded onto its low byte (halves XORed, then quarters, ... 8 bits), a few big-integer
    operations instead of one Python step a character (half the time for a sentence)."""
    data = body if isinstance(body, bytes) else body.encode("ascii")
    folded = int.from_bytes(data, "little")
    while folded >> 1024:  # longer than 128 characters: the part above folded down first
        folded = (folded >> 1024) ^ (folded & _LOW_1024)
    # each step leaves the XOR of both halves in the low half; what is above it is never read
    folded ^= folded >> 512
    folded ^= folded >> 256
    folded ^= folded >> 128
    folded ^= folded >> 64
    folded ^= folded >> 32
    folded ^= folded >> 16
    folded ^= folded >> 8
    return folded & 0xFF


_TAILS = tuple(f"*{value:02X}\r\n" for value in range(256))  # '*hh' + CRLF of each checksum


def frame(body: str) -> str:
    """'$' + body + '*hh' + CRLF; body is the text between '$' and '*'."""
    return "$" + body + _TAILS[checksum(body)]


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


def _parse_number(text: str, kind: type) -> object:
    if not text:
        return None
    try:
        value = kind(text)
    except ValueError as err:
        raise SentenceError(f"not a number: {text!r}") from err
    if isinstance(value, float) and not math.isfinite(value):
        raise SentenceError(f"not a finite number: {text!r}")
    return value


def render_coordinate(value: float | None, degree_digits: int) -> str:
    """'ddmm.mmmmmm,N' (latitude, 2 degree digits) or 'dddmm.mmmmmm,E' (longitude, 3), rounded
    in whole micro-minutes so that 59.9999996' carries into the degree; empty ',' for None."""
    if value is None or not math.isfinite(value):
        return ","
    q = round(abs(value) * 60e6)
    deg, rest = divmod(q, 60_000_000)
    minutes, frac = divmod(rest, 1_000_000)
    pos, neg = ("N", "S") if degree_digits == 2 else ("E", "W")
    hemi = neg if value < 0 and q > 0 else pos
    return f"{deg:0{degree_digits}d}{minutes:02d}.{frac:06d},{hemi}"


def render_angle(value: float, decimals: int) -> str:
    """An angle in [0, 360) with fixed decimals; what rounds up to 360 is 0 (never '360.000')."""
    if not math.isfinite(value):
        return ""
    scale = 10**decimals
    q = round(value * scale) % (360 * scale)
    whole, frac = divmod(q, scale)
    return f"{whole}.{frac:0{decimals}d}" if decimals else str(whole)


def parse_coordinate(number: str, hemi: str, degree_digits: int) -> float | None:
    """Degrees from 'ddmm.mmmm' and its hemisphere letter; None when both are empty."""
    if not number and not hemi:
        return None
    signs = {"N": 1.0, "S": -1.0} if degree_digits == 2 else {"E": 1.0, "W": -1.0}
    if hemi not in signs or len(number) < degree_digits + 2 or not number[:degree_digits].isdigit():
        raise SentenceError(f"bad coordinate: {number!r},{hemi!r}")
    minutes = _parse_number(number[degree_digits:], float)
    assert isinstance(minutes, float)
    if not 0.0 <= minutes < 60.0:
        raise SentenceError(f"bad minutes: {number!r}")
    return signs[hemi] * (int(number[:degree_digits]) + minutes / 60.0)


@dataclass(frozen=True, slots=True)
class Field:
    """One field: ``kind`` is 'time' (hhmmss.ss from UNIX seconds), 'date' (ddmmyy from UNIX
    seconds), 'int', 'id3' (three digits), 'str', 'f1'..'f4' (fixed decimals), 'a1'..'a3'
    (angles in [0, 360), fixed decimals), 'lat'/'lon'
    (two comma-separated parts: ddmm.mmmmmm and the hemisphere).  ``default`` renders when
    the value is absent (constant fields such as GGA's 'M')."""

    name: str
    kind: str
    default: object = None

    @property
    def width(self) -> int:
        return 2 if self.kind in ("lat", "lon") else 1

    def render(self, value: object) -> str:
        render: Callable[[object], str] = _RENDER[self.kind]
        return render(self.default if value is None else value)

    def parse(self, parts: list[str]) -> object:
        text = parts[0]
        kind = self.kind
        if kind in ("lat", "lon"):
            return parse_coordinate(text, parts[1], 2 if kind == "lat" else 3)
        if kind in ("time", "date", "str"):
            return text or None
        if kind in ("int", "id3"):
            if kind == "id3" and text and len(text) != 3:
                raise SentenceError(f"not a three-digit identifier: {text!r}")
            return _parse_number(text, int)
        return _parse_number(text, float)


def _angle_text(value: Any, decimals: int) -> str:
    return render_angle(float(value), decimals)


def _text_or(render: Callable[[Any], str]) -> Callable[[object], str]:
    """Parsed text renders back as it was; None as an empty field; numbers through ``render``."""

    def one(value: object) -> str:
        if value is None:
            return ""
        if isinstance(value, str):
            return value
        return render(value)

    return one


# The kinds whose renderer, for any value that is not None, is one '%' conversion, apart from
# what a rendered line shows (a non-finite number, a negative zero; _render_fields): a
# sentence of them is one '%' of a template, not one call a field.  A number kind given text
# (a parsed line rendered back) makes the '%' fail, and the fields render one by one.
_CONVERSION = {"int": "%d", "id3": "%03d", "str": "%s", **{f"f{d}": f"%.{d}f" for d in range(1, 5)}}


def _fixed(decimals: int) -> Callable[[object], str]:
    """Fixed decimals, '-0.00' as '0.00', non-finite as empty; the hot path of every tick."""
    conversion = _CONVERSION[f"f{decimals}"]
    negative_zero = "-0." + "0" * decimals
    zero = negative_zero[1:]
    isfinite = math.isfinite

    def one(value: object) -> str:
        if value is None:
            return ""
        if isinstance(value, str):
            return value
        if not isfinite(value):  # type: ignore[arg-type]  # a number by the renderers' contract
            return ""
        text: str = conversion % value
        return zero if text == negative_zero else text

    return one


_RENDER: dict[str, Callable[[object], str]] = {
    "lat": lambda v: render_coordinate(v, 2),  # type: ignore[arg-type]  # a number by the renderers' contract
    "lon": lambda v: render_coordinate(v, 3),  # type: ignore[arg-type]  # a number by the renderers' contract
    "time": _text_or(lambda v: hhmmss(float(v))),
    "date": _text_or(lambda v: ddmmyy(float(v))),
    "int": _text_or(lambda v: str(int(v))),
    "id3": _text_or(lambda v: f"{int(v):03d}"),
    "str": _text_or(str),
    **{f"f{d}": _fixed(d) for d in range(1, 5)},
    **{f"a{d}": _text_or(functools.partial(_angle_text, decimals=d)) for d in range(1, 4)},
}


_NEGATIVE_ZERO = re.compile(r",-0\.0+(?=,|$)")  # a whole field '-0.00' (of a '%.2f')
_PERCENT_FAILS = (TypeError, ValueError, OverflowError)  # a value '%' does not convert


@dataclass(frozen=True, slots=True)
class _Template:
    text: str  # '%s' (the address), then each field's conversion or constant text
    renders: tuple[tuple[int, Callable[[object], str]], ...]  # (argument, renderer) rendered first


class Plan:
    """How one sentence's fields render: each field's renderer and default, and the '%'
    templates of the patterns of absent fields met so far (a handful a sentence)."""

    __slots__ = ("_templates", "complete", "fields")

    def __init__(self, fields: tuple[Field, ...]) -> None:
        self.fields = tuple((_RENDER[f.kind], f.default, f.kind) for f in fields)
        self._templates: dict[tuple[bool, ...], _Template] = {}
        self.complete = self.template((False,) * len(fields))  # every field given

    def template(self, absent: tuple[bool, ...]) -> _Template:
        """The template of the address and the fields, with ``absent`` (one flag a field)
        marking those given as None: each is its default's rendering in the text."""
        found = self._templates.get(absent)
        if found is not None:
            return found
        parts, renders = ["%s"], []
        argument = 1  # the address is the first
        for (render, default, kind), none in zip(self.fields, absent, strict=True):
            if none:
                parts.append(render(default).replace("%", "%%"))  # a constant of the sentence
                continue
            if kind in _CONVERSION:
                parts.append(_CONVERSION[kind])
            else:  # time, date, coordinates, angles: the field's own renderer, into a '%s'
                renders.append((argument, render))
                parts.append("%s")
            argument += 1
        made = self._templates[absent] = _Template(",".join(parts), tuple(renders))
        return made


def _render_each(address: str, plan: Plan, values: Sequence[object]) -> str:
    """The body of ``address`` and the fields, field by field: the rule the template follows."""
    parts = [address]
    append = parts.append
    for (render, default, _), value in zip(plan.fields, values, strict=True):
        append(render(default if value is None else value))
    return ",".join(parts)


def _emitted(body: str) -> str:
    """The framed line of a sentence trinav emits, refused when longer than MAX_SENTENCE."""
    line = frame(body)
    if len(line) > MAX_SENTENCE:
        raise SentenceError(f"rendered sentence longer than {MAX_SENTENCE}: {line!r}")
    return line


def _render_fields(address: str, plan: Plan, values: Sequence[object]) -> str:
    """The framed line of ``address`` and one value per field, in the fields' order.

    One '%' of the plan's template for the fields absent; the fields one by one
    (``_render_each``) where the template's text is not theirs: a value '%' refuses, a
    non-finite number ('nan', 'inf': an empty field) or a negative zero ('0.00') in it."""
    if None in values:
        template = plan.template(tuple([value is None for value in values]))
        args = [address, *[value for value in values if value is not None]]
    else:
        template = plan.complete
        args = [address, *values]
    for i, render in template.renders:
        args[i] = render(args[i])
    body: str | None
    try:
        body = template.text % tuple(args)
    except _PERCENT_FAILS:
        body = None
    if body is None or "nan" in body or "inf" in body or ("-0.0" in body and _NEGATIVE_ZERO.search(body)):
        body = _render_each(address, plan, values)
    return _emitted(body)


def _parse_fields(parts: list[str], fields: tuple[Field, ...], line: str) -> dict[str, object]:
    if len(parts) != sum(f.width for f in fields):
        raise SentenceError(f"wrong number of fields: {line!r}")
    out: dict[str, object] = {}
    i = 0
    for f in fields:
        out[f.name] = f.parse(parts[i : i + f.width])
        i += f.width
    return out


@dataclass(frozen=True, slots=True)
class SentenceSpec:
    """A proprietary sentence: P + manufacturer + suffix, then the fields in order."""

    suffix: str  # e.g. "A" for $PTNVA
    fields: tuple[Field, ...]
    plan: Plan = field(init=False, repr=False, compare=False)
    names: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "plan", Plan(self.fields))
        object.__setattr__(self, "names", tuple(f.name for f in self.fields))

    def address(self, manufacturer: str) -> str:
        return f"P{manufacturer}{self.suffix}"

    def render(self, manufacturer: str, values: Mapping[str, object]) -> str:
        return _render_fields(self.address(manufacturer), self.plan, list(map(values.get, self.names)))

    def render_row(self, address: str, row: Sequence[object]) -> str:
        """``render`` of the values given in the fields' order (None: absent), at an
        ``address`` from :meth:`address`: a tick's sentences without a mapping each."""
        return _render_fields(address, self.plan, row)

    def parse(self, line: str, manufacturer: str) -> dict[str, object]:
        parts = unframe(line).split(",")
        if parts[0] != f"P{manufacturer}{self.suffix}":
            raise SentenceError(f"not a P{manufacturer}{self.suffix} sentence: {line!r}")
        return _parse_fields(parts[1:], self.fields, line)


@dataclass(frozen=True, slots=True)
class StandardSpec:
    """A standard sentence: talker (two letters) + formatter (e.g. "GGA"), then the fields."""

    formatter: str
    fields: tuple[Field, ...]
    plan: Plan = field(init=False, repr=False, compare=False)
    names: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "plan", Plan(self.fields))
        object.__setattr__(self, "names", tuple(f.name for f in self.fields))

    def render(self, talker: str, values: Mapping[str, object]) -> str:
        return _render_fields(talker + self.formatter, self.plan, list(map(values.get, self.names)))

    def parse(self, line: str) -> tuple[str, dict[str, object]]:
        """(talker, values) of a line of this formatter; raises SentenceError."""
        parts = unframe(line).split(",")
        address = parts[0]
        if len(address) != 5 or address[2:] != self.formatter:
            raise SentenceError(f"not a {self.formatter} sentence: {line!r}")
        return address[:2], _parse_fields(parts[1:], self.fields, line)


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

# $PTNVP,hhmmss.ss,j,m_lat,m_lon,m_hdg,s*hh — the a priori RMSE (the paper's conclusion)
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

# --- standard sentences (IEC 61162-1 / NMEA 0183 4.x) --------------------------------------------

# GGA: time, lat, lon, quality (6 = estimated / dead reckoning: what an INS is), satellites,
# HDOP, altitude, M, geoid separation, M, age of differential data, reference station
GGA = StandardSpec(
    "GGA",
    (
        Field("time", "time"),
        Field("lat", "lat"),
        Field("lon", "lon"),
        Field("quality", "int"),
        Field("satellites", "str"),
        Field("hdop", "f1"),
        Field("altitude", "f1"),
        Field("altitude_unit", "str", "M"),
        Field("separation", "f1"),
        Field("separation_unit", "str", "M"),
        Field("dgps_age", "str"),
        Field("dgps_station", "str"),
    ),
)

# RMC: time, status A/V, lat, lon, SOG kn, COG deg true, date, magnetic variation and its
# direction, mode indicator (E = estimated / dead reckoning)
RMC = StandardSpec(
    "RMC",
    (
        Field("time", "time"),
        Field("status", "str"),
        Field("lat", "lat"),
        Field("lon", "lon"),
        Field("sog", "f1"),
        Field("cog", "a1"),
        Field("date", "date"),
        Field("variation", "f1"),
        Field("variation_dir", "str"),
        Field("mode", "str"),
    ),
)

# VTG: COG degrees true, T, COG magnetic, M, SOG knots, N, SOG km/h, K, mode indicator
VTG = StandardSpec(
    "VTG",
    (
        Field("cog", "a1"),
        Field("cog_true", "str", "T"),
        Field("cog_magnetic", "a1"),
        Field("cog_magnetic_ref", "str", "M"),
        Field("sog", "f1"),
        Field("sog_knots", "str", "N"),
        Field("sog_kmh", "f1"),
        Field("sog_kmh_unit", "str", "K"),
        Field("mode", "str"),
    ),
)

# HDT: heading degrees true, T
HDT = StandardSpec("HDT", (Field("heading", "a3"), Field("true", "str", "T")))

# THS: heading degrees true, mode indicator (A autonomous, E estimated, V not valid)
THS = StandardSpec("THS", (Field("heading", "a3"), Field("mode", "str")))

# GST: time, RMS of the pseudorange residuals (empty: no ranges), σ of the error ellipse's
# semi-major and semi-minor axes (m), orientation of the semi-major axis (degrees from true
# north), σ of latitude, longitude, altitude (m; altitude empty)
GST = StandardSpec(
    "GST",
    (
        Field("time", "time"),
        Field("rms", "f2"),
        Field("major", "f2"),
        Field("minor", "f2"),
        Field("orientation", "f1"),
        Field("lat_sd", "f2"),
        Field("lon_sd", "f2"),
        Field("alt_sd", "f2"),
    ),
)

# ALR (IEC 61162-1): time of the last change of the condition, alert identifier (three
# digits), condition (A threshold exceeded, V not exceeded), acknowledge state
# (A acknowledged, V not acknowledged), text
ALR = StandardSpec(
    "ALR",
    (
        Field("time", "time"),
        Field("id", "id3"),
        Field("condition", "str"),
        Field("acknowledged", "str"),
        Field("text", "str"),
    ),
)

# ALF (IEC 61162-1 ed. 5, the BAM alert of IEC 62923): number of sentences, sentence number,
# sequential message identifier, time of the last change, category (A/B/C), priority
# (E emergency alarm, A alarm, W warning, C caution), state (V active-unacknowledged,
# S silenced, A active-acknowledged, U rectified-unacknowledged, N normal), manufacturer
# mnemonic (proprietary alerts), alert identifier, instance, revision counter, escalation
# counter, text (title, at most 16 characters in sentence 1).  trinav sends V, A, U
# (rectified-unacknowledged) and N.
ALF = StandardSpec(
    "ALF",
    (
        Field("sentences", "int", 1),
        Field("sentence", "int", 1),
        Field("sequence", "int"),
        Field("time", "time"),
        Field("category", "str"),
        Field("priority", "str"),
        Field("state", "str"),
        Field("manufacturer", "str"),
        Field("id", "int"),
        Field("instance", "int"),
        Field("revision", "int"),
        Field("escalation", "int", 0),
        Field("text", "str"),
    ),
)

# ACK (IEC 61162-1): the identifier of the alert acknowledged (ALR's three digits)
ACK = StandardSpec("ACK", (Field("id", "id3"),))

# ACN (IEC 61162-1 ed. 5 / IEC 62923-2): time, manufacturer mnemonic (empty for standard
# alerts), alert identifier, instance, command (A acknowledge, Q request to repeat,
# O responsibility transfer, S silence), sentence status flag (C command)
ACN = StandardSpec(
    "ACN",
    (
        Field("time", "time"),
        Field("manufacturer", "str"),
        Field("id", "int"),
        Field("instance", "int"),
        Field("command", "str"),
        Field("status", "str"),
    ),
)

# ARC (IEC 61162-1 ed. 5 / IEC 62923-2): an alert command refused: release time,
# manufacturer mnemonic, alert identifier, instance, the command refused
ARC = StandardSpec(
    "ARC",
    (
        Field("time", "time"),
        Field("manufacturer", "str"),
        Field("id", "int"),
        Field("instance", "int"),
        Field("command", "str"),
    ),
)

# ALC (IEC 61162-1 ed. 5 / IEC 62923-2): the cyclic alert list: total sentences, sentence
# number (01-99), sequential message identifier (00-99), number of entries in this
# sentence, then per entry manufacturer mnemonic, alert identifier, instance, revision
# counter (an entry is never split between sentences)
ALC_ENTRIES = 3  # a sentence; four fit 82 characters, some receivers take at most three
ALC_ENTRY = (
    Field("manufacturer", "str"),
    Field("id", "int"),
    Field("instance", "int"),
    Field("revision", "int"),
)


def render_alc(talker: str, sequence: int, entries: list[Mapping[str, object]]) -> list[str]:
    """The ALC sentences of one alert list (one sentence with 0 entries when it is empty)."""
    chunks = [entries[i : i + ALC_ENTRIES] for i in range(0, len(entries), ALC_ENTRIES)] or [[]]
    lines = []
    for number, chunk in enumerate(chunks, start=1):
        fields = [f"{talker}ALC", f"{len(chunks):02d}", f"{number:02d}", f"{sequence:02d}", str(len(chunk))]
        fields += [f.render(entry.get(f.name)) for entry in chunk for f in ALC_ENTRY]
        lines.append(_emitted(",".join(fields)))
    return lines


def parse_alc(line: str) -> tuple[str, dict[str, object]]:
    """(talker, {sentences, sentence, sequence, entries: [...]}) of an ALC line."""
    parts = unframe(line).split(",")
    if len(parts[0]) != 5 or parts[0][2:] != "ALC" or len(parts) < 5:
        raise SentenceError(f"not an ALC sentence: {line!r}")
    count = _parse_number(parts[4], int)
    if not isinstance(count, int) or len(parts) != 5 + 4 * count:
        raise SentenceError(f"wrong number of fields: {line!r}")
    entries = [_parse_fields(parts[5 + 4 * i : 9 + 4 * i], ALC_ENTRY, line) for i in range(count)]
    head = {
        k: _parse_number(v, int)
        for k, v in zip(("sentences", "sentence", "sequence"), parts[1:4], strict=True)
    }
    return parts[0][:2], {**head, "entries": entries}


STANDARD_SPECS = {
    "GGA": GGA,
    "RMC": RMC,
    "VTG": VTG,
    "HDT": HDT,
    "THS": THS,
    "GST": GST,
    "ALR": ALR,
    "ALF": ALF,
    "ACK": ACK,
    "ACN": ACN,
    "ARC": ARC,
}
