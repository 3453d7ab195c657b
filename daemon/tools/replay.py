"""``trinav replay``: recorded logs back onto serial lines, like gpsd's gpsfake.

One log (or one TAG-block source of a combined log) per port.  The ports are serial devices
or pyserial URLs given with ``--port``, or ptys created here (their paths printed, or
symlinked to the paths given with ``--link``).  Lines go out at the log's own pace, scaled
by ``--speed`` (``max``: as fast as the line takes them).  CAN logs (anything
``can.LogReader`` reads, and candump ``-l`` files) go onto a python-can bus given by explicit
arguments.

Timing rule (README, "Replay"):

* A log with TAG blocks is timed by their ``c:`` (UNIX seconds or milliseconds); its ``s:``
  names the port (one port per source, in order of first appearance).  The TAG block is
  stripped: an INS on a serial line sends plain sentences.
* Any other log is timed by its sentences' own UTC (GGA, RMC, GNS, GST, ZDA field 1, GLL
  field 5) on the date of RMC or ZDA (or ``--date``, or the log's first date); a time of day
  12 h before the previous one is the next day.
* A line with no time of its own (HDT, garbage…) goes with the line before it, in the same
  burst; lines before the first timed line go with that line.  Time never runs backwards:
  a line stamped before its predecessor goes out with it.
* A time far ahead of the log's (more than the reader's ``JUMP``) counts only if the next
  timed line is later still, as the reader has it: a corrupt time goes out with its
  predecessor instead of holding the log back.
* ``#`` comment lines (gpsd-style headers) are not sent.

Nothing is parsed beyond the time: garbage in the log is replayed as garbage, so the daemon
sees what the ship would have sent.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import pty
import re
import select
import signal
import sys
import threading
import time
import tty
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from trinav.drivers.nmea0183 import JUMP, SAME_TIME, date_start, first_date, parse_date, utc_on
from trinav.errors import ConfigError, DriverError
from trinav.tools.progress import Progress

log = logging.getLogger("trinav.tools.replay")

LINGER = 1.0  # s the ports stay open after the last line, so the reader gets the tail
CAN_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc")

_TAG = re.compile(rb"^\\([^\\]*)\\")
_TAG_FIELD = re.compile(rb"([a-z]):([^,*]*)")
# sentences whose time of day is field 1 (GLL: field 5)
_TIMED = re.compile(rb"^[$!][A-Z]{2}(GGA|RMC|GNS|GST|ZDA|GLL|GBS|GRS),")
_TOD = re.compile(rb"^(\d\d)(\d\d)(\d\d(?:\.\d+)?)$")
_DATE = re.compile(rb"^(\d\d)(\d\d)(\d\d)$")


# --- the lines of a log and their times -------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Stream:
    """One port's worth of a log: the whole log, or one TAG-block source of it."""

    log: str
    source: str | None  # TAG-block s:, None for a plain log

    @property
    def name(self) -> str:
        return self.source if self.source is not None else Path(self.log).name


@dataclass(slots=True)
class Consumed:
    """Bytes of the logs read so far (the progress bar's ``done``)."""

    bytes: int = 0


def _tag_fields(tag: bytes) -> dict[bytes, bytes]:
    body = tag.rsplit(b"*", 1)[0]
    return dict(_TAG_FIELD.findall(body))


def scan_sources(path: str) -> list[str]:
    """TAG-block ``s:`` sources of a log in order of first appearance (empty: not tagged)."""
    seen: dict[str, None] = {}
    with open(path, "rb") as fh:
        for raw in fh:
            m = _TAG.match(raw)
            if m:
                source = _tag_fields(m.group(1)).get(b"s")
                if source is not None:
                    seen.setdefault(source.decode("ascii", "replace"), None)
    return list(seen)


def has_tag_times(path: str) -> bool:
    with open(path, "rb") as fh:
        for raw in fh:
            m = _TAG.match(raw)
            if m and b"c" in _tag_fields(m.group(1)):
                return True
    return False


