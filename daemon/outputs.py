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
import queue
import socket
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Sequence
from typing import IO

from trinav.config import OutputConfig
from trinav.drivers.base import backoff_delay, device_identity
from trinav.emitter import Sentence
from trinav.errors import ConfigError, DriverError
from trinav.sentences import checksum

log = logging.getLogger("trinav.outputs")


class Output(ABC):
    def __init__(self, name: str, config: OutputConfig) -> None:
        self.name = name
        self.config = config
        self.kinds = frozenset(config.sentences)  # the sentences this output takes
        self.counts: Counter[str] = Counter()
        self._queue: queue.Queue[str | None] = queue.Queue(maxsize=config.queue)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._open_now = False
        self._closed = False

    # --- what an output implements ---------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _write(self, text: str) -> None:
        """Write one sentence; raise OSError/DriverError when the device is gone."""

    @abstractmethod
    def _close(self) -> None: ...

    # --- policy ----------------------------------------------------------------------------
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
                self.counts["dropped"] += 1
                log.warning(
                    "%s: output too slow for the configured sentences and rate; dropping (%d so far)",
                    self.name,
                    self.counts["dropped"],
                )

    def write(self, sentences: Sequence[Sentence]) -> None:
        """Offline mode: write through, in order, nothing dropped."""
        if not self._open_now:
            self._open()
            self._open_now = True
        for s in sentences:
            if self.accepts(s):
                self._write(self.encode(s))
                self.counts["sent"] += 1

    def _run(self) -> None:
        tries = 0
        pending: str | None = None
        while not self._stop.is_set():
            if not self._open_now:
                try:
                    self._open()
                    self._open_now = True
                    if tries:
                        log.warning("%s: reopened", self.name)
                    tries = 0
                except OSError as err:
                    log.log(
                        logging.WARNING if tries == 0 else logging.DEBUG,
                        "%s: cannot open (%s)",
                        self.name,
                        err,
                    )
                    self._stop.wait(backoff_delay(tries))
                    tries += 1
                    self._drain_while_closed()
                    continue
            if pending is None:
                try:
                    pending = self._queue.get(timeout=0.2)
                except queue.Empty:
                    continue
                if pending is None:
                    break
            try:
                self._write(pending)
                self.counts["sent"] += 1
                pending = None
            except OSError as err:
                log.warning("%s: write failed (%s); reopening", self.name, err)
                self._safe_close()
                self._open_now = False

    def _drain_while_closed(self) -> None:
        """While the device is absent, what is queued is dropped (and counted), not hoarded."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                self.counts["dropped"] += 1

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
            self._thread.join(0.5)
        if self._open_now:
            self._safe_close()
            self._open_now = False


class StdoutOutput(Output):
    def _open(self) -> None:
        pass

    def _write(self, text: str) -> None:
        try:
            sys.stdout.write(text.rstrip("\r\n") + "\n")
            sys.stdout.flush()
        except BrokenPipeError as err:
            raise DriverError("stdout closed") from err

    def _close(self) -> None:
        pass


class FileOutput(Output):
    def __init__(self, name: str, config: OutputConfig) -> None:
        super().__init__(name, config)
        self._fh: IO[str] | None = None

    def _open(self) -> None:
        self._fh = open(self.config.path, "a", encoding="ascii", newline="")  # noqa: SIM115

    def _write(self, text: str) -> None:
        assert self._fh is not None
        self._fh.write(text)
        self._fh.flush()

    def _close(self) -> None:
        if self._fh is not None:
            fh, self._fh = self._fh, None
            fh.close()


class SerialOutput(Output):
    def __init__(self, name: str, config: OutputConfig) -> None:
        super().__init__(name, config)
        self._port = None
        self._identity: tuple[int, int, int] | None = None
        self._checked = 0.0

    def _open(self) -> None:
        import serial  # type: ignore[import-untyped]  # pyserial ships no stubs

        try:
            self._port = serial.serial_for_url(
                self.config.port, baudrate=self.config.baudrate, timeout=0, write_timeout=1.0
            )
        except (serial.SerialException, ValueError) as err:
            raise DriverError(f"{self.config.port}: {err}") from err
        self._identity = device_identity(self.config.port)
        self._checked = time.monotonic()

    def _write(self, text: str) -> None:
        import serial

        assert self._port is not None
        now = time.monotonic()
        if self._identity is not None and now - self._checked >= 0.5:
            # a /dev/serial/by-id link re-pointed at a re-plugged adapter: the old fd still
            # "works" (writes time out), so only the path tells
            self._checked = now
            if device_identity(self.config.port) != self._identity:
                raise DriverError(f"{self.config.port} now names another device")
        try:
            self._port.write(text.encode("ascii"))
        except serial.SerialTimeoutException as err:
            self.counts["dropped"] += 1  # the consumer is not reading: drop, keep the port
            log.debug("%s: write timeout: %s", self.name, err)
        except (serial.SerialException, TypeError) as err:
            raise DriverError(f"{self.config.port}: {err}") from err

    def _close(self) -> None:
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
    ``format = "plain"``: the bare sentence (OpenCPN, kplex, Signal K)."""

    def __init__(self, name: str, config: OutputConfig) -> None:
        super().__init__(name, config)
        self._sock: socket.socket | None = None
        self._address: tuple[str, int] | None = None
        self._line_count = 0
        self._framed = config.format == "iec61162-450"

    def encode(self, sentence: Sentence) -> str:
        if not self._framed:
            return sentence.text
        self._line_count = self._line_count % LINE_COUNT_MAX + 1
        stamp = sentence.time if sentence.time is not None else time.time()
        return UDPBC + tag_block(self.config.source, stamp, self._line_count) + sentence.text

    def _open(self) -> None:
        host, port = self.config.host, self.config.port
        try:
            family, _, _, _, address = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
        except OSError as err:
            raise DriverError(f"udp {host}:{port}: {err}") from err
        sock.setblocking(False)  # a full socket buffer drops the datagram, never blocks
        if ipaddress.ip_address(address[0]).is_multicast:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.config.ttl)
        self._sock, self._address = sock, (str(address[0]), int(address[1]))

    def _write(self, text: str) -> None:
        assert self._sock is not None and self._address is not None
        try:
            self._sock.sendto(text.encode("ascii"), self._address)
        except (BlockingIOError, ConnectionRefusedError):
            self.counts["dropped"] += 1  # no room, or nobody listening on unicast: drop, keep going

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
            OUTPUTS["signalk"] = __import__("trinav.signalk", fromlist=["SignalKOutput"]).SignalKOutput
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
