"""The base of every input driver: it owns the policy (reconnect with backoff, counting
rejects, handing readings on); a driver owns only the I/O (``_open``, ``_read``, ``_close``).

Modelled on python-can's ``BusABC.recv`` / ``_recv_internal`` split and on
aioesphomeapi's reconnect logic (backoff ``min(base * 1.8**tries, max)``, first failure at
WARNING, the retries at DEBUG).
"""

from __future__ import annotations

import importlib
import logging
import os
import select
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

from trinav.core.records import Reading, ReadingBlock
from trinav.errors import ConfigError

if TYPE_CHECKING:
    from trinav.config import InsConfig

log = logging.getLogger("trinav.drivers")

ReadingSink = Callable[[Reading], None]
BatchSink = Callable[[Sequence[Reading]], None]  # what one wake-up of the select loop read

BACKOFF_BASE = 0.1  # s; a port that comes back is reopened within ~2 s (BACKOFF_MAX)
BACKOFF_MAX = 1.5
PRESENCE_POLL = 0.1  # s between looks for an absent device's path during the backoff


def backoff_delay(tries: int, base: float = BACKOFF_BASE, maximum: float = BACKOFF_MAX) -> float:
    return float(min(base * 1.8**tries, maximum))


class Reopening:
    """The reconnect rule every input and output follows, in one place: after a failed open
    wait ``backoff_delay(tries)``; say the first failure at WARNING and the retries at DEBUG;
    when the device is back, say after how long and how many failed attempts.  The owner's
    loop calls ``failed`` (it returns the delay to wait), ``lost`` when an open device goes,
    and ``opened``."""

    __slots__ = ("_lost_at", "log", "name", "tries")

    def __init__(self, name: str, logger: logging.Logger = log) -> None:
        self.name = name
        self.log = logger  # the owner's logger: trinav.drivers or trinav.service.outputs
        self.tries = 0  # failed opens since the device was last open
        self._lost_at: float | None = None  # monotonic time it was lost (or first failed)

    def failed(self, err: BaseException) -> float:
        self.log.log(
            logging.WARNING if self.tries == 0 else logging.DEBUG,
            "%s: cannot open (%s); retrying",
            self.name,
            err,
        )
        if self._lost_at is None:
            self._lost_at = time.monotonic()
        delay = backoff_delay(self.tries)
        self.tries += 1
        return delay

    def lost(self, err: BaseException, what: str = "device lost") -> None:
        self.log.warning("%s: %s (%s); reopening", self.name, what, err)
        self._lost_at = time.monotonic()

    def opened(self) -> None:
        if self._lost_at is not None:
            self.log.warning(
                "%s: reopened, %.1f s after it was lost (%d failed attempts)",
                self.name,
                time.monotonic() - self._lost_at,
                self.tries,
            )
        self.tries = 0
        self._lost_at = None


def device_identity(port: str) -> tuple[int, int, int] | None:
    """(device, inode, rdev) a port's path leads to, symlinks followed; None for a URL or no
    file.  A /dev/serial/by-id link re-pointed at a re-plugged adapter changes it."""
    if "://" in port:
        return None
    try:
        st = os.stat(port)
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_rdev)


class RejectCounter:
    """Counts of rejected / ignored input by reason, per source; written by one thread."""

    __slots__ = ("counts",)

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def add(self, reason: str, count: int = 1) -> None:
        self.counts[reason] += count

    def snapshot(self) -> dict[str, int]:
        return dict(self.counts)


