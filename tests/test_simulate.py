"""`trinav simulate` → `trinav analyze` / `trinav report` through subprocesses: what analyze
says about the simulated logs equals what the test computes from the logs it reads back
(with pynmea2), and a simulated fault is marked on the INS it was put on."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pynmea2  # type: ignore[import-untyped]  # ships no py.typed
import pytest
from conftest import run_trinav
from expected import expected_indices, parse_tnv, radii, wrap180

from trinav.core.sentences import unframe
from trinav.tools.simulate import UsageError, parse_duration, parse_fault, parse_start
from trinav.tools.simulator import Fault

START = "2026-03-01T06:00:00Z"
START_S = 1_772_344_800.0  # the same, in UNIX seconds


def simulate(out: Path, *args: str) -> list[str]:
    res = run_trinav("simulate", "--out", str(out), "--start", START, *args, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""
    return sorted(str(p) for p in out.glob("ins*.nmea"))


def config(path: Path, interval: float, window: float) -> str:
    ins = "".join(f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3))
    path.write_text(
        f"[sampling]\ninterval = {interval}\nwindow = {window}\nmax_age = 0.5\nmin_samples = 10\n" + ins
    )
    return str(path)


def read_log(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(time, lat, lon, heading) per epoch as pynmea2 reads the log back (RMC, GGA, HDT)."""
    t, lat, lon, hdg = [], [], [], []
    for line in Path(path).read_text(encoding="ascii").splitlines():
        msg = pynmea2.parse(line, check=True)
        if msg.sentence_type == "RMC":
            t.append(msg.datetime.timestamp())
            lat.append(msg.latitude)
            lon.append(msg.longitude)
        elif msg.sentence_type == "HDT":
            hdg.append(float(msg.heading))
    return np.array(t), np.array(lat), np.array(lon), np.array(hdg)


def status_by_tick(stdout: str) -> dict[float, list[str]]:
    """PTNVA status letters by the tick's seconds after START (within its day), INS in order."""
    ticks: dict[float, list[str]] = {}
    for row in parse_tnv(stdout):
        if row["kind"] == "PTNVA":
            hh, mm, ss = int(row["time"][:2]), int(row["time"][2:4]), float(row["time"][4:])
            ticks.setdefault(hh * 3600 + mm * 60 + ss - 6 * 3600, []).append(row["status"])
    return ticks


@pytest.mark.timeout(180)
def test_analyze_of_simulated_logs_matches_the_formulas_over_what_was_written(tmp_path: Path) -> None:
    """n, the RMSE m and the limiting error L of every INS at every tick, as the formulas give
    them over the positions and headings pynmea2 reads from the written logs."""
    logs = simulate(tmp_path / "sim", "--hours", "150s", "--seed", "11")
    assert [Path(p).name for p in logs] == ["ins1.nmea", "ins2.nmea", "ins3.nmea"]
    read = [read_log(p) for p in logs]
    t = read[0][0]
    assert len(t) == 150 and t[0] == START_S and all(np.array_equal(r[0], t) for r in read)
    lat, lon, hdg = (np.stack([r[k] for r in read]) for k in (1, 2, 3))
    res = run_trinav("analyze", "--config", config(tmp_path / "c.toml", 1.0, 60.0), "--stdout", *logs)
    assert res.returncode == 0, res.stderr
    rows = [r for r in parse_tnv(res.stdout) if r["kind"] in ("PTNVA", "PTNVL")]
    a_rows = [r for r in rows if r["kind"] == "PTNVA"]
    l_rows = [r for r in rows if r["kind"] == "PTNVL"]
    # a tick at every epoch: the first reading is on a tick, and analyze samples it
    assert len(a_rows) == len(l_rows) == 3 * len(t)
    exp = expected_indices(lat, lon, hdg, interval=1.0, window_ticks=60)
    checked = 0
    for k, (a, lim) in enumerate(zip(a_rows, l_rows, strict=True)):
        i, j = divmod(k, 3)
        e = exp[i][j]
        assert e is not None and int(a["ins"]) == j + 1 and int(a["n"]) == e.n
        if e.n < 10:
            assert a["status"] == "V"
            continue
        assert a["status"] in ("A", "D"), a
        for c, digits in (("lat", 2), ("lon", 2), ("hdg", 3)):
            assert float(a[f"m_{c}"]) == pytest.approx(e.m[c], abs=1.5 * 10**-digits), (c, a, e)
            assert float(lim[f"L_{c}"]) == pytest.approx(e.lim[c], abs=1.5 * 10**-digits), (c, lim, e)
        checked += 1
    assert checked == 3 * (len(t) - 9)  # n = 1 … 9 at the first nine ticks


