"""Fixtures shared by the black-box tests: ptys, configs, the daemon as a subprocess."""

from __future__ import annotations

import contextlib
import os
import pty
import subprocess
import sys
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL = REPO / "tests" / "data" / "real"  # recorded logs of other projects, licences beside them


def trinav_cmd(*args: str) -> list[str]:
    """The console script of the venv running the tests (falls back to -m)."""
    exe = Path(sys.executable).with_name("trinav")
    if exe.exists():
        return [str(exe), *args]
    return [sys.executable, "-m", "trinav.cli", *args]


class PtyPair:
    """A virtual serial line: the test owns the master, the daemon opens the slave path."""

    def __init__(self) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)

    def write(self, data: str | bytes) -> None:
        if isinstance(data, str):
            data = data.encode("latin-1")
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]

    def close(self) -> None:
        """Safe to call twice: a descriptor number closed twice may by then be another's."""
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = -1


@pytest.fixture
def pty_pair() -> Iterator[PtyPair]:
    pair = PtyPair()
    yield pair
    pair.close()


@pytest.fixture
def three_ins() -> Iterator[list[PtyPair]]:
    pairs = [PtyPair() for _ in range(3)]
    yield pairs
    for p in pairs:
        p.close()


def real_log(name: str) -> Path:
    """A recorded log from tests/data/real (see its README for origins and licences)."""
    path = REAL / name
    assert path.is_file(), f"{path} is missing from the checkout"
    return path


def stop_process(proc: subprocess.Popen[str], timeout: float = 10.0) -> int:
    """SIGTERM, wait up to ``timeout``, else SIGKILL; the exit status (safe when it has exited)."""
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def run_trinav(*args: str, timeout: float = 60.0, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(trinav_cmd(*args), capture_output=True, text=True, timeout=timeout, **kw)  # type: ignore[call-overload]


class Reader:
    """Collects what arrives on a pty master, in a thread, until the other side is gone.

    It reads its own duplicate of the descriptor: the test closing its pty must not leave
    this thread reading whatever the descriptor's number is given to next (the next test's
    pty), which took that test's lines."""

    def __init__(self, fd: int) -> None:
        import threading

        self.fd = os.dup(fd)
        self.chunks: list[bytes] = []
        self._thread = threading.Thread(target=self._run, name="pty-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select

        try:
            while True:
                ready, _, _ = select.select([self.fd], [], [], 0.2)
                if ready:
                    data = os.read(self.fd, 4096)
                    if not data:
                        return
                    self.chunks.append(data)
        except OSError:  # EIO: every slave descriptor is closed
            return
        finally:
            os.close(self.fd)

    def text(self) -> str:
        """What has arrived, as complete lines: a line still arriving (the daemon wrote it
        as the test stopped it, or this thread has not read its end yet) is left out."""
        data = b"".join(self.chunks)
        return data[: data.rfind(b"\n") + 1].decode("ascii", "replace")


def write_config(path: Path, body: str) -> str:
    path.write_text(body)
    return str(path)


def ins_block(ports: list[str]) -> str:
    return "".join(
        f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "{p}"\nbaudrate = 115200\n'
        for j, p in enumerate(ports, start=1)
    )


@pytest.fixture
def daemon(tmp_path: Path):  # type: ignore[no-untyped-def]
    """Start `trinav run --config FILE` as a subprocess; stopped with SIGTERM at the end.

    The process gets a NOTIFY_SOCKET bound here, so ``proc.wait_ready(timeout)`` waits for
    the daemon's READY=1 (inputs open, first tick scheduled) instead of sleeping.  A thread
    reads that socket for as long as the daemon runs, as systemd does: a queue left full
    would make every STATUS= of the daemon wait for room."""
    import socket
    import threading

    procs: list[subprocess.Popen[str]] = []
    sockets: list[socket.socket] = []
    readers: list[threading.Thread] = []
    done = threading.Event()

    def start(config_path: str, *extra: str) -> subprocess.Popen[str]:
        notify_path = tmp_path / f"notify-{len(procs)}.sock"
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(str(notify_path))
        sockets.append(sock)
        env = {**os.environ, "NOTIFY_SOCKET": str(notify_path)}
        proc = subprocess.Popen(
            trinav_cmd("run", "--config", config_path, *extra),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        messages: list[str] = []
        ready = threading.Event()

        def read_notifications() -> None:
            sock.settimeout(0.2)  # to see the end of the test
            while not done.is_set():
                try:
                    message = sock.recv(4096).decode()
                except TimeoutError:
                    continue
                messages.append(message)
                if "READY=1" in message:
                    ready.set()

        reader = threading.Thread(target=read_notifications, name="notify-reader", daemon=True)
        reader.start()
        readers.append(reader)

        def wait_ready(timeout: float = 20.0) -> None:
            import time as _time

            deadline = _time.monotonic() + timeout
            while not ready.wait(0.5):
                assert _time.monotonic() < deadline, (
                    f"no READY=1 from the daemon within {timeout} s: {messages}"
                )
                assert proc.poll() is None, f"the daemon exited with {proc.returncode}"

        proc.wait_ready = wait_ready  # type: ignore[attr-defined]
        proc.notifications = messages  # type: ignore[attr-defined]
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        stop_process(proc)
    done.set()
    for reader in readers:
        reader.join()
    for sock in sockets:
        sock.close()


def wait_for(predicate: Callable[[], object], timeout: float, what: str, poll: float = 0.05) -> object:
    """Poll until ``predicate()`` is truthy; fail naming ``what`` at the deadline."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)