class Source(ABC):
    """One physical input (a serial port, a CAN bus) feeding one or more INS.

    ``run`` is the thread body: open, read, hand readings to the sink, and on a lost device
    close and reopen with backoff until ``stop`` is set.  ``connected`` tells the status
    line whether the device is there.
    """

    def __init__(self, name: str, ins: Sequence[int]) -> None:
        self.name = name
        self.ins = tuple(ins)
        self.rejects = RejectCounter()
        self.connected = False
        # set once the first open has been tried (device there or not): what the INS sends
        # before that is not read (pyserial's open flushes the port's input)
        self.first_open_tried = threading.Event()
        self._closed = False

    # --- what a driver implements --------------------------------------------------------
    @abstractmethod
    def _open(self) -> None:
        """Open the device; raise DriverError (or OSError) when it is not there."""

    @abstractmethod
    def _read(self) -> Iterable[Reading]:
        """Block for at most ~0.2 s; return the readings decoded meanwhile (maybe none).

        Raise DriverError (or OSError) when the device is lost."""

    @abstractmethod
    def _close(self) -> None:
        """Release the device; called once per successful ``_open``."""

    # --- what a driver whose device has a descriptor implements as well ------------------------
    selectable = False  # True: read by ``SelectLoop`` beside the other ports, not by ``run``

    def descriptor(self) -> int:
        """The open device's file descriptor, for a selector."""
        raise NotImplementedError

    def read_chunk(self) -> bytes:
        """What the descriptor holds once it selected readable, read without blocking (maybe
        nothing after all); raise DriverError (or OSError) when the device is lost."""
        raise NotImplementedError

    def decode(self, chunk: bytes, received: float) -> Iterable[Reading]:
        """The readings of a chunk ``read_chunk`` gave at monotonic time ``received``."""
        raise NotImplementedError

    def idle(self) -> None:
        """The device has said nothing for a read timeout: raise when it is lost."""
        return  # most devices cannot tell: a silent one is only silent

    # --- the policy ----------------------------------------------------------------------
    def run(self, sink: ReadingSink, stop: threading.Event) -> None:
        reopening = Reopening(self.name)
        while not stop.is_set():
            try:
                self._open()
            except (OSError, ValueError) as err:
                self.first_open_tried.set()
                self._wait_to_retry(stop, reopening.failed(err))
                continue
            reopening.opened()
            self.connected = True
            self.first_open_tried.set()
            try:
                while not stop.is_set():
                    for reading in self._read():
                        sink(reading)
            except (OSError, ValueError) as err:  # DriverError is an OSError
                reopening.lost(err)
                self.rejects.add("device_lost")
            finally:
                self.connected = False
                self._safe_close()
            stop.wait(backoff_delay(0))

    def _present(self) -> bool | None:
        """Whether the device's path exists (None: cannot tell, e.g. a URL or a CAN bus)."""
        return None

    def _wait_to_retry(self, stop: threading.Event, delay: float) -> None:
        """The backoff paces retries of a device that fails; one whose path was absent is
        retried as soon as the path appears (a re-plugged adapter), checked every 0.1 s."""
        absent = self._present() is False
        deadline = time.monotonic() + delay
        while not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0 or stop.wait(min(left, PRESENCE_POLL)):
                return
            if absent and self._present():
                return

    def _safe_close(self) -> None:
        try:
            self._close()
        except (OSError, ValueError) as err:
            log.debug("%s: close failed: %s", self.name, err)

    def shutdown(self) -> None:
        """Safe to call twice."""
        if not self._closed:
            self._closed = True
            if self.connected:
                self._safe_close()
                self.connected = False


READ_TIMEOUT = 0.2  # s the select loop waits before it looks at its stop event and retries
HOLD_MAX = 1.0  # s: the longest chunks wait to be decoded while no reading is wanted yet
IDLE_CHECK = 0.1  # s between two looks for silent ports (each source's ``idle`` paces itself too)