@pytest.mark.timeout(180)
def test_a_step_fault_is_marked_on_the_ins_it_was_put_on(tmp_path: Path) -> None:
    """3 km north on INS-2 (about 17 times its RMS) from 1 h: INS-2 doubtful at the step's
    second tick (a fault is marked at the second tick in a row it is found) and the next,
    invalid at the fourth, the other two never marked after that; before the fault no INS is."""
    logs = simulate(tmp_path / "sim", "--hours", "2", "--fault", "step:2:3000:1h")
    res = run_trinav("analyze", "--config", config(tmp_path / "c.toml", 10.0, 1800.0), "--stdout", *logs)
    assert res.returncode == 0, res.stderr
    ticks = status_by_tick(res.stdout)
    assert len(ticks) == 720  # every 10 s of 2 h, the first at the first reading
    before = [s for tm, s in ticks.items() if 120 <= tm < 3600]  # after the first 10 ticks
    after = [s for tm, s in ticks.items() if tm >= 3600]
    assert len(before) == 348 and len(after) == 360
    assert all(s == ["A", "A", "A"] for s in before), before
    faulty = [s[1] for s in after]
    assert faulty[0:3] == ["A", "D", "D"] and faulty[3] == "V", faulty  # fail_after (3) D ticks: V
    assert sum(x in ("D", "V") for x in faulty) >= 0.95 * len(faulty), faulty
    assert sum(x == "V" for x in faulty[3:]) >= 0.9 * len(faulty[3:]), faulty
    healthy = [s[j] for s in after[3:] for j in (0, 2)]
    assert healthy and all(x in ("A", "P") for x in healthy), healthy  # P: two INS left


@pytest.mark.timeout(120)
def test_the_tag_block_log_analyzes_as_the_three_logs(tmp_path: Path) -> None:
    logs = simulate(tmp_path / "three", "--hours", "10min", "--seed", "3")
    simulate(tmp_path / "one", "--hours", "10min", "--seed", "3", "--tag-blocks")
    combined = tmp_path / "one" / "combined.nmea"
    assert not list((tmp_path / "one").glob("ins*.nmea"))
    lines = combined.read_text(encoding="ascii").splitlines()
    assert len(lines) == 3 * 3 * 600
    first = lines[0]
    assert first.startswith("\\s:INS-1,c:1772344800,") and unframe(first[first.index("$") :])
    cfg = config(tmp_path / "c.toml", 10.0, 600.0)
    three = run_trinav("analyze", "--config", cfg, "--stdout", *logs)
    one = run_trinav("analyze", "--config", cfg, "--stdout", str(combined))
    assert three.returncode == one.returncode == 0, one.stderr
    assert one.stdout == three.stdout and "PTNVA" in one.stdout


