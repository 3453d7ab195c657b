"""sd_notify against real unix datagram sockets, as systemd's would receive them."""

from __future__ import annotations

import logging
import os
import re
import socket
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from trinav.service.notify import STATUS_MAX, Notifier


@pytest.fixture
def notify_socket() -> Iterator[tuple[socket.socket, str]]:
    """A bound datagram socket and its NOTIFY_SOCKET value (a short path: sun_path is 108 bytes)."""
    with tempfile.TemporaryDirectory(prefix="sdn") as tmp:
        path = str(Path(tmp) / "notify")
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
            server.bind(path)
            server.settimeout(5.0)
            yield server, path


@pytest.fixture
def abstract_socket() -> Iterator[tuple[socket.socket, str]]:
    name = f"trinav-test-{os.getpid()}-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind("\0" + name)
        server.settimeout(5.0)
        yield server, "@" + name


def _no_more(server: socket.socket) -> None:
    server.setblocking(False)
    with pytest.raises(BlockingIOError):
        server.recv(4096)


@pytest.mark.timeout(10)
def test_each_method_sends_one_exact_datagram(notify_socket: tuple[socket.socket, str]) -> None:
    server, path = notify_socket
    with Notifier.from_env({"NOTIFY_SOCKET": path}) as notifier:
        assert notifier.enabled
        assert notifier.ready()
        assert notifier.status("3 INS, 1 Hz")
        assert notifier.watchdog()
        assert notifier.stopping()
        received = [server.recv(4096) for _ in range(4)]
    assert received == [b"READY=1", b"STATUS=3 INS, 1 Hz", b"WATCHDOG=1", b"STOPPING=1"]
    _no_more(server)


@pytest.mark.timeout(10)
def test_reloading_carries_the_monotonic_clock(notify_socket: tuple[socket.socket, str]) -> None:
    server, path = notify_socket
    notifier = Notifier.from_env({"NOTIFY_SOCKET": path})
    before = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    assert notifier.reloading()
    after = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    match = re.fullmatch(rb"RELOADING=1\nMONOTONIC_USEC=(\d+)", server.recv(4096))
    assert match is not None
    assert before <= int(match[1]) <= after
    notifier.close()


@pytest.mark.timeout(10)
def test_status_is_one_capped_line(notify_socket: tuple[socket.socket, str]) -> None:
    server, path = notify_socket
    notifier = Notifier(path)
    notifier.status("INS 2 lost\nretrying\r\n")
    assert server.recv(4096) == b"STATUS=INS 2 lost retrying"
    notifier.status("x" * 1000)
    text = server.recv(4096).decode()
    assert text == "STATUS=" + "x" * (STATUS_MAX - 1) + "…"
    notifier.close()


@pytest.mark.timeout(10)
def test_abstract_socket(abstract_socket: tuple[socket.socket, str]) -> None:
    server, address = abstract_socket
    notifier = Notifier.from_env({"NOTIFY_SOCKET": address})
    assert notifier.ready()
    assert server.recv(4096) == b"READY=1"
    notifier.close()


def test_without_notify_socket_everything_is_a_noop() -> None:
    notifier = Notifier.from_env({})
    assert not notifier.enabled
    assert not notifier.ready()
    assert not notifier.status("x")
    assert not notifier.reloading()
    assert notifier.watchdog_interval() is None
    notifier.close()


def test_send_failure_is_logged_not_raised(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    notifier = Notifier(str(tmp_path / "nobody-listens"))
    with caplog.at_level(logging.DEBUG, logger="trinav.service.notify"):
        assert not notifier.ready()
    assert [r.levelno for r in caplog.records] == [logging.DEBUG]
    assert "READY=1" in caplog.records[0].getMessage()
    notifier.close()


@pytest.mark.timeout(10)
def test_close_twice_and_send_after_close(notify_socket: tuple[socket.socket, str]) -> None:
    server, path = notify_socket
    notifier = Notifier(path)
    notifier.ready()
    notifier.close()
    notifier.close()
    assert notifier.watchdog()  # reopens: close() ends a run, not the object
    assert [server.recv(4096), server.recv(4096)] == [b"READY=1", b"WATCHDOG=1"]
    notifier.close()


@pytest.mark.parametrize(
    ("environ", "interval"),
    [
        ({"WATCHDOG_USEC": "30000000"}, 15.0),
        ({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": str(os.getpid())}, 15.0),
        ({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": str(os.getpid() + 1)}, None),
        ({"WATCHDOG_USEC": "500000"}, 0.25),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "thirty"}, None),
        ({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": "me"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_from_env(environ: dict[str, str], interval: float | None) -> None:
    assert Notifier.from_env(environ).watchdog_interval() == interval


def test_from_env_defaults_to_os_environ(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    monkeypatch.setenv("WATCHDOG_USEC", "4000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    notifier = Notifier.from_env()
    assert not notifier.enabled
    assert notifier.watchdog_interval() == 2.0