class SelectLoop:
    """Every selectable source read by one thread with one selector, the way gpsd reads all
    its devices in one select loop: an epoch the INS send together costs one wake-up of this
    thread, not one per INS (a Python thread's wake-up is most of what a live read costs,
    docs/performance.md).  The policy is ``Source.run``'s, per source: ``Reopening`` after a
    failed open (an absent path retried as soon as it appears), ``backoff_delay(0)`` after a
    lost device, ``idle`` after a read timeout of silence.

    What is read is decoded at once, or, while the consumer says it wants no reading before
    monotonic ``decode_at`` (the daemon: its next tick), held until then (at most
    ``HOLD_MAX``) and decoded in one go, each chunk with its own reception time, in the order
    read: the same readings, but the parse runs once for many chunks, with its code and data
    still in the CPU's caches, instead of once an epoch from cold (five times the cost)."""

    def __init__(self, sources: Sequence[Source]) -> None:
        self.sources = list(sources)
        self.name = "ports: " + ", ".join(src.name for src in self.sources)
        self.decode_at = 0.0  # monotonic; set by the consumer from another thread (a float: atomic)
        self._poll: select.poll | None = None
        self._by_fd: dict[int, Source] = {}  # the open sources by descriptor
        self._reopening = {src: Reopening(src.name) for src in self.sources}
        self._closed: dict[Source, tuple[float, bool]] = {}  # a closed source → (retry at, path absent)
        self._heard: dict[Source, float] = {}  # an open source → when it last gave data (or opened)
        self._fds: dict[Source, int] = {}
        self._held: list[tuple[Source, bytes, float]] = []  # read, not decoded yet: (source, chunk, received)

    def run(self, sink: BatchSink, stop: threading.Event) -> None:
        # select.poll, not a ``selectors`` selector: its Python wrapper cost about a third of
        # a wake-up here (≈ 20 µs of ≈ 70, docs/performance.md)
        self._poll = poll = select.poll()
        self._closed = closed = {src: (0.0, False) for src in self.sources}
        held, heard, by_fd, monotonic = self._held, self._heard, self._by_fd, time.monotonic
        idle_check = 0.0  # monotonic: the next look for ports silent for a read timeout
        try:
            while not stop.is_set():
                # a wake-up per epoch is most of this thread's cost: what it does each time
                # is kept to the select, the reads and their reception times
                wait = self._reopen_due(monotonic()) if closed else READ_TIMEOUT
                if held:
                    wait = min(wait, max(0.0, min(self.decode_at, held[0][2] + HOLD_MAX) - monotonic()))
                for fd, _ in poll.poll(wait * 1000.0):  # any event: the read says what it is
                    src = by_fd[fd]
                    try:
                        chunk = src.read_chunk()
                    except (OSError, ValueError) as err:  # DriverError is an OSError
                        self._decode(sink)  # what it gave before it went, before its parser is reset
                        self._lost(src, err)
                        continue
                    heard[src] = received = monotonic()
                    if chunk:
                        held.append((src, chunk, received))
                now = monotonic()
                if held and (now >= self.decode_at or now - held[0][2] >= HOLD_MAX):
                    self._decode(sink)
                if now >= idle_check:
                    idle_check = now + IDLE_CHECK
                    for src, last in list(heard.items()):
                        if now - last >= READ_TIMEOUT:
                            try:
                                src.idle()
                            except (OSError, ValueError) as err:
                                self._decode(sink)
                                self._lost(src, err)
        finally:
            self._decode(sink)
            for src in list(self._heard):
                self._close(src)

    def _reopen_due(self, now: float) -> float:
        """Open the closed sources whose retry is due (or whose absent path appeared); how long
        the select may wait before the next retry is due."""
        for src, (retry_at, absent) in list(self._closed.items()):
            if now >= retry_at or (absent and src._present()):
                self._open(src)
        wait = READ_TIMEOUT
        if self._closed:
            soonest = min(retry_at for retry_at, _ in self._closed.values())
            wait = min(wait, max(0.0, soonest - now))
            if any(absent for _, absent in self._closed.values()):
                wait = min(wait, PRESENCE_POLL)
        return wait

    def _decode(self, sink: BatchSink) -> None:
        """The held chunks, in the order read, to the sink as one batch."""
        batch: list[Reading] = []
        for src, chunk, received in self._held:
            batch.extend(src.decode(chunk, received))
        self._held.clear()
        if batch:
            sink(batch)

    def _open(self, src: Source) -> None:
        assert self._poll is not None
        try:
            src._open()
            fd = src.descriptor()
        except (OSError, ValueError) as err:
            src.first_open_tried.set()
            self._closed[src] = (time.monotonic() + self._reopening[src].failed(err), src._present() is False)
            return
        self._poll.register(fd, select.POLLIN)
        self._by_fd[fd] = src
        self._fds[src] = fd
        del self._closed[src]
        self._heard[src] = time.monotonic()
        self._reopening[src].opened()
        src.connected = True
        src.first_open_tried.set()

    def _lost(self, src: Source, err: BaseException) -> None:
        self._reopening[src].lost(err)
        src.rejects.add("device_lost")
        self._close(src)
        self._closed[src] = (time.monotonic() + backoff_delay(0), False)

    def _close(self, src: Source) -> None:
        assert self._poll is not None
        fd = self._fds.pop(src)
        self._poll.unregister(fd)
        del self._by_fd[fd]
        del self._heard[src]
        src.connected = False
        src._safe_close()


