"""`trinav report` as a black box on a simulated voyage with a reference track: the table's
cells are the formulas over the simulator's known errors and values, the figures and the
page are there; and the progress bar stays off stderr when it is not a terminal."""

from __future__ import annotations

import calendar
import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trinav, write_config
from expected import parse_tnv, radii, wrap180

from trinav.progress import Progress
from trinav.simulator import simulate, write_logs

START = float(calendar.timegm((2024, 3, 1, 0, 0, 0)))
RATE = 1.0 / 30.0  # an epoch every 30 s keeps two days of logs small
INTERVAL = 60.0
DOF = 1.45


def config(tmp: Path) -> str:
    ins = "".join(f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3))
    return write_config(
        tmp / "trinav.toml",
        f"[sampling]\ninterval = {INTERVAL}\nwindow = 21600\nmax_age = 2.0\nmin_samples = 10\n" + ins,
    )


@pytest.fixture(scope="module")
def voyage_logs(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    tmp = tmp_path_factory.mktemp("voyage")
    voyage = simulate(START, 2 * 86400.0, RATE, seed=21)
    paths = [str(p) for p in write_logs(voyage, tmp / "logs", reference=True)]
    return tmp, voyage, paths[:3], paths[3]


def read_table(path: Path) -> dict[tuple[str, str, str], dict[str, str]]:
    with path.open(encoding="utf-8") as fh:
        return {(r["period"], r["ins"], r["channel"]): r for r in csv.DictReader(fh)}


def rms(x: np.ndarray) -> float:
    return math.sqrt(float(np.sum(x * x)) / (x.size - DOF))


def kurt(x: np.ndarray) -> float:
    return x.size * float(np.sum(x**4)) / float(np.sum(x * x)) ** 2 - 3.0


@pytest.mark.timeout(180)
def test_report_cells_are_the_formulas_over_the_known_errors(voyage_logs) -> None:  # type: ignore[no-untyped-def]
    tmp, voyage, logs, reference = voyage_logs
    out = tmp / "report"
    res = run_trinav("report", "--config", config(tmp), "--reference", reference, "--out", str(out), *logs)
    assert res.returncode == 0, res.stderr
    assert "\r" not in res.stderr  # stderr is a pipe: no progress bar
    rows = read_table(out / "table.csv")
    assert {p for p, _, _ in rows} == {"2024-03-01", "2024-03-02", "weighted average"}

    # the ticks of day 1: the first multiple of the interval after the first epoch, to midnight
    ticks = np.arange(START + INTERVAL, START + 86400.0, INTERVAL)
    idx = np.rint((ticks - START) * RATE).astype(int)
    assert np.allclose(voyage.t[idx], ticks)
    j = 1  # INS-2, the least precise, the seed's table
    lat = voyage.lat[:, idx]
    lat_mean = lat.mean(axis=0)
    m_r = np.array([radii(x)[0] for x in lat_mean])
    n_r = np.array([radii(x)[1] for x in lat_mean])
    u_lat = np.radians(lat[j] - lat_mean) * m_r
    dlon = wrap180(voyage.lon[:, idx] - voyage.lon[0, idx])
    u_lon = np.radians(dlon[j] - dlon.mean(axis=0)) * n_r * np.cos(np.radians(lat_mean))
    x_lat = voyage.err_north_m[j, idx]
    x_lon = voyage.err_east_m[j, idx]
    for channel, u, x, k in (("lat", u_lat, x_lat, 1.32), ("lon", u_lon, x_lon, 1.49)):
        cell = rows[("2024-03-01", "INS-2", channel)]
        assert int(cell["n"]) == ticks.size
        # positions are written with 1e-6 minutes (2 mm): the table may differ by that much
        assert float(cell["m_x"]) == pytest.approx(rms(x), rel=1e-4, abs=5e-3), channel
        assert float(cell["m_u"]) == pytest.approx(rms(u), rel=1e-4, abs=5e-3), channel
        assert float(cell["k_star"]) == pytest.approx(rms(x) / rms(u), rel=1e-3)
        assert float(cell["e_x"]) == pytest.approx(kurt(x), abs=2e-3)
        assert float(cell["e_u"]) == pytest.approx(kurt(u), abs=2e-3)
        assert cell["k_mark"] == ("+" if rms(x) / rms(u) <= k else "−")
        e_u, e_x = round(kurt(u), 1), round(kurt(x), 1)
        assert cell["e_mark"] == ("=" if e_u == e_x else "<" if e_u < e_x else ">")

    # the last row: quadratic mean of the days' RMSEs weighted by n, k* their ratio
    days = [rows[(d, "INS-2", "lat")] for d in ("2024-03-01", "2024-03-02")]
    avg = rows[("weighted average", "INS-2", "lat")]
    n = [int(d["n"]) for d in days]
    for key in ("m_x", "m_u"):
        want = math.sqrt(sum(w * float(d[key]) ** 2 for w, d in zip(n, days, strict=True)) / sum(n))
        assert float(avg[key]) == pytest.approx(want, rel=1e-5)
    assert float(avg["k_star"]) == pytest.approx(float(avg["m_x"]) / float(avg["m_u"]), rel=1e-5)

    # exceeded: |known error| > the limiting error analyze emits, over the ticks with status A
    res = run_trinav("analyze", "--config", config(tmp), "--stdout", *logs)
    assert res.returncode == 0, res.stderr
    lims = [r for r in parse_tnv(res.stdout) if r["kind"] == "PTNVL" and r["ins"] == "2"]
    day1 = [r for r in lims[: ticks.size] if r["status"] == "A"]
    assert len(lims) >= ticks.size
    status_a = [i for i, r in enumerate(lims[: ticks.size]) if r["status"] == "A"]
    over = sum(abs(x_lat[i]) > float(lims[i]["L_lat"]) for i in status_a)
    cell = rows[("2024-03-01", "INS-2", "lat")]
    assert int(cell["checked"]) == len(day1)
    assert float(cell["exceeded"]) == pytest.approx(over / len(day1), abs=1.5 / len(day1))

    # the page ties the table and the figures together; the figures are PNGs
    page = (out / "report.md").read_text(encoding="utf-8")
    assert "## INS-2, latitude" in page and "weighted average" in page
    for name in ("figure1_INS-2_lat.png", "indices_INS-2_lat.png", "figure1_INS-1_hdg.png"):
        assert f"]({name})" in page
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.timeout(180)
def test_report_without_reference_and_per_window(voyage_logs) -> None:  # type: ignore[no-untyped-def]
    tmp, _voyage, logs, _reference = voyage_logs
    out = tmp / "no-ref"
    res = run_trinav(
        "report", "--config", config(tmp), "--window", "43200", "--no-figures", "--out", str(out), *logs
    )
    assert res.returncode == 0, res.stderr
    rows = read_table(out / "table.csv")
    periods = sorted({p for p, _, _ in rows} - {"weighted average"})
    assert periods == ["2024-03-01 00:00", "2024-03-01 12:00", "2024-03-02 00:00", "2024-03-02 12:00"]
    for (_, _, _), r in rows.items():
        assert r["m_x"] == "" and r["k_mark"] == "" and float(r["m_u"]) > 0
    assert not list(out.glob("*.png"))


def test_report_bad_arguments(tmp_path: Path) -> None:
    res = run_trinav(
        "report", "--config", config(tmp_path), "--out", str(tmp_path / "o"), str(tmp_path / "x.nmea")
    )
    assert res.returncode == 2 and "no such log" in res.stderr


def test_progress_bar_only_on_a_terminal_after_the_delay() -> None:
    quiet = io.StringIO()
    with Progress(100, "report", stream=quiet) as bar:  # StringIO is no terminal
        bar.update(50)
    assert quiet.getvalue() == ""

    now = [0.0]
    shown = io.StringIO()
    bar = Progress(100, "report", stream=shown, enabled=True, clock=lambda: now[0])
    bar.update(10)
    assert shown.getvalue() == ""  # a quick command prints nothing extra
    now[0] = 2.5
    bar.update(50)
    assert "\rreport [" in shown.getvalue() and " 50.0%" in shown.getvalue()
    bar.close()
    assert shown.getvalue().endswith("\r\x1b[K")  # erased at the end


@pytest.mark.timeout(120)
def test_report_on_a_real_log_made_three_ins_against_the_original(tmp_path: Path) -> None:
    from conftest import real_log
    from test_replay import three_from_real

    src = real_log("gpsd-saab-r4.log")
    logs, epochs = three_from_real(src, tmp_path / "logs", seed=11)
    ins = "".join(f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3))
    cfg = write_config(
        tmp_path / "t.toml", "[sampling]\ninterval = 1\nwindow = 60\nmax_age = 0.5\nmin_samples = 5\n" + ins
    )
    out = tmp_path / "report"
    res = run_trinav(
        "report", "--config", cfg, "--reference", str(src), "--out", str(out), "--no-figures", *logs
    )
    assert res.returncode == 0, res.stderr
    rows = read_table(out / "table.csv")
    # the reference: the original log's GGA position at each epoch (the copies add offset + noise)
    original: dict[int, tuple[float, float]] = {}
    for line in src.read_text(errors="replace").splitlines():
        if line.startswith("$GPGGA"):
            f = line.split(",")
            tod = int(f[1][:2]) * 3600 + int(f[1][2:4]) * 60 + int(f[1][4:6])
            lat = int(f[2][:2]) + float(f[2][2:]) / 60.0
            lon = -(int(f[4][:3]) + float(f[4][3:]) / 60.0)
            original[tod] = (lat, lon)
    ticks = sorted(epochs)[1:]  # the first tick is the second epoch
    x = np.array([math.radians(epochs[t][1][0] - original[t][0]) * radii(original[t][0])[0] for t in ticks])
    cell = rows[("2011-06-01", "INS-2", "lat")]
    assert int(cell["n"]) == len(ticks)
    assert float(cell["m_x"]) == pytest.approx(rms(x), rel=1e-6, abs=1e-6)
    assert 9.0 < float(cell["m_x"]) < 16.0  # the 12 m offset north, plus 3 m of noise
    assert float(cell["e_x"]) == pytest.approx(kurt(x), abs=1e-6)
