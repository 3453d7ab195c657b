"""NMEA 0183 input: the one line reader and parser, a serial Source, and a log reader.

Bytes → lines (bounded buffer) → checksum (numpy, a whole chunk at once) → sentence
parsed by a declared pattern → Reading.  Every line that gives no reading is counted by
reason; nothing here raises on bad input.

Time rule (README, "Time of a reading"): a reading carries the UTC time of its own
sentence (hhmmss.ss) on the INS's current date (from RMC or ZDA; a time of day more than
12 h before the previous one rolls the date over).  HDT and THS carry no time: they take the
time of the same INS's last timed sentence when that was received less than 0.5 s ago (the
same epoch), else that time plus the monotonic time elapsed since it when it was received
less than 10 s ago (the INS's own clock carried on, whatever the computer's clock says),
else the reception time mapped to UTC by the system clock.  Until a date is known, the date of
``default_date`` (analyze: ``--date`` or the first RMC/ZDA in the log; run: today's UTC
date) is used.
"""

from __future__ import annotations

import calendar
import logging
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from trinav.drivers.base import RejectCounter, Source, device_identity
from trinav.errors import DriverError
from trinav.records import Reading

if TYPE_CHECKING:
    from trinav.config import InsConfig

log = logging.getLogger("trinav.drivers.nmea0183")

MAX_LINE = 82  # characters from '$' to the checksum, plus CRLF (IEC 61162-1)
MAX_PENDING = 1024  # bytes held without a line end before they are dropped as overlong
EPOCH_GAP = 0.5  # s: an untimed sentence this soon after a timed one is of the same epoch
TIMED_LATE = 10.0  # s: an untimed sentence this soon after a timed one takes the INS's time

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
        SentenceType("THS", ("angle", "mode")),
        # time, day, month, year
        SentenceType("ZDA", ("time", "int", "int", "int")),
    )
}
_PATTERNS = {name: s.pattern() for name, s in SENTENCES.items()}
_TAG_FIELD = re.compile(r"([a-z]):([^,*]*)")

REASONS = (
    "not_ascii",
    "no_checksum",
    "bad_checksum",
    "too_long",
    "malformed",
    "out_of_range",
    "invalid_fix",
    "no_date",
    "time_backwards",
    "unsupported",
    "bad_tag_block",
    "comment",
)


def _degrees(value: str, hemisphere: str, deg_digits: int) -> float | None:
    minutes = float(value[deg_digits:])
    if minutes >= 60.0:
        return None
    deg = int(value[:deg_digits]) + minutes / 60.0
    return -deg if hemisphere in ("S", "W") else deg


def _seconds_of_day(text: str) -> float | None:
    h, m, s = int(text[0:2]), int(text[2:4]), float(text[4:])
    if h > 23 or m > 59 or s >= 61.0:
        return None
    return h * 3600 + m * 60 + s


def _day_start(ddmmyy: str) -> float | None:
    day, month, yy = int(ddmmyy[0:2]), int(ddmmyy[2:4]), int(ddmmyy[4:6])
    year = 2000 + yy if yy < 80 else 1900 + yy
    if not _valid_date(year, month, day):  # timegm takes day 0 or 99 without a word
        return None
    return float(calendar.timegm((year, month, day, 0, 0, 0)))


def _valid_date(year: int, month: int, day: int) -> bool:
    return 1 <= month <= 12 and 1 <= day <= calendar.monthrange(year, month)[1]


