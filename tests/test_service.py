"""`trinav run` as a systemd service, black box: sd_notify on a real unix datagram socket the
test binds (READY, WATCHDOG, STATUS, RELOADING, STOPPING), SIGHUP reload with a changed and
with a broken config, the exit status of SIGTERM.

The helpers here (Feeder, Service, wait_for, service_config) are shared by test_state,
test_faults and test_status.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import PtyPair, Reader, ins_block, stop_process, trinav_cmd, wait_for, write_config
from expected import gga, hdt, parse_tnv, rmc

STEP = 0.25  # s between INS epochs (ticks at 0.5 s fall on epochs)


class Feeder:
    """Writes RMC+GGA+HDT for each INS at every STEP of the wall clock, in a thread.

    ``silent`` holds INS indices not written; ``pairs[j] = None`` unplugs INS j (the test
    replaces it with a fresh PtyPair to plug it back).  Writes never block: a full pty (the
    daemon killed) drops the epoch."""

    def __init__(self, pairs: list[PtyPair | None], seed: int = 1, step: float = STEP) -> None:
        self.pairs = list(pairs)
        self.silent: set[int] = set()
        self.offset = 0.0  # s added to the time written in the sentences (an INS clock step)
        self.step = step
        self.epochs = 0
        self._rng = np.random.default_rng(seed)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="feeder", daemon=True)

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def replace(self, j: int, pair: PtyPair | None) -> None:
        with self._lock:
            self.pairs[j] = pair

    def _run(self) -> None:
        t = math.ceil(time.time() / self.step) * self.step + self.step
        k = 0
        while not self._stop.is_set():
            delay = t - time.time()
            if delay > 0:
                self._stop.wait(delay)
            with self._lock:
                pairs = list(self.pairs)
            for j, pair in enumerate(pairs):
                lat = 59.9 + k * 1e-6 + self._rng.normal(0, 4.0 * (j + 1)) / 111_000
                lon = 10.7 + k * 1e-6 + self._rng.normal(0, 3.0 * (j + 1)) / 55_000
                hdg = (45.0 + self._rng.normal(0, 0.05 * (j + 1))) % 360
                if pair is None or j in self.silent:
                    continue
                ts = t + self.offset
                text = (rmc(ts, lat, lon) + gga(ts, lat, lon) + hdt(hdg)).encode("ascii")
                try:
                    os.set_blocking(pair.master, False)
                    os.write(pair.master, text)
                except OSError:
                    pass  # full (nobody reading) or closed (unplugged): this epoch is lost
            self.epochs += 1
            k += 1
            t += self.step


def service_config(
    tmp: Path,
    ports: list[str],
    out_port: str | None,
    *,
    interval: float = 0.5,
    window: float = 10.0,
    max_age: float = 0.3,
    min_samples: int = 5,
    state: str | None = None,
    extra: str = "",
    name: str = "trinav.toml",
    integrity: str = "false_alarm = 1e-12\nrecover_after = 1\n",
) -> str:
    """A config for these tests.  The integrity marks (issue 6) are made permissive by
    default: a test of a fault in the service must not see a random D from the noise, nor
    wait out recover_after consistent ticks after an INS returns (which is integrity's rule,
    tested in test_integrity)."""
    state_line = f'[state]\npath = "{state if state is not None else tmp / "state.sqlite"}"\n'
    body = (
        f"[sampling]\ninterval = {interval}\nwindow = {window}\nmax_age = {max_age}\n"
        f"min_samples = {min_samples}\n"
        f"[estimator]\nkurtosis_horizon = {2 * window}\ncorrelation_interval = {interval}\n"
        + f"[integrity]\n{integrity}"
        + state_line
        + extra
        + ins_block(ports)
    )
    if out_port is not None:
        body += f'[[output]]\ndriver = "serial"\nport = "{out_port}"\nbaudrate = 115200\n'
    return write_config(tmp / name, body)


class Service:
    """One `trinav run` subprocess; stderr goes to a file the test reads at any time."""

    def __init__(self, config: str, log: Path, env: dict[str, str] | None = None) -> None:
        self.log = log
        self._log_fh = open(log, "w")  # noqa: SIM115 - closed in stop()
        full_env = dict(os.environ)
        full_env.pop("NOTIFY_SOCKET", None)
        full_env.pop("WATCHDOG_USEC", None)
        full_env.update(env or {})
        self.proc = subprocess.Popen(
            trinav_cmd("run", "--config", config),
            stdout=subprocess.DEVNULL,
            stderr=self._log_fh,
            env=full_env,
        )

    def stderr(self) -> str:
        return self.log.read_text(errors="replace")

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def stop(self) -> int:
        code = stop_process(self.proc)
        self._log_fh.close()
        return code


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Callable[..., Service]]:
    started: list[Service] = []

    def start(config: str, env: dict[str, str] | None = None, log: str = "stderr.log") -> Service:
        s = Service(config, tmp_path / log, env)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()


def tnva(reader: Reader, start: int = 0) -> list[dict[str, str]]:
    """The PTNVA rows in what the reader got after chunk ``start``."""
    text = b"".join(reader.chunks[start:]).decode("ascii", "replace")
    return [r for r in parse_tnv(text) if r["kind"] == "PTNVA"]


def all_valid(rows: list[dict[str, str]], ins: tuple[int, ...] = (1, 2, 3), n: int = 5) -> bool:
    """The last row of every INS in ``ins`` is status A with at least n samples."""
    last: dict[int, dict[str, str]] = {}
    for r in rows:
        last[int(r["ins"])] = r
    return all(j in last and last[j]["status"] == "A" and int(last[j]["n"]) >= n for j in ins)


# --- sd_notify -------------------------------------------------------------------------------
class NotifyListener:
    """systemd's side: a bound unix datagram socket, every message collected in a thread."""

    def __init__(self) -> None:
        self._dir = tempfile.TemporaryDirectory(prefix="sdn")  # sun_path is 108 bytes: keep it short
        self.path = str(Path(self._dir.name) / "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="notify-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode()))

    def texts(self) -> list[str]:
        return [m for _, m in self.messages]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()
        self._dir.cleanup()


