"""Faults on a live daemon, black box: a serial port unplugged behind a symlink and plugged
back (a new pty), an INS gone silent, an output port that vanishes, a consumer too slow
for the sentences."""

# ruff: noqa: F401, F811 - `service` is a fixture imported from test_service and used as an argument

from __future__ import annotations

import itertools
import json
import os
import time
from pathlib import Path

import pytest
from conftest import PtyPair, Reader, write_config
from test_service import Feeder, service, service_config, tnva, wait_for

INTERVAL = 0.5


def latest(rows: list[dict[str, str]], ins: int) -> dict[str, str] | None:
    mine = [r for r in rows if int(r["ins"]) == ins]
    return mine[-1] if mine else None


def is_valid(reader: Reader, ins: int, start: int = 0) -> bool:
    row = latest(tnva(reader, start), ins)
    return row is not None and row["status"] == "A"


def is_invalid(reader: Reader, ins: int, start: int = 0) -> bool:
    row = latest(tnva(reader, start), ins)
    return row is not None and row["status"] == "V"


def repoint(link: Path, target: str) -> None:
    """Atomically re-point a symlink, as udev does with /dev/serial/by-id/…"""
    tmp = link.with_name(link.name + ".new")
    os.symlink(target, tmp)
    os.replace(tmp, link)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("old_pty", ["closed", "left open"])
def test_unplugged_behind_a_symlink_comes_back(
    tmp_path: Path,
    three_ins: list[PtyPair],
    pty_pair: PtyPair,
    service,
    old_pty: str,
) -> None:
    """INS-1 behind a by-id-like symlink: unplugged for 3 s, then the link names a new pty.

    "closed": the old pty is gone (the daemon's read fails).  "left open": the old device
    still exists but falls silent, the link now names another (only the path tells)."""
    link = tmp_path / "usb-FTDI_INS-1-if00-port0"
    os.symlink(three_ins[0].path, link)
    reader = Reader(pty_pair.master)
    ports = [str(link), three_ins[1].path, three_ins[2].path]
    svc = service(service_config(tmp_path, ports, pty_pair.path))
    replacement = PtyPair()
    try:
        with Feeder(list(three_ins)) as feeder:
            wait_for(lambda: all(is_valid(reader, j) for j in (1, 2, 3)), 30, "all valid before the unplug")
            feeder.replace(0, None)  # the adapter is pulled: no more data on INS-1
            if old_pty == "closed":
                three_ins[0].close()
                link.unlink()
            mark = len(reader.chunks)
            wait_for(lambda: is_invalid(reader, 1, mark), 5, "INS-1 V while unplugged")
            time.sleep(3.0)  # the scenario: 3 s without the device
            # two INS left: valid, their values apportioned from the pair (P; A before the unplug)
            others = [r for r in tnva(reader, mark) if int(r["ins"]) in (2, 3)]
            assert len(others) >= 2 * 4, others  # the ticks went on meanwhile (0.5 s apart)
            assert any(r["status"] == "P" for r in others), others
            assert all(r["status"] in ("A", "P") for r in others), [
                (r["time"], r["ins"], r["status"], r["n"]) for r in others
            ]
            if old_pty == "closed":
                os.symlink(replacement.path, link)
            else:
                repoint(link, replacement.path)
            back = time.monotonic()
            feeder.replace(0, replacement)
            mark = len(reader.chunks)
            wait_for(lambda: is_valid(reader, 1, mark), 3.0, "INS-1 valid again within 3 s of its return")
            delay = time.monotonic() - back
            print(f"\nINS-1 ({old_pty}) valid again {delay:.2f} s after its return")
        assert svc.proc.poll() is None
        assert svc.stop() == 0
        log = svc.stderr()
        assert "INS-1: device lost" in log and "INS-1: reopened" in log, log
    finally:
        replacement.close()


@pytest.mark.timeout(90)
def test_one_ins_silent_the_others_go_on(
    tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, service
) -> None:
    reader = Reader(pty_pair.master)
    svc = service(service_config(tmp_path, [p.path for p in three_ins], pty_pair.path))
    with Feeder(list(three_ins)) as feeder:
        wait_for(lambda: all(is_valid(reader, j) for j in (1, 2, 3)), 30, "all valid")
        feeder.silent.add(1)  # INS-2 stops talking (the port stays open)
        mark = len(reader.chunks)
        wait_for(lambda: is_invalid(reader, 2, mark), 5, "INS-2 V after max_age")
        silent_mark = len(reader.chunks)
        # silent for longer than the window (10 s): INS-2's samples all age out meanwhile
        wait_for(lambda: len(tnva(reader, silent_mark)) >= 3 * 24, 30, "24 ticks with INS-2 silent")
        during = tnva(reader, silent_mark)
        assert all(r["status"] == "V" for r in during if r["ins"] == "2")
        assert all(r["status"] == "P" for r in during if r["ins"] in ("1", "3")), during  # a pair
        # the two-INS ticks still count in the others' windows: after a window's length of
        # silence INS-1's n is still most of its 20 ticks, while INS-2's has aged out to nothing
        n1 = [int(r["n"]) for r in during if r["ins"] == "1"]
        n2 = [int(r["n"]) for r in during if r["ins"] == "2"]
        assert n1[-1] > 10 and n2[-1] == 0, (n1, n2)
        feeder.silent.clear()
        mark = len(reader.chunks)
        wait_for(lambda: is_valid(reader, 2, mark), 5, "INS-2 valid again by itself")
    assert svc.stop() == 0


