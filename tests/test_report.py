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

from trinav.config import Config, parse
from trinav.tools.progress import Progress
from trinav.tools.simulator import simulate, write_logs

START = float(calendar.timegm((2024, 3, 1, 0, 0, 0)))
# the voyage starts between two ticks: the first tick is the next minute whether or not the
# schedule starts on a first reading that falls on a tick (analyze and report alike)
VOYAGE_START = START + 30.0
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
    voyage = simulate(VOYAGE_START, 2 * 86400.0 - 30.0, RATE, seed=21)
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
    assert {p for p, _, _ in rows} == {"2024-03-01", "2024-03-02", "weighted average", "equal-weight mean"}

    # the ticks of day 1: the first multiple of the interval after the first epoch, to midnight
    ticks = np.arange(START + INTERVAL, START + 86400.0, INTERVAL)
    idx = np.rint((ticks - VOYAGE_START) * RATE).astype(int)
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
    for name in (
        "figure1_INS-2_lat.png",
        "indices_INS-2_lat.png",
        "figure1_INS-1_hdg.png",
        "figure1_INS-2_lat_2024-03-02.png",
    ):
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
    periods = sorted({p for p, _, _ in rows} - {"weighted average", "equal-weight mean"})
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
    ticks = sorted(epochs)  # report's first tick samples the first epoch (on a whole second)
    x = np.array([math.radians(epochs[t][1][0] - original[t][0]) * radii(original[t][0])[0] for t in ticks])
    cell = rows[("2011-06-01", "INS-2", "lat")]
    assert int(cell["n"]) == len(ticks)
    assert float(cell["m_x"]) == pytest.approx(rms(x), rel=1e-6, abs=1e-6)
    assert 9.0 < float(cell["m_x"]) < 16.0  # the 12 m offset north, plus 3 m of noise
    assert float(cell["e_x"]) == pytest.approx(kurt(x), abs=1e-6)


# --- the paper's view: eight days from 25 October, hourly ticks -----------------------------------
PAPER_START = float(calendar.timegm((2026, 10, 25, 0, 0, 0)))
PAPER_DAYS = [f"2026-10-{d}" for d in range(25, 32)] + ["2026-11-01"]
HOURLY = "[sampling]\ninterval = 3600\nwindow = 86400\nmax_age = 2.0\nmin_samples = 10\n" + "".join(
    f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3)
)


def hourly_config() -> Config:
    import tomllib

    return parse(tomllib.loads(HOURLY))


