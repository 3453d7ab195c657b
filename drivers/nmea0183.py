"""NMEA 0183 input: the one line reader and parser, a serial Source, and a log reader.

Bytes → lines (bounded buffer) → a chunk's lines checked and converted at once in numpy
(the common GGA/RMC/HDT lines; those of one layout as a byte matrix), every other line
parsed by its declared pattern → a ReadingBlock of columns (``feed`` gives the same
readings one by one).  Every line that gives no reading is counted by reason; nothing here
raises on bad input.

Time rule (README, "Time of a reading"): a reading carries the UTC time of its own
sentence (hhmmss.ss) on the INS's current date (from RMC or ZDA; a time of day more than
12 h before the previous one rolls the date over).  HDT, THS and VTG carry no time: they take the
time of the same INS's last timed sentence when that was received less than 0.5 s ago (the
same epoch), else that time plus the monotonic time elapsed since it when it was received
less than 10 s ago (the INS's own clock carried on, whatever the computer's clock says),
else the reception time mapped to UTC by the system clock.  Until a date is known, the date of
``default_date`` (analyze: ``--date`` or the first RMC/ZDA in the log; run: today's UTC
date) is used.

A time before the INS's newest is dropped (``time_backwards``).  A time more than ``JUMP``
ahead of the INS's own clock (its readings' lead over the monotonic clock; in a log, which
has no reception times, its newest time) is held, with the rest of its epoch, until the
INS's next timed sentence: one later still confirms a clock step (or a gap in a log) and
the held readings go on; one between the two times shows a corrupted time, whose epoch is
dropped (``time_jump``), never the good readings after it.
"""

from __future__ import annotations

import calendar
import functools
import logging
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from trinav.core.records import Reading, ReadingBlock
from trinav.core.sentences import checksum
from trinav.drivers.base import RejectCounter, Source, device_identity
from trinav.errors import DriverError

if TYPE_CHECKING:
    from trinav.config import InsConfig

log = logging.getLogger("trinav.drivers.nmea0183")

MAX_LINE = 82  # characters from '$' to the checksum, plus CRLF (IEC 61162-1)
MAX_PENDING = 1024  # bytes held without a line end before they are dropped as overlong
EPOCH_GAP = 0.5  # s: an untimed sentence this soon after a timed one is of the same epoch
TIMED_LATE = 10.0  # s: an untimed sentence this soon after a timed one takes the INS's time
JUMP = 2.0  # s: a time this far ahead of its INS's own clock waits for the next epoch to confirm it
SAME_TIME = 1e-9  # s: two sentences of one epoch

# --- declared sentence patterns ---------------------------------------------------------------
# One regex per field kind; the sentence pattern is built from the declaration, so a bad
# field (NaN, 1e5, '1_0', blanks) never becomes a number: it does not match.
_KIND = {
    "time": r"(\d{6}(?:\.\d{1,4})?)",
    "lat": r"(\d{4}\.\d+|\d{4})?",
    "ns": r"([NS]?)",
    "lon": r"(\d{5}\.\d+|\d{5})?",
    "ew": r"([EW]?)",
    "status": r"([AV]?)",
    "quality": r"(\d?)",
    "mode": r"([A-Z]*)",
    "angle": r"(\d{1,3}(?:\.\d+)?)?",
    "T": r"(T?)",
    "date": r"(\d{6})?",
    "int": r"(\d+)?",
    "any": r"([^,]*)",
}


@dataclass(frozen=True, slots=True)
class SentenceType:
    name: str
    fields: tuple[str, ...]  # kinds, in order; the sentence may carry more fields after them
    optional_tail: tuple[str, ...] = ()  # kinds of fields that may be absent (older versions)

    def pattern(self) -> re.Pattern[str]:
        body = "".join("," + _KIND[k] for k in self.fields)
        for k in self.optional_tail:
            body += "(?:," + _KIND[k]
        body += ")?" * len(self.optional_tail)
        return re.compile(body + r"(?:,[^,]*)*")


SENTENCES = {
    s.name: s
    for s in (
        # time, lat, N/S, lon, E/W, quality
        SentenceType("GGA", ("time", "lat", "ns", "lon", "ew", "quality")),
        # time, status, lat, N/S, lon, E/W, sog, cog, date [, magvar, E/W, mode]
        SentenceType(
            "RMC",
            ("time", "status", "lat", "ns", "lon", "ew", "any", "any", "date"),
            ("any", "any", "mode"),
        ),
        # lat, N/S, lon, E/W, time, status [, mode]
        SentenceType("GLL", ("lat", "ns", "lon", "ew", "time", "status"), ("mode",)),
        # time, lat, N/S, lon, E/W, mode
        SentenceType("GNS", ("time", "lat", "ns", "lon", "ew", "mode")),
        SentenceType("HDT", ("angle", "T")),
        # COG true, T, COG magnetic, M, SOG knots, N, SOG km/h, K [, mode]
        SentenceType("VTG", ("any", "T", "any", "any", "any", "any", "any", "any"), ("mode",)),
        SentenceType("THS", ("angle", "mode")),
        # time, day, month, year
        SentenceType("ZDA", ("time", "int", "int", "int")),
    )
}
_PATTERNS = {name: s.pattern() for name, s in SENTENCES.items()}
_TAG_FIELD = re.compile(r"([a-z]):([^,*]*)")
# SOG and COG fields: a field of another shape gives no value (the position stays); the
# columnar path takes the same shapes (``_decimal`` with these digit counts)
SOG_DIGITS, COG_DIGITS, MOTION_DECIMALS = 4, 3, 8
_SOG = re.compile(rf"\d{{1,{SOG_DIGITS}}}(?:\.\d{{1,{MOTION_DECIMALS}}})?")
_COG = re.compile(rf"\d{{1,{COG_DIGITS}}}(?:\.\d{{1,{MOTION_DECIMALS}}})?")
KMH_PER_KNOT = 1.852

# --- the common sentences' fields by hand -----------------------------------------------------
# GGA, RMC and HDT are nearly all a ship's line carries; ``NmeaParser._common`` checks their
# fields with these string tests instead of the declared pattern's regex and its dispatch,
# and sends any line it is not sure of to the declared patterns.  Each test
# accepts exactly what the field kind's regex in ``_KIND`` accepts (tests/test_fastparse.py).
_COMMON_FIELDS = {b"GGA": 6, b"RMC": 9, b"HDT": 2}  # fields a sentence of the kind must carry
_HEX_PAIR = {
    (a + b).encode(): int(a + b, 16) for a in "0123456789abcdefABCDEF" for b in "0123456789abcdefABCDEF"
}


def _is_time(text: str) -> bool:
    r"""``\d{6}(?:\.\d{1,4})?``"""
    size = len(text)
    if size == 6:
        return text.isdigit()
    return 8 <= size <= 11 and text[6] == "." and text[:6].isdigit() and text[7:].isdigit()


def _is_degrees(text: str, digits: int) -> bool:
    r"""``(\d{digits}\.\d+|\d{digits})?`` (latitude 4, longitude 5)"""
    size = len(text)
    if size == digits:
        return text.isdigit()
    return size == 0 or (
        size > digits + 1 and text[digits] == "." and text[:digits].isdigit() and text[digits + 1 :].isdigit()
    )


def _is_angle(text: str) -> bool:
    r"""``(\d{1,3}(?:\.\d+)?)?``"""
    dot = text.find(".")
    if dot < 0:
        return len(text) <= 3 and (not text or text.isdigit())
    return 1 <= dot <= 3 and dot + 1 < len(text) and text[:dot].isdigit() and text[dot + 1 :].isdigit()


def _degrees(value: str, hemisphere: str, deg_digits: int) -> float | None:
    minutes = float(value[deg_digits:])
    if minutes >= 60.0:
        return None
    deg = int(value[:deg_digits]) + minutes / 60.0
    return -deg if hemisphere in ("S", "W") else deg


def _motion(sog: str, cog: str) -> tuple[float | None, float | None]:
    """(SOG knots, COG degrees true in [0, 360)) of RMC's or VTG's fields, None where empty
    or of another shape."""
    speed = float(sog) if _SOG.fullmatch(sog) else None
    course = float(cog) if _COG.fullmatch(cog) else None
    if course is not None and course >= 360.0:
        course = None
    return speed, course


def _seconds_of_day(text: str) -> float | None:
    h, m, s = int(text[0:2]), int(text[2:4]), float(text[4:])
    if h > 23 or m > 59 or s >= 61.0:
        return None
    return h * 3600 + m * 60 + s


@functools.lru_cache(maxsize=64)  # every RMC of a day carries the same date
def _day_start(ddmmyy: str) -> float | None:
    day, month, yy = int(ddmmyy[0:2]), int(ddmmyy[2:4]), int(ddmmyy[4:6])
    return date_start(2000 + yy if yy < 80 else 1900 + yy, month, day)


def date_start(year: int, month: int, day: int) -> float | None:
    """00:00 UTC of a date, None for an impossible one."""
    if not _valid_date(year, month, day):  # timegm takes day 0 or 99 without a word
        return None
    return float(calendar.timegm((year, month, day, 0, 0, 0)))


def utc_on(day: float, last_tod: float | None, tod: float) -> tuple[float, float]:
    """The time rule's date: (UTC, the day it is on) of a time of day on ``day``, or on the
    next day when it is more than 12 h before the previous time of day (past midnight
    without a new date)."""
    if last_tod is not None and tod < last_tod - 43200.0:
        day += 86400.0
    return day + tod, day