@pytest.mark.timeout(90)
def test_serial_output_unplugged_behind_a_symlink(tmp_path: Path, three_ins: list[PtyPair], service) -> None:
    first, second = PtyPair(), PtyPair()
    try:
        link = tmp_path / "usb-ECDIS-port0"
        os.symlink(first.path, link)
        reader1 = Reader(first.master)
        svc = service(service_config(tmp_path, [p.path for p in three_ins], str(link)))
        with Feeder(list(three_ins)):
            wait_for(lambda: len(tnva(reader1)) >= 6, 30, "output on the first ECDIS port")
            first.close()
            link.unlink()
            time.sleep(2.0)  # the scenario: the ECDIS cable is out for 2 s
            os.symlink(second.path, link)
            back = time.monotonic()
            reader2 = Reader(second.master)
            wait_for(lambda: len(tnva(reader2)) >= 3, 5, "output again on the re-plugged port")
            print(f"\noutput reopened, first sentences {time.monotonic() - back:.2f} s after its return")
        assert svc.proc.poll() is None
        assert svc.stop() == 0
    finally:
        first.close()
        second.close()


@pytest.mark.timeout(120)
def test_slow_consumer_never_stalls_the_daemon(tmp_path: Path, three_ins: list[PtyPair], service) -> None:
    """An output nobody reads (the extreme of a 4800-baud line): its sentences are dropped and
    counted, while the ticks go on, on time, to a file output."""
    stuck = PtyPair()  # nobody ever reads its master: the kernel's buffer fills, then writes time out
    try:
        out_file = tmp_path / "out.nmea"
        body = Path(
            service_config(tmp_path, [p.path for p in three_ins], None, interval=0.1, window=5.0)
        ).read_text()
        config = write_config(
            tmp_path / "slow.toml",
            body
            + f'[[output]]\ndriver = "serial"\nport = "{stuck.path}"\nbaudrate = 4800\nqueue = 8\n'
            + f'[[output]]\ndriver = "file"\npath = "{out_file}"\n',
        )
        svc = service(config)
        status_file = tmp_path / "state.status.json"

        def serial_dropped() -> int:
            try:
                data = json.loads(status_file.read_text())
            except (OSError, ValueError):
                return 0
            return int(next(o["dropped"] for o in data["outputs"] if "serial" in o["name"]))

        with Feeder(list(three_ins), step=0.05):
            wait_for(lambda: serial_dropped() > 0, 90, "dropped sentences counted on the stuck output")
            t0 = time.monotonic()
            size0 = out_file.stat().st_size
            wait_for(
                lambda: out_file.stat().st_size > size0 + 9 * 60 * 10, 10, "ten more ticks in the file output"
            )
            assert time.monotonic() - t0 < 10
        text = out_file.read_text()
        ticks = sorted({line.split(",")[1] for line in text.splitlines() if line.startswith("$PTNVA")})
        secs = [int(t[:2]) * 3600 + int(t[2:4]) * 60 + float(t[4:]) for t in ticks]
        gaps = [round(b - a, 2) for a, b in itertools.pairwise(secs) if b > a]
        assert max(gaps) <= 0.2 + 1e-9, gaps  # no tick lost on the file output while the serial one is stuck
        log = svc.stderr()
        assert log.count("the line is too slow") == 1  # the measured load against 4800 baud, once
        assert "output too slow for the configured sentences and rate" in log  # the drops
        assert log.count("output too slow") <= 6, "rate limited"
        assert svc.stop() == 0
    finally:
        stuck.close()


def test_first_open_is_awaitable_whether_the_device_is_there_or_not() -> None:
    """What READY=1 waits for (daemon/service/daemon.py): each input's first open tried.  A slow open
    (an import, a USB adapter) is waited for; an absent device does not hold READY back."""
    import threading

    from trinav.drivers.base import Source, wait_first_opens

    class Slow(Source):
        def __init__(self, name: str, delay: float, present: bool) -> None:
            super().__init__(name, (0,))
            self.delay, self.present = delay, present
            self.go = threading.Event()
            self.idle = threading.Event()  # never set: a read that blocks for its timeout

        def _open(self) -> None:
            self.go.wait(self.delay)
            if not self.present:
                raise OSError("no such device")

        def _read(self):  # type: ignore[no-untyped-def]
            self.idle.wait(0.05)
            return ()

        def _close(self) -> None:
            pass

    stop = threading.Event()
    sources = [Slow("there", 30.0, True), Slow("absent", 30.0, False)]
    threads = [threading.Thread(target=s.run, args=(lambda r: None, stop), daemon=True) for s in sources]
    for t in threads:
        t.start()
    try:
        assert not wait_first_opens(sources, 0.2)  # both still opening
        sources[0].go.set()
        assert not wait_first_opens(sources, 0.2)  # the absent one still trying its first open
        sources[1].go.set()
        assert wait_first_opens(sources, 10.0)
        assert sources[0].connected and not sources[1].connected
    finally:
        stop.set()
        for t in threads:
            t.join(5.0)
