"""An slcan (Lawicel) CAN-USB adapter emulated on a pty, for black-box tests.

The code under test opens ``path`` (a symlink to the pty's slave, as udev's
/dev/serial/by-id names are) with ``interface = "slcan"``; the emulator answers the
adapter's commands (``S<n>``, ``s<btr>``, ``O``, ``L``, ``C``, ``V``, ``v``, ``N``, ``F``,
``Z<n>``, ``t…``/``T…`` transmits) and, while the channel is open, sends the frames the test
gives it as ``T<id:08X><len><data hex>\\r``.  ``unplug()`` makes the adapter vanish (the
client's reads fail, the path is gone) and ``replug()`` brings it back at the same path.

Each plug-in is one pty and one thread that owns it; nothing here needs a kernel vcan.
"""

from __future__ import annotations

import contextlib
import errno
import os
import pty
import select
import threading
import tty
from pathlib import Path

# S<n> → bitrate, as in the Lawicel CAN232/CANUSB manual (and python-can's slcan)
BITRATES = {
    "S0": 10_000,
    "S1": 20_000,
    "S2": 50_000,
    "S3": 100_000,
    "S4": 125_000,
    "S5": 250_000,
    "S6": 500_000,
    "S7": 750_000,
    "S8": 1_000_000,
    "S9": 83_300,
}
OK = b"\r"
ERROR = b"\a"
VERSION = b"V1013\r"  # hardware 1.0, software 1.3
WRITE_WAIT = 0.5  # s a frame may wait for room in the pty before it is dropped


class _Plug:
    """One pty and the thread that answers on it."""

    def __init__(self, emulator: SlcanEmulator) -> None:
        self.emulator = emulator
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)  # no echo of commands, no CR/LF translation
        os.set_blocking(self.master, False)
        self.tty_name = os.ttyname(self.slave)
        self.stop = threading.Event()
        self.write_lock = threading.Lock()
        self.thread = threading.Thread(target=self._serve, name=f"slcan-emulator {self.tty_name}")
        self.thread.start()

    def _serve(self) -> None:
        pending = b""
        while not self.stop.is_set():
            readable, _, _ = select.select([self.master], [], [], 0.05)
            if not readable:
                continue
            try:
                chunk = os.read(self.master, 4096)
            except BlockingIOError:
                continue
            except OSError as err:
                if err.errno == errno.EIO:  # no client has the slave open: wait for one
                    self.stop.wait(0.05)
                    continue
                raise
            pending += chunk
            while b"\r" in pending:
                line, pending = pending.split(b"\r", 1)
                self.write(self.emulator.answer(line.decode("ascii", "replace")))

    def write(self, data: bytes) -> bool:
        """Write all of ``data`` or (client not reading for WRITE_WAIT) none of what is left."""
        with self.write_lock:
            while data:
                _, writable, _ = select.select([], [self.master], [], WRITE_WAIT)
                if not writable:
                    return False
                try:
                    data = data[os.write(self.master, data) :]
                except BlockingIOError:
                    continue
                except OSError:
                    return False
        return True

    def close(self) -> None:
        """Safe to call twice: a descriptor number closed twice may by then be another's."""
        self.stop.set()
        self.thread.join(timeout=5)
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = -1


class SlcanEmulator:
    """A Lawicel adapter at ``path``; ``send`` puts a frame on its (emulated) bus."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.commands: list[str] = []  # every command received, in order
        self.transmitted: list[tuple[int, bytes]] = []  # frames the client sent
        self.bitrate: int | None = None
        self.opened = threading.Event()  # set while the channel is open (O or L)
        self.closed = threading.Event()  # set by C, cleared by O/L
        self.dropped = 0  # frames not sent: channel closed or client not reading
        self._state_lock = threading.Lock()
        self._plug: _Plug | None = None
        self.replug()

    # --- the adapter's side of the protocol --------------------------------------------------
    def answer(self, command: str) -> bytes:
        with self._state_lock:
            self.commands.append(command)
            head = command[:1]
            if command in BITRATES:
                self.bitrate = BITRATES[command]
                return OK
            if head == "s" and len(command) == 5:  # BTR0/BTR1 registers
                return OK
            if command in ("O", "L"):
                self.closed.clear()
                self.opened.set()
                return OK
            if command == "C":
                self.opened.clear()
                self.closed.set()
                return OK
            if command in ("", "Y2", "Y5", "Z0", "Z1"):  # blank, CAN FD data rate, timestamps
                return OK
            if command == "V":
                return VERSION
            if command == "v":
                return b"v0113\r"
            if command == "N":
                return b"NT123\r"
            if command == "F":
                return b"F00\r"  # no error flags
            if head in ("t", "T") and self.opened.is_set():
                try:
                    self.transmitted.append(_parse_transmit(command))
                except ValueError:
                    return ERROR
                return b"z\r" if head == "t" else b"Z\r"
            return ERROR

    # --- what a test does --------------------------------------------------------------------
    def send(self, arbitration_id: int, data: bytes) -> bool:
        """Put an extended (29-bit) frame on the bus; False (and counted) if not delivered."""
        plug = self._plug
        if plug is None or not self.opened.is_set() or len(data) > 8:
            self.dropped += 1
            return False
        line = f"T{arbitration_id:08X}{len(data)}{data.hex().upper()}\r".encode("ascii")
        if not plug.write(line):
            self.dropped += 1
            return False
        return True

    def unplug(self) -> None:
        """The adapter vanishes: the client's reads fail and ``path`` no longer exists."""
        plug, self._plug = self._plug, None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        self.opened.clear()
        if plug is not None:
            plug.close()

    def replug(self) -> None:
        """A (new) adapter appears at ``path``."""
        if self._plug is not None:
            self.unplug()
        self._plug = _Plug(self)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        self.path.symlink_to(self._plug.tty_name)

    def close(self) -> None:
        self.unplug()


def _parse_transmit(command: str) -> tuple[int, bytes]:
    width = 8 if command[0] == "T" else 3
    arbitration_id = int(command[1 : 1 + width], 16)
    length = int(command[1 + width])
    data = bytes.fromhex(command[2 + width : 2 + width + 2 * length])
    if len(data) != length:
        raise ValueError(f"short frame {command!r}")
    return arbitration_id, data
