"""The acknowledgement input: ACK/ACN lines from an ECDIS or alert management system.

``[alerts] ack_input`` names it: ``udp://HOST:PORT`` is a UDP port listened on (one or more
lines a datagram, e.g. ``udp://127.0.0.1:10120``), anything else a serial port (a path or a
pyserial URL) read at ``ack_baudrate``.  A sentence starts at its ``$``: what precedes it
on its line (an IEC 61162-450 ``UdPbC`` header and TAG block) is not read.  It is a
:class:`Source` so that it reopens a lost device with the inputs' backoff; what it hands
the sink are text lines, which the daemon's loop gives to ``Alerts.acknowledge``.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterable
from typing import Any
from urllib.parse import urlsplit

from trinav.config import AlertsConfig
from trinav.drivers.base import Source
from trinav.errors import DriverError

LineSink = Callable[[str], None]
READ_TIMEOUT = 0.2  # s: the longest a read blocks, so that a stop is seen


def sentences(text: str) -> list[str]:
    """The lines of ``text`` from their ``$`` on (a line without one is kept whole, to be
    refused and counted)."""
    out = []
    for line in text.splitlines():
        start = line.find("$")
        line = line[start:] if start >= 0 else line.strip()
        if line:
            out.append(line.strip())
    return out


class AckInput(Source):
    def __init__(self, url: str, baudrate: int) -> None:
        super().__init__(f"ack_input:{url}", ())
        self.url = url
        self.baudrate = baudrate
        self._udp: tuple[str, int] | None = None
        if url.startswith("udp://"):  # checked by the config loader
            parts = urlsplit(url)
            assert parts.hostname is not None and parts.port is not None
            self._udp = (parts.hostname, parts.port)
        self._sock: socket.socket | None = None
        self._port: Any = None
        self._pending = b""

    def run_lines(self, sink: LineSink, stop: threading.Event) -> None:
        """The thread body: ``Source.run`` with lines instead of readings."""
        self.run(sink, stop)  # type: ignore[arg-type]  # the sink takes what _read yields

    def _open(self) -> None:
        self._pending = b""
        if self._udp is not None:
            sock = socket.socket(
                socket.AF_INET6 if ":" in self._udp[0] else socket.AF_INET, socket.SOCK_DGRAM
            )
            try:
                sock.bind(self._udp)
            except OSError:
                sock.close()
                raise
            sock.settimeout(READ_TIMEOUT)
            self._sock = sock
            return
        import serial

        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=READ_TIMEOUT)
        except (serial.SerialException, ValueError) as err:
            raise DriverError(f"{self.url}: {err}") from err

    def _read(self) -> Iterable[str]:  # type: ignore[override]  # lines, not readings: see run_lines
        if self._sock is not None:
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                return []
            return sentences(data.decode("ascii", "replace"))
        import serial

        try:
            data = self._port.read(4096)
        except serial.SerialException as err:
            raise DriverError(f"{self.url}: {err}") from err
        *lines, self._pending = (self._pending + data).split(b"\n")
        return sentences(b"\n".join(lines).decode("ascii", "replace"))

    def _close(self) -> None:
        if self._sock is not None:
            sock, self._sock = self._sock, None
            sock.close()
        if self._port is not None:
            port, self._port = self._port, None
            port.close()


def make_ack_input(config: AlertsConfig) -> AckInput | None:
    """The configured acknowledgement input, or None."""
    if config.ack_input is None:
        return None
    return AckInput(config.ack_input, config.ack_baudrate)