def _tag_time(value: bytes) -> float | None:
    try:
        stamp = float(value)
    except ValueError:
        return None
    return stamp / 1000.0 if stamp > 1e11 else stamp  # ms or s since the epoch


def _sentence_time(line: bytes, state: dict[str, float | None]) -> float | None:
    """UTC of a sentence from its own time field (and the date it or its predecessors set)."""
    m = _TIMED.match(line)
    if m is None:
        return None
    kind = m.group(1)
    fields = line.split(b"*", 1)[0].split(b",")
    index = 5 if kind == b"GLL" else 1
    if len(fields) <= index:
        return None
    tod_m = _TOD.match(fields[index])
    if tod_m is None:
        return None
    h, mi, s = int(tod_m.group(1)), int(tod_m.group(2)), float(tod_m.group(3))
    if h > 23 or mi > 59 or s >= 61:
        return None
    tod = h * 3600 + mi * 60 + s
    if kind == b"RMC" and len(fields) > 9 and (d := _DATE.match(fields[9])):
        yy = int(d.group(3))
        state["day"] = date_start(2000 + yy if yy < 80 else 1900 + yy, int(d.group(2)), int(d.group(1)))
        state["tod"] = None
    elif kind == b"ZDA" and len(fields) > 4 and all(f.isdigit() for f in fields[2:5]):
        state["day"] = date_start(int(fields[4]), int(fields[3]), int(fields[2]))
        state["tod"] = None
    utc, day = utc_on(state["day"] if state["day"] is not None else 0.0, state["tod"], tod)
    if state["day"] is not None:
        state["day"] = day
    state["tod"] = tod
    return utc


def timed_lines(
    path: str, port_of_source: dict[str | None, int], default_date: str | None, consumed: Consumed
) -> Iterator[tuple[float, int, bytes]]:
    """(due time, port, bytes) of every line of a log that is to be sent, in log order.

    ``port_of_source`` maps a TAG-block source (None for untagged) to a port index."""
    tag_timed = has_tag_times(path)
    day = parse_date(default_date) if default_date else first_date(path)
    state: dict[str, float | None] = {"day": day, "tod": None}
    default_port = port_of_source.get(None, next(iter(port_of_source.values())))
    port = default_port
    last: float | None = None
    waiting: list[tuple[int, bytes]] = []  # lines before the first timed one
    # a time more than JUMP ahead: (its time, the date state it leaves, its lines), until the
    # next timed line tells a step or a gap (later still) from a corrupt time (before it)
    held: tuple[float, dict[str, float | None], list[tuple[int, bytes]]] | None = None
    with open(path, "rb") as fh:
        for raw in fh:
            consumed.bytes += len(raw)
            line = raw.rstrip(b"\r\n")
            if not line or line[:1] == b"#":
                continue
            t = None
            m = _TAG.match(line)
            if m:
                fields = _tag_fields(m.group(1))
                source = fields.get(b"s")
                if source is not None:
                    port = port_of_source.get(source.decode("ascii", "replace"), default_port)
                if tag_timed and b"c" in fields:
                    t = _tag_time(fields[b"c"])
                line = line[m.end() :]
            data = line + b"\r\n"
            if not tag_timed:
                before = dict(state)
                t = _sentence_time(line, state)
                if held is not None and t is not None and abs(t - held[0]) > SAME_TIME:
                    held_time, after, held_lines = held
                    held = None
                    if t > held_time:  # the time did step: it goes out at its time
                        for p, d in held_lines:
                            yield held_time, p, d
                        last = held_time
                        state.clear()
                        state.update(after)
                        t = _sentence_time(line, state)
                    else:  # it was corrupt: it goes out with the line before it
                        for p, d in held_lines:
                            yield last, p, d  # type: ignore[misc]  # last is set: a held line follows one
                if held is not None:  # untimed, or another line of the held epoch
                    held[2].append((port, data))
                    state.clear()
                    state.update(before)
                    continue
                if t is not None and last is not None and t > last + JUMP:
                    held = (t, dict(state), [(port, data)])
                    state.clear()
                    state.update(before)
                    continue
            if t is None or (last is not None and t < last):
                t = last
            if t is None:
                waiting.append((port, data))
                continue
            if waiting:
                for p, d in waiting:
                    yield t, p, d
                waiting.clear()
            last = t
            yield t, port, data
    if held is not None:  # nothing after it said otherwise
        for p, d in held[2]:
            yield held[0], p, d
    for p, d in waiting:  # a log with no time at all: everything at once
        yield 0.0, p, d


