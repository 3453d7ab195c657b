"""NMEA 2000 input: INS on a CAN bus (any python-can interface), or recorded CAN logs.

CAN frame → (PGN, source address) from the 29-bit identifier → frames of other devices and
other PGNs dropped before any decoding → the ``nmea2000`` package (canboat's PGN database,
its fast-packet reassembly keyed on PGN, source and sequence) → the fields an INS reading
needs, checked here → Reading.

Decoded PGNs: 129025 Position Rapid Update and 129029 GNSS Position Data give lat/lon,
127250 Vessel Heading gives the heading when its reference is true (a magnetic heading is
counted and dropped), 129026 COG & SOG Rapid Update the speed and course over ground (a
magnetic course is counted and dropped; a speed with a course not available is a speed).

Time rule (README, "Input: NMEA 2000"): 129029 carries its own date and time (days since 1970,
seconds since midnight to 0.1 ms) and a reading of it is stamped with them; 129025, 129026
and 127250 carry none and take the CAN frame's timestamp (UNIX time: the host clock at
reception on a live bus, the recorded time in a log).

Not-available values (a field's highest value, for signed fields the highest positive)
and the error value one below come back from canboat as None and give no reading.
"""

from __future__ import annotations

import calendar
import gzip
import heapq
import math
import re
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO, cast

import can
from can.io.generic import MessageReader
from nmea2000 import (  # type: ignore[import-untyped]  # ships no py.typed marker
    NMEA2000Decoder,
    NMEA2000Message,
)

from trinav.core.records import Reading
from trinav.drivers.base import RejectCounter, Source
from trinav.errors import ConfigError, DriverError

if TYPE_CHECKING:
    from trinav.config import InsConfig

PGN_VESSEL_HEADING = 127250
PGN_POSITION_RAPID = 129025
PGN_COG_SOG_RAPID = 129026
PGN_GNSS_POSITION = 129029
WANTED_PGNS = frozenset({PGN_VESSEL_HEADING, PGN_POSITION_RAPID, PGN_COG_SOG_RAPID, PGN_GNSS_POSITION})

HEADING_TRUE = 0  # 127250 "reference" and 129026 "cogReference": 0 true, 1 magnetic, 2 error, 3 n/a
KNOTS_PER_METRE_SECOND = 3600.0 / 1852.0
GNSS_NO_FIX = 0  # 129029 "method": 0 no GNSS fix (6, dead reckoning, is what an INS may say)
RECV_TIMEOUT = 0.2  # s: the base's bound on one _read
REORDER_HORIZON = 2.0  # s: 129029's own time may run a little behind the frames' time in a log
RELATIVE_BEFORE = 1e9  # s: log timestamps below this (2001-09-09) count from the log's start
TWO_PI = 2.0 * math.pi
HEADING_SLACK = 1.5e-4  # rad: 62832 * 1e-4 rad is 360.0004°, still a heading of 0°

# candump -l lines: "(1502984866.421964) slcan0 09F112CC#FF725AFF7FFF7FFD"
CANDUMP_LINE = re.compile(r"^\(\d+(\.\d*)?\)\s+\S+\s+[0-9A-Fa-f]+#")


