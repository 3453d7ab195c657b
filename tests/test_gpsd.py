"""A real NMEA client on the gateway's serial output: Debian's gpsd reads the fused
GGA/RMC/HDT/THS/GST from a socat pty pair and must report the same fix, heading and GST,
every report valid JSON (gpsd 3.22 broke ATT when GST came before the heading).

gpsd runs in the foreground (-N), bound to loopback only (no -G), on a free port, with its
control socket in the test's tmp directory; started as root it drops to its own user.
Needs the Debian packages gpsd and socat (skipped with a reason otherwise)."""

from __future__ import annotations

import calendar
import json
import math
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import PtyPair, ins_block, stop_process, wait_for, write_config
from test_run import feed

from trinav.core.sentences import GGA, GST, HDT, RMC, unframe

pytestmark = pytest.mark.skipif(
    shutil.which("gpsd") is None or shutil.which("socat") is None,
    reason="needs gpsd and socat (apt-get install -y gpsd gpsd-clients socat)",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Watcher:
    """gpsd's JSON reports, collected by a thread from a ?WATCH connection."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.sendall(b'?WATCH={"enable":true,"json":true}\n')
        self.lines: list[str] = []
        self._buf = b""
        self._thread = threading.Thread(target=self._run, name="gpsd-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except OSError:
                return
            if not data:
                return
            self._buf += data
            *done, self._buf = self._buf.split(b"\n")
            self.lines.extend(d.decode("ascii", "replace").strip() for d in done)

    def reports(self, cls: str) -> list[dict]:
        """gpsd's reports of a class; every line gpsd sent must be valid JSON."""
        return [r for r in (json.loads(line) for line in list(self.lines) if line) if r["class"] == cls]

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def gpsd_on_pty(tmp_path: Path) -> Iterator[tuple[str, Watcher]]:
    """(the gateway's end of a socat pty pair, a watcher of gpsd reading the other end)."""
    gw, gps = tmp_path / "gateway-tty", tmp_path / "gpsd-tty"
    socat = subprocess.Popen(
        ["socat", f"pty,raw,echo=0,link={gw}", f"pty,raw,echo=0,link={gps}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    procs = [socat]
    watcher = None
    try:
        wait_for(lambda: gw.exists() and gps.exists(), 5.0, "socat's ptys")
        port = free_port()
        gpsd = subprocess.Popen(
            ["gpsd", "-N", "-n", "-S", str(port), "-F", str(tmp_path / "gpsd.sock"), str(gps)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        procs.append(gpsd)

        def connectable() -> bool:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                return True
            except OSError:
                return False

        wait_for(connectable, 10.0, "gpsd's port")
        watcher = Watcher(port)
        yield str(gw), watcher
    finally:
        if watcher is not None:
            watcher.close()
        for proc in reversed(procs):
            stop_process(proc, timeout=5)


def gateway_epochs(path: Path) -> dict[str, dict[str, dict]]:
    """What the gateway computed, by sentence time: {time: {"GGA": values, ...}} (HDT/THS
    and GST follow their epoch's GGA and RMC)."""
    out: dict[str, dict[str, dict]] = {}
    current = None
    for line in path.read_text().splitlines():
        body = unframe(line)
        kind = body[2:5]
        spec = {"RMC": RMC, "GGA": GGA, "GST": GST, "HDT": HDT}.get(kind)
        if spec is None:
            continue
        _, values = spec.parse(line)
        if kind in ("GGA", "RMC"):  # the epoch's first sentences carry its time
            current = values["time"]
        if current is not None:
            out.setdefault(str(current), {})[kind] = values
    return out


def iso(day: float, hhmmss: str) -> float:
    return day + int(hhmmss[:2]) * 3600 + int(hhmmss[2:4]) * 60 + float(hhmmss[4:])


def gpsd_time(text: str) -> float:
    base, frac = text.rstrip("Z").split(".")
    return calendar.timegm(time.strptime(base, "%Y-%m-%dT%H:%M:%S")) + float("0." + frac)


@pytest.mark.timeout(90)
def test_gpsd_reports_the_fused_fix_heading_and_gst(
    tmp_path: Path, three_ins: list[PtyPair], gpsd_on_pty: tuple[str, Watcher], daemon
) -> None:
    gw_port, watcher = gpsd_on_pty
    fused_log = tmp_path / "fused.nmea"
    cfg = write_config(
        tmp_path / "trinav.toml",
        "[sampling]\ninterval = 0.5\nwindow = 10\nmax_age = 0.3\nmin_samples = 5\n"
        '[state]\npath = ""\n[fusion]\nposition_rate = 1\n'
        + ins_block([p.path for p in three_ins])
        + f'[[output]]\ndriver = "serial"\nport = "{gw_port}"\nbaudrate = 115200\n'
        + 'sentences = ["RMC", "GGA", "VTG", "GST", "HDT", "THS"]\n'
        + f'[[output]]\ndriver = "file"\npath = "{fused_log}"\n'
        + 'sentences = ["RMC", "GGA", "VTG", "GST", "HDT", "THS"]\n',
    )
    proc = daemon(cfg)
    proc.wait_ready()  # READY=1: the daemon has opened its ports
    values = feed(three_ins, 12.0, seed=8)
    wait_for(lambda: len(watcher.reports("TPV")) >= 8 and watcher.reports("GST"), 10.0, "gpsd's reports")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0, proc.stderr.read()
    (tmp_path / "gpsd.json").write_text("\n".join(watcher.lines))  # for a failure's post-mortem
    day = math.floor(min(values) / 86400) * 86400

    ours = {iso(day, t): v for t, v in gateway_epochs(fused_log).items()}
    assert len(ours) >= 8
    tpv = [r for r in watcher.reports("TPV") if r.get("mode", 0) >= 2 and "time" in r]
    matched = 0
    for r in tpv:
        epoch = ours.get(gpsd_time(r["time"]))
        if epoch is None or "GGA" not in epoch:
            continue
        fix = epoch["GGA"]
        assert r["lat"] == pytest.approx(fix["lat"], abs=2e-9) and r["lon"] == pytest.approx(
            fix["lon"], abs=2e-9
        )
        assert r["status"] == 5  # gpsd's "dead reckoning": what GGA quality 6 / RMC mode E say
        motion = epoch["RMC"]  # feed's RMC say 12.0 kn, 45.0°: the fused RMC and VTG too
        assert (motion["sog"], motion["cog"]) == (12.0, 45.0)
        assert r["speed"] == pytest.approx(12.0 * 1852.0 / 3600.0, abs=1e-3)  # gpsd's m/s, 3 decimals
        assert r["track"] == pytest.approx(45.0, abs=1e-4)
        matched += 1
    assert matched >= 8, (len(tpv), len(ours), watcher.lines[:40])

    gst_matched = 0
    for r in watcher.reports("GST"):
        epoch = ours.get(gpsd_time(r["time"]))
        if epoch is None or "GST" not in epoch:
            continue
        g = epoch["GST"]
        assert r["major"] == pytest.approx(g["major"], abs=1e-6) and r["minor"] == pytest.approx(
            g["minor"], abs=1e-6
        )
        assert r["orient"] == pytest.approx(g["orientation"], abs=1e-6)
        assert r["lat"] == pytest.approx(g["lat_sd"], abs=1e-6) and r["lon"] == pytest.approx(
            g["lon_sd"], abs=1e-6
        )
        assert "rms" not in r and "alt" not in r  # the fields we leave empty
        gst_matched += 1
    assert gst_matched >= 3

    headings = {round(e["HDT"]["heading"], 3) for e in ours.values() if "HDT" in e}
    att = watcher.reports("ATT")
    assert len(att) >= 8
    for r in att:  # the heading alone: no GST value written into the attitude
        assert set(r) <= {"class", "device", "time", "heading"}, r
        assert round(r["heading"], 3) in headings
    for line in filter(None, watcher.lines):
        json.loads(line)  # every report gpsd sent is valid JSON
    print(f"gpsd: {len(watcher.lines)} reports, all JSON; {matched} TPV, {gst_matched} GST, {len(att)} ATT")