# --- ports ------------------------------------------------------------------------------------
class Port:
    name: str
    path: str
    dropped: int = 0
    sent: int = 0

    def wait_open(self, stop: threading.Event, timeout: float | None) -> bool:
        return True

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class PtyPort(Port):
    """A pty we own: the daemon opens the slave path (or the symlink to it)."""

    def __init__(self, name: str, link: str | None = None) -> None:
        self.name = name
        self.master, slave = pty.openpty()
        tty.setraw(slave)  # no echo, no CR/LF mangling: bytes pass as on a serial line
        self.path = os.ttyname(slave)
        os.close(slave)  # held open, we could not see whether a reader is there (POLLHUP)
        self.link = link
        self._poll = select.poll()
        self._poll.register(self.master, select.POLLOUT | select.POLLHUP)
        self.dropped = 0
        self.sent = 0
        if link is not None:
            target = Path(link)
            if target.is_symlink():
                target.unlink()
            elif target.exists():
                os.close(self.master)
                raise ConfigError(f"--link {link}: exists and is not a symlink")
            target.symlink_to(self.path)

    def reader_present(self) -> bool:
        """Linux sets POLLHUP on a master whose slave nobody has open."""
        events = self._poll.poll(0)
        return not any(ev & select.POLLHUP for _, ev in events)

    def wait_open(self, stop: threading.Event, timeout: float | None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not stop.is_set():
            if self.reader_present():
                return True
            if deadline is not None and time.monotonic() >= deadline:
                return False
            stop.wait(0.05)
        return False

    def write(self, data: bytes) -> None:
        if not self.reader_present():  # nobody listening: the bytes are lost, as on a wire
            self.dropped += len(data)
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                select.select([], [self.master], [], 0.1)
                continue
            except OSError as err:
                raise DriverError(f"{self.path}: {err}") from err
            view = view[n:]
        self.sent += len(data)

    def close(self) -> None:
        if self.master < 0:
            return
        if self.link is not None:
            with contextlib.suppress(OSError):  # someone else's link by now: leave it
                if os.path.islink(self.link) and os.readlink(self.link) == self.path:
                    os.unlink(self.link)
        with contextlib.suppress(OSError):
            os.close(self.master)
        self.master = -1


class SerialPort(Port):
    """A real serial line (or any pyserial URL: socket://, rfc2217://…)."""

    def __init__(self, name: str, url: str, baudrate: int) -> None:
        import serial

        self.name = name
        self.path = url
        self.dropped = 0
        self.sent = 0
        try:
            self._serial: Any = serial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=5.0)
        except (serial.SerialException, ValueError, OSError) as err:
            raise DriverError(f"{url}: {err}") from err

    def write(self, data: bytes) -> None:
        import serial

        try:
            self._serial.write(data)
        except (serial.SerialException, OSError) as err:
            raise DriverError(f"{self.path}: {err}") from err
        self.sent += len(data)

    def close(self) -> None:
        if self._serial is not None:
            port, self._serial = self._serial, None
            port.close()


