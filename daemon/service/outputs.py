"""Outputs: where sentences go (serial, file, stdout, UDP).

Live, an output never blocks the inputs or the clock: ``send`` puts the sentence on a
bounded queue that the output's own named thread drains; what does not fit is dropped and
counted, with a (rate-limited) warning that the line is too slow.  A device that is gone
is reopened with backoff.  Offline (``analyze``), ``write`` writes straight through.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import os
import queue
import select
import socket
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Sequence
from typing import IO, Any

from trinav.config import OutputConfig
from trinav.core.emitter import Sentence
from trinav.core.sentences import checksum
from trinav.drivers.base import Reopening, device_identity
from trinav.errors import ConfigError, DriverError

log = logging.getLogger("trinav.service.outputs")


DROP_LOG_INTERVAL = 30.0  # s between two warnings of one output's drops (the first is at once)


class Output(ABC):
    """One destination of sentences.  The policy lives here: a bounded queue, a named
    writer thread, reopening with backoff, and counting what is sent and what is dropped
    (``counts["dropped"]`` in all, ``drops`` by reason).  A sentence is written whole or
    not at all: an output drops the sentence it cannot start, never the end of one."""

    def __init__(self, name: str, config: OutputConfig) -> None:
        self.name = name
        self.config = config
        self.kinds = frozenset(config.sentences)  # the sentences this output takes
        self.counts: Counter[str] = Counter()
        self.drops: Counter[str] = Counter()  # dropped sentences by reason
        self._queue: queue.Queue[str | None] = queue.Queue(maxsize=config.queue)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._open_now = False
        self._closed = False
        self._drop_logged_at: float | None = None
        self._drops_logged = 0

    # --- what an output implements ---------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _write(self, text: str) -> bool:
        """Write one sentence whole; False if it was dropped (counted by ``_drop``) rather than
        started.  Raise OSError/DriverError when the device is gone."""

    @abstractmethod
    def _close(self) -> None: ...

    # How often the writer thread calls ``_idle`` while it has nothing to write; None: never,
    # it sleeps until a sentence (or the end) is queued: no wake-up of its own between ticks
    idle_period: float | None = None

    def _idle(self) -> None:  # noqa: B027 - an optional hook: most outputs have nothing to do
        """Called by the writer thread when it has nothing to write (every ``idle_period``)."""

    # --- policy ----------------------------------------------------------------------------
    @property
    def live(self) -> bool:
        """Live (a writer thread, drop rather than wait) or offline (write through, wait)."""
        return self._thread is not None

    def accepts(self, sentence: Sentence) -> bool:
        return sentence.kind in self.kinds

    def encode(self, sentence: Sentence) -> str:
        """What goes on the line for one sentence (the UDP output wraps it in a datagram)."""
        return sentence.text

    def start(self) -> None:
        """Live mode: a named writer thread drains the queue."""
        self._thread = threading.Thread(target=self._run, name=f"output:{self.name}", daemon=True)
        self._thread.start()

    def send(self, sentences: Sequence[Sentence]) -> None:
        """Never blocks: a full queue drops the sentence and counts it."""
        for s in sentences:
            if not self.accepts(s):
                continue
            try:
                self._queue.put_nowait(self.encode(s))
            except queue.Full:
                self._drop("queue_full", "output too slow for the configured sentences and rate")

    def _drop(self, reason: str, why: str) -> None:
        """Count one dropped sentence; a warning at the first, then one per DROP_LOG_INTERVAL."""
        self.drops[reason] += 1
        self.counts["dropped"] += 1
        now = time.monotonic()
        if self._drop_logged_at is None or now - self._drop_logged_at >= DROP_LOG_INTERVAL:
            log.warning(
                "%s: %s; dropping whole sentences (%d dropped, %d since the last warning; by reason: %s)",
                self.name,
                why,
                self.counts["dropped"],
                self.counts["dropped"] - self._drops_logged,
                ", ".join(f"{k} {v}" for k, v in sorted(self.drops.items())),
            )
            self._drop_logged_at = now
            self._drops_logged = self.counts["dropped"]

    def write(self, sentences: Sequence[Sentence]) -> None:
        """Offline mode: write through, in order, nothing dropped."""
        if not self._open_now:
            self._open()
            self._open_now = True
        texts = [self.encode(s) for s in sentences if self.accepts(s)]
        if texts:
            self.counts["sent"] += self._write_through(texts)

    def _write_through(self, texts: list[str]) -> int:
        """Offline: write these sentences in order, each whole; how many were written.  A
        stream output writes them at once (one write and one flush a tick, not a sentence)."""
        return sum(1 for text in texts if self._write(text))

    def _run(self) -> None:
        reopening = Reopening(self.name, log)
        pending: str | None = None
        while not self._stop.is_set():
            if not self._open_now:
                try:
                    self._open()
                except OSError as err:
                    self._stop.wait(reopening.failed(err))
                    self._drain_while_closed()
                    continue
                self._open_now = True
                reopening.opened()
            if pending is None:
                try:
                    pending = self._queue.get(timeout=self.idle_period)
                except queue.Empty:
                    self._idle_safely()
                    continue
                if pending is None:
                    break
            try:
                if self._write(pending):
                    self.counts["sent"] += 1
                pending = None  # written whole, or dropped whole: a lost device keeps it for the next
                self._idle()
            except OSError as err:
                reopening.lost(err, "write failed")
                self._safe_close()
                self._open_now = False

    def _idle_safely(self) -> None:
        try:
            self._idle()
        except OSError as err:
            log.debug("%s: %s", self.name, err)

    def _drain_while_closed(self) -> None:
        """While the device is absent, what is queued is dropped (and counted), not hoarded."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                self._drop("not_open", "the device is not open")

    def _safe_close(self) -> None:
        try:
            self._close()
        except OSError as err:
            log.debug("%s: close failed: %s", self.name, err)

    def shutdown(self, timeout: float = 2.0) -> None:
        """Flush what is queued (for up to ``timeout``) and close; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=timeout)
            self._thread.join(timeout)
            self._stop.set()
            with contextlib.suppress(queue.Full):  # a writer that drained a full queue since
                self._queue.put_nowait(None)
            self._thread.join(0.5)
        if self._open_now:
            self._safe_close()
            self._open_now = False


class _StreamOutput(Output):
    """An output that takes any text whole (a stream, not datagrams or a paced line)."""

    def _write_through(self, texts: list[str]) -> int:
        self._write("".join(texts))
        return len(texts)


class StdoutOutput(_StreamOutput):
    """The sentences as they are, CRLF-terminated, on the process's standard output."""

    def _open(self) -> None:
        pass

    def _write(self, text: str) -> bool:
        try:
            sys.stdout.flush()  # anything printed before goes first
            binary = getattr(sys.stdout, "buffer", None)  # the bytes as they are: no newline translation
            if binary is None:
                sys.stdout.write(text)
                sys.stdout.flush()
            else:
                binary.write(text.encode("ascii"))
                binary.flush()
        except BrokenPipeError as err:
            raise DriverError("stdout closed") from err
        return True

    def _close(self) -> None:
        pass