@pytest.fixture
def notify_listener() -> Iterator[NotifyListener]:
    listener = NotifyListener()
    yield listener
    listener.close()


@pytest.mark.timeout(60)
def test_notify_ready_watchdog_status_stopping(
    tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, service, notify_listener: NotifyListener
) -> None:
    reader = Reader(pty_pair.master)
    config = service_config(tmp_path, [p.path for p in three_ins], pty_pair.path)
    env = {"NOTIFY_SOCKET": notify_listener.path, "WATCHDOG_USEC": "400000"}  # a ping every 0.2 s
    with Feeder(list(three_ins)):
        svc = service(config, env)
        wait_for(lambda: "READY=1" in notify_listener.texts(), 20, "READY=1")
        wait_for(lambda: notify_listener.texts().count("WATCHDOG=1") >= 5, 20, "five WATCHDOG=1")
        wait_for(lambda: all_valid(tnva(reader)), 30, "all three INS valid")
        wait_for(
            lambda: any(m.startswith("STATUS=3/3 INS valid") for m in notify_listener.texts()),
            10,
            "STATUS= 3/3",
        )
        svc.signal(signal.SIGTERM)
        assert svc.proc.wait(timeout=10) == 0, svc.stderr()
    texts = notify_listener.texts()
    assert texts[-1] == "STOPPING=1", texts[-5:]
    ready_at = texts.index("READY=1")
    # READY comes once the inputs are started and the first tick is scheduled: before any STATUS
    assert not any(m.startswith("STATUS=") for m in texts[:ready_at])
    status = [m for m in texts if m.startswith("STATUS=")]
    assert "last tick" in status[-1] and "rejected lines" in status[-1], status[-1]
    # the pings come from the loop at WATCHDOG_USEC/2: steady, not in a burst at the start
    pings = [t for t, m in notify_listener.messages if m == "WATCHDOG=1"]
    assert pings[-1] - pings[0] > 1.0