class FrameDecoder:
    """One bus's frames → Readings of the INS it carries, told apart by source address.

    Owns the fast-packet state of that bus: make a new one when the bus is reopened, so
    that a packet half sent before a loss is not completed by frames after it."""

    def __init__(self, ins_by_source: dict[int, int], rejects: RejectCounter) -> None:
        self._ins_by_source = ins_by_source
        self._rejects = rejects
        # "si": lat/lon in degrees, heading in radians, date in days, time in seconds
        self._decoder = NMEA2000Decoder(units="si")

    def decode(self, frame: can.Message, received: float) -> Reading | None:
        if frame.is_error_frame:
            self._rejects.add("bus_error")
            return None
        if frame.is_remote_frame or not frame.is_extended_id:
            self._rejects.add("not_nmea2000")  # NMEA 2000 is 29-bit data frames only
            return None
        pgn, source, _destination, _priority = NMEA2000Decoder.extract_header(frame.arbitration_id)
        ins = self._ins_by_source.get(source)
        if ins is None:
            self._rejects.add("other_source")
            return None
        if pgn not in WANTED_PGNS:
            self._rejects.add("other_pgn")
            return None
        message = self._decoder.decode(frame)
        if message is None:  # a fast-packet frame awaiting the rest, or undecodable
            return None
        try:
            if pgn == PGN_VESSEL_HEADING:
                return self._heading(ins, message, frame.timestamp, received)
            if pgn == PGN_COG_SOG_RAPID:
                return self._motion(ins, message, frame.timestamp, received)
            return self._position(ins, message, frame.timestamp, received)
        except ValueError:  # a field id the installed nmea2000 does not have (get_field_by_id)
            self._rejects.add("undecodable")
            return None

    def _heading(self, ins: int, message: NMEA2000Message, stamp: float, received: float) -> Reading | None:
        reference = _field(message, "reference").raw_value
        if reference != HEADING_TRUE:
            self._rejects.add("magnetic_heading" if reference == 1 else "not_available")
            return None
        heading = _number(message, "heading", "rad")
        if heading is None:
            self._rejects.add("not_available")
            return None
        if not 0.0 <= heading <= TWO_PI + HEADING_SLACK:
            self._rejects.add("out_of_range")
            return None
        return Reading(ins=ins, time=stamp, heading=math.degrees(heading) % 360.0, received=received)

    def _motion(self, ins: int, message: NMEA2000Message, stamp: float, received: float) -> Reading | None:
        """129026: SOG (m/s → knots) and COG true (rad → degrees)."""
        sog = _number(message, "sog", "m/s")
        cog = _number(message, "cog", "rad")
        if cog is not None:
            reference = _field(message, "cogReference").raw_value
            if reference != HEADING_TRUE:
                self._rejects.add("magnetic_course" if reference == 1 else "not_available")
                return None
            if not 0.0 <= cog <= TWO_PI + HEADING_SLACK:
                self._rejects.add("out_of_range")
                return None
        if sog is None and cog is None:
            self._rejects.add("not_available")
            return None
        return Reading(
            ins=ins,
            time=stamp,
            received=received,
            sog=None if sog is None else sog * KNOTS_PER_METRE_SECOND,
            cog=None if cog is None else math.degrees(cog) % 360.0,
        )

    def _position(self, ins: int, message: NMEA2000Message, stamp: float, received: float) -> Reading | None:
        lat = _number(message, "latitude", "deg")
        lon = _number(message, "longitude", "deg")
        if lat is None or lon is None:
            self._rejects.add("not_available")
            return None
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._rejects.add("out_of_range")
            return None
        if message.PGN == PGN_GNSS_POSITION:
            if _field(message, "method").raw_value == GNSS_NO_FIX:
                self._rejects.add("no_fix")
                return None
            stamp = _gnss_time(message, stamp)
        return Reading(ins=ins, time=stamp, lat=lat, lon=lon, received=received)


def _field(message: NMEA2000Message, field_id: str) -> Any:
    return message.get_field_by_id(field_id)


def _number(message: NMEA2000Message, field_id: str, unit: str) -> float | None:
    """A numeric field in the unit we compute with; None when not available (or when a
    changed library reports another unit: radians must never be read as degrees)."""
    field = _field(message, field_id)
    if field.value is None or field.unit_of_measurement != unit:
        return None
    return float(field.value)


def _gnss_time(message: NMEA2000Message, frame_time: float) -> float:
    """129029's date and time (raw: days since 1970, seconds since midnight) or the frame's.

    (The field's ``value`` is a datetime.time in whole seconds; ``raw_value`` keeps the
    0.1 ms of the PGN, with float noise that the rounding removes.)"""
    days = _field(message, "date").raw_value
    seconds = _field(message, "time").raw_value
    if days is None or seconds is None or not 0.0 <= seconds < 86401.0:  # 86400.x: a leap second
        return frame_time
    return float(days) * 86400.0 + round(float(seconds), 4)


# --- the live bus ------------------------------------------------------------------------------
class Nmea2000Source(Source):
    """One CAN bus (interface + channel) and the INS on it, picked by source address."""

    def __init__(
        self,
        name: str,
        ins: Iterable[int],
        *,
        interface: str,
        channel: str,
        bitrate: int,
        ins_by_source: dict[int, int],
    ) -> None:
        super().__init__(name, list(ins))
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self._ins_by_source = dict(ins_by_source)
        self._bus: can.BusABC | None = None
        self._decoder = FrameDecoder(self._ins_by_source, self.rejects)

    def _open(self) -> None:
        try:
            # ignore_config: can.Bus would otherwise fill keys we did not give from
            # ~/.canrc, /etc/can.conf and CAN_* variables (can.util.load_config); a
            # config_context alone does not stop that.
            self._bus = can.Bus(
                interface=self.interface,
                channel=self.channel,
                bitrate=self.bitrate,
                ignore_config=True,
            )
        except (can.CanError, OSError) as err:
            raise DriverError(_describe(err)) from err
        self._decoder = FrameDecoder(self._ins_by_source, self.rejects)

    def _read(self) -> Iterable[Reading]:
        bus = self._bus
        if bus is None:
            raise DriverError("not open")
        try:
            frame = bus.recv(timeout=RECV_TIMEOUT)
        except (can.CanError, OSError) as err:  # serial.SerialException is an OSError
            raise DriverError(_describe(err)) from err
        if frame is None:
            return ()
        reading = self._decoder.decode(frame, time.monotonic())
        return () if reading is None else (reading,)

    def _close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is None:
            return
        try:
            bus.shutdown()
        except (can.CanError, OSError) as err:
            # slcan's shutdown writes "C" first; on a vanished port that fails before the
            # serial port is closed, which would leak one descriptor per reconnect.
            port = getattr(bus, "serialPortOrig", None)
            if port is not None:
                port.close()
            raise DriverError(_describe(err)) from err