class FileOutput(_StreamOutput):
    def __init__(self, name: str, config: OutputConfig) -> None:
        super().__init__(name, config)
        self._fh: IO[str] | None = None

    def _open(self) -> None:
        self._fh = open(self.config.path, "a", encoding="ascii", newline="")  # noqa: SIM115

    def _write(self, text: str) -> bool:
        assert self._fh is not None
        self._fh.write(text)
        self._fh.flush()
        return True

    def _close(self) -> None:
        if self._fh is not None:
            fh, self._fh = self._fh, None
            fh.close()


LINE_SPAN = 1.0  # s: a sentence is started only if the line carries what is queued before it within this
FINISH_POLL = 0.5  # s between looks at the device (gone, replaced) while a started sentence waits for room


class SerialOutput(Output):
    """A serial port (a device path or any pyserial URL).

    Whole sentences or none: pyserial's ``write`` on a write timeout may have sent part of a
    line and says not how much, so the bytes go out through the port's own descriptor,
    non-blocking.  Live, a sentence is started only when the port has room (``poll`` says
    writable: a UART or USB serial driver then has fewer than 256 characters waiting in its
    buffer of some kilobytes) and the characters already queued in the driver go out within
    ``LINE_SPAN`` at the baud rate; otherwise it is dropped whole (``line_busy``).  A sentence
    once started is finished, however long the consumer takes (a pty's room cannot be
    known in advance); meanwhile the queue takes the drops.  Only a device that is gone or
    replaced ends it, and then the fragment went to a device that is no longer the line."""

    def __init__(self, name: str, config: OutputConfig) -> None:
        super().__init__(name, config)
        self._port: Any = None  # a pyserial port object (untyped)
        self._fd: int | None = None
        self._identity: tuple[int, int, int] | None = None
        self._checked = 0.0

    def _open(self) -> None:
        import serial

        try:
            self._port = serial.serial_for_url(
                self.config.port, baudrate=self.config.baudrate, timeout=0, write_timeout=None
            )
        except (serial.SerialException, ValueError) as err:
            raise DriverError(f"{self.config.port}: {err}") from err
        try:
            self._fd = int(self._port.fileno())
            os.set_blocking(self._fd, False)
        except (AttributeError, OSError, TypeError, ValueError):
            self._fd = None  # e.g. loop://: pyserial's own write, which blocks until all is sent
        self._identity = device_identity(self.config.port)
        self._checked = time.monotonic()

    def _check_identity(self) -> None:
        now = time.monotonic()
        if self._identity is not None and now - self._checked >= FINISH_POLL:
            # a /dev/serial/by-id link re-pointed at a re-plugged adapter: the old fd still
            # "works" (it takes nothing), so only the path tells
            self._checked = now
            if device_identity(self.config.port) != self._identity:
                raise DriverError(f"{self.config.port} now names another device")

    def _room(self, length: int) -> bool:
        """Whether a sentence of ``length`` characters can be started now."""
        assert self._port is not None and self._fd is not None
        poller = select.poll()
        poller.register(self._fd, select.POLLOUT)
        if not any(mask & select.POLLOUT for _, mask in poller.poll(0)):
            return False
        try:
            queued = int(self._port.out_waiting)  # TIOCOUTQ: 0 on a pty, the driver's queue on a UART
        except (OSError, AttributeError, NotImplementedError, TypeError, ValueError):
            return True  # a URL port that cannot tell: poll's word alone
        capacity = float(self.config.options["baudrate"]) / 10.0 * LINE_SPAN  # 8N1: ten bits a character
        return queued + length <= capacity

    def _write(self, text: str) -> bool:
        import serial

        assert self._port is not None
        self._check_identity()
        data = text.encode("ascii")
        if self._fd is None:
            try:
                self._port.write(data)
            except (serial.SerialException, TypeError) as err:
                raise DriverError(f"{self.config.port}: {err}") from err
            return True
        if self.live and not self._room(len(data)):
            self._drop("line_busy", "the line is not taking the sentences")
            return False
        if not self._write_whole(memoryview(data)):
            self._drop("cut_at_stop", "stopped while the consumer held a sentence half taken")
            return False
        return True

    def _write_whole(self, view: memoryview) -> bool:
        """Write all of ``view``; False only if the output was stopped before the consumer took it."""
        assert self._fd is not None
        poller = select.poll()
        poller.register(self._fd, select.POLLOUT)
        while view:
            try:
                view = view[os.write(self._fd, view) :]
            except BlockingIOError:
                pass
            except OSError as err:
                raise DriverError(f"{self.config.port}: {err}") from err
            if not view:
                return True
            # started: finish it when the consumer takes more, unless the device goes away
            for _, mask in poller.poll(FINISH_POLL * 1000):
                if mask & (select.POLLERR | select.POLLHUP | select.POLLNVAL):
                    raise DriverError(f"{self.config.port}: gone in the middle of a sentence")
            self._check_identity()
            if self._stop.is_set():
                return False
        return True

    def _close(self) -> None:
        self._fd = None
        if self._port is not None:
            port, self._port = self._port, None
            port.close()


