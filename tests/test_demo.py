"""`trinav demo` as a subprocess, bounded by --ticks: the table a person reads (three INS,
numbers with their units, warm from the first tick), --nmea's sentences, the cold start's
countdown, and the redraw on a terminal."""

from __future__ import annotations

import calendar
import itertools
import os
import pty
import re
import subprocess
import time
from pathlib import Path

import pytest
from conftest import Reader, run_trinav, trinav_cmd
from expected import cks

WINDOW_TICKS = 300  # the demo's window: warm means full from the first tick
NUMBER = r"(\d+\.\d+)"
ROW = re.compile(
    rf"^(SIM-[123])\s+([APDV])\s+(\d+)\s+{NUMBER} m\s+{NUMBER} m\s+{NUMBER}°"
    rf"\s+{NUMBER} m\s+{NUMBER} m\s+{NUMBER}°$"
)
FUSED = re.compile(
    r"^fused\s+(\d\d):(\d\d):(\d\d)Z (\d\d)°(\d\d\.\d{4})'([NS]) (\d{3})°(\d\d\.\d{4})'([EW])"
    r"\s+hdg (\d+\.\d{3})°\s+INS ([1-3,]+)$"
)
SIGMA = re.compile(r"^\s+σ north (\d+\.\d\d) m, east (\d+\.\d\d) m$")


def demo(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path)}  # the demo's status file goes there
    res = run_trinav("demo", "--seed", "1", *args, timeout=90, env=env)
    assert res.returncode == 0, res.stderr
    return res


def blocks(stdout: str) -> list[list[str]]:
    return [b.splitlines() for b in stdout.strip("\n").split("\n\n")]


@pytest.mark.timeout(120)
def test_the_table_shows_three_ins_with_units_and_numbers_warm_from_the_first_tick(tmp_path: Path) -> None:
    res = demo(tmp_path, "--ticks", "3")
    assert "\x1b[" not in res.stdout  # not a terminal: one block per tick, no redraw
    shown = blocks(res.stdout)
    assert len(shown) == 3
    ticks = []
    for block in shown:
        head = re.match(r"^trinav demo  tick (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d)Z", block[0])
        assert head, block[0]
        ticks.append(calendar.timegm(time.strptime(head.group(1), "%Y-%m-%d %H:%M:%S")))
        assert block[1].split() == [
            "INS",
            "st",
            "n",
            "m",
            "lat",
            "m",
            "lon",
            "m",
            "hdg",
            "L",
            "lat",
            "L",
            "lon",
            "L",
            "hdg",
        ]
        rows = [ROW.match(line) for line in block[2:5]]
        assert all(rows), block[2:5]
        by_name = {m.group(1): m for m in rows if m}
        assert sorted(by_name) == ["SIM-1", "SIM-2", "SIM-3"]
        for m in by_name.values():
            assert m.group(2) in ("A", "P", "D")  # numbers shown
            assert int(m.group(3)) == WINDOW_TICKS  # the history filled the window
            m_lat, m_lon, m_hdg, l_lat, l_lon, l_hdg = (float(m.group(k)) for k in range(4, 10))
            assert 0 < m_lat < l_lat and 0 < m_lon < l_lon and 0 < m_hdg < l_hdg < 5.0
        # INS-2 is the least precise of the simulator's three (1.8 times INS-1, INS-3 1.1 times)
        assert float(by_name["SIM-2"].group(4)) > max(float(by_name[n].group(4)) for n in ("SIM-1", "SIM-3"))
        fused = FUSED.match(block[5])
        assert fused, block[5]
        lat = int(fused.group(4)) + float(fused.group(5)) / 60
        lon = int(fused.group(7)) + float(fused.group(8)) / 60
        assert 57.0 < lat < 58.1 and 7.0 < lon < 9.6  # the voyage bound WSW from 58° N 9.5° E
        assert fused.group(11) == "1,2,3"
        sigma = SIGMA.match(block[6])
        assert sigma and all(float(x) > 0 for x in sigma.groups()), block[6]
        assert block[7].startswith("alerts  ")
        assert "L limiting error at P = 0.95" in block[-1]
        assert max(len(line) for line in block) <= 80  # an 80-column terminal shows it unwrapped
    assert [b - a for a, b in itertools.pairwise(ticks)] == [60, 60]  # a tick a minute of voyage


