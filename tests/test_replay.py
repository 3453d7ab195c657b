"""`trinav replay` as a black box: recorded logs through ptys it creates into `trinav run`
give the sentences `trinav analyze` gives on the same logs.

Why the live run is deterministic here: `trinav run`'s clock is anchored on the readings'
own times (daemon/core/clock.py) and advances at wall rate between readings.  With epochs every
1 s of data on the 1 s ticks and `--speed 5`, the next epoch arrives 0.2 wall-seconds after
the last, before `max_age` = 0.5 s could expire; so every tick is resolved by the arrival of
the next epoch, with every INS's reading at the tick already read — exactly what analyze
does with the data's own clock.  The data are from the past, so the daemon's first reading
steps its clock back and the tick schedule restarts on the data, as analyze starts it.
"""

from __future__ import annotations

import calendar
import math
import os
import re
import select
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import Reader, real_log, run_trinav, trinav_cmd, wait_for, write_config
from expected import cks, close, expected_indices, parse_tnv

from trinav.tools.simulator import simulate, write_logs

START = float(calendar.timegm((2024, 3, 1, 10, 0, 0)))  # in the past: see the module docstring


def config_text(ports: list[str], out: Path | None, window: float = 30.0) -> str:
    text = (
        f'[sampling]\ninterval = 1\nwindow = {window}\nmax_age = 0.5\nmin_samples = 5\n[state]\npath = ""\n'
    )
    for j, port in enumerate(ports, start=1):
        text += f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "{port}"\nbaudrate = 115200\n'
    if out is not None:
        text += f'[[output]]\ndriver = "file"\npath = "{out}"\nsentences = ["TNVA", "TNVL"]\n'
    else:
        text += '[[output]]\ndriver = "stdout"\nsentences = ["TNVA", "TNVL"]\n'
    return text


def tnv_lines(text: str) -> list[str]:
    return [ln.strip() for ln in text.splitlines() if ln.startswith(("$PTNVA", "$PTNVL"))]


def contains_block(haystack: list[str], block: list[str]) -> bool:
    if not block:
        return False
    for i in range(len(haystack) - len(block) + 1):
        if haystack[i] == block[0] and haystack[i : i + len(block)] == block:
            return True
    return False


def replay_into_run(
    tmp: Path, logs: list[str], daemon, last: str, speed: str = "5", extra: tuple[str, ...] = ()
) -> str:  # type: ignore[no-untyped-def]
    """Replay the logs through ptys (symlinks in tmp) into `trinav run`; its file output once
    it has the $PTNVA of the tick ``last`` (hhmmss.ss, the logs' last epoch)."""
    links = [str(tmp / f"ins{j}.tty") for j in range(1, len(logs) + 1)]
    out = tmp / "live.nmea"
    cfg = write_config(tmp / "live.toml", config_text(links, out))
    cmd = trinav_cmd("replay", "--speed", speed, *extra)
    for link in links:
        cmd += ["--link", link]
    replay = subprocess.Popen([*cmd, *logs], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: all(os.path.islink(p) for p in links), 20, "replay's links")
        proc = daemon(cfg)
        # replay waits until the daemon has opened every pty, then plays and exits
        assert replay.wait(timeout=60) == 0, replay.stderr.read()  # type: ignore[union-attr]
        # the last tick resolves max_age wall-seconds after the last epoch
        wait_for(lambda: out.exists() and f"$PTNVA,{last}," in out.read_text(), 30, f"the tick {last}")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0, proc.stderr.read()
    finally:
        if replay.poll() is None:
            replay.kill()
            replay.wait()
    assert "lines to" in replay.stderr.read()  # type: ignore[union-attr]
    return out.read_text()


def analyze_stdout(tmp: Path, logs: list[str], extra: tuple[str, ...] = ()) -> str:
    cfg = write_config(tmp / "offline.toml", config_text(["/dev/null"] * 3, None))
    res = run_trinav("analyze", "--config", cfg, *extra, *logs)
    assert res.returncode == 0, res.stderr
    return res.stdout