UDPBC = "UdPbC\0"  # IEC 61162-450 header of a sentence datagram
LINE_COUNT_MAX = 999  # the TAG block's n: runs 1..999 and wraps


def tag_block(source: str, unix_time: float, line_count: int) -> str:
    """IEC 61162-450 / 61162-1 TAG block: \\s:source,c:UNIX seconds,n:line count*hh\\."""
    body = f"s:{source},c:{int(unix_time)},n:{line_count}"
    return f"\\{body}*{checksum(body):02X}\\"


class UdpOutput(Output):
    """UDP datagrams, one sentence each, to a unicast address or a multicast group.

    ``format = "iec61162-450"``: ``UdPbC\0`` + TAG block (s: source, c: the sentence's data
    time in UNIX seconds or else the wall clock, n: line count) + the sentence.
    ``format = "plain"``: the bare sentence (OpenCPN, kplex, Signal K).

    The socket is bound to ``bind`` (a local address; by default the one the route to
    ``host`` goes out of, which is loopback for a loopback destination), never to the
    wildcard address, and connected to the destination, so the kernel delivers it nothing
    but the destination's own datagrams; those are read and discarded at every wake of the
    writer, in a receive buffer of the smallest size: nothing received accumulates."""

    def __init__(self, name: str, config: OutputConfig) -> None:
        super().__init__(name, config)
        self._sock: socket.socket | None = None
        self._line_count = 0
        self._framed = config.format == "iec61162-450"
        self.discarded = 0  # datagrams received on the output socket and thrown away

    def encode(self, sentence: Sentence) -> str:
        if not self._framed:
            return sentence.text
        self._line_count = self._line_count % LINE_COUNT_MAX + 1
        stamp = sentence.time if sentence.time is not None else time.time()
        return UDPBC + tag_block(self.config.source, stamp, self._line_count) + sentence.text

    def _open(self) -> None:
        host, port = self.config.host, self.config.port
        bind = str(self.config.options.get("bind") or "")
        try:
            family, _, _, _, address = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except OSError as err:
            raise DriverError(f"udp {host}:{port}: {err}") from err
        try:
            sock.setblocking(False)  # a full socket buffer drops the datagram, never blocks
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)  # the kernel's minimum
            multicast = ipaddress.ip_address(address[0]).is_multicast
            if multicast:
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.config.ttl)
                if bind:  # the group is sent to out of the interface that has this address
                    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(bind))
            if bind:
                sock.bind((bind, 0))
            sock.connect(address)  # without bind: the route's source address and a free port
        except OSError as err:
            sock.close()
            raise DriverError(f"udp {host}:{port} from {bind or 'the route'}: {err}") from err
        self._sock = sock

    def _write(self, text: str) -> bool:
        assert self._sock is not None
        try:
            self._sock.send(text.encode("ascii"))
        except BlockingIOError:
            self._drop("no_room", "the socket's send buffer is full")
            return False
        except ConnectionRefusedError:  # unicast, nobody listening (the ICMP of an earlier datagram)
            self._drop("refused", "nobody listens at the destination")
            return False
        return True

    idle_period = 0.2

    def _idle(self) -> None:
        """Read and discard what the destination sent back (the socket is for sending)."""
        sock = self._sock
        while sock is not None:
            try:
                sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue  # an ICMP error reported on the receive side: nothing to read
            self.discarded += 1

    def local_address(self) -> tuple[str, int] | None:
        """The address the socket is bound to (for the status and the log)."""
        if self._sock is None:
            return None
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def _close(self) -> None:
        if self._sock is not None:
            sock, self._sock = self._sock, None
            sock.close()


OUTPUTS: dict[str, type[Output]] = {
    "stdout": StdoutOutput,
    "file": FileOutput,
    "serial": SerialOutput,
    "udp": UdpOutput,
}


def make_outputs(configs: Sequence[OutputConfig]) -> list[Output]:
    outputs = []
    for i, cfg in enumerate(configs, start=1):
        if cfg.driver == "signalk" and "signalk" not in OUTPUTS:  # imported when asked for
            OUTPUTS["signalk"] = __import__(
                "trinav.service.signalk", fromlist=["SignalKOutput"]
            ).SignalKOutput
        try:
            cls = OUTPUTS[cfg.driver]
        except KeyError as err:
            raise ConfigError(f"output[{i}].driver: unknown output {cfg.driver!r}") from err
        if cfg.driver == "udp":
            where = f":{cfg.options.get('host')}:{cfg.options.get('port')}"
        else:
            where = f":{cfg.options.get('port') or cfg.options.get('path')}" if cfg.options else ""
        name = f"output[{i}]:{cfg.driver}{where}"
        outputs.append(cls(name, cfg))
    return outputs