def _describe(err: BaseException) -> str:
    """python-can wraps the OS error ("Could not read from serial device"): say both."""
    cause = err.__cause__
    return f"{err}: {cause}" if cause is not None and str(cause) not in str(err) else str(err)


def _ins_by_source(entries: list[tuple[int, InsConfig]], where: str) -> dict[int, int]:
    by_source: dict[int, int] = {}
    for index, entry in entries:
        if entry.source in by_source:
            raise ConfigError(f"{where}: two [[ins]] have source address {entry.source}")
        by_source[entry.source] = index
    return by_source


def open_sources(entries: list[tuple[int, InsConfig]]) -> list[Source]:
    """One Source per CAN bus: [[ins]] entries naming the same interface and channel share it."""
    by_bus: dict[tuple[str, str], list[tuple[int, InsConfig]]] = {}
    for index, entry in entries:
        by_bus.setdefault((entry.interface, entry.channel), []).append((index, entry))
    sources: list[Source] = []
    for (interface, channel), group in by_bus.items():
        where = f"CAN bus {interface}:{channel}"
        if interface not in can.VALID_INTERFACES:
            known = ", ".join(sorted(can.VALID_INTERFACES))
            raise ConfigError(f"{where}: python-can has no interface {interface!r} (known: {known})")
        bitrates = sorted({entry.bitrate for _, entry in group})
        if len(bitrates) > 1:
            raise ConfigError(f"{where}: [[ins]] on one bus give different bitrates {bitrates}")
        sources.append(
            Nmea2000Source(
                f"nmea2000 {interface}:{channel}",
                [index for index, _ in group],
                interface=interface,
                channel=channel,
                bitrate=bitrates[0],
                ins_by_source=_ins_by_source(group, where),
            )
        )
    return sources


# --- recorded logs -----------------------------------------------------------------------------
class _SkipComments:
    """The lines of a text file without its '#' comment lines (candump -l files from
    canboat start with some, which can.CanutilsLogReader would fail on)."""

    def __init__(self, file: TextIO) -> None:
        self._file = file

    def __iter__(self) -> Iterator[str]:
        return (line for line in self._file if not line.lstrip().startswith("#"))

    def close(self) -> None:
        self._file.close()


def _open_text(path: str) -> TextIO:
    if path.lower().endswith(".gz"):
        return gzip.open(path, "rt", encoding="ascii", errors="replace")
    return open(path, encoding="ascii", errors="replace")  # closed by the reader that reads it


def _is_candump(path: str) -> bool:
    with _open_text(path) as text:
        for line in _SkipComments(text):
            if line.strip():
                return CANDUMP_LINE.match(line.strip()) is not None
    return False


def _log_reader(path: str) -> MessageReader:
    """can.LogReader for what it reads by suffix (also gzipped), candump -l text (.log,
    .txt, …) minus its comment lines, ASC with absolute times (its "date" header)."""
    name = path.lower()
    suffix = Path(name[:-3] if name.endswith(".gz") else name).suffix
    try:
        if suffix == ".asc":
            return can.ASCReader(_open_text(path), relative_timestamp=False)
        if suffix != ".log" and suffix in can.io.player.MESSAGE_READERS:
            return can.LogReader(path)
        if _is_candump(path):
            # CanutilsLogReader only iterates its file and closes it
            return can.CanutilsLogReader(cast(TextIO, _SkipComments(_open_text(path))))
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    readable = ", ".join(sorted(can.io.player.MESSAGE_READERS))
    raise ConfigError(f"{path}: not a CAN log python-can reads ({readable}) nor candump -l text")


def read_logs(
    entries: list[tuple[int, InsConfig]], path: str, rejects: RejectCounter, default_date: str | None
) -> Iterator[Reading]:
    """Readings of a recorded CAN log, in time order; the [[ins]] pick their frames by
    source address (a log is one bus: its interface and channel names are not compared).

    ``received`` is the frame's timestamp.  Timestamps before 2001 are taken as counted
    from the log's start and put on 00:00 UTC of ``default_date`` (YYYY-MM-DD) if given."""
    decoder = FrameDecoder(_ins_by_source(entries, path), rejects)
    offset = 0.0
    if default_date:
        offset = float(calendar.timegm(time.strptime(default_date, "%Y-%m-%d")))
    pending: list[tuple[float, int, Reading]] = []  # a heap on the reading's time
    order = 0
    with _log_reader(path) as frames:
        for frame in frames:
            if frame.timestamp < RELATIVE_BEFORE:
                frame.timestamp += offset
            reading = decoder.decode(frame, frame.timestamp)
            if reading is None:
                continue
            heapq.heappush(pending, (reading.time, order, reading))
            order += 1
            while pending and pending[0][0] <= reading.time - REORDER_HORIZON:
                yield heapq.heappop(pending)[2]
    while pending:
        yield heapq.heappop(pending)[2]