# --- playing ----------------------------------------------------------------------------------
@dataclass(slots=True)
class Player:
    """Writes (time, port, bytes) events at ``speed`` times their recorded pace."""

    ports: Sequence[Port]
    speed: float | None  # None: as fast as possible
    stop: threading.Event = field(default_factory=threading.Event)
    lines: int = 0

    def play(
        self,
        events: Iterable[tuple[float, int, bytes]],
        progress: Progress | None = None,
        consumed: Consumed | None = None,
    ) -> int:
        """Returns the number of lines written (or dropped for want of a reader)."""
        t0: float | None = None
        start = time.monotonic()
        burst_time: float | None = None
        pending: dict[int, list[bytes]] = {}
        for t, port, data in events:
            if self.stop.is_set():
                break
            if t != burst_time:
                self._flush(pending)
                burst_time = t
                if t0 is None:
                    t0 = t
                if self.speed is not None:
                    delay = start + (t - t0) / self.speed - time.monotonic()
                    if delay > 0 and self.stop.wait(delay):
                        break
                if progress is not None and consumed is not None:
                    progress.update(consumed.bytes)
            pending.setdefault(port, []).append(data)
            self.lines += 1
        self._flush(pending)
        return self.lines

    def _flush(self, pending: dict[int, list[bytes]]) -> None:
        for port, chunks in pending.items():
            self.ports[port].write(b"".join(chunks))  # one burst per epoch, as an INS sends it
        pending.clear()


def merge_events(streams: Sequence[Iterator[tuple[float, int, bytes]]]) -> Iterable[tuple[float, int, bytes]]:
    """Several logs in one time order; lines of one log keep their order."""
    import heapq

    if len(streams) == 1:
        return streams[0]
    return heapq.merge(*streams, key=lambda e: e[0])


def parse_speed(text: str) -> float | None:
    if text == "max":
        return None
    try:
        speed = float(text)
    except ValueError:
        speed = -1.0
    if not speed > 0:
        raise argparse.ArgumentTypeError(f"--speed must be a positive number or 'max', not {text!r}")
    return speed


def plan_streams(logs: Sequence[str]) -> list[Stream]:
    streams: list[Stream] = []
    for path in logs:
        sources = scan_sources(path)
        if sources:
            streams.extend(Stream(path, s) for s in sources)
        else:
            streams.append(Stream(path, None))
    return streams


def replay_nmea(args: argparse.Namespace, stop: threading.Event) -> int:
    for path in args.logs:
        if not os.path.isfile(path):
            raise ConfigError(f"{path}: no such log")
    streams = plan_streams(args.logs)
    n = len(streams)
    if args.port and len(args.port) != n:
        raise ConfigError(
            f"--port given {len(args.port)} times for {n} streams ({', '.join(s.name for s in streams)})"
        )
    if args.link and len(args.link) != n:
        raise ConfigError(
            f"--link given {len(args.link)} times for {n} streams ({', '.join(s.name for s in streams)})"
        )
    ports: list[Port] = []
    try:
        for i, stream in enumerate(streams):
            if args.port:
                ports.append(SerialPort(stream.name, args.port[i], args.baudrate))
            else:
                ports.append(PtyPort(stream.name, args.link[i] if args.link else None))
        for port in ports:
            shown = f"{port.path} ← {port.link}" if isinstance(port, PtyPort) and port.link else port.path
            print(f"{port.name}\t{shown}", flush=True)
        if args.wait is None or args.wait > 0:
            for port in ports:
                if not port.wait_open(stop, args.wait):
                    if stop.is_set():
                        return 0
                    log.warning("%s: nobody opened %s; playing anyway", port.name, port.path)
        consumed = Consumed()
        events = []
        index = 0
        for path in args.logs:
            mine = [s for s in streams if s.log == path]
            mapping: dict[str | None, int] = {s.source: index + k for k, s in enumerate(mine)}
            index += len(mine)
            events.append(timed_lines(path, mapping, args.date, consumed))
        player = Player(ports, args.speed, stop)
        total = sum(os.path.getsize(p) for p in args.logs)
        with Progress(total, "replay") as bar:
            lines = player.play(merge_events(events), bar, consumed)
        if not stop.is_set():
            stop.wait(args.linger)
        dropped = sum(p.dropped for p in ports)
        print(
            f"trinav replay: {lines} lines to {n} ports"
            + (f"; {dropped} bytes dropped with no reader" if dropped else ""),
            file=sys.stderr,
        )
    finally:
        for port in ports:
            port.close()
    return 0