@pytest.mark.timeout(120)
def test_nmea_gives_valid_checksummed_sentences_warm_from_the_first_tick(tmp_path: Path) -> None:
    res = demo(tmp_path, "--nmea", "--ticks", "2")
    lines = res.stdout.splitlines()
    assert len(lines) == 2 * 3 * 3  # PTNVA, PTNVL, PTNVP per INS per tick
    for line in lines:
        body, _, given = line.removeprefix("$").rpartition("*")
        assert line.startswith("$") and given == cks(body), line
    tnva = [line.split("*")[0].split(",") for line in lines if line.startswith("$PTNVA")]
    assert [f[2] for f in tnva] == ["1", "2", "3"] * 2
    for f in tnva:
        assert int(f[3]) == WINDOW_TICKS and f[-1] in ("A", "P", "D")
        assert all(float(x) > 0 for x in f[4:7])  # m lat, lon (m), hdg (°)


@pytest.mark.timeout(120)
def test_a_cold_start_says_how_long_until_the_indices(tmp_path: Path) -> None:
    res = demo(tmp_path, "--cold", "--ticks", "2")
    assert "cold start: the first indices in about 10 s" in res.stderr
    for k, block in enumerate(blocks(res.stdout)):
        rows = [line for line in block if line.startswith("SIM-")]
        assert len(rows) == 3
        for row in rows:
            fields = row.split()
            n = int(fields[2])
            assert fields[1] == "V" and n == k + 1, row
            assert row.endswith(f"warming up: indices in {10 - n} ticks (~{10 - n} s)"), row


@pytest.mark.timeout(120)
def test_on_a_terminal_the_table_is_redrawn_in_place(tmp_path: Path) -> None:
    master, slave = pty.openpty()
    env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path)}
    reader = Reader(master)
    try:
        proc = subprocess.Popen(
            trinav_cmd("demo", "--seed", "1", "--ticks", "2"),
            stdin=subprocess.DEVNULL,
            stdout=slave,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        os.close(slave)
        assert proc.wait(timeout=90) == 0
        reader._thread.join(timeout=30)  # it ends when the last slave descriptor is gone
    finally:
        os.close(master)
    text = reader.text()
    assert text.count("\x1b[H\x1b[J") == 2 and text.startswith("\x1b[H\x1b[J"), text[:80]
    assert text.count("SIM-1 ") == text.count("SIM-2 ") == text.count("SIM-3 ") == 2


@pytest.mark.timeout(120)
def test_a_fault_shows_as_a_mark_and_an_alert_on_its_ins(tmp_path: Path) -> None:
    """3 km north on INS-2 from 2 min of voyage after the start: before it every INS is A and no
    alert is active; by the ninth tick INS-2 is V and its alert ALR 012 active, the others not."""
    res = demo(tmp_path, "--ticks", "9", "--fault", "step:2:3000:2min")
    shown = blocks(res.stdout)
    assert len(shown) == 9
    status = [{row.split()[0]: row.split()[1] for row in b if row.startswith("SIM-")} for b in shown]
    alerts = ["\n".join(line for line in b if line.startswith(("alerts", "        ALR"))) for b in shown]
    first = shown[0][0]
    assert status[0] == {"SIM-1": "A", "SIM-2": "A", "SIM-3": "A"} and alerts[0] == "alerts  none", first
    assert status[-1]["SIM-2"] == "V" and "ALR 012 warning: INS 2 invalid" in alerts[-1], shown[-1]
    assert all(s["SIM-1"] in ("A", "P") and s["SIM-3"] in ("A", "P") for s in status)
    marked = [k for k, s in enumerate(status) if s["SIM-2"] != "A"]
    assert marked == list(range(marked[0], 9)) and status[marked[0]]["SIM-2"] == "D"  # D, then V


def test_a_bad_option_is_one_line_and_exit_status_2() -> None:
    for args in (["--ticks", "0"], ["--speed", "fast"], ["--interval", "-1"], ["--fault", "step:4:10"]):
        res = run_trinav("demo", *args)
        assert res.returncode == 2 and len(res.stderr.splitlines()) == 1, res.stderr
        assert res.stderr.startswith("trinav demo: ")