@pytest.fixture(scope="module")
def paper_voyage(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """The paper's eight days (25.10 to 01.11) at a reading every 5 min, hourly ticks; the
    report drawn for two of the days."""
    tmp = tmp_path_factory.mktemp("paper")
    voyage = simulate(PAPER_START, 8 * 86400.0, 1.0 / 300.0, seed=5)
    paths = [str(p) for p in write_logs(voyage, tmp / "logs", reference=True)]
    cfg = write_config(tmp / "hourly.toml", HOURLY)
    out = tmp / "report"
    res = run_trinav(
        "report", "--config", cfg, "--reference", paths[3], "--out", str(out),
        "--day", "2026-10-25", "--day", "2026-10-29", *paths[:3], timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return out, cfg


@pytest.mark.timeout(660)
def test_paper_voyage_has_a_row_a_day_and_the_chosen_days_figures(paper_voyage) -> None:  # type: ignore[no-untyped-def]
    out, _cfg = paper_voyage
    rows = read_table(out / "table.csv")
    for ins in ("INS-1", "INS-2", "INS-3"):
        for channel in ("lat", "lon", "hdg"):
            days = [p for p, i, c in rows if i == ins and c == channel and p[0].isdigit()]
            assert days == PAPER_DAYS
            # every day's 24 hourly ticks, the first day's first tick on its first reading
            assert all(int(rows[(d, ins, channel)]["n"]) == 24 for d in days)
            assert int(rows[("weighted average", ins, channel)]["n"]) == 8 * 24
    for channel in ("lat", "lon", "hdg"):
        assert (out / f"figure1_INS-2_{channel}.png").is_file()  # the whole voyage
        assert (out / f"indices_INS-2_{channel}.png").is_file()
        drawn = sorted(p.name for p in out.glob(f"figure1_INS-2_{channel}_*.png"))
        assert drawn == [f"figure1_INS-2_{channel}_2026-10-25.png", f"figure1_INS-2_{channel}_2026-10-29.png"]
    # 150 dpi, 10 in wide
    from PIL import Image

    with Image.open(out / "indices_INS-2_lat.png") as image:
        assert image.size[0] == 1500
        assert round(image.info["dpi"][0]) == 150
    page = (out / "report.md").read_text(encoding="utf-8")
    assert "Figure 1 drawn every 300 s (the readings' own period)" in page
    assert "should be about 1 − P = 0.05 or a little less" in page and "0.965–0.983" in page
    assert "weights each period by its n" in page
    assert "Left out" not in page  # no short period here


def test_a_period_shorter_than_min_samples_is_neither_a_row_nor_averaged() -> None:
    """Hand-made ticks: day 1 holds 24 ticks, day 2 one (after midnight), which would give
    E = −2.0 exactly and pull the averages."""
    from trinav.tools.report.voyage import Ticks, table

    config = hourly_config()
    t = PAPER_START + 3600.0 * np.arange(25)
    rng = np.random.default_rng(3)
    u = rng.normal(0.0, 1.0, (3, 3, t.size))
    x = 1.3 * u + rng.normal(0.0, 0.3, u.shape)
    nan = np.full(u.shape, np.nan)
    ticks = Ticks(("INS-1", "INS-2", "INS-3"), t, u, x, nan, nan, True, {})
    dropped: list = []  # type: ignore[type-arg]
    rows = table(ticks, config, 86400.0, dropped)
    assert {r.period for r in rows} == {"2026-10-25", "weighted average", "equal-weight mean"}
    assert {(d.period, d.n) for d in dropped} == {("2026-10-26", 1)}
    assert len(dropped) == 9  # every INS and channel
    day = next(r for r in rows if r.period == "2026-10-25" and r.ins == "INS-2" and r.channel == "lat")
    avg = next(r for r in rows if r.period == "weighted average" and r.ins == "INS-2" and r.channel == "lat")
    assert day.n == avg.n == 24
    want = math.sqrt(float(np.sum(u[1, 0, :24] ** 2)) / (24 - DOF))
    assert day.m_u == pytest.approx(want, rel=1e-12)
    assert (avg.m_u, avg.m_x, avg.e_u, avg.e_x) == (day.m_u, day.m_x, day.e_u, day.e_x)


def test_the_two_summary_rows_over_hand_numbers_and_the_papers_days() -> None:
    from trinav.tools.report.voyage import Row, equal_weight, summaries_differ, weighted

    def row(n: int, m_x: float, m_u: float, e: float) -> Row:
        return Row("d", 0.0, "INS-2", "lat", n, m_x, m_u, m_x / m_u, "", e, e, "", 0, math.nan)

    two = [row(24, 0.1, 0.1, 1.0), row(12, 0.2, 0.2, -1.0)]
    w, e = weighted(two, 1.32), equal_weight(two, 1.32)
    assert w.m_u == pytest.approx(math.sqrt((24 * 0.01 + 12 * 0.04) / 36))  # 0.141421
    assert e.m_u == pytest.approx(math.sqrt((0.01 + 0.04) / 2))  # 0.158114
    assert w.e_u == pytest.approx((24 - 12) / 36) and e.e_u == pytest.approx(0.0)
    assert summaries_differ(w, e, 2)
    # the paper's printed latitude column (errors, deviations), hourly days of equal n: either
    # weighting gives .120/.092, not the printed .124/.096
    err = [0.08, 0.21, 0.03, 0.06, 0.10, 0.15, 0.14, 0.09]
    dev = [0.06, 0.16, 0.02, 0.05, 0.08, 0.11, 0.11, 0.07]
    days = [row(24, a, b, 0.0) for a, b in zip(err, dev, strict=True)]
    w, e = weighted(days, 1.32), equal_weight(days, 1.32)
    assert f"{e.m_x:.3f}/{e.m_u:.3f}" == f"{w.m_x:.3f}/{w.m_u:.3f}" == "0.120/0.092"
    assert not summaries_differ(w, e, 2)


@pytest.mark.timeout(180)
def test_a_trailing_tick_after_midnight_leaves_no_row(tmp_path: Path) -> None:
    voyage = simulate(PAPER_START, 86400.0 + 180.0, 1.0 / 60.0, seed=9)  # to 00:03 of the 26th
    paths = [str(p) for p in write_logs(voyage, tmp_path / "logs", reference=True)]
    cfg = write_config(tmp_path / "hourly.toml", HOURLY)
    out = tmp_path / "report"
    res = run_trinav(
        "report", "--config", cfg, "--reference", paths[3], "--out", str(out), "--no-figures", *paths[:3]
    )
    assert res.returncode == 0, res.stderr
    rows = read_table(out / "table.csv")
    assert {p for p, _, _ in rows} == {"2026-10-25", "weighted average", "equal-weight mean"}
    for (period, ins, channel), r in rows.items():
        assert float(r["e_u"]) != -2.0 and float(r["e_x"]) != -2.0
        day = rows[("2026-10-25", ins, channel)]
        for key in ("n", "m_x", "m_u", "e_x", "e_u"):
            assert r[key] == day[key], (period, key)
    page = (out / "report.md").read_text(encoding="utf-8")
    left_out = "Left out of the table and the averages (fewer than min_samples = 10 ticks)"
    assert f"{left_out}: 2026-10-26 (n = 1)." in page


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "the log is empty"),
        (b"garbage\r\n$GPXXX,1,2*00\r\nmore garbage\r\n", "no tick to report on: no timed position sentence"),
    ],
)
def test_no_input_gives_one_line_and_status_2(tmp_path: Path, content: bytes, message: str) -> None:
    logs = []
    for j in (1, 2, 3):
        (tmp_path / f"ins{j}.nmea").write_bytes(content)
        logs.append(str(tmp_path / f"ins{j}.nmea"))
    out = tmp_path / "report"
    cfg = write_config(tmp_path / "h.toml", HOURLY)
    res = run_trinav("report", "--config", cfg, "--out", str(out), *logs)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert not (out / "table.csv").exists()