# --- CAN --------------------------------------------------------------------------------------
def can_messages(path: str) -> Iterator[Any]:
    """Messages of a CAN log: whatever can.LogReader reads; other names as candump -l."""
    import can

    suffix = Path(path).suffix.lower()
    if suffix in CAN_SUFFIXES or path.endswith(".gz"):
        yield from can.LogReader(path)
        return
    with open(path, encoding="ascii", errors="replace") as fh:
        # candump -l; the reader wants a file of frames only: '#' comments and blanks dropped
        frames = _FrameLines(line for line in fh if line.strip() and not line.lstrip().startswith("#"))
        yield from can.CanutilsLogReader(frames)  # type: ignore[arg-type]  # any iterable of lines will do


class _FrameLines:
    """A file-like iterator over lines (what CanutilsLogReader iterates)."""

    def __init__(self, lines: Iterator[str]) -> None:
        self._lines = lines

    def __iter__(self) -> Iterator[str]:
        return self._lines

    def close(self) -> None:
        pass


def replay_can(args: argparse.Namespace, stop: threading.Event) -> int:
    """Onto a python-can bus built from explicit arguments only (no can.rc lookup)."""
    import heapq

    import can

    kwargs: dict[str, Any] = {"interface": args.can_interface, "channel": args.can_channel}
    if args.can_bitrate:
        kwargs["bitrate"] = args.can_bitrate
    try:
        bus = can.Bus(ignore_config=True, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise DriverError(f"CAN bus {args.can_interface}:{args.can_channel}: {err}") from err
    sent = 0
    try:
        messages = heapq.merge(*(can_messages(p) for p in args.logs), key=lambda m: m.timestamp)
        t0: float | None = None
        start = time.monotonic()
        for msg in messages:
            if stop.is_set():
                break
            if t0 is None:
                t0 = msg.timestamp
            if args.speed is not None:  # MessageSync's timing, scaled
                delay = start + (msg.timestamp - t0) / args.speed - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            try:
                bus.send(msg)
            except can.CanError as err:
                log.warning("CAN send failed: %s", err)
                continue
            sent += 1
    finally:
        bus.shutdown()
    print(f"trinav replay: {sent} CAN frames to {args.can_interface}:{args.can_channel}", file=sys.stderr)
    return 0


# --- the command ------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", help="NMEA 0183 logs (raw, TAG blocks, gpsd-style) or CAN logs")
    parser.add_argument(
        "--speed", type=parse_speed, default=1.0, help="X times the recorded pace, or 'max' (default 1)"
    )
    parser.add_argument("--date", help="YYYY-MM-DD for logs with no RMC/ZDA date")
    parser.add_argument("--port", action="append", help="serial device or pyserial URL, one per stream")
    parser.add_argument("--baudrate", type=int, default=4800, help="for --port (default 4800)")
    parser.add_argument("--link", action="append", help="symlink to make to each created pty, one per stream")
    parser.add_argument(
        "--wait",
        type=float,
        default=None,
        help="seconds to wait for a reader on every pty before playing (default: until one comes; 0: none)",
    )
    parser.add_argument("--linger", type=float, default=LINGER, help="seconds the ports stay open at the end")
    parser.add_argument(
        "--can-interface", help="python-can interface (socketcan, slcan, virtual…): replay CAN logs"
    )
    parser.add_argument("--can-channel", help="python-can channel (can0, /dev/ttyACM0…)")
    parser.add_argument("--can-bitrate", type=int, help="CAN bitrate, when the interface takes one")


def main(args: argparse.Namespace) -> int:
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
    if args.can_interface or args.can_channel:
        if not (args.can_interface and args.can_channel):
            raise ConfigError("CAN replay needs both --can-interface and --can-channel")
        return replay_can(args, stop)
    return replay_nmea(args, stop)
