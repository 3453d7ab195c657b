"""`trinav analyze` over three logs the test writes: every tick's indices equal the issue's
formulas computed here from what was written."""

from __future__ import annotations

import calendar
import math
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trinav
from expected import close, expected_indices, gga, hdt, parse_tnv, rmc, written

BASE = float(calendar.timegm((2026, 12, 13, 10, 0, 0)))


def make_track(n: int, seed: int, sigma_m=(3.0, 6.0, 4.0), lon0: float = 10.7):
    rng = np.random.default_rng(seed)
    t = BASE + np.arange(n, dtype=float)
    true_lat = 59.9 + np.arange(n) * 1e-5
    true_lon = lon0 + np.arange(n) * 1e-5
    true_hdg = (350.0 + np.arange(n) * 0.1) % 360.0
    lat = np.empty((3, n))
    lon = np.empty((3, n))
    hdg = np.empty((3, n))
    for j, s in enumerate(sigma_m):
        lat[j] = true_lat + rng.standard_t(5, n) * s / 111_000.0
        lon[j] = true_lon + rng.normal(0, s, n) / 55_000.0
        lon[j] = (lon[j] + 180.0) % 360.0 - 180.0
        hdg[j] = (true_hdg + rng.normal(0, 0.05 * (j + 1), n)) % 360.0
    return t, lat, lon, hdg


def write_logs(tmp: Path, t, lat, lon, hdg, garbage: bool = False) -> list[str]:
    paths = []
    rng = np.random.default_rng(99)
    for j in range(3):
        p = tmp / f"ins{j + 1}.nmea"
        with open(p, "w", newline="") as fh:
            fh.write("# a gpsd-style comment header\n")
            for i in range(len(t)):
                fh.write(rmc(t[i], lat[j, i], lon[j, i]))
                fh.write(gga(t[i], lat[j, i], lon[j, i]))
                fh.write(hdt(hdg[j, i]))
                if garbage and i % 7 == 3:
                    fh.write("$INGGA,bad,checksum*00\r\n")
                    fh.write(bytes(rng.integers(0, 256, 40, dtype=np.uint8)).decode("latin-1"))
                    fh.write("\r\n$INHDT,NaN,T*" + "00\r\n")
        paths.append(str(p))
    return paths


def config(tmp: Path, interval=1.0, window=60.0, min_samples=10) -> str:
    c = tmp / "trinav.toml"
    ins = "".join(f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3))
    c.write_text(
        f"[sampling]\ninterval = {interval}\nwindow = {window}\nmax_age = 0.5\nmin_samples = {min_samples}\n"
        + ins
    )
    return str(c)


def check_against_formulas(out: str, t, lat, lon, hdg, window_ticks: int, interval: float = 1.0) -> int:
    wl = np.empty_like(lat)
    wo = np.empty_like(lon)
    for j in range(3):
        for i in range(lat.shape[1]):
            wl[j, i], wo[j, i] = written(lat[j, i], lon[j, i])
    wh = np.round(hdg, 3)
    # recorded data: the first tick is the first multiple of the interval at or after the first
    # reading (the readings here are at whole seconds, one tick on each)
    first = int(np.searchsorted(t, math.ceil(t[0] / interval - 1e-9) * interval))
    exp = expected_indices(
        wl[:, first:], wo[:, first:], wh[:, first:], interval=interval, window_ticks=window_ticks
    )
    rows = parse_tnv(out)
    a_rows = [r for r in rows if r["kind"] == "PTNVA"]
    l_rows = [r for r in rows if r["kind"] == "PTNVL"]
    assert len(a_rows) == 3 * (len(t) - first), len(a_rows)
    checked = 0
    for k, (a, lim) in enumerate(zip(a_rows, l_rows, strict=True)):
        i, j = divmod(k, 3)
        assert int(a["ins"]) == j + 1
        e = exp[i][j]
        assert int(a["n"]) == e.n
        if e.n < 10:
            assert a["status"] == "V" and a["m_lat"] == ""
            continue
        # D: a healthy INS marked doubtful at the integrity's false_alarm rate (Student t
        # tails here); the formulas' numbers are shown all the same
        assert a["status"] in ("A", "D") and lim["status"] == a["status"]
        assert close(a["m_lat"], e.m["lat"], 2), (a, e)
        assert close(a["m_lon"], e.m["lon"], 2), (a, e)
        assert close(a["m_hdg"], e.m["hdg"], 3), (a, e)
        for c in ("lat", "lon", "hdg"):
            assert close(a[f"E_{c}"], e.e[c], 2), (c, a, e)
        assert close(a["r"], e.r, 3)
        assert close(lim["L_lat"], e.lim["lat"], 2), (lim, e)
        assert close(lim["L_lon"], e.lim["lon"], 2)
        assert close(lim["L_hdg"], e.lim["hdg"], 3)
        assert lim["P"] == "0.95"
        checked += 1
    return checked