@pytest.mark.timeout(60)
def test_status_line_counts_rejects_by_reason(
    tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, service, notify_listener: NotifyListener
) -> None:
    config = service_config(tmp_path, [p.path for p in three_ins], pty_pair.path)
    svc = service(config, {"NOTIFY_SOCKET": notify_listener.path})
    with Feeder(list(three_ins)):
        wait_for(lambda: "READY=1" in notify_listener.texts(), 20, "READY=1")
        for _ in range(7):
            three_ins[0].write("$INGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*00\r\n")
        wait_for(
            lambda: any("bad_checksum 7" in m for m in notify_listener.texts()),
            20,
            "STATUS= with bad_checksum 7",
        )
    assert svc.stop() == 0


def tick_of(row: dict[str, str]) -> float:
    t = row["time"]
    return int(t[:2]) * 3600 + int(t[2:4]) * 60 + float(t[4:])


def _reload_config(tmp: Path, ports: list[str], out: str, **kw: object) -> str:
    return service_config(tmp, ports, out, **kw)  # type: ignore[arg-type]


@pytest.mark.timeout(90)
def test_sighup_reload_changed_then_broken_config(
    tmp_path: Path, three_ins: list[PtyPair], service, notify_listener: NotifyListener
) -> None:
    out_a, out_b = PtyPair(), PtyPair()
    try:
        reader_a, reader_b = Reader(out_a.master), Reader(out_b.master)
        ports = [p.path for p in three_ins]
        config = _reload_config(tmp_path, ports, out_a.path)
        svc = service(config, {"NOTIFY_SOCKET": notify_listener.path})
        with Feeder(list(three_ins)):
            wait_for(lambda: all_valid(tnva(reader_a)), 30, "valid output on the first port")
            n_before = max(int(r["n"]) for r in tnva(reader_a))

            # changed: the output moves to another port; the pipeline settings are the same
            _reload_config(tmp_path, ports, out_b.path)
            mark = len(notify_listener.messages)
            svc.signal(signal.SIGHUP)
            wait_for(lambda: tnva(reader_b), 20, "output on the new port after SIGHUP")
            # the datagram and the pty output race each other into this process: await READY;
            # a tick's STATUS= may come between the mark and RELOADING=1
            wait_for(lambda: "READY=1" in notify_listener.texts()[mark:], 10, "READY=1 after RELOADING=1")
            texts = [t for t in notify_listener.texts()[mark:] if not t.startswith("STATUS=")]
            assert texts[0].startswith("RELOADING=1\nMONOTONIC_USEC="), texts[:3]
            assert texts.index("READY=1") > 0
            assert "reloaded in-process" in svc.stderr()
            assert "estimator and window kept" in svc.stderr()
            assert int(tnva(reader_b)[0]["n"]) >= n_before  # the window carried on
            wait_for(lambda: len(tnva(reader_b)) >= 6, 10, "two ticks on the new port")
            # nothing goes to the old port any more: its last tick is before the new port's first
            assert max(tick_of(r) for r in tnva(reader_a)) < min(tick_of(r) for r in tnva(reader_b))

            # changed pipeline settings (min_samples): rebuilt from the state database
            _reload_config(tmp_path, ports, out_b.path, min_samples=6)
            svc.signal(signal.SIGHUP)
            wait_for(lambda: "estimator rebuilt from" in svc.stderr(), 20, "rebuild logged")
            mark_b = len(reader_b.chunks)
            wait_for(lambda: all_valid(tnva(reader_b, mark_b), n=6), 20, "valid after the rebuild")

            # broken: logged, ignored, the daemon goes on with the previous configuration
            Path(config).write_text("[sampling]\ninterval = -1\n")
            mark = len(notify_listener.messages)
            svc.signal(signal.SIGHUP)
            wait_for(
                lambda: "still running with the previous configuration" in svc.stderr(), 20, "reload error"
            )
            assert "sampling.interval" in svc.stderr()
            wait_for(lambda: "READY=1" in notify_listener.texts()[mark:], 10, "READY=1 after a failed reload")
            mark_b = len(reader_b.chunks)
            wait_for(lambda: len(tnva(reader_b, mark_b)) >= 6, 10, "output goes on after a broken reload")
            assert svc.proc.poll() is None
        assert svc.stop() == 0
    finally:
        out_a.close()
        out_b.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("interval", "too_slow"), [(1.0, False), (0.5, True)])