def checksums_ok(lines: Sequence[bytes], bodies: Sequence[tuple[int, int]]) -> np.ndarray:
    """XOR over ``line[start:end]`` for each line, all lines at once (numpy reduceat).

    ``bodies`` holds (start, end) with end > start; returns the XOR values."""
    joined = b"".join(lines)
    arr = np.frombuffer(joined, dtype=np.uint8)
    offsets = np.zeros(len(lines), dtype=np.int64)
    if len(lines) > 1:
        np.cumsum([len(x) for x in lines[:-1]], out=offsets[1:])
    idx = np.empty(2 * len(lines), dtype=np.int64)
    b = np.asarray(bodies, dtype=np.int64).reshape(-1, 2)
    idx[0::2] = offsets + b[:, 0]
    idx[1::2] = offsets + b[:, 1]
    if len(arr) == 0:
        return np.zeros(0, dtype=np.uint8)
    # reduceat needs indices < len; the last end may equal len(arr)
    arr = np.append(arr, np.uint8(0))
    return np.bitwise_xor.reduceat(arr, idx)[0::2]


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

    # --- framing ----------------------------------------------------------------------------
    def feed(self, chunk: bytes, received: float) -> list[Reading]:
        """Any bytes in any chunking give the same readings and the same reject counts."""
        if self._dropping:  # inside an overlong line: nothing is kept until its end
            end = chunk.find(b"\n")
            if end < 0:
                return []
            chunk = chunk[end + 1 :]
            self._dropping = False
        data = self._pending + chunk if self._pending else chunk
        lines = data.split(b"\n")
        self._pending = lines.pop()
        if len(self._pending) > MAX_PENDING:
            self.rejects.add("too_long")
            self._pending = b""
            self._dropping = True
        if any(len(line) > MAX_PENDING for line in lines):
            # counted here, whatever it starts with, as when it arrives in pieces (above)
            self.rejects.add("too_long", sum(1 for line in lines if len(line) > MAX_PENDING))
            lines = [line for line in lines if len(line) <= MAX_PENDING]
        return self.parse_lines(lines, received)

    def reset(self) -> None:
        """A reopened port: what was half-read before belongs to no line."""
        self._pending = b""
        self._dropping = False

    def flush(self, received: float) -> list[Reading]:
        """End of stream: a last line without its end is still a line."""
        rest, self._pending = self._pending, b""
        return self.parse_lines([rest], received) if rest.strip() else []

    # --- lines ------------------------------------------------------------------------------
    def parse_lines(self, lines: Sequence[bytes], received: float) -> list[Reading]:
        """Lines without their '\\n'; checksums of all of them computed in one pass."""
        rejects = self.rejects
        kept: list[bytes] = []
        bodies: list[tuple[int, int]] = []
        given: list[int] = []
        tags: list[bytes | None] = []
        for raw in lines:
            line = raw.rstrip(b"\r")
            if not line:
                continue
            if line[:1] == b"#":  # gpsd-style log comments
                rejects.add("comment")
                continue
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
                given.append(int(line[star + 1 :], 16))
            except ValueError:
                rejects.add("no_checksum")
                continue
            if star < 2:
                given.pop()
                rejects.add("malformed")
                continue
            kept.append(line)
            bodies.append((1, star))
            tags.append(tag)
        if not kept:
            return []
        sums = checksums_ok(kept, bodies)
        out: list[Reading] = []
        for line, (_, star), want, got, tag in zip(kept, bodies, given, sums.tolist(), tags, strict=True):
            if want != got:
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
                reading = self._sentence(ins, line[1:star].decode("ascii"), received, tag_time)
            except (ValueError, IndexError, OverflowError) as err:  # a bug, never a crash
                log.debug("unparsed line %r: %s", line, err)
                rejects.add("malformed")
                continue
            if reading is not None:
                out.append(reading)
        return out

    def _tag(self, tag: bytes) -> tuple[str | None, float | None] | None:
        text = tag.decode("ascii", "replace")
        star = text.rfind("*")
        if star < 0 or len(text) - star != 3:
            return None
        try:
            if int(text[star + 1 :], 16) != np.bitwise_xor.reduce(np.frombuffer(tag[:star], np.uint8)):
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
    def _sentence(self, ins: int, body: str, received: float, tag_time: float | None) -> Reading | None:
        kind = body[2:5] if body[0] != "P" else ""  # talker (any: GP, GN, IN, HE…) + type
        pattern = _PATTERNS.get(kind) if len(body) > 5 and body[5] == "," else None
        if pattern is None:
            self.rejects.add("unsupported")
            return None
        m = pattern.fullmatch(body, 5)
        if m is None:
            self.rejects.add("malformed")
            return None
        g = m.groups()
        if kind == "GGA":
            return self._position(ins, g[0], g[1], g[2], g[3], g[4], g[5] not in ("", "0"), received)
        if kind == "RMC":
            if g[8] and not self._set_date(ins, g[8]):
                return None
            ok = g[1] == "A" and (g[11] or "A") != "N"
            return self._position(ins, g[0], g[2], g[3], g[4], g[5], ok, received)
        if kind == "GLL":
            ok = g[5] == "A" and (g[6] or "A") != "N"
            return self._position(ins, g[4], g[0], g[1], g[2], g[3], ok, received)
        if kind == "GNS":
            ok = bool(g[5]) and set(g[5]) != {"N"}
            return self._position(ins, g[0], g[1], g[2], g[3], g[4], ok, received)
        if kind == "HDT":
            return self._heading(ins, g[0], True, received, tag_time)
        if kind == "THS":
            # A autonomous, E estimated (dead reckoning) are headings; M manual, S simulator, V invalid
            return self._heading(ins, g[0], g[1] in ("A", "E"), received, tag_time)
        # ZDA: sets the date, no reading
        if g[1] and g[2] and g[3]:
            day, month, year = int(g[1]), int(g[2]), int(g[3])
            if not _valid_date(year, month, day) or _seconds_of_day(g[0]) is None:
                self.rejects.add("out_of_range")
                return None
            self._day[ins] = float(calendar.timegm((year, month, day, 0, 0, 0)))
            self._last_tod[ins] = _seconds_of_day(g[0]) or 0.0
        return None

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
        last = self._last_tod.get(ins)
        if last is not None and tod < last - 43200.0:  # past midnight without a new date
            day += 86400.0
            self._day[ins] = day
        self._last_tod[ins] = tod
        return day + tod

    def _position(
        self, ins: int, t: str, lat: str, ns: str, lon: str, ew: str, ok: bool, received: float
    ) -> Reading | None:
        if not ok or not lat or not lon or not ns or not ew:
            self.rejects.add("invalid_fix")
            return None
        tod = _seconds_of_day(t)
        la = _degrees(lat, ns, 2)
        lo = _degrees(lon, ew, 3)
        if tod is None or la is None or lo is None or abs(la) > 90.0 or abs(lo) > 180.0:
            self.rejects.add("out_of_range")
            return None
        utc = self._utc(ins, tod)
        if utc is None:
            self.rejects.add("no_date")
            return None
        if not self._forward(ins, utc):
            return None
        self._last_timed[ins] = (utc, received)
        return Reading(ins, utc, la, lo, None, received)

    def _heading(
        self, ins: int, value: str, ok: bool, received: float, tag_time: float | None
    ) -> Reading | None:
        if not ok or not value:
            self.rejects.add("invalid_fix")
            return None
        heading = float(value)
        if not 0.0 <= heading < 360.0:
            self.rejects.add("out_of_range")
            return None
        last = self._last_timed.get(ins)
        if last is not None and abs(received - last[1]) <= EPOCH_GAP:
            utc = last[0]
        elif tag_time is not None:
            utc = tag_time
        elif last is not None and (self._wall_from_received is None or 0 <= received - last[1] <= TIMED_LATE):
            # the INS's own UTC carried on by the monotonic clock: a heading at 10 Hz between
            # 1 Hz positions stays on the INS's time even when the computer's clock is off
            utc = last[0] + (received - last[1])
        elif self._wall_from_received is not None:
            utc = self._wall_from_received(received)
        else:
            self.rejects.add("no_date")
            return None
        if not self._forward(ins, utc, strict=False):
            return None
        return Reading(ins, utc, None, None, heading, received)

    def _forward(self, ins: int, utc: float, strict: bool = True) -> bool:
        """Readings whose time goes backwards are dropped and counted."""
        last = self._last_time.get(ins)
        if last is not None and (utc < last if not strict else utc < last - 1e-9):
            self.rejects.add("time_backwards")
            return False
        if not math.isfinite(utc):
            self.rejects.add("out_of_range")
            return False
        self._last_time[ins] = utc
        return True