def _valid_date(year: int, month: int, day: int) -> bool:
    return 1 <= month <= 12 and 1 <= day <= calendar.monthrange(year, month)[1]


# --- the columnar front: a whole chunk of lines at once ---------------------------------------
# Lines of the common shape (GGA, RMC, HDT of any talker, no TAG block, fields within the
# widths below) are framed, checked and converted for the whole chunk in numpy; every other
# line (garbage, TAG blocks, GLL/GNS/THS/ZDA, overlong fields) and any run of lines whose
# state rules are not the monotone common case (midnight without a date, time going
# backwards, no date yet) goes through the per-line rules above, in order, so both give the
# same readings and rejects (tests/test_columnar.py holds that).  The lines of a chunk that
# share a kind, a length and a layout (an INS's fixed-width fields) are converted as one byte
# matrix (``_whole_columns``); ``_fields`` stays for the others, whose fields must be found
# line by line (variable widths, a few lines of a kind); tests/test_wholecolumns.py holds
# the two equal.
_HEX = np.full(256, 255, dtype=np.int64)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEX[_c] = 10 + _i
_KIND_CODE = {name: int.from_bytes(name.encode(), "big") for name in ("GGA", "RMC", "HDT")}
_POW10 = np.array([float(f"1e{k}") for k in range(23)])  # exact: mantissa / 10**k == float(text)
_WIDTH = 16  # longest numeric field the columnar path converts (mantissa < 2**53)
_ONES = np.ones(_WIDTH, np.uint8)
_COLUMNS = np.arange(_WIDTH, dtype=np.uint8)  # their sum, 120, fits the uint8 product
_NEUTRAL, _CLAIMED, _PER_LINE = 0, 1, 2
_NO_ROWS = np.empty(0, np.int64)
_COMMA_ROWS = np.arange(13)  # commas of a line the columnar path reads: RMC's field 12 ends at the 13th
COLUMNAR_LINES = 128  # lines from which a chunk is converted columnar (measured crossover ≈ 100-190)
# lines of one kind and length from which they are converted as whole columns: a layout costs
# about 0.1 ms and 0.25 µs a line, the per-field conversion about 1.3 µs a line (measured)
LAYOUT_LINES = 128
_LAYOUTS = 4  # layouts tried among the lines of one kind and length (a field's dot moved)
# the numeric fields' shapes, as ``_decimal`` takes them (int_lo, int_hi, frac_max, skip), and
# the one-letter fields' letters: one declaration for both conversions
_TIME = (6, 6, 4, 4)  # hhmmss(.ssss): hhmm, then the seconds
_LAT = (4, 4, _WIDTH, 2)  # ddmm(.m+): the degrees, then the minutes
_LON = (5, 5, _WIDTH, 3)
_DATE = (6, 6, 0, 6)  # ddmmyy
_SOG_FIELD = (1, SOG_DIGITS, MOTION_DECIMALS, 0)
_COG_FIELD = (1, COG_DIGITS, MOTION_DECIMALS, 0)
_ANGLE = (1, 3, _WIDTH, 0)
_NUMBERS = {
    "time": _TIME, "lat": _LAT, "lon": _LON, "date": _DATE,
    "sog": _SOG_FIELD, "cog": _COG_FIELD, "angle": _ANGLE,
}  # fmt: skip
_LETTERS = {"ns": b"NS", "ew": b"EW", "quality": b"0123456789", "status": b"AV", "T": b"T"}
# the fields each kind's conversion reads (0 GGA, 1 RMC, 2 HDT: field numbers after the type),
# and how many fields a line of the kind must carry
_KIND_FIELDS = (
    {"time": 1, "lat": 2, "ns": 3, "lon": 4, "ew": 5, "quality": 6},
    {"time": 1, "status": 2, "lat": 3, "ns": 4, "lon": 5, "ew": 6, "sog": 7, "cog": 8, "date": 9, "mode": 12},
    {"angle": 1, "T": 2},
)
_REQUIRED_FIELDS = (6, 9, 2)
_MAY_BE_EMPTY = frozenset(("date", "sog", "cog", "angle"))  # else the line goes to ``_fields``


def _many_lines(buf: bytes) -> bool:
    """Whether ``buf`` holds at least ``COLUMNAR_LINES`` lines: its first lines' worth of bytes
    is counted first, which a log's chunk fills (counting all of 1 MiB costs about 0.8 ms)."""
    head = COLUMNAR_LINES * MAX_LINE
    lines = buf.count(b"\n", 0, head)
    return lines >= COLUMNAR_LINES or (len(buf) > head and lines + buf.count(b"\n", head) >= COLUMNAR_LINES)


@dataclass(slots=True)
class _Field:
    """Field k of some lines: [a, b) in the chunk."""

    a: np.ndarray
    b: np.ndarray

    @property
    def size(self) -> np.ndarray:
        size: np.ndarray = self.b - self.a
        return size


def _padded(arr: np.ndarray) -> np.ndarray:
    """``arr`` and ``_WIDTH`` copies of its last byte: any ``_WIDTH`` bytes from a position in
    it are then one contiguous row (``_decimal``), the bytes past its end its last one."""
    return np.concatenate((arr, np.full(_WIDTH, arr[-1], np.uint8)))


