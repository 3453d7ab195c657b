"""Fixtures shared by the black-box tests: ptys, configs, the daemon as a subprocess."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL = SHARED / "data" / "real"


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
            data = data.encode("ascii", "surrogateescape")
        view = memoryview(data)
        while view:
            n = os.write(self.master, view)
            view = view[n:]

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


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
    path = REAL / name
    if not path.exists():
        pytest.skip(f"{path} is absent (the shared data folder is not beside the repo)")
    return path


def run_trinav(*args: str, timeout: float = 60.0, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(trinav_cmd(*args), capture_output=True, text=True, timeout=timeout, **kw)  # type: ignore[call-overload]