@pytest.mark.timeout(120)
def test_the_trace_is_at_the_readings_period_and_is_the_known_errors(tmp_path: Path) -> None:
    """Figure 1's data: every reading (60 s), not only the hourly ticks; the error is the
    simulator's known error, the deviation the INS minus the mean of the three."""
    from trinav.tools.report.voyage import collect

    voyage = simulate(PAPER_START, 6 * 3600.0, 1.0 / 60.0, seed=4)
    paths = [str(p) for p in write_logs(voyage, tmp_path / "logs", reference=True)]
    ticks = collect(hourly_config(), paths[:3], paths[3])
    trace = ticks.trace
    assert trace is not None and trace.interval == 60.0
    assert ticks.tick.size == 6  # 00:00 to 05:00
    assert np.array_equal(trace.time, voyage.t)  # every reading, the last one included
    known = np.stack([voyage.err_north_m, voyage.err_east_m], axis=1)  # (ins, 2, n)
    assert np.nanmax(np.abs(trace.error[:, :2] - known)) < 5e-3  # positions carry 2 mm
    hdg = (voyage.err_hdg_deg + 180.0) % 360.0 - 180.0
    assert np.nanmax(np.abs(trace.error[:, 2] - hdg)) < 1.5e-3  # headings carry 0.001°
    dev_n = voyage.err_north_m - voyage.err_north_m.mean(axis=0)
    assert np.nanmax(np.abs(trace.deviation[:, 0] - dev_n)) < 0.05  # the mean INS's radius, not the true one
    # at the ticks the trace is what the table uses
    at = np.searchsorted(trace.time, ticks.tick)
    assert np.allclose(trace.deviation[:, :, at], ticks.deviation, atol=1e-9, equal_nan=True)


# --- the HTML page in a real browser ----------------------------------------------------------------
def chromium() -> str:
    import shutil

    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no chromium on PATH (Debian: apt-get install chromium): the HTML page is not rendered")


@pytest.mark.timeout(300)
@pytest.mark.parametrize("fmt", ["png", "svg"])
def test_html_report_renders_in_headless_chromium(tmp_path: Path, fmt: str) -> None:
    import re
    import subprocess

    from PIL import Image

    browser = chromium()
    voyage = simulate(PAPER_START, 86400.0, 1.0 / 120.0, seed=8)
    paths = [str(p) for p in write_logs(voyage, tmp_path / "logs", reference=True)]
    cfg = write_config(tmp_path / "hourly.toml", HOURLY)
    out = tmp_path / "report"
    res = run_trinav(
        "report", "--config", cfg, "--reference", paths[3], "--out", str(out), "--format", fmt, *paths[:3],
        timeout=240,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    html = (out / "report.html").read_text(encoding="utf-8")
    # one self-contained file: the figures inside, nothing fetched, the config and command shown
    assert not re.search(r"<(script|link|iframe)\b", html)
    sources = re.findall(r'<img[^>]* src="([^"]*)"', html)
    if fmt == "png":
        assert len(sources) == 9 * 3 and all(s.startswith("data:image/png;base64,") for s in sources)
    else:
        assert not sources and html.count("<svg") == 9 * 3
    assert "[sampling]" in html and "trinav report --config" in html
    assert "<td>weighted average</td>" in html and "<em>exceeded</em>" in html

    shot = tmp_path / "shot.png"
    done = subprocess.run(
        [
            browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1280,3000",
            f"--screenshot={shot}", (out / "report.html").as_uri(),
        ],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    with Image.open(shot) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=np.int32)
    assert pixels.shape == (3000, 1280, 3)
    flat = pixels.reshape(-1, 3)
    assert np.mean(np.any(flat < 235, axis=1)) > 0.05  # text, table, figures: not a blank page
    colours = np.unique(flat[:, 0] * 65536 + flat[:, 1] * 256 + flat[:, 2]).size
    assert colours > 1000  # antialiased text alone gives ~600
    # the figures' own colours, which nothing else on the page has: L red, m blue
    red = (flat[:, 0] > 170) & (flat[:, 1] < 90) & (flat[:, 2] < 90)
    blue = (flat[:, 0] < 90) & (flat[:, 1] > 90) & (flat[:, 1] < 150) & (flat[:, 2] > 150)
    assert red.sum() > 300 and blue.sum() > 300, (red.sum(), blue.sum())