def _decimal(
    padded: np.ndarray, f: _Field, int_lo: int, int_hi: int, frac_max: int, skip: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Fields matching ``\d{int_lo,int_hi}(\.\d{1,frac_max})?`` of a chunk (``_padded``):
    (ok, the int of the first ``skip`` digits, float(text[skip:]) as integer mantissa /
    10**k, bit-identical)."""
    n = f.a.size
    size = f.size
    width = max(1, min(_WIDTH, int(size.max(initial=0))))
    j = np.arange(width)
    inside = j[None, :] < size[:, None]
    # each field's bytes as one row of a sliding view: a copy of n rows, no index matrix
    chars = np.lib.stride_tricks.sliding_window_view(padded, width)[f.a]
    value = chars - np.uint8(48)  # wraps below '0': a digit is 0..9
    digit = (value <= 9) & inside
    dot = (chars == 46) & inside
    # counts along a row as a product with a column of ones (5× a bool sum); the product with
    # the column numbers is the position of a row's one dot (a row of more is not ok)
    ones, columns = _ONES[:width], _COLUMNS[:width]
    dots = dot.view(np.uint8) @ ones
    dot_at = np.where(dots > 0, dot.view(np.uint8) @ columns, size)
    frac = np.where(dots > 0, size - dot_at - 1, 0)
    ok = (
        (size <= _WIDTH)
        & (dots <= 1)
        & ((digit.view(np.uint8) @ ones) + dots == size)  # every byte of the field a digit or a dot
        & (dot_at >= int_lo)
        & (dot_at <= int_hi)
        & ((dots == 0) | ((frac >= 1) & (frac <= frac_max)))
    )
    head = np.zeros(n, np.int64)
    for k in range(min(skip, width)):
        head *= 10
        head += value[:, k]
    mant = np.zeros(n, np.int64)
    shifted = np.empty(n, np.int64)  # in place: no new arrays per column
    for k in range(skip, width):
        np.multiply(mant, 10, out=shifted)
        shifted += value[:, k]
        np.copyto(mant, shifted, where=digit[:, k])
    return ok, head, mant / _POW10[np.clip(frac, 0, 22)]


def _one_of(arr: np.ndarray, f: _Field, allowed: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(the field is empty or one of ``allowed``, its character or 0 when empty)."""
    size = f.size
    char = np.where(size > 0, arr[np.minimum(f.a, arr.size - 1)], 0)
    table = _ALLOWED.get(allowed)
    if table is None:  # a byte table, not np.isin: a lookup per line
        table = _ALLOWED[allowed] = np.zeros(256, bool)
        table[np.frombuffer(allowed, np.uint8)] = True
    ok = (size == 0) | ((size == 1) & table[char])
    return ok, char


_ALLOWED: dict[bytes, np.ndarray] = {}


def _date_starts(ddmmyy: np.ndarray) -> np.ndarray:
    """00:00 UTC of each ddmmyy number (NaN for an impossible date), one timegm per distinct date."""
    if ddmmyy.size and ddmmyy.min() == ddmmyy.max():  # a log's chunk: one date
        start = _day_start(f"{int(ddmmyy[0]):06d}")
        return np.full(ddmmyy.size, math.nan if start is None else start)
    uniq, inverse = np.unique(ddmmyy, return_inverse=True)
    starts = [_day_start(f"{int(u):06d}") for u in uniq.tolist()]
    return np.array([math.nan if s is None else s for s in starts], np.float64)[inverse]


@dataclass(slots=True)
class _Jump:
    """An epoch too far ahead of its INS's clock, held until the next epoch tells."""

    time: float
    received: float
    readings: list[Reading]
    sentences: int  # what it cost if its time was corrupt
    dated: tuple[float | None, float | None]  # the date state it leaves (its RMC's date)


@dataclass(slots=True)
class _Lines:
    """The claimed lines of a chunk, converted: one row per line, in line order."""

    kind: np.ndarray  # 0 GGA, 1 RMC, 2 HDT
    tod: np.ndarray  # seconds of day (positions)
    lat: np.ndarray
    lon: np.ndarray
    fix: np.ndarray  # valid fix with every field given (else invalid_fix)
    in_range: np.ndarray  # (else out_of_range)
    day: np.ndarray  # RMC date: 00:00 UTC, NaN impossible date
    has_date: np.ndarray
    heading: np.ndarray  # NaN when empty
    sog: np.ndarray  # RMC's SOG, knots, NaN when none
    cog: np.ndarray  # RMC's COG, degrees true, NaN when none

    def take(self, rows: slice) -> _Lines:
        return _Lines(*(getattr(self, f)[rows] for f in self.__slots__))

    @staticmethod
    def merge(parts: list[tuple[np.ndarray, _Lines]], rank: np.ndarray) -> _Lines:
        """Parts of one chunk's claimed lines, each (its rows in the chunk, its columns), as
        one in row order; ``rank`` is each row's place among the claimed."""
        total = sum(taken.size for taken, _ in parts)
        columns = []
        for name in _Lines.__slots__:
            out = np.empty(total, getattr(parts[0][1], name).dtype)
            for taken, lines in parts:
                out[rank[taken]] = getattr(lines, name)
            columns.append(out)
        return _Lines(*columns)


def _by_layout(
    arr: np.ndarray, rows: np.ndarray, s: np.ndarray, length: np.ndarray, kind: np.ndarray
) -> tuple[list[tuple[np.ndarray, _Lines]], np.ndarray]:
    """The lines ``rows`` (starts ``s``; framing and checksum checked) of each kind and line
    length that at least ``LAYOUT_LINES`` of them share, converted as whole columns where they
    share a layout (``_whole_columns``): (the parts converted, each its rows and columns; the
    rows left to ``_fields``)."""
    key = kind * 128 + length  # a line is at most MAX_LINE long
    parts: list[tuple[np.ndarray, _Lines]] = []
    left = np.ones(rows.size, bool)
    for k in np.flatnonzero(np.bincount(key) >= LAYOUT_LINES).tolist():
        group = np.flatnonzero(key == k)
        for _ in range(_LAYOUTS):
            taken, lines, same = _whole_columns(arr, s[group], k % 128, k // 128)
            if lines is not None:
                parts.append((rows[group[taken]], lines))
                left[group[taken]] = False
            group = group[~same]
            if group.size < LAYOUT_LINES:
                break
    return parts, rows[left]


@dataclass(frozen=True, slots=True)
class _Layout:
    """Where the fields of a kind's lines of one layout are: the columns of the numeric
    fields' digits and dots, and of the one-letter fields."""

    digit_cols: np.ndarray
    dot_cols: np.ndarray
    numbers: dict[str, tuple[int, int, int | None]]  # [start, end) of digit_cols, decimals (None: an integer)
    letters: dict[str, int | None]  # a one-letter field's column, None when empty


@functools.lru_cache(maxsize=256)  # a log's lines come in a few layouts
def _layout(kind: int, pattern: bytes) -> _Layout | None:
    """The layout of a line of ``kind`` (its bytes, digits and checksum as '0'), or None when
    its fields are not of the shapes the whole-column conversion takes: then ``_fields``
    decides.  Each numeric field is checked by ``_decimal``, the rule ``_fields`` applies."""
    first = np.frombuffer(pattern, np.uint8)
    length = first.size
    commas = np.flatnonzero(first[6 : length - 3] == 44) + 6  # the body's: a field after each
    count = commas.size
    if count < _REQUIRED_FIELDS[kind]:
        return None
    spans = {
        name: (int(commas[k - 1]) + 1, int(commas[k]) if k < count else length - 3)
        for name, k in _KIND_FIELDS[kind].items()
        if k <= count
    }
    digit_cols: list[int] = []
    dot_cols: list[int] = []
    numbers: dict[str, tuple[int, int, int | None]] = {}
    letters: dict[str, int | None] = {}
    padded = _padded(first)
    for name, (a, b) in spans.items():
        shape = _NUMBERS.get(name)
        if shape is None:
            if b - a <= 1:
                letters[name] = a if b > a else None
            elif name != "mode":  # only a mode of one letter can be N
                return None
            continue
        if a == b and name in _MAY_BE_EMPTY:
            continue
        if a == b or not _decimal(padded, _Field(np.array([a]), np.array([b])), *shape)[0][0]:
            return None
        dot = pattern.find(b".", a, b)
        start = len(digit_cols)
        digit_cols += [i for i in range(a, b) if i != dot]
        dot_cols += [dot] if dot >= 0 else []
        skip = shape[3]
        if name == "time":  # hhmm: the hours and the minutes, then the seconds
            numbers["hh"], numbers["mm"] = (start, start + 2, None), (start + 2, start + 4, None)
        elif name == "date":
            numbers[name] = (start, start + skip, None)
            continue
        elif skip:  # the degrees, then the minutes
            numbers[name + "_deg"] = (start, start + skip, None)
        numbers[name] = (start + skip, len(digit_cols), b - dot - 1 if dot >= 0 else 0)
    return _Layout(np.array(digit_cols, np.int64), np.array(dot_cols, np.int64), numbers, letters)


def _whole_columns(
    arr: np.ndarray, s: np.ndarray, length: int, kind: int
) -> tuple[np.ndarray, _Lines | None, np.ndarray]:
    """Lines of one kind and one length (starts ``s``) as an (n, length) byte matrix.  The
    first line's commas fix every field's columns (``_layout``); a line with its commas, and
    its digits and dots in the numeric fields, where the first line has them (``same``) has
    fields of the first line's shapes, which ``_layout`` checked once for all of them.  Their
    numbers are formed from the digit columns as ``_decimal`` forms them (an integer mantissa
    over a power of ten), so the values are bit-identical.  Returns (the lines converted,
    their columns or None, ``same``); a line of the layout with a letter that its field does
    not allow, or every line when ``_layout`` takes none, is left to ``_fields``."""
    step = np.diff(s)
    if step.size and step.min() == step.max():  # lines at one distance (a kind among others): a view
        block = np.lib.stride_tricks.as_strided(
            arr[s[0] :], (s.size, length), (int(step[0]), 1), writeable=False
        )
    else:
        block = np.lib.stride_tricks.sliding_window_view(arr, length)[s]
    first = block[0]
    pattern = np.where(first - np.uint8(48) <= 9, np.uint8(48), first)
    pattern[-2:] = 48  # nor its checksum: a key of its layout
    layout = _layout(kind, pattern.tobytes())
    # each check over the whole matrix first (one reduction), row by row only when it fails
    commas = (block == 44) == (first == 44)
    same = np.ones(s.size, bool) if commas.all() else commas.all(axis=1)
    if layout is None:
        return np.empty(0, np.int64), None, same
    digits = block[:, layout.digit_cols] - np.uint8(48)  # wraps below '0': a digit is 0..9
    digit = digits <= 9
    if not digit.all():
        same &= digit.all(axis=1)
    dots = block[:, layout.dot_cols] == 46
    if not dots.all():
        same &= dots.all(axis=1)
    good = same.copy()
    letters: dict[str, np.ndarray] = {}
    for name, col in layout.letters.items():
        letters[name] = block[:, col] if col is not None else np.zeros(s.size, np.uint8)
        if col is not None and name in _LETTERS:
            good &= _letter_in(letters[name], _LETTERS[name])
    taken = np.flatnonzero(good)
    if taken.size == 0:
        return taken, None, same
    if taken.size < s.size:
        digits = digits[taken]
        letters = {name: char[taken] for name, char in letters.items()}
    # a digit column a row (contiguous); int32 holds the integers of up to 9 digits exactly
    narrow = max((end - start for start, end, _ in layout.numbers.values()), default=0) <= 9
    columns = digits.T.astype(np.int32 if narrow else np.int64, order="C")
    value: dict[str, np.ndarray] = {}
    for name, (start, end, frac) in layout.numbers.items():
        mant = columns[start].copy()
        for k in range(start + 1, end):  # the integer, as ``_decimal`` forms it
            mant *= 10
            mant += columns[k]
        value[name] = mant if frac is None else mant / _POW10[frac]
    return taken, _columns_of(kind, value, letters), same


def _letter_in(chars: np.ndarray, allowed: bytes) -> np.ndarray:
    """Which of ``chars`` are one of ``allowed`` (a run of bytes, or a few): compares, cheaper
    than a table lookup for a whole column."""
    low, high = min(allowed), max(allowed)
    if high - low + 1 == len(allowed):
        return np.asarray(chars - np.uint8(low) <= high - low)  # wraps below ``low``
    ok = chars == allowed[0]
    for byte in allowed[1:]:
        ok |= chars == byte
    return np.asarray(ok)


def _columns_of(kind: int, value: dict[str, np.ndarray], letters: dict[str, np.ndarray]) -> _Lines:
    """``_Lines`` of lines of one kind from their numbers and letters, by ``_fields``'s
    formulas (empty fields: absent from ``value``)."""
    n = next(iter(letters.values())).size
    nan = np.full(n, math.nan)
    no = np.zeros(n, bool)
    if kind == 2:
        heading = value.get("angle", nan)
        return _Lines(np.full(n, 2), nan, nan, nan, no, no, nan, no, heading, nan, nan)
    hh, mm, secs = value["hh"], value["mm"], value["time"]
    la_min, lo_min = value["lat"], value["lon"]
    la = value["lat_deg"] + la_min / 60.0
    lo = value["lon_deg"] + lo_min / 60.0
    ns, ew = letters["ns"], letters["ew"]
    lat = np.where(ns == 83, -la, la)
    lon = np.where(ew == 87, -lo, lo)
    tod = hh * 3600 + mm * 60 + secs
    in_range = (hh <= 23) & (mm <= 59) & (secs < 61.0) & (la_min < 60.0) & (lo_min < 60.0)
    in_range &= (la <= 90.0) & (lo <= 180.0)
    given = (ns > 0) & (ew > 0)
    if kind == 0:
        quality = letters["quality"]
        fix = given & (quality > 0) & (quality != 48)
        return _Lines(np.zeros(n, np.int64), tod, lat, lon, fix, in_range, nan, no, nan, nan, nan)
    mode_n = letters["mode"] == 78 if "mode" in letters else no  # 'N'
    fix = given & (letters["status"] == 65) & ~mode_n
    cog = value.get("cog", nan)
    cog = np.where(cog < 360.0, cog, math.nan)
    if "date" in value:
        day, has_date = _date_starts(value["date"]), np.ones(n, bool)
    else:
        day, has_date = nan, no
    return _Lines(
        np.ones(n, np.int64), tod, lat, lon, fix, in_range, day, has_date, nan, value.get("sog", nan), cog
    )


def _fields(arr: np.ndarray, s: np.ndarray, star: np.ndarray, code: np.ndarray) -> tuple[np.ndarray, _Lines]:
    """Lines of any layout (framing and checksum checked): which have the common shape (a
    bool per line), and their columns.  Each field's bounds are found from the chunk's commas
    and its bytes checked and converted by ``_decimal``/``_one_of``."""
    commas = np.flatnonzero(arr == 44)
    first = np.searchsorted(commas, s + 6)
    count = np.searchsorted(commas, star) - first  # commas in the body: fields after the type
    last_comma = commas.size - 1

    fields: dict[int, _Field] = {}
    padded = _padded(arr)
    # row i: where each line's (i+1)-th comma of the body is, for the 13 the kinds use
    comma_at = commas[np.minimum(first[None, :] + _COMMA_ROWS[:, None], last_comma)]

    def field(k: int) -> _Field:  # each once: GGA's field k is RMC's k - 1 (``shifted``)
        if k not in fields:
            a = comma_at[k - 1] + 1
            b = np.where(k < count, comma_at[k], star)
            fields[k] = _Field(a, np.maximum(b, a))
        return fields[k]

    n = s.size
    gga, rmc, hdt = (code == _KIND_CODE[k] for k in ("GGA", "RMC", "HDT"))
    shape = (gga & (count >= 6)) | (rmc & (count >= 9)) | (hdt & (count >= 2))
    pos = gga | rmc
    # positions: GGA fields 1-6, RMC 1-6 and 9 (time, status, lat, N/S, lon, E/W … date)
    f_time = field(1)

    def shifted(k: int) -> _Field:  # field k of GGA, k + 1 of RMC
        fg, fr = field(k), field(k + 1)
        return _Field(np.where(rmc, fr.a, fg.a), np.where(rmc, fr.b, fg.b))

    p = np.flatnonzero(pos)

    def sub(f: _Field, rows: np.ndarray) -> _Field:
        return _Field(f.a[rows], f.b[rows])

    def spread(values: np.ndarray, rows: np.ndarray, fill: float | int | bool) -> np.ndarray:
        out = np.full(n, fill, dtype=values.dtype)
        out[rows] = values
        return out

    f_lat, f_ns, f_lon, f_ew = shifted(2), shifted(3), shifted(4), shifted(5)
    ok_t, hhmm, secs = _decimal(padded, sub(f_time, p), *_TIME)
    ok_la, la_deg, la_min = _decimal(padded, sub(f_lat, p), *_LAT)
    ok_lo, lo_deg, lo_min = _decimal(padded, sub(f_lon, p), *_LON)
    ok_ns, ns = _one_of(arr, f_ns, _LETTERS["ns"])
    ok_ew, ew = _one_of(arr, f_ew, _LETTERS["ew"])
    f_q = field(6)
    ok_q, quality = _one_of(arr, f_q, _LETTERS["quality"])
    ok_st, status = _one_of(arr, field(2), _LETTERS["status"])
    f_date = field(9)
    r = np.flatnonzero(rmc)
    ok_d, ddmmyy, _ = _decimal(padded, sub(f_date, r), *_DATE)
    ok_d, ddmmyy = spread(ok_d, r, False), spread(ddmmyy, r, 0)
    lat_size, lon_size = f_lat.size, f_lon.size
    shape &= ~pos | (
        spread(ok_t, p, False)
        & ((lat_size == 0) | spread(ok_la, p, False))
        & ((lon_size == 0) | spread(ok_lo, p, False))
        & ok_ns
        & ok_ew
        & (rmc | ok_q)
        & (gga | (ok_st & ((f_date.size == 0) | ok_d)))
    )
    mode_n = rmc & (count >= 12)
    if mode_n.any():
        f_mode = field(12)
        mode_n &= (f_mode.size == 1) & (arr[np.minimum(f_mode.a, arr.size - 1)] == 78)  # 'N'
    given = (lat_size > 0) & (lon_size > 0) & (ns > 0) & (ew > 0)
    fix = given & np.where(rmc, (status == 65) & ~mode_n, (quality > 0) & (quality != 48))
    south, west = (ns == 83)[p], (ew == 87)[p]
    la = la_deg + la_min / 60.0
    lo = lo_deg + lo_min / 60.0
    lat = spread(np.where(south, -la, la), p, math.nan)
    lon = spread(np.where(west, -lo, lo), p, math.nan)
    tod = spread((hhmm // 100) * 3600 + (hhmm % 100) * 60 + secs, p, math.nan)
    in_range = spread(
        (hhmm // 100 <= 23)
        & (hhmm % 100 <= 59)
        & (secs < 61.0)
        & (la_min < 60.0)
        & (lo_min < 60.0)
        & (la <= 90.0)
        & (lo <= 180.0),
        p,
        False,
    )
    # RMC's SOG and COG (fields 7, 8): a field of another shape is none, as per line
    f_sog, f_cog = sub(field(7), r), sub(field(8), r)
    ok_sog, _, sog_r = _decimal(padded, f_sog, *_SOG_FIELD)
    ok_cog, _, cog_r = _decimal(padded, f_cog, *_COG_FIELD)
    sog = spread(np.where(ok_sog, sog_r, math.nan), r, math.nan)
    cog = spread(np.where(ok_cog & (cog_r < 360.0), cog_r, math.nan), r, math.nan)
    has_date = rmc & (f_date.size > 0)
    day = np.full(n, math.nan)
    if has_date.any():
        day[has_date] = _date_starts(ddmmyy[has_date])
    # headings: HDT angle, T
    h = np.flatnonzero(hdt)
    f_angle = sub(field(1), h)
    ok_a, _, angle = _decimal(padded, f_angle, *_ANGLE)
    ok_T, _ = _one_of(arr, sub(field(2), h), _LETTERS["T"])
    shape[h] &= ((f_angle.size == 0) | ok_a) & ok_T
    heading = spread(np.where(f_angle.size > 0, angle, math.nan), h, math.nan)
    keep = shape
    kind = np.where(gga, 0, np.where(rmc, 1, 2))
    return shape, _Lines(
        kind[keep],
        tod[keep],
        lat[keep],
        lon[keep],
        fix[keep],
        in_range[keep],
        day[keep],
        has_date[keep],
        heading[keep],
        sog[keep],
        cog[keep],
    )


class NmeaParser:
    """The line reader and parser of one input stream.

    ``feed(chunk, received)`` takes raw bytes as they come (partial lines kept, bounded) and
    returns the readings.  ``ins_for_tag`` maps a TAG-block ``s:`` source to an INS index
    (combined logs); without it, every sentence belongs to ``default_ins``.
    """

    def __init__(
        self,
        default_ins: int | None,
        rejects: RejectCounter,
        *,
        ins_for_tag: dict[str, int] | None = None,
        default_date: Callable[[], float | None] = lambda: None,
        wall_from_received: Callable[[float], float] | None = None,
    ) -> None:
        self.default_ins = default_ins
        self.rejects = rejects
        self.ins_for_tag = ins_for_tag or {}
        self._default_date = default_date
        self._wall_from_received = wall_from_received
        self._pending = b""
        self._dropping = False  # inside an overlong line, until its end
        # per-INS state
        self._day: dict[int, float] = {}  # UTC seconds at 00:00 of the current date
        self._last_tod: dict[int, float] = {}
        self._last_timed: dict[int, tuple[float, float]] = {}  # (utc time, received)
        self._last_time: dict[int, float] = {}  # newest reading time, to drop backward jumps
        self._lead: dict[int, float] = {}  # largest (time - received) of its timed readings
        self._jumps: dict[int, _Jump] = {}  # an epoch held for being too far ahead

    # --- framing ----------------------------------------------------------------------------
    def feed(self, chunk: bytes, received: float) -> list[Reading]:
        """Any bytes in any chunking give the same readings and the same reject counts."""
        whole = self._frame(chunk)
        if not _many_lines(whole):
            return self._few(whole, received, overlong=True)  # live: no column block to build
        return self._parse(whole, received, overlong=True).readings()

    def feed_block(self, chunk: bytes, received: float) -> ReadingBlock:
        """``feed`` as one column block: the form the sampler takes."""
        return self._lines(self._frame(chunk), received, overlong=True)

    def _frame(self, chunk: bytes) -> bytes:
        """The whole lines that ``chunk`` completes (each ending in '\n'); the rest is kept."""
        if self._dropping:  # inside an overlong line: nothing is kept until its end
            end = chunk.find(b"\n")
            if end < 0:
                return b""
            chunk = chunk[end + 1 :]
            self._dropping = False
        data = self._pending + chunk if self._pending else chunk
        cut = data.rfind(b"\n") + 1
        self._pending = data[cut:]
        if len(self._pending) > MAX_PENDING:
            self.rejects.add("too_long")
            self._pending = b""
            self._dropping = True
        return data[:cut]

    def reset(self) -> None:
        """A reopened port: what was half-read before belongs to no line."""
        self._pending = b""
        self._dropping = False

    def flush(self, received: float) -> list[Reading]:
        """End of stream: a last line without its end is still a line."""
        return self.flush_block(received).readings()

    def flush_block(self, received: float) -> ReadingBlock:
        rest, self._pending = self._pending, b""
        block = self._lines(rest + b"\n", received, overlong=False) if rest.strip() else ReadingBlock.empty()
        held = self.release_held()
        return ReadingBlock.concat([block, ReadingBlock.of(held)]) if held else block

    def parse_lines(self, lines: Sequence[bytes], received: float) -> list[Reading]:
        """Lines without their '\\n'."""
        return self._lines(b"\n".join(lines) + b"\n", received, overlong=False).readings()

    def _lines(self, buf: bytes, received: float, *, overlong: bool) -> ReadingBlock:
        """Whole lines (each ending in '\\n') as a block: columnar when there are many."""
        if not buf:
            return ReadingBlock.empty()
        if not _many_lines(buf):
            return ReadingBlock.of(self._few(buf, received, overlong=overlong))
        return self._parse(buf, received, overlong=overlong)

    def _few(self, buf: bytes, received: float, *, overlong: bool) -> list[Reading]:
        """A few whole lines through the per-line rules (``_parse`` says why)."""
        lines = buf.split(b"\n")
        lines.pop()  # after the last '\n'
        if overlong and len(buf) > MAX_PENDING:  # else no line of it can be overlong
            long = [line for line in lines if len(line) > MAX_PENDING]
            if long:  # as _parse counts them: whatever they start with
                self.rejects.add("too_long", len(long))
                lines = [line for line in lines if len(line) <= MAX_PENDING]
        return self._per_line(lines, received) if lines else []

    # --- a chunk of whole lines, columnar ----------------------------------------------------
    def _parse(self, buf: bytes, received: float, *, overlong: bool) -> ReadingBlock:
        """Every line of ``buf`` (each ending in '\\n'), in order.

        The columnar conversion costs about 1 ms a call whatever the number of lines (some
        hundred numpy calls) and about 3 µs a line; the per-line rules cost about 10-17 µs a
        line.  So a chunk of fewer than ``COLUMNAR_LINES`` lines (a live read: one epoch of
        three sentences is 52 µs per-line against 1 ms columnar) goes through the per-line
        rules, and a log's 1 MiB chunks through this (docs/performance.md, the crossover)."""
        arr = np.frombuffer(buf, dtype=np.uint8)
        ends = np.flatnonzero(arr == 10)
        n = ends.size
        if n == 0:
            return ReadingBlock.empty()
        starts = np.empty(n, np.int64)
        starts[0] = 0
        starts[1:] = ends[:-1] + 1
        length = ends - starts
        label = np.full(n, _PER_LINE, np.int8)
        if overlong:
            # counted here, whatever it starts with, as when it arrives in pieces (feed_block)
            over = length > MAX_PENDING
            if over.any():
                self.rejects.add("too_long", int(over.sum()))
                label[over] = _NEUTRAL
        cr = (length > 0) & (arr[np.maximum(ends - 1, 0)] == 13)
        stop = ends - cr  # one '\r' stripped; more are left to the per-line rules
        size = stop - starts
        label[size == 0] = _NEUTRAL
        comment = (size > 0) & (arr[starts] == 35) & (label != _NEUTRAL)
        if comment.any():  # gpsd-style log comments
            self.rejects.add("comment", int(comment.sum()))
            label[comment] = _NEUTRAL
        convertible = (size >= 10) & (size <= MAX_LINE - 2) & (label == _PER_LINE)
        # a chunk whose only '$' and '!' start its lines (the count tells) has no inner one
        at_start = np.count_nonzero((arr[starts] == 36) | (arr[starts] == 33))
        inside = np.count_nonzero(arr == 36) + np.count_nonzero(arr == 33) > at_start
        starters = np.flatnonzero((arr == 36) | (arr == 33)) if inside else _NO_ROWS
        if starters.size:
            # a '$' or '!' inside a line (not at its start, not after a TAG block) starts a new
            # sentence: such lines are split by the per-line rules
            before = arr[np.maximum(starters - 1, 0)]
            inner = starters[(starters > 0) & (before != 10) & (before != 92)]
            convertible[np.searchsorted(ends, inner)] = False
        rows = np.flatnonzero(convertible)
        converted: tuple[np.ndarray, _Lines] | None
        try:
            converted = self._convert(arr, starts[rows], stop[rows]) if rows.size else None
        except (ValueError, IndexError) as err:  # a bug, never a crash: the per-line rules take them
            log.debug("columnar conversion failed: %s", err)
            converted = None
        lines: _Lines | None = None
        if converted is not None:
            claimed, lines = converted
            label[rows[claimed]] = _CLAIMED
        used = np.flatnonzero(label != _NEUTRAL)
        if used.size == 0:
            return ReadingBlock.empty()
        kinds = label[used]
        edges = np.flatnonzero(kinds[1:] != kinds[:-1]) + 1
        blocks: list[ReadingBlock] = []
        first_claimed = 0  # row of the claimed lines' columns where the next run starts
        for run in np.split(used, edges):
            if label[run[0]] == _CLAIMED:
                assert lines is not None
                part = lines.take(slice(first_claimed, first_claimed + run.size))
                first_claimed += run.size
                block = self._run(part, received)
                if block is not None:
                    blocks.append(block)
                    continue
            raw = [buf[s:e] for s, e in zip(starts[run].tolist(), ends[run].tolist(), strict=True)]
            blocks.append(ReadingBlock.of(self._per_line(raw, received)))
        return ReadingBlock.concat(blocks)

    def _convert(self, arr: np.ndarray, s: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, _Lines] | None:
        """Which of these lines have the common shape (a bool per line), and their columns."""
        star = e - 3
        code = (arr[s + 3].astype(np.int64) << 16) | (arr[s + 4].astype(np.int64) << 8) | arr[s + 5]
        high, low = _HEX[arr[e - 2]], _HEX[arr[e - 1]]
        ok = (
            (arr[s] == 36)
            & (arr[star] == 42)
            & (arr[s + 1] != 80)
            & (arr[s + 6] == 44)
            & (high < 16)
            & (low < 16)
            & ((code == _KIND_CODE["GGA"]) | (code == _KIND_CODE["RMC"]) | (code == _KIND_CODE["HDT"]))
        )
        if arr.max(initial=0) >= 128:
            non_ascii = np.concatenate(([0], np.cumsum(arr >= 128)))
            ok &= non_ascii[e] == non_ascii[s]
        idx = np.empty(2 * s.size, np.int64)
        idx[0::2], idx[1::2] = s + 1, star
        xor = np.bitwise_xor.reduceat(np.append(arr, np.uint8(0)), idx)[0::2]
        ok &= xor == (high << 4) | low
        rows = np.flatnonzero(ok)
        if rows.size == 0:
            return None
        kind = np.where(code == _KIND_CODE["GGA"], 0, np.where(code == _KIND_CODE["RMC"], 1, 2))
        parts: list[tuple[np.ndarray, _Lines]] = []  # (rows of these lines, their columns)
        rest = rows
        if rows.size >= LAYOUT_LINES:
            parts, rest = _by_layout(arr, rows, s[rows], e[rows] - s[rows], kind[rows])
        if rest.size:
            shape, lines = _fields(arr, s[rest], star[rest], code[rest])
            parts.append((rest[shape], lines))
        claimed = np.zeros(ok.size, bool)
        if len(parts) == 1:
            claimed[parts[0][0]] = True
            return claimed, parts[0][1]
        for taken, _ in parts:
            claimed[taken] = True
        return claimed, _Lines.merge(parts, np.cumsum(claimed) - 1)

    def _run(self, lines: _Lines, received: float) -> ReadingBlock | None:
        """The state rules over a run of claimed lines of one INS, when they are the monotone
        common case; None (nothing changed) sends the run through the per-line rules."""
        rejects = self.rejects
        n = lines.kind.size
        ins = self.default_ins
        if ins is None:
            rejects.add("unsupported", n)  # no TAG block: a source that is none of ours
            return ReadingBlock.empty()
        if ins in self._jumps:
            return None  # an epoch held for a jump: the per-line rules decide
        pos = lines.kind != 2
        hdg = ~pos
        date_bad = lines.has_date & np.isnan(lines.day)
        date_set = lines.has_date & ~date_bad
        alive = pos & ~date_bad
        invalid_fix = alive & ~lines.fix
        out_of_range = alive & lines.fix & ~lines.in_range
        cand = alive & lines.fix & lines.in_range
        no_heading = hdg & np.isnan(lines.heading)
        with np.errstate(invalid="ignore"):
            heading_range = hdg & ~no_heading & ~((lines.heading >= 0.0) & (lines.heading < 360.0))
        hcand = hdg & ~no_heading & ~heading_range
        # the date of each timed line: the last RMC date before it (its own), else the state's
        segment = np.cumsum(date_set)
        set_days = lines.day[date_set]
        day0 = self._day.get(ins)
        last_tod = self._last_tod.get(ins)
        ci = np.flatnonzero(cand)
        utc = np.empty(0)
        if ci.size:
            cseg = segment[ci]
            if day0 is None and cseg[0] == 0:
                day0 = self._default_date()
                if day0 is None:
                    return None  # no_date
            bases = np.concatenate(([math.nan if day0 is None else day0], set_days))
            ctod = lines.tod[ci]
            prev = np.empty(ci.size)
            prev[0] = last_tod if (cseg[0] == 0 and last_tod is not None) else math.nan
            prev[1:] = np.where(cseg[1:] == cseg[:-1], ctod[:-1], math.nan)
            if np.any(ctod < prev - 43200.0):
                return None  # past midnight without a new date
            utc = bases[cseg] + ctod
        hi = np.flatnonzero(hcand)
        htime = np.empty(0)
        if hi.size:
            prior = np.searchsorted(ci, hi) - 1
            lead = None
            if prior[0] < 0:
                lead = self._untimed_utc(ins, received, None, wall=False)
                if lead is None:
                    return None
            htime = np.where(prior >= 0, utc[np.maximum(prior, 0)] if utc.size else 0.0, lead or 0.0)
        events = np.flatnonzero(cand | hcand)
        when = np.empty(n)
        when[ci] = utc
        when[hi] = htime
        times = when[events]
        if times.size:
            last = self._last_time.get(ins)
            before = np.empty(times.size)
            before[0] = -math.inf if last is None else last
            before[1:] = times[:-1]
            forward = np.where(cand[events], times >= before - SAME_TIME, times >= before)
            if not forward.all() or not np.isfinite(times).all():
                return None  # time_backwards: the per-line rules
        lead = self._lead.get(ins)
        if ci.size:
            offsets = utc - received
            leads = np.maximum.accumulate(np.concatenate(([offsets[0] if lead is None else lead], offsets)))
            if np.any(offsets - leads[:-1] > JUMP):
                return None  # a jump ahead: the per-line rules hold it
            lead = float(leads[-1])
        # the run is the common case: the state and the counts as the per-line rules leave them
        for reason, mask in (
            ("out_of_range", date_bad | out_of_range | heading_range),
            ("invalid_fix", invalid_fix | no_heading),
        ):
            count = int(mask.sum())
            if count:
                rejects.add(reason, count)
        if set_days.size:
            self._day[ins] = float(set_days[-1])
            if ci.size and segment[ci[-1]] == segment[-1]:
                self._last_tod[ins] = float(lines.tod[ci[-1]])
            else:
                self._last_tod.pop(ins, None)
        elif ci.size:
            assert day0 is not None
            self._day[ins] = day0
            self._last_tod[ins] = float(lines.tod[ci[-1]])
        if ci.size:
            self._last_timed[ins] = (float(utc[-1]), received)
            assert lead is not None
            self._lead[ins] = lead
        if times.size:
            self._last_time[ins] = float(times[-1])
        heading_rows = hcand[events]
        return ReadingBlock(
            np.full(events.size, ins, np.int64),
            times,
            np.where(heading_rows, math.nan, lines.lat[events]),
            np.where(heading_rows, math.nan, lines.lon[events]),
            np.where(heading_rows, lines.heading[events], math.nan),
            np.full(events.size, float(received)),
            np.where(heading_rows, math.nan, lines.sog[events]),
            np.where(heading_rows, math.nan, lines.cog[events]),
        )

    # --- lines, one at a time: the rules the columnar path follows ---------------------------
    def _per_line(self, lines: Sequence[bytes], received: float) -> list[Reading]:
        """Lines without their '\\n': each a GGA, RMC or HDT of the plain shape by ``_common``,
        any other by ``_general``; the two give the same readings and rejects."""
        out: list[Reading] = []
        ins = self.default_ins
        common = self._common
        for raw in lines:
            if ins is not None:
                try:
                    readings = common(raw, ins, received)
                except (ValueError, IndexError, OverflowError) as err:  # a bug, never a crash
                    log.debug("unparsed line %r: %s", raw, err)
                    self.rejects.add("malformed")
                    continue
                if readings is not None:
                    out += readings
                    continue
            out += self._general(raw, received)
        return out

    def _common(self, raw: bytes, ins: int, received: float) -> list[Reading] | None:
        """A GGA, RMC or HDT line of the plain shape (no TAG block, one sentence, a valid
        checksum, every field of its kind's shape) through the same sentence rules as
        ``_general``; None for any other line, which ``_general`` then decides.

        Two paths remain because the declared patterns serve every kind (GLL, GNS, VTG, THS,
        ZDA, TAG blocks, every reject reason) and are the reference; this one is the same
        decision for the three kinds a live line mostly carries, a quarter cheaper a line."""
        line = raw[:-1] if raw[-1:] == b"\r" else raw
        size = len(line)
        if (
            size < 10
            or size + 2 > MAX_LINE
            or line[0] != 36  # '$'
            or line[size - 3] != 42  # '*'
            or line[6] != 44  # ','
            or line[1] == 80  # 'P': proprietary
            or line.find(b"$", 1) >= 0  # a second sentence begins inside it
            or line.find(b"!", 1) >= 0
            or not line.isascii()
        ):
            return None
        kind = line[3:6]
        want = _HEX_PAIR.get(line[size - 2 :])
        need = _COMMON_FIELDS.get(kind)
        if want is None or need is None or checksum(line[1 : size - 3]) != want:
            return None
        f = line[7 : size - 3].decode("ascii").split(",")  # the fields after the type
        if len(f) < need:
            return None
        if need == 2:  # HDT: heading, T; a heading leaves the date state alone
            if not (_is_angle(f[0]) and f[1] in ("", "T")):
                return None
            return self._heading(ins, f[0], True, received, None)
        t = f[0]
        at = 2 if need == 9 else 1  # RMC's status comes between the time and the position
        lat, ns, lon, ew = f[at : at + 4]
        if not (
            _is_time(t)
            and _is_degrees(lat, 4)
            and ns in ("", "N", "S")
            and _is_degrees(lon, 5)
            and ew in ("", "E", "W")
        ):
            return None
        dated = (self._day.get(ins), self._last_tod.get(ins))  # as the INS's last epoch left it
        if need == 6:  # GGA: time, lat, N/S, lon, E/W, quality
            quality = f[5]
            if len(quality) > 1 or (quality and not quality.isdigit()):
                return None
            return self._position(ins, t, lat, ns, lon, ew, quality not in ("", "0"), received, dated)
        # RMC: time, status, lat, N/S, lon, E/W, SOG, COG, date [, magvar, E/W, mode]
        status, date = f[1], f[8]
        if status not in ("", "A", "V") or (date and not (len(date) == 6 and date.isdigit())):
            return None
        if date and not self._set_date(ins, date):
            return []
        ok = status == "A" and not (len(f) > 11 and f[11] == "N")
        sog, cog = _motion(f[6], f[7])
        return self._position(ins, t, lat, ns, lon, ew, ok, received, dated, sog, cog)

    def _general(self, raw: bytes, received: float) -> list[Reading]:
        """One line through the declared patterns: every sentence kind, every reject reason."""
        rejects = self.rejects
        out: list[Reading] = []
        sentence = self._sentence
        for line in self._sentences((raw,)):
            tag = None
            if line[:1] == b"\\":
                end = line.find(b"\\", 1)
                if end < 0:
                    rejects.add("bad_tag_block")
                    continue
                tag, line = line[1:end], line[end + 1 :]
            if line[:1] not in (b"$", b"!"):
                rejects.add("malformed")
                continue
            if len(line) + 2 > MAX_LINE:
                rejects.add("too_long")
                continue
            if not line.isascii():
                rejects.add("not_ascii")
                continue
            star = line.rfind(b"*")
            if star < 0 or star != len(line) - 3:
                rejects.add("no_checksum")
                continue
            try:
                want = int(line[star + 1 :], 16)
            except ValueError:
                rejects.add("no_checksum")
                continue
            if star < 2:
                rejects.add("malformed")
                continue
            if want != checksum(line[1:star]):
                rejects.add("bad_checksum")
                continue
            ins = self.default_ins
            tag_time = None
            if tag is not None:
                parsed = self._tag(tag)
                if parsed is None:
                    rejects.add("bad_tag_block")
                    continue
                source, tag_time = parsed
                if source is not None and source in self.ins_for_tag:
                    ins = self.ins_for_tag[source]
            if ins is None:
                rejects.add("unsupported")  # a source that is none of ours
                continue
            try:
                out.extend(sentence(ins, line[1:star].decode("ascii"), received, tag_time))
            except (ValueError, IndexError, OverflowError) as err:  # a bug, never a crash
                log.debug("unparsed line %r: %s", line, err)
                rejects.add("malformed")
                continue
        return out

    def _sentences(self, lines: Sequence[bytes]) -> Iterator[bytes]:
        """The sentences of these lines (without line ends, comments counted).  A '$' or '!'
        inside a sentence starts a new one, as gpsd's lexer does (a device restarting mid-line):
        the sentence it cuts short is counted (``truncated``), text before it that began no
        sentence as ``malformed``; a sentence ended by a CR alone is whole."""
        rejects = self.rejects
        for raw in lines:
            line = raw.rstrip(b"\r")
            if not line:
                continue
            if line[:1] == b"#":  # gpsd-style log comments
                rejects.add("comment")
                continue
            first = 1  # where a '$' or '!' would be inside the sentence
            if line[:1] == b"\\":
                end = line.find(b"\\", 1)
                if end < 0:
                    yield line  # a TAG block without its end: the rules count it
                    continue
                first = end + 2  # the sentence begins after the TAG block
            if line.find(b"$", first) < 0 and line.find(b"!", first) < 0:
                yield line
                continue
            start = 0
            for i in range(first, len(line)):  # rare lines: byte by byte is fine
                if line[i] not in b"$!":
                    continue
                piece = line[start:i]
                if piece.endswith(b"\r"):
                    if piece.rstrip(b"\r"):
                        yield piece.rstrip(b"\r")
                elif piece[:1] in (b"$", b"!", b"\\"):
                    rejects.add("truncated")
                else:
                    rejects.add("malformed")
                start = i
            yield line[start:]

    def _tag(self, tag: bytes) -> tuple[str | None, float | None] | None:
        text = tag.decode("ascii", "replace")
        star = text.rfind("*")
        if star < 0 or len(text) - star != 3:
            return None
        try:
            if int(text[star + 1 :], 16) != checksum(tag[:star]):
                return None
        except ValueError:
            return None
        source = unix = None
        for key, value in _TAG_FIELD.findall(text[:star]):
            if key == "s":
                source = value
            elif key == "c":
                try:
                    stamp = float(value)
                except ValueError:
                    return None
                unix = stamp / 1000.0 if stamp > 1e11 else stamp  # ms or s since the epoch
        return source, unix

    # --- sentences --------------------------------------------------------------------------
    def _sentence(self, ins: int, body: str, received: float, tag_time: float | None) -> list[Reading]:
        kind = body[2:5] if body[0] != "P" else ""  # talker (any: GP, GN, IN, HE…) + type
        pattern = _PATTERNS.get(kind) if len(body) > 5 and body[5] == "," else None
        if pattern is None:
            self.rejects.add("unsupported")
            return []
        m = pattern.fullmatch(body, 5)
        if m is None:
            self.rejects.add("malformed")
            return []
        g = m.groups()
        if kind == "HDT":  # the commonest kind first; a heading leaves the date state alone
            return self._heading(ins, g[0], True, received, tag_time)
        dated = (self._day.get(ins), self._last_tod.get(ins))  # as the INS's last epoch left it
        if kind == "GGA":
            return self._position(ins, g[0], g[1], g[2], g[3], g[4], g[5] not in ("", "0"), received, dated)
        if kind == "RMC":
            if g[8] and not self._set_date(ins, g[8]):
                return []
            ok = g[1] == "A" and (g[11] or "A") != "N"
            sog, cog = _motion(g[6], g[7])
            return self._position(ins, g[0], g[2], g[3], g[4], g[5], ok, received, dated, sog, cog)
        if kind == "GLL":
            ok = g[5] == "A" and (g[6] or "A") != "N"
            return self._position(ins, g[4], g[0], g[1], g[2], g[3], ok, received, dated)
        if kind == "GNS":
            ok = bool(g[5]) and set(g[5]) != {"N"}
            return self._position(ins, g[0], g[1], g[2], g[3], g[4], ok, received, dated)
        if kind == "VTG":
            return self._course(ins, g, received, tag_time)
        if kind == "THS":
            # A autonomous, E estimated (dead reckoning) are headings; M manual, S simulator, V invalid
            return self._heading(ins, g[0], g[1] in ("A", "E"), received, tag_time)
        # ZDA: sets the date, no reading
        if g[1] and g[2] and g[3]:
            start = date_start(int(g[3]), int(g[2]), int(g[1]))
            if start is None or _seconds_of_day(g[0]) is None:
                self.rejects.add("out_of_range")
                return []
            self._day[ins] = start
            self._last_tod[ins] = _seconds_of_day(g[0]) or 0.0
        return []

    def _set_date(self, ins: int, ddmmyy: str) -> bool:
        day = _day_start(ddmmyy)
        if day is None:
            self.rejects.add("out_of_range")
            return False
        self._day[ins] = day
        self._last_tod.pop(ins, None)
        return True

    def _utc(self, ins: int, tod: float) -> float | None:
        day = self._day.get(ins)
        if day is None:
            default = self._default_date()
            if default is None:
                return None
            day = self._day[ins] = default
        utc, self._day[ins] = utc_on(day, self._last_tod.get(ins), tod)
        self._last_tod[ins] = tod
        return utc

    def _position(
        self,
        ins: int,
        t: str,
        lat: str,
        ns: str,
        lon: str,
        ew: str,
        ok: bool,
        received: float,
        dated: tuple[float | None, float | None],
        sog: float | None = None,
        cog: float | None = None,
    ) -> list[Reading]:
        if not ok or not lat or not lon or not ns or not ew:
            self.rejects.add("invalid_fix")
            return []
        tod = _seconds_of_day(t)
        la = _degrees(lat, ns, 2)
        lo = _degrees(lon, ew, 3)
        if tod is None or la is None or lo is None or abs(la) > 90.0 or abs(lo) > 180.0:
            self.rejects.add("out_of_range")
            return []
        utc = self._utc(ins, tod)
        if utc is None:
            self.rejects.add("no_date")
            return []
        return self._timed(ins, Reading(ins, utc, la, lo, None, received, sog, cog), dated)

    def _timed(self, ins: int, reading: Reading, dated: tuple[float | None, float | None]) -> list[Reading]:
        """A timed reading through the time rule (the module's docstring); ``dated`` is the
        date state before this sentence, which a held epoch must not have changed yet."""
        utc, received = reading.time, reading.received
        out: list[Reading] = []
        jump = self._jumps.get(ins)
        if jump is not None:
            if abs(utc - jump.time) <= SAME_TIME:  # another sentence of the held epoch
                jump.readings.append(reading)
                jump.sentences += 1
                # the date state the held epoch leaves includes this sentence (an RMC's date)
                jump.dated = (self._day.get(ins), self._last_tod.get(ins))
                self._restore_date(ins, dated)
                return []
            last = self._last_time.get(ins)
            if utc > jump.time:  # the INS's clock did step (or the log has a gap): go on from it
                current = (self._day.get(ins), self._last_tod.get(ins))  # as this sentence left it
                out = self._release(ins)
                self._restore_date(ins, current)
                # the state before this sentence is now the one the released epoch left: a hold
                # of this sentence goes back to it, not to the state before the released epoch
                dated = jump.dated
            elif last is None or utc >= last - SAME_TIME:  # back on the INS's clock: that time was corrupt
                del self._jumps[ins]
                self.rejects.add("time_jump", jump.sentences)
        last = self._last_time.get(ins)
        if last is not None and utc < last - SAME_TIME:
            self.rejects.add("time_backwards")
            return out
        if not math.isfinite(utc):
            self.rejects.add("out_of_range")
            return out
        lead = self._lead.get(ins)
        if lead is not None and utc - received - lead > JUMP:
            self._jumps[ins] = _Jump(
                utc, received, [reading], 1, (self._day.get(ins), self._last_tod.get(ins))
            )
            self._restore_date(ins, dated)
            return out
        self._last_time[ins] = utc
        self._lead[ins] = utc - received if lead is None else max(lead, utc - received)
        self._last_timed[ins] = (utc, received)
        out.append(reading)
        return out

    def _restore_date(self, ins: int, dated: tuple[float | None, float | None]) -> None:
        for state, value in zip((self._day, self._last_tod), dated, strict=True):
            if value is None:
                state.pop(ins, None)
            else:
                state[ins] = value

    def _release(self, ins: int) -> list[Reading]:
        """The held epoch was a step of the INS's clock: it becomes the INS's clock."""
        jump = self._jumps.pop(ins)
        self._restore_date(ins, jump.dated)
        self._last_time[ins] = max(self._last_time.get(ins, -math.inf), *(r.time for r in jump.readings))
        self._lead[ins] = jump.time - jump.received
        self._last_timed[ins] = (jump.time, jump.received)
        return jump.readings

    def release_held(self) -> list[Reading]:
        """End of stream: epochs held for a jump that nothing contradicted."""
        out: list[Reading] = []
        for ins in list(self._jumps):
            out.extend(self._release(ins))
        return out

    def _heading(
        self, ins: int, value: str, ok: bool, received: float, tag_time: float | None
    ) -> list[Reading]:
        if not ok or not value:
            self.rejects.add("invalid_fix")
            return []
        heading = float(value)
        if not 0.0 <= heading < 360.0:
            self.rejects.add("out_of_range")
            return []
        return self._untimed(ins, received, tag_time, heading)

    def _course(self, ins: int, g: Sequence[str], received: float, tag_time: float | None) -> list[Reading]:
        """VTG: COG true and SOG in knots (in km/h when the knots are empty); a field of
        another shape is none, a VTG with neither (or mode N) gives no reading."""
        sog, cog = _motion(g[4], g[0])
        if sog is None:
            kmh, _ = _motion(g[6], "")
            sog = None if kmh is None else kmh / KMH_PER_KNOT
        if (g[8] or "A") == "N" or (sog is None and cog is None):
            self.rejects.add("invalid_fix")
            return []
        return self._untimed(ins, received, tag_time, None, sog, cog)

    def _untimed(
        self,
        ins: int,
        received: float,
        tag_time: float | None,
        heading: float | None,
        sog: float | None = None,
        cog: float | None = None,
    ) -> list[Reading]:
        """A reading of a sentence without time (HDT, THS, VTG) on the time rule's time; the
        Reading is built once its time is known (this runs for every live heading)."""
        jump = self._jumps.get(ins)
        if jump is not None and tag_time is None and abs(received - jump.received) <= EPOCH_GAP:
            # of the held epoch
            jump.readings.append(Reading(ins, jump.time, None, None, heading, received, sog, cog))
            jump.sentences += 1
            return []
        utc = self._untimed_utc(ins, received, tag_time)
        if utc is None:
            self.rejects.add("no_date")
            return []
        if not self._forward(ins, utc, strict=False):
            return []
        return [Reading(ins, utc, None, None, heading, received, sog, cog)]

    def _untimed_utc(
        self, ins: int, received: float, tag_time: float | None, wall: bool = True
    ) -> float | None:
        """The time of an HDT/THS/VTG (the module's time rule); None when it has none (or, with
        ``wall`` false, when it would be the system clock's: each line reads it anew)."""
        last = self._last_timed.get(ins)
        if last is not None and abs(received - last[1]) <= EPOCH_GAP:
            return last[0]
        if tag_time is not None:
            return tag_time
        if last is not None and (self._wall_from_received is None or 0 <= received - last[1] <= TIMED_LATE):
            # the INS's own UTC carried on by the monotonic clock: a heading at 10 Hz between
            # 1 Hz positions stays on the INS's time even when the computer's clock is off
            return last[0] + (received - last[1])
        if self._wall_from_received is not None and wall:
            return self._wall_from_received(received)
        return None

    def _forward(self, ins: int, utc: float, strict: bool = True) -> bool:
        """Readings whose time goes backwards are dropped and counted."""
        last = self._last_time.get(ins)
        if last is not None and (utc < last if not strict else utc < last - SAME_TIME):
            self.rejects.add("time_backwards")
            return False
        if not math.isfinite(utc):
            self.rejects.add("out_of_range")
            return False
        self._last_time[ins] = utc
        return True


# --- the serial Source ------------------------------------------------------------------------
IDENTITY_CHECK = 0.5  # s of silence between checks that the port's path still names our device
READ_TIMEOUT = 0.2  # s a URL's read waits for data (the base's ``_read`` contract)
READ_SIZE = 4096  # bytes at most a read


class Nmea0183Source(Source):
    """One serial port (device path or any pyserial URL) carrying one INS."""

    def __init__(self, index: int, entry: InsConfig) -> None:
        super().__init__(entry.name, (index,))
        self.port: str = entry.port
        self.baudrate: int = entry.baudrate
        self._serial: Any = None  # a pyserial port (Serial, or what serial_for_url gives for a URL)
        self._identity: tuple[int, int, int] | None = None
        self._checked = 0.0
        self.parser = NmeaParser(
            index,
            self.rejects,
            default_date=lambda: float(math.floor(time.time() / 86400.0) * 86400.0),
            wall_from_received=lambda received: time.time() - (time.monotonic() - received),
        )

    def _open(self) -> None:
        import serial  # pyserial, imported by the driver that needs it

        try:
            self._serial = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=READ_TIMEOUT)
        except (serial.SerialException, OSError, ValueError) as err:
            raise DriverError(f"{self.port}: {err}") from err
        self.parser.reset()
        self._identity = device_identity(self.port)
        self._checked = time.monotonic()

    @property
    def selectable(self) -> bool:  # type: ignore[override]  # a device path, known from the config
        """A device path is read by the daemon's select loop beside the other ports; a URL
        (socket://, rfc2217://, loop://…) keeps a thread of its own, because pyserial's URL
        handlers buffer and negotiate inside their own ``read``."""
        return "://" not in self.port

    def descriptor(self) -> int:
        fd = getattr(self._serial, "fd", None)
        if not isinstance(fd, int):
            raise DriverError(f"{self.port}: no file descriptor to select on")
        return fd

    def _read(self) -> Iterable[Reading]:
        """A URL's read, on the source's own thread (``Source.run``)."""
        import serial

        assert self._serial is not None
        try:
            chunk = self._read_pyserial()
        except (serial.SerialException, OSError, TypeError) as err:
            # pyserial raises TypeError from a closed fd on some paths
            raise DriverError(f"{self.port}: {err}") from err
        if not chunk:
            return ()
        return self.parser.feed(chunk, time.monotonic())

    def read_chunk(self) -> bytes:
        """A device pyserial opened and configured (its descriptor is non-blocking) that selected
        readable: one ``os.read`` of what is there.  pyserial's ``read`` makes it three or four
        system calls and some Python, 60-70 µs more per read on the benchmark machine
        (docs/performance.md)."""
        try:
            chunk = os.read(self.descriptor(), READ_SIZE)
        except BlockingIOError:
            return b""
        except OSError as err:
            raise DriverError(f"{self.port}: {err}") from err
        if not chunk:  # what pyserial says of a port that reads ready and empty
            raise DriverError(f"{self.port}: device reports readiness to read but returned no data")
        return chunk

    def decode(self, chunk: bytes, received: float) -> Iterable[Reading]:
        return self.parser.feed(chunk, received)

    def idle(self) -> None:
        self._check_device()

    def _read_pyserial(self) -> bytes:
        """A URL (socket://, rfc2217://, loop://…): pyserial's own read."""
        assert self._serial is not None
        waiting = self._serial.in_waiting
        chunk: bytes = self._serial.read(max(1, min(waiting, READ_SIZE)))
        if len(chunk) == 1 and not waiting:
            # woken by the first byte of a burst (an epoch's sentences are written at once):
            # the rest of it is read now, not by another trip through the loop
            rest = self._serial.in_waiting
            if rest:
                chunk += self._serial.read(min(rest, READ_SIZE))
        return chunk

    def _present(self) -> bool | None:
        return None if "://" in self.port else os.path.exists(self.port)

    def _check_device(self) -> None:
        """A silent port whose path is gone or now names another device (a /dev/serial/by-id
        link re-pointed at a re-plugged adapter) is lost, even if the old fd still reads."""
        if self._identity is None:
            return
        now = time.monotonic()
        if now - self._checked < IDENTITY_CHECK:
            return
        self._checked = now
        current = device_identity(self.port)
        if current != self._identity:
            what = "is gone" if current is None else "now names another device"
            raise DriverError(f"{self.port} {what}")

    def _close(self) -> None:
        if self._serial is not None:
            serial_port, self._serial = self._serial, None
            serial_port.close()


def open_sources(entries: list[tuple[int, InsConfig]]) -> list[Source]:
    return [Nmea0183Source(index, entry) for index, entry in entries]


# --- recorded logs ----------------------------------------------------------------------------
_DATE_IN_LOG = re.compile(
    rb"\$..(?:RMC,[^,]*,[^,]*,[^,]*,[^,]*,[^,]*,[^,]*,[^,]*,[^,]*,(\d{6})|ZDA,[^,]*,(\d\d),(\d\d),(\d{4}))"
)
CHUNK = 1 << 20


def first_date(path: str) -> float | None:
    """00:00 UTC of the first RMC/ZDA date in a log (for lines before it)."""
    with open(path, "rb") as fh:
        for line in fh:
            m = _DATE_IN_LOG.search(line)
            if m:
                if m.group(1):
                    return _day_start(m.group(1).decode())
                return date_start(int(m.group(4)), int(m.group(3)), int(m.group(2)))
    return None


def parse_date(text: str) -> float:
    """YYYY-MM-DD → 00:00 UTC of that day."""
    return float(calendar.timegm(time.strptime(text, "%Y-%m-%d")))


def read_log_blocks(
    entries: list[tuple[int, InsConfig]], path: str, rejects: RejectCounter, default_date: str | None
) -> Iterator[ReadingBlock]:
    """Readings of a raw NMEA 0183 log as column blocks, one per chunk read (gpsd-style '#'
    comment lines are skipped).

    One INS per log, or several in one log told apart by TAG-block ``s:`` sources (each
    [[ins]] names its ``tag_source``, by default its ``name``)."""
    day = parse_date(default_date) if default_date else first_date(path)
    if len(entries) == 1:
        parser = NmeaParser(entries[0][0], rejects, default_date=lambda: day)
    else:
        tags = {(e.options.get("tag_source") or e.name): i for i, e in entries}
        parser = NmeaParser(None, rejects, ins_for_tag=tags, default_date=lambda: day)
    # a log has no reception times: untimed sentences join the INS's last timed one
    with open(path, "rb") as fh:
        while chunk := fh.read(CHUNK):
            block = parser.feed_block(chunk, 0.0)
            if len(block):
                yield block
    block = parser.flush_block(0.0)
    if len(block):
        yield block


def read_logs(
    entries: list[tuple[int, InsConfig]], path: str, rejects: RejectCounter, default_date: str | None
) -> Iterator[Reading]:
    """``read_log_blocks`` one reading at a time."""
    for block in read_log_blocks(entries, path, rejects, default_date):
        yield from block.readings()