@pytest.mark.timeout(120)
def test_analyze_matches_formulas_every_tick(tmp_path: Path) -> None:
    t, lat, lon, hdg = make_track(150, seed=1)
    logs = write_logs(tmp_path, t, lat, lon, hdg)
    res = run_trinav("analyze", "--config", config(tmp_path), "--stdout", *logs)
    assert res.returncode == 0, res.stderr
    assert check_against_formulas(res.stdout, t, lat, lon, hdg, window_ticks=60) > 3 * 100


@pytest.mark.timeout(120)
def test_analyze_across_antimeridian(tmp_path: Path) -> None:
    t, lat, lon, hdg = make_track(40, seed=2, lon0=179.9995)
    assert (lon > 0).any() and (lon < 0).any()
    logs = write_logs(tmp_path, t, lat, lon, hdg)
    res = run_trinav("analyze", "--config", config(tmp_path), "--stdout", *logs)
    assert res.returncode == 0, res.stderr
    assert check_against_formulas(res.stdout, t, lat, lon, hdg, window_ticks=60) > 3 * 25


@pytest.mark.timeout(120)
def test_garbage_changes_only_the_counts(tmp_path: Path) -> None:
    t, lat, lon, hdg = make_track(60, seed=3)
    clean = run_trinav(
        "analyze", "--config", config(tmp_path), "--stdout", *write_logs(tmp_path, t, lat, lon, hdg)
    )
    dirty_dir = tmp_path / "dirty"
    dirty_dir.mkdir()
    dirty = run_trinav(
        "analyze",
        "--config",
        config(tmp_path),
        "--stdout",
        *write_logs(dirty_dir, t, lat, lon, hdg, garbage=True),
    )
    assert clean.returncode == dirty.returncode == 0, dirty.stderr
    assert dirty.stdout == clean.stdout
    assert "bad_checksum" in dirty.stderr and "bad_checksum" not in clean.stderr


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("method", "low", "high"), [("paper", 1.15, 1.6), ("grubbs", 1.6, 2.5)])
def test_two_ins_stretch_is_apportioned_and_marked_p(
    tmp_path: Path, method: str, low: float, high: float
) -> None:
    """σ 2, 4, 3 m; INS-3 stops after 300 s.  With two INS only their difference is
    observable: each gets its share by the last three-INS ratio, with status P, instead of
    the same number for both.  That ratio is the method's: Grubbs' is the true 2; the
    paper's k·m_u of three unequal INS is (4·16 + 4 + 9)^½ / (4·4 + 16 + 9)^½ = 1.37."""
    t, lat, lon, hdg = make_track(700, seed=5, sigma_m=(2.0, 4.0, 3.0))
    logs = write_logs(tmp_path, t, lat, lon, hdg)
    lines = Path(logs[2]).read_text().splitlines(keepends=True)
    Path(logs[2]).write_text("".join(lines[: 3 * 300]))  # RMC, GGA, HDT a second
    cfg = config(tmp_path, window=120.0)
    Path(cfg).write_text(Path(cfg).read_text() + f'[estimator]\nmethod = "{method}"\n')
    res = run_trinav("analyze", "--config", cfg, "--stdout", *logs)
    assert res.returncode == 0, res.stderr
    rows = [r for r in parse_tnv(res.stdout) if r["kind"] == "PTNVA"]
    late = [r for r in rows if r["time"] >= "{:02d}{:02d}{:02d}".format(*time.gmtime(BASE + 450)[3:6])]
    assert late
    by_time: dict[str, dict[str, dict[str, str]]] = {}
    for r in late:
        by_time.setdefault(r["time"], {})[r["ins"]] = r
    ratios = []
    for tick in by_time.values():
        assert tick["3"]["status"] == "V"
        assert tick["1"]["status"] in ("P", "D") and tick["2"]["status"] in ("P", "D")
        ratios.append(float(tick["2"]["m_lat"]) / float(tick["1"]["m_lat"]))
    marks = [r["status"] for r in late if r["ins"] in ("1", "2")]
    assert marks.count("P") >= 0.95 * len(marks)
    assert low < float(np.median(ratios)) < high  # the old two-INS rule gave exactly 1