# --- the serial Source ------------------------------------------------------------------------
IDENTITY_CHECK = 0.5  # s of silence between checks that the port's path still names our device


class Nmea0183Source(Source):
    """One serial port (device path or any pyserial URL) carrying one INS."""

    def __init__(self, index: int, entry: InsConfig) -> None:
        super().__init__(entry.name, (index,))
        self.port: str = entry.port
        self.baudrate: int = entry.baudrate
        self._serial = None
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
            self._serial = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.2)
        except (serial.SerialException, OSError, ValueError) as err:
            raise DriverError(f"{self.port}: {err}") from err
        self.parser.reset()
        self._identity = device_identity(self.port)
        self._checked = time.monotonic()

    def _read(self) -> Iterable[Reading]:
        import serial

        assert self._serial is not None
        try:
            waiting = self._serial.in_waiting
            chunk = self._serial.read(max(1, min(waiting, 4096)))
        except (serial.SerialException, OSError, TypeError) as err:
            # pyserial raises TypeError from a closed fd on some paths
            raise DriverError(f"{self.port}: {err}") from err
        if not chunk:
            self._check_device()
            return ()
        return self.parser.feed(chunk, time.monotonic())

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
                d, mo, y = int(m.group(2)), int(m.group(3)), int(m.group(4))
                if _valid_date(y, mo, d):
                    return float(calendar.timegm((y, mo, d, 0, 0, 0)))
    return None


def parse_date(text: str) -> float:
    """YYYY-MM-DD → 00:00 UTC of that day."""
    return float(calendar.timegm(time.strptime(text, "%Y-%m-%d")))


def read_logs(
    entries: list[tuple[int, InsConfig]], path: str, rejects: RejectCounter, default_date: str | None
) -> Iterator[Reading]:
    """Readings of a raw NMEA 0183 log (gpsd-style '#' comment lines are skipped).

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
            yield from parser.feed(chunk, 0.0)
    yield from parser.flush(0.0)