@pytest.mark.timeout(120)
def test_the_written_config_and_summary_describe_the_logs(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    logs = simulate(out, "--hours", "2", "--rate", "0.5", "--sigma", "20,40,30", "--law", "white")
    res = run_trinav("analyze", "--config", str(out / "trinav.toml"), "--stdout", *logs)
    # hourly ticks, the first at the first reading: 06:00 and 07:00
    assert res.returncode == 0 and "trinav analyze: 2 ticks" in res.stderr, res.stderr
    assert res.stdout.startswith("$PTNVA,060000.00,1,")
    summary = json.loads((out / "simulation.json").read_text())
    assert summary["epochs"] == 3600 and summary["rate_hz"] == 0.5 and summary["law"] == "white"
    assert summary["start"] == START and summary["names"] == ["INS-1", "INS-2", "INS-3"]
    # the true errors' RMS, from the logs against the reference: white noise of σ 20, 40, 30 m north
    _, ref_lat, _, _ = read_log(str(out / "reference.nmea"))
    m, _ = radii(float(ref_lat.mean()))
    for j, sigma in enumerate((20.0, 40.0, 30.0)):
        _, lat, _, _ = read_log(logs[j])
        north = np.radians(lat - ref_lat) * m
        rms = float(np.sqrt(np.mean(north**2)))
        assert rms == pytest.approx(summary["true_error_rms"]["north_m"][j], rel=1e-3)
        assert rms == pytest.approx(sigma, rel=0.1)  # 3600 draws: 1.2 % standard error


@pytest.mark.timeout(180)
def test_report_compares_with_the_written_reference(tmp_path: Path) -> None:
    """report's m_x is the RMS of INS − reference at its ticks, computed here from the logs."""
    out = tmp_path / "sim"
    logs = simulate(out, "--hours", "3", "--rate", "0.2", "--interval", "60")
    res = run_trinav(
        "report",
        "--config",
        str(out / "trinav.toml"),
        "--reference",
        str(out / "reference.nmea"),
        "--out",
        str(tmp_path / "report"),
        "--no-figures",
        *logs,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    with (tmp_path / "report" / "table.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["period"] == "2026-03-01"]
    ref_t, ref_lat, ref_lon, ref_hdg = read_log(str(out / "reference.nmea"))
    at_ticks = np.flatnonzero(np.mod(ref_t, 60.0) == 0.0)
    for j, log in enumerate(logs):
        _, lat, lon, hdg = read_log(log)
        x = {"lat": [], "lon": [], "hdg": []}
        for i in at_ticks:
            m, n = radii(float(ref_lat[i]))
            x["lat"].append(math.radians(lat[i] - ref_lat[i]) * m)
            x["lon"].append(
                math.radians(float(wrap180(np.array(lon[i] - ref_lon[i]))))
                * n
                * math.cos(math.radians(ref_lat[i]))
            )
            x["hdg"].append(float(wrap180(np.array(hdg[i] - ref_hdg[i]))))
        for c, values in x.items():
            row = next(r for r in rows if r["ins"] == f"INS-{j + 1}" and r["channel"] == c)
            v = np.array(values[-int(row["n"]) :])
            expected = math.sqrt(float(np.sum(v**2)) / (v.size - 1.45))
            assert float(row["m_x"]) == pytest.approx(expected, rel=1e-4, abs=1e-5), (c, row)


def test_same_seed_same_logs_other_seed_other_logs(tmp_path: Path) -> None:
    a = simulate(tmp_path / "a", "--hours", "1min", "--seed", "5")
    b = simulate(tmp_path / "b", "--hours", "1min", "--seed", "5")
    c = simulate(tmp_path / "c", "--hours", "1min", "--seed", "6")
    for x, y, z in zip(a, b, c, strict=True):
        assert Path(x).read_bytes() == Path(y).read_bytes() != Path(z).read_bytes()


@pytest.mark.parametrize(
    ("args", "says"),
    [
        ([], "--out"),
        (["--out", "{d}", "--hours", "0"], "more than 0 s"),
        (["--out", "{d}", "--hours", "two"], "--hours 'two'"),
        (["--out", "{d}", "--rate", "-1"], "--rate"),
        (["--out", "{d}", "--start", "yesterday"], "--start"),
        (["--out", "{d}", "--fault", "step:4:10"], "INS must be 1…3"),
        (["--out", "{d}", "--fault", "jump:1:10"], "KIND:INS:SIZE"),
        (["--out", "{d}", "--fault", "step:1:10:3h", "--hours", "2"], "after the voyage's end"),
        (["--out", "{d}", "--sigma", "10,0,5"], "--sigma"),
        (["--out", "{d}", "--sigma", "10"], "between 2 and 9 INS"),
        (["--out", "{d}", "--law", "cauchy"], "--law"),
        (["--out", "{d}", "--sentences", "HDT"], "position sentence"),
        (["--out", "{d}", "--position", "89.5,0"], "--position"),
        (["--out", "{d}", "--days", "400"], "lower --rate"),
        (["--out", "{d}", "--common", "1"], "--common"),
        (["--out", "{d}", "--names", "A,A,B"], "--names"),
    ],
)
def test_a_user_error_is_one_line_and_exit_status_2(tmp_path: Path, args: list[str], says: str) -> None:
    res = run_trinav("simulate", *(a.replace("{d}", str(tmp_path / "out")) for a in args))
    assert res.returncode == 2
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("trinav simulate: ") and says in lines[0], res.stderr
    assert not (tmp_path / "out").exists()  # nothing written


def test_existing_files_are_kept_unless_forced(tmp_path: Path) -> None:
    simulate(tmp_path / "sim", "--hours", "1min")
    again = run_trinav("simulate", "--out", str(tmp_path / "sim"), "--hours", "1min")
    assert again.returncode == 2 and "--force" in again.stderr
    simulate(tmp_path / "sim", "--hours", "1min", "--force")


# --- the option parsers, to hand-computed values ------------------------------------------------------
def test_fault_syntax() -> None:
    assert parse_fault("step:2:50:3h", 3) == Fault(1, start=10800.0, north_m=50.0)
    assert parse_fault("step:2:50/-20:90min", 3) == Fault(1, start=5400.0, north_m=50.0, east_m=-20.0)
    assert parse_fault("ramp:1:0.01/0.02:30s", 3) == Fault(
        0, start=30.0, north_m_per_s=0.01, east_m_per_s=0.02
    )
    assert parse_fault("offset:3:-30", 3) == Fault(2, start=0.0, north_m=-30.0)
    for bad in ("offset:3:30:1h", "step:0:5", "step:2:5/6/7", "step:2:x", "step:2:5:3 hours"):
        with pytest.raises(UsageError):
            parse_fault(bad, 3)


def test_durations_and_start() -> None:
    assert parse_duration("90", "x") == 90.0 and parse_duration("2", "x", plain_unit=86400.0) == 172800.0
    assert parse_duration("15min", "x") == 900.0 and parse_duration("1.5h", "x") == 5400.0
    assert parse_duration("2d", "x", plain_unit=3600.0) == 172800.0
    assert (
        parse_start(START)
        == START_S
        == parse_start("2026-03-01T06:00")
        == parse_start("2026-03-01") + 6 * 3600
    )