# --- a time from the future ------------------------------------------------------------------
def with_lines_after(path: str, epoch_lines: dict[int, list[str]]) -> None:
    """Insert lines after epoch i's RMC/GGA/HDT of a log written by ``write_logs``."""
    lines = Path(path).read_text().splitlines(keepends=True)
    out = [lines[0]]  # the comment header
    for i in range(0, len(lines) - 1, 3):
        out.extend(lines[1 + i : 4 + i])
        out.extend(epoch_lines.get(i // 3, []))
    Path(path).write_text("".join(out))


@pytest.mark.timeout(120)
def test_a_time_from_the_future_costs_that_sentence_only(tmp_path: Path) -> None:
    """One valid-checksum sentence with a later time or date (a GGA 45 s ahead on INS-2, an RMC
    dated tomorrow on INS-1, then an 8 s glitch on all three) is rejected and counted; every
    good reading after it is read: the sentences are those of the log without them."""
    t, lat, lon, hdg = make_track(90, seed=21)
    clean = write_logs(tmp_path, t, lat, lon, hdg)
    expected = run_trinav("analyze", "--config", config(tmp_path, window=30.0), *clean)
    assert expected.returncode == 0, expected.stderr
    (tmp_path / "poisoned").mkdir()
    logs = write_logs(tmp_path / "poisoned", t, lat, lon, hdg)
    with_lines_after(
        logs[1], {20: [gga(t[20] + 45.0, lat[1, 20], lon[1, 20])], 60: [gga(t[60] + 8.0, 59.9, 10.7)]}
    )
    with_lines_after(
        logs[0], {30: [rmc(t[30] + 86400.0, lat[0, 30], lon[0, 30])], 60: [gga(t[60] + 8.0, 59.9, 10.7)]}
    )
    with_lines_after(logs[2], {60: [gga(t[60] + 8.0, 59.9, 10.7), hdt(10.0)]})
    res = run_trinav("analyze", "--config", config(tmp_path, window=30.0), *logs)
    assert res.returncode == 0, res.stderr
    assert res.stdout == expected.stdout
    assert [r["status"] for r in parse_tnv(res.stdout) if r["kind"] == "PTNVA"][-3:] == ["A", "A", "A"]
    assert "time_jump 6" in res.stderr and "time_backwards" not in res.stderr, res.stderr


@pytest.mark.timeout(120)
def test_a_clock_step_that_persists_is_followed(tmp_path: Path) -> None:
    """All three INS step 600 s ahead and stay there: one epoch of each is held until the
    next confirms it, nothing is lost, and the ticks go on at the new time."""
    t, lat, lon, hdg = make_track(120, seed=22)
    t = np.where(np.arange(t.size) >= 60, t + 600.0, t)
    res = run_trinav(
        "analyze", "--config", config(tmp_path, window=30.0), *write_logs(tmp_path, t, lat, lon, hdg)
    )
    assert res.returncode == 0, res.stderr
    rows = [r for r in parse_tnv(res.stdout) if r["kind"] == "PTNVA"]
    late = [r for r in rows if r["time"] >= "101100"]  # 10:11:00 and after: past the step
    assert len(late) == 3 * 60  # every epoch after the step is a tick
    assert all(r["status"] == "A" for r in late if int(r["n"]) >= 10), late
    assert [int(r["n"]) for r in late[-3:]] == [30, 30, 30]  # and the window fills again
    assert "time_jump" not in res.stderr and "time_backwards" not in res.stderr, res.stderr


@pytest.mark.timeout(120)
def test_sentences_cut_short_by_a_restart_lose_only_themselves(tmp_path: Path) -> None:
    """Every RMC cut short by the GGA that follows it on the same line (a device restarting
    mid-sentence): analyze reads every GGA and HDT, as from a log of those alone."""
    t, lat, lon, hdg = make_track(60, seed=23)
    date = "2026-12-13"
    (tmp_path / "whole").mkdir()
    (tmp_path / "cut").mkdir()
    whole, cut = [], []
    for j in range(3):
        a, b = tmp_path / "whole" / f"ins{j + 1}.nmea", tmp_path / "cut" / f"ins{j + 1}.nmea"
        a.write_text(
            "".join(gga(t[i], lat[j, i], lon[j, i]) + hdt(hdg[j, i]) for i in range(len(t))), newline=""
        )
        b.write_text(
            "".join(
                rmc(t[i], lat[j, i], lon[j, i])[: 20 + i % 30]
                + gga(t[i], lat[j, i], lon[j, i])
                + hdt(hdg[j, i])
                for i in range(len(t))
            ),
            newline="",
        )
        whole.append(str(a))
        cut.append(str(b))
    cfg = config(tmp_path, window=30.0)
    expected = run_trinav("analyze", "--config", cfg, "--date", date, *whole)
    res = run_trinav("analyze", "--config", cfg, "--date", date, *cut)
    assert expected.returncode == 0 and res.returncode == 0, res.stderr
    # a tick at every epoch, the first reading's included (the logs start on a whole second)
    assert res.stdout == expected.stdout and res.stdout.count("$PTNVA") == 3 * 60
    assert f"truncated {3 * 60}" in res.stderr, res.stderr


# --- what analyze says when it cannot ---------------------------------------------------------
@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", ["missing", "directory", "unreadable", "empty"])
def test_a_log_analyze_cannot_read_is_one_line_and_exit_2(tmp_path: Path, kind: str) -> None:
    import os

    t, lat, lon, hdg = make_track(5, seed=24)
    logs = write_logs(tmp_path, t, lat, lon, hdg)
    bad = tmp_path / "bad.nmea"
    if kind == "directory":
        bad.mkdir()
    elif kind == "unreadable":
        bad.write_text(Path(logs[1]).read_text())
        bad.chmod(0)
        if os.access(bad, os.R_OK):
            pytest.skip("running as a user who reads any file (root)")
    elif kind == "empty":
        bad.write_text("")
    res = run_trinav("analyze", "--config", config(tmp_path), logs[0], str(bad), logs[2])
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and str(bad) in res.stderr and "Traceback" not in res.stderr, (
        res.stderr
    )
    assert res.stdout == ""


@pytest.mark.timeout(60)
def test_an_unreadable_log_as_root_is_one_line_too(tmp_path: Path) -> None:
    """Root reads a mode-0 file; a file whose read fails (an I/O error) stands in for it."""
    t, lat, lon, hdg = make_track(5, seed=25)
    logs = write_logs(tmp_path, t, lat, lon, hdg)
    res = run_trinav("analyze", "--config", config(tmp_path), logs[0], "/proc/self/mem", logs[2])
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "/proc/self/mem" in res.stderr, res.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "case, why",
    [
        ("junk", "no timed position sentence"),
        ("no date", "--date"),
        ("untagged", "TAG blocks"),
    ],
)
def test_no_tick_says_why(tmp_path: Path, case: str, why: str) -> None:
    t, lat, lon, hdg = make_track(20, seed=26)
    logs = write_logs(tmp_path, t, lat, lon, hdg)
    if case == "junk":
        for log in logs:
            Path(log).write_text("$INHDT,NaN,T*00\r\nnot a sentence\r\n" * 50)
    elif case == "no date":
        for j, log in enumerate(logs):
            Path(log).write_text("".join(gga(t[i], lat[j, i], lon[j, i]) for i in range(len(t))))
    else:
        logs = logs[:1]  # one plain log for three [[ins]]
    res = run_trinav("analyze", "--config", config(tmp_path), *logs)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "no tick" in res.stderr and why in res.stderr, res.stderr


@pytest.mark.timeout(120)
def test_a_log_starting_on_a_tick_is_sampled_at_its_first_reading(tmp_path: Path) -> None:
    """Recorded data that start exactly on a tick (00:00:00.00 at hourly ticks) give that tick:
    its sample is the first reading of each INS, and every window holds it."""
    midnight = float(calendar.timegm((2026, 12, 13, 0, 0, 0)))
    t = midnight + np.arange(0.0, 3600.0 + 1.0, 10.0)  # 00:00:00 … 01:00:00, every 10 s
    rng = np.random.default_rng(5)
    paths = []
    for j in range(3):
        p = tmp_path / f"ins{j + 1}.nmea"
        lat = 59.9 + rng.normal(0.0, 3.0, t.size) / 111_000.0
        lon = 10.7 + rng.normal(0.0, 3.0, t.size) / 55_000.0
        p.write_text(
            "".join(
                rmc(ti, la, lo) + gga(ti, la, lo) + hdt(90.0) for ti, la, lo in zip(t, lat, lon, strict=True)
            ),
            newline="",
        )
        paths.append(str(p))
    res = run_trinav(
        "analyze", "--config", config(tmp_path, interval=3600.0, window=86400.0), "--stdout", *paths
    )
    assert res.returncode == 0, res.stderr
    rows = [(r["time"], r["ins"], int(r["n"])) for r in parse_tnv(res.stdout) if r["kind"] == "PTNVA"]
    first = [("000000.00", str(j), 1) for j in (1, 2, 3)]  # main gave only the 01:00 tick, n = 1
    assert rows == [*first, *(("010000.00", str(j), 2) for j in (1, 2, 3))]
    assert "trinav analyze: 2 ticks" in res.stderr


@pytest.mark.parametrize("order", ["RMC,GGA,HDT", "GGA,RMC,HDT"])
def test_a_log_across_midnight_at_one_epoch_a_minute_keeps_every_sentence(tmp_path: Path, order: str) -> None:
    """Epochs a minute apart are more than 2 s ahead of the INS's newest time, so each is held
    until the next confirms it; the RMC that starts the new day, held, must not leave the GGA
    of its epoch (or the next ones) on the old day.  Two days of one epoch a minute from
    00:00: nothing is rejected, and the hourly ticks of both days are all there with every
    window's n."""
    midnight = float(calendar.timegm((2026, 10, 25, 0, 0, 0)))
    t = midnight + np.arange(0.0, 2 * 86400.0, 60.0)
    writers = {"RMC": rmc, "GGA": gga}
    paths = []
    for j in range(3):
        p = tmp_path / f"ins{j + 1}.nmea"
        text = []
        for ti in t:
            lat, lon = 59.9 + 1e-5 * j, 10.7
            text += [writers[k](ti, lat, lon) if k in writers else hdt(90.0) for k in order.split(",")]
        p.write_text("".join(text), newline="")
        paths.append(str(p))
    res = run_trinav(
        "analyze", "--config", config(tmp_path, interval=3600.0, window=86400.0), "--stdout", *paths
    )
    assert res.returncode == 0, res.stderr
    assert "lines rejected or ignored: none" in res.stderr, res.stderr
    rows = [
        (r["time"], int(r["n"])) for r in parse_tnv(res.stdout) if r["kind"] == "PTNVA" and r["ins"] == "1"
    ]
    # 48 ticks from the first reading, the window (24 h) holding 1 … 24 ticks, then 24 (a
    # tick exactly 24 h back is out: windows are (t − window, t])
    assert [n for _, n in rows] == [*range(1, 25), *([24] * 24)], rows
    assert rows[24][0] == "000000.00"  # the second day's midnight tick