def test_line_too_slow_warned_once(
    tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, service, interval: float, too_slow: bool
) -> None:
    """4800 baud carries 480 characters/s: three INS' PTNVA+PTNVL+PTNVP (~140 characters
    each with their usual values) fit at 1 Hz, not at 2 Hz."""
    reader = Reader(pty_pair.master)
    ports = [p.path for p in three_ins]
    body = Path(service_config(tmp_path, ports, None, interval=interval)).read_text()
    config = write_config(
        tmp_path / "slow.toml",
        body + f'[[output]]\ndriver = "serial"\nport = "{pty_pair.path}"\nbaudrate = 4800\n',
    )
    svc = service(config)
    with Feeder(list(three_ins)):
        wait_for(lambda: len(tnva(reader)) >= 3 * 12, 30, "twelve ticks")
    assert svc.stop() == 0
    assert svc.stderr().count("the line is too slow") == (1 if too_slow else 0), svc.stderr()


@pytest.mark.timeout(60)
def test_one_select_loop_reads_every_port_and_reopens_a_lost_one(tmp_path: Path) -> None:
    """drivers.base.SelectLoop: the serial ports of every INS are read by one thread; a port
    that is lost is counted and reopened when its path comes back, the other read meanwhile."""
    from trinav.config import parse
    from trinav.core.records import Reading
    from trinav.drivers.base import SelectLoop, open_sources, wait_first_opens

    first, second, replacement = PtyPair(), PtyPair(), PtyPair()
    link = tmp_path / "usb-INS-1"  # a by-id-like name, so that the path can come back
    os.symlink(first.path, link)
    config = parse(
        {
            "state": {"path": ""},
            "ins": [
                {"name": f"INS-{j + 1}", "driver": "nmea0183", "port": port, "baudrate": 115200}
                for j, port in enumerate((str(link), second.path))
            ],
        },
        str(tmp_path / "trinav.toml"),
    )
    sources = open_sources(config.ins)
    assert all(src.selectable for src in sources)
    got: list[tuple[str, Reading]] = []
    arrived = threading.Condition()

    def sink(batch: list[Reading]) -> None:
        with arrived:
            got.extend((threading.current_thread().name, r) for r in batch)
            arrived.notify_all()

    def wait_reading(ins: int, t: float, what: str) -> None:
        with arrived:
            assert arrived.wait_for(lambda: any(r.ins == ins and r.time == t for _, r in got), 10), what

    stop = threading.Event()
    loop = threading.Thread(target=SelectLoop(sources).run, args=(sink, stop), name="ports", daemon=True)
    loop.start()
    try:
        assert wait_first_opens(sources, 10)
        t0 = float(int(time.time()))
        first.write(gga(t0, 59.9, 10.7))
        second.write(gga(t0, 60.9, 10.7))
        wait_reading(0, t0, "INS-1's reading")
        wait_reading(1, t0, "INS-2's reading")
        # INS-1's adapter is pulled: its by-id link goes, then its device.  In the other
        # order the kernel may give the freed pty number to another process's new pty before
        # the link goes, and the loop's retry (0.1 s on) would open that one through the link
        link.unlink()
        first.close()
        wait_for(lambda: sources[0].rejects.counts["device_lost"] == 1, 10, "INS-1 lost")
        assert not sources[0].connected
        second.write(gga(t0 + 1, 60.9, 10.7))
        wait_reading(1, t0 + 1, "INS-2 read while INS-1 is away")
        os.symlink(replacement.path, link)  # plugged in again
        wait_for(lambda: sources[0].connected, 10, "INS-1 reopened")
        replacement.write(gga(t0 + 2, 59.9, 10.7))
        wait_reading(0, t0 + 2, "INS-1's reading after the reopen")
        assert {name for name, _ in got} == {"ports"}  # one thread read both ports
        assert sources[1].rejects.counts["device_lost"] == 0
    finally:
        stop.set()
        loop.join(5)
        for pair in (first, second, replacement):
            pair.close()
    assert not loop.is_alive()
    assert not any(src.connected for src in sources)  # the loop closed what it opened