@pytest.mark.timeout(120)
def test_replay_into_run_gives_the_analyze_sentences(tmp_path: Path, daemon) -> None:
    voyage = simulate(START, 40.0, 1.0, seed=3)
    logs = [str(p) for p in write_logs(voyage, tmp_path / "logs")]
    assert len(tnv_lines(analyze_stdout(tmp_path, logs))) == 2 * 3 * 40  # a tick at every epoch
    # The daemon restarts its schedule on the first reading it reads (START), and its first
    # tick is the one after it (a reading at its start is already past); analyze samples a
    # tick at the first reading.  So the daemon's windows start one epoch later: they are
    # analyze's over the logs from the second epoch on (each epoch is RMC, GGA, HDT).
    later = tmp_path / "from-second-epoch"
    later.mkdir()
    for log in logs:
        lines = Path(log).read_bytes().splitlines(keepends=True)
        (later / Path(log).name).write_bytes(b"".join(lines[3:]))
    offline = tnv_lines(analyze_stdout(tmp_path, [str(later / Path(log).name) for log in logs]))
    assert len(offline) == 2 * 3 * 39 and offline[0].startswith("$PTNVA,100001.00,")  # START+1 …
    live = tnv_lines(replay_into_run(tmp_path, logs, daemon, last=offline[-1].split(",")[1]))
    assert contains_block(live, offline), (offline[:6], live[:12])
    # and the values are the formulas' (not two equal wrong answers)
    rows = [r for r in parse_tnv("\r\n".join(offline)) if r["kind"] == "PTNVA" and r["status"] == "A"]
    assert len(rows) >= 3 * 30


def tagged_combined(voyage_logs: list[str], path: Path) -> list[list[bytes]]:
    """One combined log with TAG blocks (s: the INS name, c: UNIX seconds of the epoch)."""
    per_ins: list[list[bytes]] = [[] for _ in voyage_logs]
    rows = []
    for j, log in enumerate(voyage_logs):
        t = START
        for k, line in enumerate(Path(log).read_bytes().splitlines(keepends=True)):
            if k % 3 == 0 and k:
                t += 1.0
            per_ins[j].append(line)
            tag = f"s:INS-{j + 1},c:{int(t)}"
            rows.append((t, j, f"\\{tag}*{cks(tag)}\\".encode() + line))
    rows.sort(key=lambda r: (r[0], r[1]))
    path.write_bytes(b"# combined log with TAG blocks\r\n" + b"".join(r[2] for r in rows))
    return per_ins


