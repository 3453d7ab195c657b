"""`trinav run` as a black box: three INS on ptys, the ECDIS on a fourth; every emitted
tick is checked against the formulas computed here from what the test wrote."""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PtyPair, Reader, ins_block, wait_for, write_config
from expected import check_tnv_ticks, gga, hdt, rmc, shows_tick, written

STEP = 0.25  # s between INS epochs (exact in binary, so tick times coincide with epochs)


def feed(pairs: list[PtyPair], seconds: float, seed: int, silent: int | None = None, garbage: bool = False):
    """Write RMC+GGA+HDT for three INS in real time; return {epoch time: (lat, lon, hdg) per INS}."""
    rng = np.random.default_rng(seed)
    t0 = math.ceil(time.time() / STEP) * STEP + STEP
    written_values: dict[float, list[tuple[float, float, float]]] = {}
    k = 0
    while t0 + k * STEP < t0 + seconds:
        t = t0 + k * STEP
        delay = t - time.time()
        if delay > 0:
            time.sleep(delay)
        row = []
        for j, pair in enumerate(pairs):
            lat = 59.9 + k * 1e-6 + rng.normal(0, 4.0 * (j + 1)) / 111_000
            lon = 10.7 + k * 1e-6 + rng.normal(0, 3.0 * (j + 1)) / 55_000
            hdg = (45.0 + rng.normal(0, 0.05 * (j + 1))) % 360
            row.append((*written(lat, lon), round(hdg, 3)))
            if j == silent:
                continue
            text = rmc(t, lat, lon) + gga(t, lat, lon) + hdt(hdg)
            if garbage:
                text = "$INGGA,garbage*11\r\n\x00\xff" + text[:20] + "\r\n" + text
            pair.write(text)
        written_values[t] = row
        k += 1
    return written_values


def run_config(tmp: Path, ports: list[str], out_port: str, window: float = 10.0) -> str:
    return write_config(
        tmp / "trinav.toml",
        f"[sampling]\ninterval = 0.5\nwindow = {window}\nmax_age = 0.3\nmin_samples = 5\n"
        + ins_block(ports)
        + f'[[output]]\ndriver = "serial"\nport = "{out_port}"\nbaudrate = 115200\n',
    )


def last_tick(values: dict[float, list[tuple[float, float, float]]]) -> float:
    """The last tick (0.5 s) at or before the last epoch fed: it resolves once max_age has
    passed without a reading after it, so its output says the daemon is done with the feed."""
    return math.floor(max(values) / 0.5) * 0.5


def check_ticks(text: str, values: dict[float, list[tuple[float, float, float]]], window_ticks: int) -> int:
    return check_tnv_ticks(text, values, interval=0.5, window_ticks=window_ticks, min_samples=5)


@pytest.mark.timeout(90)
def test_run_emits_formulas_live(tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, daemon) -> None:
    reader = Reader(pty_pair.master)
    proc = daemon(run_config(tmp_path, [p.path for p in three_ins], pty_pair.path))
    proc.wait_ready()  # the daemon has opened its ports
    values = feed(three_ins, 10.0, seed=5)
    wait_for(lambda: shows_tick(reader.text(), last_tick(values)), 30, "the last tick fed")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0, proc.stderr.read()
    text = reader.text()
    # 10 s at 0.5 s: ~20 ticks x 3 INS; a tick lost or mis-sampled fails n or the values
    assert check_ticks(text, values, window_ticks=20) >= 3 * 12
    for line in text.splitlines():
        assert len(line) + 1 <= 82 and line.startswith("$PTNV")


@pytest.mark.timeout(90)
def test_run_with_garbage_on_the_lines(
    tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, daemon
) -> None:
    reader = Reader(pty_pair.master)
    proc = daemon(run_config(tmp_path, [p.path for p in three_ins], pty_pair.path))
    proc.wait_ready()
    values = feed(three_ins, 8.0, seed=6, garbage=True)
    wait_for(lambda: shows_tick(reader.text(), last_tick(values)), 30, "the last tick fed")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    assert check_ticks(reader.text(), values, window_ticks=20) >= 3 * 8


@pytest.mark.timeout(30)
def test_sigint_stops_cleanly(tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, daemon) -> None:
    proc = daemon(run_config(tmp_path, [p.path for p in three_ins], pty_pair.path))
    proc.wait_ready()
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=10) == 0