def wait_first_opens(sources: Iterable[Source], timeout: float) -> bool:
    """Wait until every source's thread has tried its first open (or ``timeout`` passed):
    the daemon says READY only then, so that an INS is read from its first sentence after
    READY, not from whenever its thread got round to opening the port.  False on timeout."""
    deadline = time.monotonic() + timeout
    return all(src.first_open_tried.wait(max(0.0, deadline - time.monotonic())) for src in sources)


# --- the registry: config name → (module, factory), imported lazily --------------------------
DRIVERS: dict[str, tuple[str, str]] = {
    "nmea0183": ("trinav.drivers.nmea0183", "open_sources"),
    "nmea2000": ("trinav.drivers.nmea2000", "open_sources"),
}

LOG_READERS: dict[str, tuple[str, str]] = {
    "nmea0183": ("trinav.drivers.nmea0183", "read_log_blocks"),  # column blocks
    "nmea2000": ("trinav.drivers.nmea2000", "read_logs"),  # readings, put in blocks here
}
BLOCK_LOG_READERS = {"nmea0183"}
LOG_BLOCK = 4096  # readings a block from a reader that gives them one at a time


def _lookup(table: dict[str, tuple[str, str]], driver: str) -> Any:
    try:
        module_name, attr = table[driver]
    except KeyError as err:
        raise ConfigError(f"unknown driver {driver!r}; known: {', '.join(sorted(table))}") from err
    return getattr(importlib.import_module(module_name), attr)


def open_sources(ins: Sequence[InsConfig]) -> list[Source]:
    """One Source per physical input; INS entries that share a bus share its Source."""
    by_driver: dict[str, list[tuple[int, InsConfig]]] = {}
    for index, entry in enumerate(ins):
        by_driver.setdefault(entry.driver, []).append((index, entry))
    sources: list[Source] = []
    for driver, entries in by_driver.items():
        sources.extend(_lookup(DRIVERS, driver)(entries))
    return sources


def read_log_blocks(
    ins: Sequence[InsConfig], paths: Sequence[str], rejects: RejectCounter, default_date: str | None
) -> list[Iterable[ReadingBlock]]:
    """Readings from recorded logs as column blocks, one time-ordered stream per log.

    With one log per [[ins]], log i belongs to INS i; a single log may hold several INS
    (TAG-block ``s:`` sources for NMEA 0183, source addresses for NMEA 2000)."""
    if len(paths) not in (1, len(ins)):
        raise ConfigError(f"analyze takes one log per [[ins]] ({len(ins)}) or one combined log")
    drivers = {entry.driver for entry in ins}
    if len(paths) == 1 and len(ins) > 1:
        if len(drivers) != 1:
            raise ConfigError("a combined log needs all [[ins]] on the same driver")
        return [_log_reader(drivers.pop())(list(enumerate(ins)), paths[0], rejects, default_date)]
    return [
        _log_reader(entry.driver)([(index, entry)], path, rejects, default_date)
        for index, (entry, path) in enumerate(zip(ins, paths, strict=True))
    ]


def read_logs(
    ins: Sequence[InsConfig], paths: Sequence[str], rejects: RejectCounter, default_date: str | None
) -> list[Iterable[Reading]]:
    """``read_log_blocks`` one reading at a time."""
    return [_one_by_one(stream) for stream in read_log_blocks(ins, paths, rejects, default_date)]


def _log_reader(driver: str) -> Callable[..., Iterable[ReadingBlock]]:
    reader = _lookup(LOG_READERS, driver)
    if driver in BLOCK_LOG_READERS:
        return reader  # type: ignore[no-any-return]  # the registry's factory comes from importlib
    return lambda *args: _in_blocks(reader(*args))


def _in_blocks(readings: Iterable[Reading]) -> Iterator[ReadingBlock]:
    batch: list[Reading] = []
    for reading in readings:
        batch.append(reading)
        if len(batch) >= LOG_BLOCK:
            yield ReadingBlock.of(batch)
            batch = []
    if batch:
        yield ReadingBlock.of(batch)


def _one_by_one(blocks: Iterable[ReadingBlock]) -> Iterator[Reading]:
    for block in blocks:
        yield from block.readings()