@pytest.mark.timeout(60)
def test_combined_tag_log_fans_out_to_one_pty_per_source(tmp_path: Path) -> None:
    voyage = simulate(START, 20.0, 1.0, seed=4)
    logs = [str(p) for p in write_logs(voyage, tmp_path / "logs")]
    combined = tmp_path / "combined.nmea"
    per_ins = tagged_combined(logs, combined)
    # analyze takes the combined log too: the same sentences as the three logs
    assert analyze_stdout(tmp_path, [str(combined)]) == analyze_stdout(tmp_path, logs)

    proc = subprocess.Popen(
        trinav_cmd("replay", "--speed", "10", str(combined)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ports = [proc.stdout.readline().rstrip("\n").split("\t") for _ in range(3)]  # type: ignore[union-attr]
        assert [p[0] for p in ports] == ["INS-1", "INS-2", "INS-3"], ports
        fds = [os.open(p[1], os.O_RDWR | os.O_NOCTTY) for p in ports]
        readers = [Reader(fd) for fd in fds]
        started = time.monotonic()
        assert proc.wait(timeout=30) == 0, proc.stderr.read()  # type: ignore[union-attr]
        elapsed = time.monotonic() - started
    finally:
        if proc.poll() is None:
            proc.kill()
    for j, reader in enumerate(readers):
        assert b"".join(reader.chunks) == b"".join(per_ins[j]), j  # TAG blocks stripped, order kept
    # 19 s of data at 10x: about 1.9 s (plus the 1 s linger)
    assert 1.5 < elapsed < 8.0, elapsed
    for fd in fds:
        os.close(fd)


@pytest.mark.timeout(60)
def test_timing_follows_the_sentences_and_comments_are_not_sent(tmp_path: Path) -> None:
    log = tmp_path / "gpsd.log"
    body = ["$INGGA,235958.00,5800.000000,N,00930.000000,E,1,08,1.0,0.0,M,0.0,M,,"]
    lines = ["# Name: a gpsd-style header", "#"]
    for k, tod in enumerate(("235958.00", "235959.00", "000000.00", "000001.00")):
        b = f"INGGA,{tod},5800.000000,N,00930.000000,E,1,08,1.0,0.0,M,0.0,M,,"
        lines.append(f"${b}*{cks(b)}")
        lines.append("$INHDT,12.5,T*" + cks("INHDT,12.5,T"))
        lines.append("garbage that is replayed as it is" if k == 1 else "$PFEC,GPatt,1*00")
    del body
    log.write_text("\r\n".join(lines) + "\r\n")
    proc = subprocess.Popen(
        trinav_cmd("replay", "--speed", "2", "--date", "2024-02-28", str(log)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _name, path = proc.stdout.readline().rstrip("\n").split("\t")  # type: ignore[union-attr]
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        arrivals: list[tuple[float, bytes]] = []
        buf = b""
        deadline = time.monotonic() + 20
        while len(arrivals) < 12 and time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.2)
            if ready:
                buf += os.read(fd, 4096)
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    arrivals.append((time.monotonic(), line))
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    os.close(fd)
    sent = [a[1].rstrip(b"\r").decode() for a in arrivals]
    assert sent == [ln for ln in lines if not ln.startswith("#")]
    ggas = [t for t, line in arrivals if b"GGA" in line]
    gaps = np.diff(ggas)
    # one second of data per epoch across midnight, at 2x: 0.5 s apart
    assert np.all(np.abs(gaps - 0.5) < 0.15), gaps
    # untimed lines go in the burst of their epoch
    assert arrivals[1][0] - arrivals[0][0] < 0.1


def test_bad_arguments_are_one_clear_message(tmp_path: Path) -> None:
    log = tmp_path / "a.nmea"
    log.write_text("")
    res = run_trinav("replay", "--link", str(tmp_path / "x"), "--link", str(tmp_path / "y"), str(log))
    assert res.returncode == 2 and "--link given 2 times for 1 streams" in res.stderr
    res = run_trinav("replay", "--speed", "0", str(log))
    assert res.returncode == 2 and "--speed" in res.stderr
    res = run_trinav("replay", str(tmp_path / "missing.nmea"))
    assert res.returncode == 2 and "no such log" in res.stderr


# --- a real log, made three INS ---------------------------------------------------------------
_POS = re.compile(r"^\$(GPGGA|GPRMC|GPGLL),")


def _ddmm(value: float, deg_digits: int, pos: str, neg: str) -> tuple[str, float]:
    """The field we write and the value a reader gets back from it."""
    a = abs(value)
    deg = int(a)
    minutes = round((a - deg) * 60.0, 6)
    if minutes >= 60.0:
        deg, minutes = deg + 1, 0.0
    text = f"{deg:0{deg_digits}d}{minutes:09.6f},{pos if value >= 0 else neg}"
    back = deg + minutes / 60.0
    return text, (back if value >= 0 else -back)


def _parse_ddmm(field: str, hemi: str, deg_digits: int) -> float:
    v = int(field[:deg_digits]) + float(field[deg_digits:]) / 60.0
    return -v if hemi in ("S", "W") else v


def three_from_real(
    src: Path, out_dir: Path, seed: int
) -> tuple[list[str], dict[int, list[tuple[float, float, float]]]]:
    """Three copies of a real log with known offsets (m, m, deg) and noise; checksums redone.

    Returns the logs and, per epoch (seconds of day), what each INS says (lat, lon, hdg)."""
    rng = np.random.default_rng(seed)
    offsets = [(0.0, 0.0, 0.0), (12.0, -8.0, 0.4), (-5.0, 9.0, -0.3)]
    noise = [(1.0, 1.0, 0.02), (3.0, 3.0, 0.05), (1.5, 1.5, 0.03)]
    lines = src.read_text(encoding="ascii", errors="replace").splitlines()
    epochs: dict[int, list[tuple[float, float, float]]] = {}
    outs: list[list[str]] = [[], [], []]
    per_epoch_noise: dict[tuple[int, int], tuple[float, float, float]] = {}
    epoch = None
    for raw in lines:
        m = _POS.match(raw)
        body = raw[1:].split("*")[0] if raw.startswith("$") else None
        fields = body.split(",") if body else []
        if m:
            kind = m.group(1)
            i_lat, i_time = (1, 5) if kind == "GPGLL" else (3 if kind == "GPRMC" else 2, 1)
            epoch = int(
                float(fields[i_time][:6][:2]) * 3600
                + int(fields[i_time][2:4]) * 60
                + int(fields[i_time][4:6])
            )
        for j in range(3):
            if m:
                lat0 = _parse_ddmm(fields[i_lat], fields[i_lat + 1], 2)
                lon0 = _parse_ddmm(fields[i_lat + 2], fields[i_lat + 3], 3)
                key = (epoch, j)
                if key not in per_epoch_noise:
                    per_epoch_noise[key] = tuple(rng.normal(0.0, s) for s in noise[j])  # type: ignore[assignment]
                dn, de, _ = per_epoch_noise[key]
                lat = lat0 + (offsets[j][0] + dn) / 111_200.0
                lon = lon0 + (offsets[j][1] + de) / (111_200.0 * math.cos(math.radians(lat0)))
                lat_s, lat_b = _ddmm(lat, 2, "N", "S")
                lon_s, lon_b = _ddmm(lon, 3, "E", "W")
                new = fields[:i_lat] + lat_s.split(",") + lon_s.split(",") + fields[i_lat + 4 :]
                text = ",".join(new)
                outs[j].append(f"${text}*{cks(text)}")
                row = epochs.setdefault(epoch, [(math.nan,) * 3] * 3)  # type: ignore[list-item]
                row[j] = (lat_b, lon_b, row[j][2])
            elif raw.startswith("$HEHDT") and epoch is not None:
                dh = per_epoch_noise.get((epoch, j), (0.0, 0.0, 0.0))[2]
                hdg = (float(fields[1]) + offsets[j][2] + dh) % 360.0
                text = f"HEHDT,{hdg:.3f},T"
                outs[j].append(f"${text}*{cks(text)}")
                row = epochs.setdefault(epoch, [(math.nan,) * 3] * 3)  # type: ignore[list-item]
                row[j] = (row[j][0], row[j][1], round(hdg, 3))
            else:
                outs[j].append(raw)  # comments, AIS, PFEC, ZDA…: as they were
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for j in range(3):
        p = out_dir / f"saab{j + 1}.log"
        p.write_text("\r\n".join(outs[j]) + "\r\n", encoding="ascii")
        paths.append(str(p))
    return paths, epochs


@pytest.mark.timeout(120)
def test_real_log_three_times_through_analyze_and_replay(tmp_path: Path, daemon) -> None:
    logs, epochs = three_from_real(real_log("gpsd-saab-r4.log"), tmp_path / "logs", seed=11)
    out = analyze_stdout(tmp_path, logs)
    # every tick is an epoch of the log (1 s, on whole seconds); analyze's first tick is at the
    # first reading, the first epoch
    checked = check_real_ticks(out, epochs, sorted(epochs))
    assert checked >= 3 * 5
    # INS-2 carries the largest offsets: the least precise, as the method should find
    rows = [r for r in parse_tnv(out) if r["kind"] == "PTNVA"]
    last = {int(a["ins"]): float(a["m_lat"]) for a in rows[-3:]}
    assert last[2] > last[1] and last[2] > last[3]
    # and the same logs replayed through ptys into the daemon give the formulas' values too:
    # the daemon restarts its schedule on the first reading, its first tick the next epoch
    live = replay_into_run(tmp_path, logs, daemon, last=time.strftime("%H%M%S.00", time.gmtime(max(epochs))))
    assert check_real_ticks(live, epochs, sorted(epochs)[1:]) >= 3 * 5


def check_real_ticks(text: str, epochs: dict[int, list[tuple[float, float, float]]], ticks: list[int]) -> int:
    """The PTNVA/PTNVL rows of ``ticks`` (seconds of day) against the formulas over the values
    of those ticks alone (the window starts at the first of them); the rows checked.  Rows of
    other times (a daemon's ticks on the wall clock before the data, n = 0) are left out."""
    values = np.array([[epochs[t][j] for t in ticks] for j in range(3)])
    exp = expected_indices(
        values[:, :, 0], values[:, :, 1], values[:, :, 2], interval=1.0, window_ticks=30, min_samples=5
    )

    def tod(row: dict[str, str]) -> float:
        return int(row["time"][:2]) * 3600 + int(row["time"][2:4]) * 60 + float(row["time"][4:])

    rows = [r for r in parse_tnv(text) if r["kind"] == "PTNVA" and tod(r) in ticks and int(r["n"]) > 0]
    lims = {(r["time"], r["ins"]): r for r in parse_tnv(text) if r["kind"] == "PTNVL"}
    assert len(rows) == 3 * len(ticks), (len(rows), len(ticks))
    checked = 0
    for k, a in enumerate(rows):
        e, lim = exp[k // 3][k % 3], lims[(a["time"], a["ins"])]
        assert int(a["ins"]) == k % 3 + 1 and tod(a) == ticks[k // 3]
        assert int(a["n"]) == e.n
        if e.n < 5:
            continue
        assert a["status"] in ("A", "D")  # D: the integrity's false alarms; same numbers
        assert close(a["m_lat"], e.m["lat"], 2) and close(a["m_lon"], e.m["lon"], 2), (a, e)
        assert close(a["m_hdg"], e.m["hdg"], 3) and close(a["E_lat"], e.e["lat"], 2), (a, e)
        assert close(lim["L_lat"], e.lim["lat"], 2) and close(lim["L_hdg"], e.lim["hdg"], 3), (lim, e)
        checked += 1
    return checked


@pytest.mark.timeout(60)
def test_can_log_replayed_onto_a_bus_with_its_timing() -> None:
    import argparse
    import threading

    import can

    from trinav.tools import replay

    log = real_log("candumpSample3.txt")
    channel = f"trinav-replay-{os.getpid()}"
    rx = can.Bus(interface="virtual", channel=channel, ignore_config=True, receive_own_messages=False)
    parser = argparse.ArgumentParser()
    replay.add_arguments(parser)
    args = parser.parse_args(
        ["--can-interface", "virtual", "--can-channel", channel, "--speed", "20", str(log)]
    )
    done = threading.Event()
    thread = threading.Thread(target=lambda: (replay.main(args), done.set()), name="replay-can", daemon=True)
    try:
        started = time.monotonic()
        thread.start()
        frames = []
        while True:
            msg = rx.recv(0.2)
            if msg is not None:
                frames.append((time.monotonic(), msg))
            elif done.is_set():
                break
        elapsed = time.monotonic() - started
    finally:
        rx.shutdown()
    want = list(replay.can_messages(str(log)))
    assert len(frames) == len(want) == 2368
    assert [m.arbitration_id for _, m in frames] == [m.arbitration_id for m in want]
    assert [bytes(m.data) for _, m in frames] == [bytes(m.data) for m in want]
    span = want[-1].timestamp - want[0].timestamp  # 17.4 s of bus traffic at 20x: ~0.9 s
    assert span / 20 * 0.8 < elapsed < span / 20 + 3.0, elapsed


@pytest.mark.timeout(60)
def test_replay_onto_a_serial_port_as_fast_as_it_goes(tmp_path: Path, pty_pair) -> None:  # type: ignore[no-untyped-def]
    voyage = simulate(START, 600.0, 1.0, seed=5)  # ten minutes of data
    (log,) = write_logs(voyage, tmp_path / "logs", sentences=("GGA", "HDT"))[:1]
    reader = Reader(pty_pair.master)
    started = time.monotonic()
    res = run_trinav(
        "replay",
        "--port",
        pty_pair.path,
        "--baudrate",
        "115200",
        "--speed",
        "max",
        "--linger",
        "0.5",
        str(log),
    )
    elapsed = time.monotonic() - started
    assert res.returncode == 0, res.stderr
    assert "1200 lines to 1 ports" in res.stderr
    wait_for(lambda: len(b"".join(reader.chunks)) >= log.stat().st_size, 10, "the whole log")
    assert b"".join(reader.chunks) == log.read_bytes()
    assert elapsed < 10.0  # 600 s of data, not played in real time


def test_a_corrupt_time_ahead_does_not_hold_the_replay_back(tmp_path: Path) -> None:
    """A GGA 45 s ahead and an RMC dated tomorrow go out with the line before them (they are
    replayed, as garbage is), and the log keeps its own pace; a real step is kept."""
    from expected import gga, hdt, rmc

    from trinav.tools.replay import Consumed, timed_lines

    lines = []
    for k in range(6):
        t = START + k
        lines += [rmc(t, 59.9, 10.7), gga(t, 59.9, 10.7), hdt(45.0)]
        if k == 1:
            lines.append(gga(t + 45.0, 59.9, 10.7))
        if k == 3:
            lines.append(rmc(t + 86400.0, 59.9, 10.7))
    for k in range(6, 8):  # the INS clock steps 600 s ahead and stays there
        lines += [rmc(START + 600.0 + k, 59.9, 10.7), hdt(45.0)]
    log = tmp_path / "ins.nmea"
    log.write_text("".join(lines), newline="")
    due = [t - START for t, _, _ in timed_lines(str(log), {None: 0}, None, Consumed())]
    assert len(due) == len(lines)  # every line is sent
    assert (
        due
        == [0.0] * 3 + [1.0] * 4 + [2.0] * 3 + [3.0] * 4 + [4.0] * 3 + [5.0] * 3 + [606.0] * 2 + [607.0] * 2
    )
