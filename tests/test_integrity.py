"""Integrity marks: an INS driven off by a fault is doubtful, then invalid, excluded from the
fused position, an ALR is raised, and everything clears once it is consistent again."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from trinav.config import parse
from trinav.core.estimator import pearson_quantile
from trinav.core.geometry import radii
from trinav.core.integrity import (
    DYNAMICS,
    HOLD,
    TAIL_SAMPLES,
    TAIL_START,
    Dynamics,
    Integrity,
    Statistic,
    Tails,
    WTests,
    _residual,
    _whiten,
    isolation_margin,
    prediction,
    round1,
    threshold,
    threshold_2d,
    yule_walker,
)
from trinav.core.pipeline import EpochResult, OfflineRun, Pipeline, TickResult
from trinav.core.records import DOUBTFUL, INVALID, VALID, Reading, ReadingBlock
from trinav.core.sentences import ALR, GGA, TNVA
from trinav.core.windows import ScalarWindow

START = 1765620000.0
LAT0, LON0 = 58.0, 9.5
M_RADIUS, N_RADIUS = radii(LAT0)
DEG_N = math.degrees(1.0 / M_RADIUS)  # degrees of latitude per metre north
DEG_E = math.degrees(1.0 / (N_RADIUS * math.cos(math.radians(LAT0))))


def config(**integrity: int) -> dict:
    return {
        "sampling": {"interval": 1.0, "window": 60.0, "max_age": 0.5, "min_samples": 10},
        # ν = n (independent 1 s samples here): K_hm near 1, so the limits are tight
        "estimator": {"correlation_interval": 1.0},
        "integrity": {"false_alarm": 1e-3, "fail_after": 3, "recover_after": 10, **integrity},
        "alerts": {"repeat_interval": 5.0},
        "ins": [{"driver": "nmea0183", "port": "/dev/null"} for _ in range(3)],
        "output": [{"driver": "stdout", "sentences": ["GGA", "TNVA", "ALR"]}],
    }


def run(seconds: int, fault: tuple[int, int, float] | None, seed: int = 1, sigma=(3.0, 4.0, 3.5)):
    """Three INS at 1 Hz; ``fault`` = (first second, last second, metres north on INS-2)."""
    rng = np.random.default_rng(seed)
    cfg = parse(config())
    run = OfflineRun(Pipeline(cfg), cfg.sampling.max_age)  # as analyze runs recorded data
    results: list[TickResult | EpochResult] = []
    for k in range(seconds):
        t = START + k
        epoch = []
        for j, s in enumerate(sigma):
            north, east = rng.normal(0.0, s, 2)
            if fault and j == 1 and fault[0] <= k <= fault[1]:
                north += fault[2]
            hdg = (250.0 + rng.normal(0.0, 0.02)) % 360.0
            epoch.append(Reading(j, t, LAT0 + north * DEG_N, LON0 + east * DEG_E, hdg))
        results.extend(run.feed(ReadingBlock.of(epoch)))
    results.extend(run.finish())
    return results


def statuses(results, ins: int) -> dict[float, str]:
    out = {}
    for r in results:
        if isinstance(r, TickResult):
            for s in r.sentences:
                if s.kind == "TNVA":
                    values = TNVA.parse(s.text, "TNV")
                    if values["ins"] == ins:
                        out[r.tick] = values["status"]
    return out


@pytest.mark.timeout(30)
def test_fault_marks_doubtful_then_invalid_excludes_and_alerts() -> None:
    first, last = 100, 140
    results = run(220, (first, last, 100.0))
    st2 = statuses(results, 2)
    fault_ticks = [START + k for k in range(first, last + 1)]
    # doubtful at the second faulty tick (a fault persists, a noise peak does not), invalid
    # (V) after fail_after = 3 in a row
    assert [st2[t] for t in fault_ticks[:5]] == ["A", "D", "D", "V", "V"]
    assert all(st2[t] == "V" for t in fault_ticks[3:])  # held against its pre-fault limits
    # the two good INS are not dragged into doubt by the fault's third in the mean; once
    # INS-2 is invalid they are a pair (P), the estimator's mean taken without it
    for ins in (1, 3):
        st = statuses(results, ins)
        assert [st[t] for t in fault_ticks[:4]] == ["A", "A", "A", "A"], ins
        assert all(st[t] == "P" for t in fault_ticks[4:]), ins
    # excluded from the fused position while invalid
    epochs = {r.tick: r for r in results if isinstance(r, EpochResult)}
    for t in fault_ticks[3:]:
        assert epochs[t].fused is not None and epochs[t].fused.used_position == (0, 2)
    assert epochs[START + 50].fused.used_position == (0, 1, 2)
    # valid again after recover_after = 10 consistent ticks in a row (noise may restart the count)
    after = [START + k for k in range(last + 1, last + 40)]
    back = next(t for t in after if st2[t] == "A")
    assert START + last + 10 <= back <= START + last + 30
    # ALR 012 raised when INS-2 became invalid, repeated, cleared when it came back
    alr = [ALR.parse(s.text)[1] for r in results for s in r.sentences if s.kind == "ALR"]
    ins2 = [a for a in alr if a["id"] == 12]
    assert ins2[0]["condition"] == "A" and ins2[0]["acknowledged"] == "V"
    assert ins2[-1]["condition"] == "V"
    assert len(ins2) >= 2 + (back - fault_ticks[2]) // 5 - 1  # repeated every 5 s while active
    assert {a["id"] for a in alr} >= {12, 20}  # and "fewer than three INS valid"
    assert all(a["id"] != 21 for a in alr)  # two left: the fused position never stopped


@pytest.mark.timeout(30)
def test_healthy_ins_stay_valid_mostly() -> None:
    results = run(300, None, seed=4)
    for ins in (1, 2, 3):
        st = statuses(results, ins)
        assert "V" not in [v for t, v in st.items() if t > START + 15]
        assert sum(v == "D" for v in st.values()) <= 0.05 * len(st)


class Ix:
    """What Integrity reads of an InsIndices: the tick and the deviation from the mean."""

    def __init__(self, tick: float, deviation) -> None:  # type: ignore[no-untyped-def]
        self.tick = tick
        self.deviation = deviation


def ticks(integ: Integrity, rows, t0: float = 0.0):  # type: ignore[no-untyped-def]
    """Feed rows of (north, east, heading) per INS (None = not delivering) as deviations from
    the mean of the delivering INS; the marks of the last row."""
    marks = None
    for i, row in enumerate(rows):
        ys = [r for r in row if r is not None]
        mean = [sum(r[c] for r in ys) / len(ys) for c in range(3)] if ys else None
        dev = [(None, None, None) if r is None else tuple(r[c] - mean[c] for c in range(3)) for r in row]
        marks = integ.update([], [Ix(t0 + i, d) for d in dev])
    return marks


def healthy(rng, n: int, sigma=(1.0, 2.0, 4.0)):  # type: ignore[no-untyped-def]
    return [[tuple(rng.normal(0.0, s, 3)) for s in sigma] for _ in range(n)]


def integrity(**keys: float) -> Integrity:
    cfg = parse(config(**keys))  # type: ignore[arg-type]
    return Integrity(3, cfg.integrity, width=1e9, min_samples=10)


def test_threshold_by_hand() -> None:
    # many samples, normal tails: the two-sided normal quantile, 1 − 1e-4/2 → 3.890592
    assert threshold(1e-4, 1e6, 0.0) == pytest.approx(3.890592, abs=1e-3)
    # 10 effective samples: Student t, ν = 10, 1 − 1e-4/2 → 6.211050
    assert threshold(1e-4, 10.0, 0.0) == pytest.approx(6.211050, abs=1e-5)
    # a bounded law (negative kurtosis) never narrows the threshold below the normal one
    assert threshold(1e-4, 1e6, -1.2) == pytest.approx(threshold(1e-4, 1e6, 0.0))
    assert threshold(1e-4, 1e6, 3.0) > threshold(1e-4, 1e6, 0.0)  # heavy tails widen it


@pytest.mark.parametrize(("faulty", "size"), [(0, 16.0), (1, 12.0), (2, 8.0)])
def test_a_step_is_blamed_on_its_own_ins_whichever_the_precision(faulty: int, size: float) -> None:
    """σ 1 : 2 : 4.  A step on one INS moves the mean of three by a third of it, which for
    the most precise INS is several times its own spread; the weighted leave-one-out still
    blames the INS that stepped, and only that one.  The step is 8 × the spread of that INS's
    residual from the weighted mean of the others, √(σ_j² + 1/Σ_k σ_k⁻²): a step smaller
    than the others' own noise cannot be seen at one tick.  On the most precise INS it is
    16 ×, on the middle one 12 ×: the statistics of the two most precise INS are correlated
    (0.87 at 1 : 2 : 4, the geometry of three observations), and only a larger step
    separates them (at 8 × the first tick blames the wrong one of the two in about 1 of 10
    seeds, with either ranking of the isolation)."""
    sigma = (1.0, 2.0, 4.0)
    spread = math.sqrt(sigma[faulty] ** 2 + 1.0 / sum(s**-2 for k, s in enumerate(sigma) if k != faulty))
    for seed in range(5):
        rng = np.random.default_rng(seed)
        integ = integrity()
        rows = healthy(rng, 400, sigma)
        assert ticks(integ, rows) == [VALID] * 3
        step = [list(r) for r in healthy(rng, 4, sigma)]
        for row in step:
            row[faulty] = (row[faulty][0] + size * spread, row[faulty][1], row[faulty][2])
        seen = [ticks(integ, [row], t0=400 + i) for i, row in enumerate(step)]
        # marked at its second tick (a fault persists, a noise peak does not), then doubtful
        # until fail_after doubtful ticks make it invalid
        assert [m[faulty] for m in seen] == [VALID, DOUBTFUL, DOUBTFUL, INVALID], seed
        assert all(m[k] == VALID for m in seen for k in range(3) if k != faulty), seed


def test_healthy_unequal_ins_are_not_marked() -> None:
    rng = np.random.default_rng(11)
    integ = integrity()
    marks = []
    for i, row in enumerate(healthy(rng, 3000)):
        marks.append(ticks(integ, [row], t0=i))
    after = [m for m in marks[10:]]
    false = sum(m != VALID for row in after for m in row)
    assert false <= 0.001 * 3 * len(after)  # false_alarm = 1e-3 per tick


def test_a_standing_offset_is_caught_by_the_apriori_rmse() -> None:
    rng = np.random.default_rng(5)
    cfg = parse(config())
    rows = healthy(rng, 200, (1.0, 1.0, 1.0))
    for row in rows:
        row[1] = (row[1][0] + 20.0, row[1][1], row[1][2])  # 20 σ north on INS-2 from the start
    blind = Integrity(3, cfg.integrity, width=1e9, min_samples=10)
    assert ticks(blind, rows) == [VALID] * 3  # without a priori RMSE it is the INS's own error
    told = Integrity(3, cfg.integrity, width=1e9, min_samples=10, apriori=[(1.0, 1.0, 1.0)] * 3)
    marks = ticks(told, rows)
    assert marks[1] == INVALID and marks[0] == marks[2] == VALID


def test_not_delivering_is_invalid_only_after_start() -> None:
    integ = integrity()
    none = (None, None, None)
    integ.update([], [Ix(0.0, none)] * 3)
    assert integ.marks == [VALID] * 3  # never heard: not estimated
    assert ticks(integ, [[(0.0, 0.0, 0.0)] * 3], t0=1) == [VALID] * 3
    assert ticks(integ, [[(0.0, 0.0, 0.0), None, (0.0, 0.0, 0.0)]], t0=2) == [VALID, INVALID, VALID]
    assert DOUBTFUL not in integ.marks


@pytest.mark.timeout(120)
def test_fault_through_trinav_analyze(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The same fault through the command line: logs in, PTNVA/GGA/ALR out on stdout."""
    from conftest import run_trinav
    from expected import gga, hdt, rmc

    rng = np.random.default_rng(3)
    first, last, seconds = 100, 140, 200
    paths = []
    for j, s in enumerate((3.0, 4.0, 3.5)):
        path = tmp_path / f"ins{j + 1}.nmea"
        with open(path, "w", newline="") as fh:
            for k in range(seconds):
                north, east = rng.normal(0.0, s, 2)
                if j == 1 and first <= k <= last:
                    north += 100.0
                lat, lon = LAT0 + north * DEG_N, LON0 + east * DEG_E
                fh.write(
                    rmc(START + k, lat, lon) + gga(START + k, lat, lon) + hdt(250.0 + rng.normal(0, 0.02))
                )
        paths.append(str(path))
    cfg = tmp_path / "trinav.toml"
    cfg.write_text(
        "[sampling]\ninterval = 1\nwindow = 60\nmax_age = 0.5\nmin_samples = 10\n"
        "[estimator]\ncorrelation_interval = 1\n[alerts]\nrepeat_interval = 5\n"
        + "".join('[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n' for _ in range(3))
        + '[[output]]\ndriver = "stdout"\nsentences = ["GGA", "TNVA", "ALR"]\n'
    )
    res = run_trinav("analyze", "--config", str(cfg), *paths)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    st2 = [TNVA.parse(x, "TNV")["status"] for x in lines if x.startswith("$PTNVA") and x.split(",")[2] == "2"]
    # the first tick is START, at the first reading; tick k is index k
    assert st2[first : first + 5] == ["A", "D", "D", "V", "V"]

    fused_north = {
        GGA.parse(x)[1]["time"]: (GGA.parse(x)[1]["lat"] - LAT0) / DEG_N
        for x in lines
        if x.startswith("$INGGA")
    }
    during = [v for t, v in fused_north.items() if "100144" <= t[:6] <= "100220"]  # 10:01:44 … 10:02:20
    assert during and max(abs(v) for v in during) < 10.0  # INS-2's 100 m is not in the fused fix
    alr = [ALR.parse(x)[1] for x in lines if x.startswith("$INALR")]
    ins2 = [a for a in alr if a["id"] == 12]
    assert ins2[0]["condition"] == "A" and ins2[-1]["condition"] == "V"


def test_all_back_from_a_gap_vouch_for_each_other() -> None:
    rng = np.random.default_rng(2)
    integ = integrity()
    ticks(integ, healthy(rng, 50))
    assert ticks(integ, [[None] * 3], t0=50) == [INVALID] * 3
    # only silent, never doubtful: back at the first consistent tick (recover_after is for
    # INS that failed through doubtful marks; at hourly ticks it would be 10 h of V otherwise)
    assert ticks(integ, healthy(rng, 1), t0=51) == [VALID] * 3


def test_a_failed_ins_needs_recover_after_consistent_ticks() -> None:
    rng = np.random.default_rng(3)
    integ = integrity()
    ticks(integ, healthy(rng, 200))
    marks = []
    for i, row in enumerate(healthy(rng, 4)):
        row[1] = (row[1][0] + 40.0, row[1][1], row[1][2])
        marks.append(ticks(integ, [row], t0=200 + i)[1])
    assert marks == [VALID, DOUBTFUL, DOUBTFUL, INVALID]  # marked at its second tick; fail_after = 3
    # back to its healthy errors: valid at the 10th tick in a row (recover_after) at which its
    # statistic is below HOLD of the threshold (the hysteresis of a failed INS), not before
    run, recovered = 0, None
    for i, row in enumerate(healthy(rng, 60)):
        mark = ticks(integ, [row], t0=204 + i)[1]
        run = run + 1 if integ.exceedance[1] <= HOLD else 0
        if run < 10:
            assert mark == INVALID, i
        else:
            recovered = i
            assert mark == VALID, i
            break
    assert recovered is not None and recovered >= 9


@pytest.mark.timeout(120)
def test_standing_offset_with_apriori_through_trinav_analyze(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """INS-2 60 m north of the truth from the first second (15 × its 4 m noise).  Without a
    priori RMSE it is its own error and inflates the others' m; with apriori_* = 4 m it is
    marked invalid once the windows hold min_samples, and left out of the mean the others'
    windows learn from, so their m stays near their own noise."""
    from conftest import run_trinav
    from expected import gga, hdt, rmc

    rng = np.random.default_rng(8)
    paths = []
    for j, s in enumerate((3.0, 4.0, 3.5)):
        path = tmp_path / f"ins{j + 1}.nmea"
        with open(path, "w", newline="") as fh:
            for k in range(300):
                north, east = rng.normal(0.0, s, 2)
                north += 60.0 if j == 1 else 0.0
                lat, lon = LAT0 + north * DEG_N, LON0 + east * DEG_E
                fh.write(
                    rmc(START + k, lat, lon) + gga(START + k, lat, lon) + hdt(250.0 + rng.normal(0, 0.02))
                )
        paths.append(str(path))

    def m_lat(apriori: bool) -> tuple[list[float], list[str]]:
        cfg = tmp_path / "trinav.toml"
        prior = "apriori_lat = 4.0\napriori_lon = 4.0\n" if apriori else ""
        cfg.write_text(
            "[sampling]\ninterval = 1\nwindow = 120\nmax_age = 0.5\nmin_samples = 10\n"
            + "".join(f'[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n{prior}' for _ in range(3))
            + '[[output]]\ndriver = "stdout"\nsentences = ["TNVA"]\n'
        )
        res = run_trinav("analyze", "--config", str(cfg), *paths)
        assert res.returncode == 0, res.stderr
        rows = [TNVA.parse(x, "TNV") for x in res.stdout.splitlines() if x.startswith("$PTNVA")]
        last = rows[-3:]
        return [r["m_lat"] for r in last if r["ins"] == 1], [r["status"] for r in last]

    blind, blind_status = m_lat(False)
    told, told_status = m_lat(True)
    assert blind_status == ["A", "A", "A"] and blind[0] > 15.0  # 60 m / 3 · 1.32 in INS-1's m
    assert told_status == ["P", "V", "P"] and told[0] < 6.0  # INS-1's own 3 m, k-scaled


def test_two_invalid_ins_and_one_valid() -> None:
    """INS-3 failed; INS-1 is silent for a tick, so it is invalid too; when INS-1 returns only
    INS-2 is trusted and the two candidates are tested with it (this crashed: an unsorted
    pair).  INS-1 is back at once (it was only silent), INS-3 stays out while it is off."""
    rng = np.random.default_rng(4)
    integ = integrity()
    ticks(integ, healthy(rng, 300, (1.0, 1.0, 1.0)))
    for i, row in enumerate(healthy(rng, 4, (1.0, 1.0, 1.0))):
        row[2] = (row[2][0] + 30.0, row[2][1], row[2][2])
        ticks(integ, [row], t0=300 + i)
    assert integ.marks[2] == INVALID
    silent = healthy(rng, 1, (1.0, 1.0, 1.0))[0]
    silent[0] = None
    silent[2] = (silent[2][0] + 30.0, silent[2][1], silent[2][2])
    assert ticks(integ, [silent], t0=304) == [INVALID, VALID, INVALID]
    back = healthy(rng, 1, (1.0, 1.0, 1.0))[0]
    back[2] = (back[2][0] + 30.0, back[2][1], back[2][2])
    assert ticks(integ, [back], t0=305) == [VALID, VALID, INVALID]


def _write_logs(tmp_path, errors) -> list[str]:  # type: ignore[no-untyped-def]
    """One NMEA log per INS from ``errors[j][k]`` = (north m, east m) at second k, around
    58°06' N (not a whole degree: minutes that round to 60.0000 are a rejected line)."""
    from expected import gga, hdt, rmc

    paths = []
    for j, rows in enumerate(errors):
        path = tmp_path / f"ins{j + 1}.nmea"
        with open(path, "w", newline="") as fh:
            for k, (north, east) in enumerate(rows):
                lat, lon = LAT0 + 0.1 + north * DEG_N, LON0 + east * DEG_E
                fh.write(rmc(START + k, lat, lon) + gga(START + k, lat, lon) + hdt(250.0))
        paths.append(str(path))
    return paths


def _analyze_statuses(tmp_path, paths: list[str], window: int) -> dict[int, list[str]]:  # type: ignore[no-untyped-def]
    """``trinav analyze`` at 1 s ticks: each INS's PTNVA status letters, tick by tick."""
    from conftest import run_trinav

    cfg = tmp_path / "trinav.toml"
    cfg.write_text(
        f"[sampling]\ninterval = 1\nwindow = {window}\nmax_age = 0.5\nmin_samples = 10\n"
        + "".join('[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n' for _ in paths)
        + '[[output]]\ndriver = "stdout"\nsentences = ["TNVA"]\n'
    )
    res = run_trinav("analyze", "--config", str(cfg), *paths)
    assert res.returncode == 0, res.stderr
    out: dict[int, list[str]] = {j + 1: [] for j in range(len(paths))}
    for line in res.stdout.splitlines():
        if line.startswith("$PTNVA"):
            values = TNVA.parse(line, "TNV")
            out[values["ins"]].append(values["status"])
    return out


def gauss_markov_errors(
    rng: np.random.Generator, seconds: int, sigma: float, tau: float, onset: int, step: float
) -> list[list[tuple[float, float]]]:
    """North/east errors (m) of three INS at 1 s: first-order Gauss–Markov (σ, τ) plus 5 cm
    of white noise; from second ``onset`` on, INS-3 is ``step``·σ north."""
    a = math.exp(-1.0 / tau)
    errors = []
    for j in range(3):
        x = rng.normal(0.0, sigma, 2)
        rows = []
        for k in range(seconds):
            x = a * x + sigma * math.sqrt(1.0 - a * a) * rng.normal(0.0, 1.0, 2)
            north, east = x + rng.normal(0.0, 0.05, 2)
            if j == 2 and k >= onset:
                north += step * sigma
            rows.append((float(north), float(east)))
        errors.append(rows)
    return errors


@pytest.mark.timeout(120)
def test_step_on_slowly_varying_errors_through_trinav_analyze(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Gauss–Markov errors (τ = 600 s, σ 5 m) at 1 s ticks with a 300 s window: the window
    holds about one effective sample, so the level of an INS's residual cannot be judged; a
    step of 10 σ on INS-3 is found at once by the tick-to-tick change and marked at its
    second tick (A, D, D, V), and the two others stay valid throughout."""
    rng = np.random.default_rng(7)
    seconds, onset, sigma, tau = 900, 600, 5.0, 600.0
    errors = gauss_markov_errors(rng, seconds, sigma, tau, onset, 10.0)
    st = _analyze_statuses(tmp_path, _write_logs(tmp_path, errors), window=300)
    # the first tick is START, the log's first reading (analyze samples it): tick k is index k
    assert st[3][onset : onset + 4] == ["A", "D", "D", "V"]
    assert all(s == "V" for s in st[3][onset + 4 :])  # held while the fault lasts
    for ins in (1, 2):
        assert "D" not in st[ins][20:] and "V" not in st[ins][20:onset], ins


@pytest.mark.timeout(180)
def test_no_healthy_ins_marked_over_a_long_fault_through_trinav_analyze(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A 100 m step on INS-2 for 2400 ticks: once it is out, INS-1 and INS-3 are a pair tested
    at the per-tick false-alarm rate, where one noise peak used to mark both (seeds 1 to 8 of
    this case: 5 of 8 runs, 3 times in this one).  They must disagree at two ticks in a row:
    neither is marked (0 of 8)."""
    rng = np.random.default_rng(1)
    seconds, onset = 2600, 150
    errors = []
    for j, s in enumerate((3.0, 4.0, 3.5)):
        rows = []
        for k in range(seconds):
            north, east = rng.normal(0.0, s, 2)
            if j == 1 and k >= onset:
                north += 100.0
            rows.append((float(north), float(east)))
        errors.append(rows)
    st = _analyze_statuses(tmp_path, _write_logs(tmp_path, errors), window=60)
    assert st[2][onset : onset + 4] == ["A", "D", "D", "V"]  # tick k is index k (first tick START)
    for ins in (1, 3):
        marked = [k for k, s in enumerate(st[ins]) if k >= onset and s in ("D", "V")]
        assert marked == [], (ins, marked[:5])


def test_pooled_tails_by_hand() -> None:
    """Σz² and Σz⁴ over every value of the pool, position channels together, heading apart:
    z = ±1, ±2 repeated, n = 500: 500·4250 / 1250² − 3 = −1.64; nothing below 500 values."""
    tails = Tails()
    windows = [ScalarWindow(100.0) for _ in range(3)]
    for w in windows:
        for k in range(50):  # Σx²/n = 1: each value is its own z
            w.push(float(k), 1.0)
    for k in range(500):
        values = [None, None, None]
        values[k % 2] = (1.0, -1.0, 2.0, -2.0)[k % 4]
        tails.add(tuple(values), windows)  # north and east pool
        if k == 498:
            assert tails.kurtosis(0) is None  # 499 values
    assert tails.kurtosis(0) == pytest.approx(500 * 4250 / 1250**2 - 3.0) == pytest.approx(-1.64)
    assert tails.kurtosis(1) == tails.kurtosis(0)
    assert tails.kurtosis(2) is None  # heading has its own pool


def test_pooled_tails_z_is_over_the_window_before_the_value() -> None:
    """z = x / √(Σx²/n) of the window as it is before x enters it; none before TAIL_START
    values; the rounded kurtosis the thresholds use follows every value added."""
    tails = Tails()
    windows = [ScalarWindow(1e9) for _ in range(3)]
    stat = Statistic(1e9, tails)
    stat.windows = windows
    for k in range(TAIL_START):
        stat.learn(float(k), (2.0, None, 3.0))  # Σx²/n = 4 north, 9 heading
    assert tails.count == [0, 0]  # the window had fewer than TAIL_START values at each
    stat.learn(float(TAIL_START), (4.0, None, -3.0))  # z = 4 / 2 north, −3 / 3 heading
    assert tails.count == [1, 1]
    assert tails.s2 == [4.0, 1.0] and tails.s4 == [16.0, 1.0]
    rng = np.random.default_rng(11)
    for k in range(2 * TAIL_SAMPLES):
        stat.learn(float(TAIL_START + 1 + k), tuple(rng.standard_t(5, 3)))
        for g, c in ((0, 0), (1, 2)):
            fresh = tails.kurtosis(c)
            assert tails.rounded_kurtosis(g) == (None if fresh is None else round1(fresh))


def test_w_tests_taken_later_are_those_of_their_tick() -> None:
    """The w-tests are computed only when an episode takes them in, up to SHORT_MEAN − 1
    ticks after theirs (the statistics have learnt since): marks, exceedances and evidence
    are those of w-tests computed at their own tick, through faults that open episodes."""

    class Eager(Integrity):
        def _w_tests(self, members: list[int]) -> WTests:
            tests = super()._w_tests(members)
            tests.value()
            return tests

    cfg = parse(config())
    lazy = Integrity(3, cfg.integrity, width=1e9, min_samples=10)
    eager = Eager(3, cfg.integrity, width=1e9, min_samples=10)
    rng = np.random.default_rng(8)
    # slowly varying errors (Gauss–Markov, φ = 0.98) beside white noise: the w-tests take
    # the change, whose covariance is learnt at every consistent tick
    drift = np.zeros((3, 3))
    rows = []
    for i in range(900):
        drift = 0.98 * drift + rng.normal(0.0, 1.0, (3, 3))
        row = [tuple(drift[j] + rng.normal(0.0, 0.3, 3)) for j in range(3)]
        if 300 <= i < 340:  # a step on INS-2, north
            row[1] = (row[1][0] + 12.0, row[1][1], row[1][2])
        if 600 <= i < 700 and i % 9 == 0:  # single peaks on INS-3, east
            row[2] = (row[2][0], row[2][1] + 6.0, row[2][2])
        rows.append(row)
    opened = 0
    for i, row in enumerate(rows):
        assert ticks(lazy, [row], t0=i) == ticks(eager, [row], t0=i), i
        assert lazy.exceedance == eager.exceedance, i
        assert lazy.evidence == eager.evidence, i
        assert (lazy.leader, lazy.undecided) == (eager.leader, eager.undecided), i
        opened += any(lazy.evidence)
    assert opened > 0  # episodes opened: the w-tests were taken in


class Moments:
    """A statistic whose second moment is given (what ``_whitened`` reads)."""

    def __init__(self, v: float) -> None:
        self.v = v

    def second_moment(self, c: int, min_samples: int) -> float:
        return self.v


def test_w_test_by_hand() -> None:
    """σ 1 : 2 : 4, a step of 8 on INS b.  V_ac = 17, V_bc = 20, V_ab = 5, so the covariance
    of d = (y_a − y_c, y_b − y_c) is S = [[17, 16], [16, 20]] (16 = (17 + 20 − 5)/2), det 84,
    S⁻¹d = (−128, 136)/84 for d = (0, 8).  w² = (aᵀS⁻¹d)² / aᵀS⁻¹a: INS a (1, 0):
    (128/84)²/(20/84) = 16384/1680; INS b (0, 1): 136²/(84·17) = 18496/1428; INS c (−1, −1):
    (8/84)²/(5/84) = 64/420.  The stepped INS has the largest, the others follow from the
    correlation of three observations; growth 2 halves them all."""
    integ = integrity()
    stats = {(0, 2): Moments(17.0), (1, 2): Moments(20.0), (0, 1): Moments(5.0)}
    out = integ._whitened(stats, (0, 1, 2), 0, 0.0, 8.0, 1.0)  # type: ignore[arg-type]
    assert out is not None
    (wa, wb, wc), trace = out
    assert (wa, wb, wc) == pytest.approx((16384 / 1680, 18496 / 1428, 64 / 420))
    assert trace == 37.0
    slow = integ._whitened(stats, (0, 1, 2), 0, 0.0, 8.0, 2.0)  # type: ignore[arg-type]
    assert slow is not None
    assert slow[0] == pytest.approx((wa / 2, wb / 2, wc / 2)) and slow[1] == 74.0
    singular = {(0, 2): Moments(1.0), (1, 2): Moments(1.0), (0, 1): Moments(0.0)}  # d1 ≡ d2
    assert integ._whitened(singular, (0, 1, 2), 0, 1.0, 1.0, 1.0) is None  # type: ignore[arg-type]


Errors = list[list[tuple[float, float]]]


def _schuler_errors(seed: int, faulty: int, size: float, seconds: int, onset: int) -> Errors:
    """Three INS whose errors are one oscillation of a common period (60 s at 1 s ticks, the
    Schuler oscillation scaled down) of amplitude 10 : 20 : 40 m, north and east in
    quadrature, phases within ±0.4 rad of each other (nearly in phase), plus 0.2 m of white
    noise; from ``onset`` a step of ``size`` × its RMSE on INS ``faulty`` in north and east."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0.0, 2.0 * math.pi)
    errors = []
    for j, amp in enumerate((10.0, 20.0, 40.0)):
        ph = phase + rng.uniform(-0.4, 0.4)
        rows = []
        for k in range(seconds):
            w = 2.0 * math.pi * k / 60.0 + ph
            north, east = amp * math.sin(w) + rng.normal(0.0, 0.2), amp * math.cos(w) + rng.normal(0.0, 0.2)
            if j == faulty and k >= onset:
                north, east = north + size * amp / math.sqrt(2.0), east + size * amp / math.sqrt(2.0)
            rows.append((float(north), float(east)))
        errors.append(rows)
    return errors


@pytest.mark.timeout(180)
@pytest.mark.parametrize("seed", [0, 5])
def test_step_on_the_best_of_in_phase_oscillating_ins_through_trinav_analyze(tmp_path, seed: int) -> None:  # type: ignore[no-untyped-def]
    """A 5 × RMSE step on the most precise of three INS whose errors oscillate with one
    period, nearly in phase: the plain change since the last tick keeps the shared
    oscillation, and at these seeds a healthy INS was marked from the 103rd (seed 0) and
    138th (seed 5) fault tick on, by the two left tested against each other.  The AR(2)
    prediction of the differences removes the oscillation: the step is INS-1's, marked at its
    second tick (A, D, D, V), and neither other INS is ever marked."""
    seconds, onset = 900, 600
    errors = _schuler_errors(seed, faulty=0, size=5.0, seconds=seconds, onset=onset)
    st = _analyze_statuses(tmp_path, _write_logs(tmp_path, errors), window=300)
    assert st[1][onset : onset + 4] == ["A", "D", "D", "V"], st[1][onset - 2 : onset + 5]
    for ins in (2, 3):
        marked = [k for k, s in enumerate(st[ins]) if k >= 20 and s in ("D", "V")]
        assert marked == [], (ins, marked[:5])


def test_isolation_margin_by_hand() -> None:
    """2·ln(1/false_alarm): 2·ln 1000 = 13.8155 at the default 10⁻³, 2·ln 10⁴ = 18.4207."""
    assert isolation_margin(1e-3) == pytest.approx(13.815511, abs=1e-6)
    assert isolation_margin(1e-4) == pytest.approx(18.420681, abs=1e-6)


def test_yule_walker_and_prediction_by_hand() -> None:
    """A sinusoid sampled at θ = π/3 a tick has ρ₁ = cos θ = 0.5, ρ₂ = cos 2θ = −0.5:
    φ₁ = 0.5·1.5/0.75 = 1, φ₂ = (−0.5 − 0.25)/0.75 = −1 (x_t = 2cos θ·x_{t−1} − x_{t−2}).
    A Gauss–Markov series, ρ₂ = ρ₁² = 0.81: φ₁ = 0.9·0.19/0.19 = 0.9, φ₂ = 0.  White: 0, 0."""
    assert yule_walker(0.5, -0.5) == pytest.approx((1.0, -1.0))
    assert yule_walker(0.9, 0.81) == pytest.approx((0.9, 0.0))
    assert yule_walker(0.0, 0.0) == pytest.approx((0.0, 0.0))
    # sin(kθ) from sin 0 = 0 and sin θ = 0.866: two ticks on, sin 3θ = 0; ψ = 1, 1: growth 2;
    # three ticks on, sin 4θ = −0.866, ψ₂ = 1·1 − 1·1 = 0: growth still 2
    s60 = math.sin(math.pi / 3)
    assert prediction(s60, 0.0, 2, (1.0, -1.0)) == pytest.approx((0.0, 2.0), abs=1e-12)
    assert prediction(s60, 0.0, 3, (1.0, -1.0)) == pytest.approx((-s60, 2.0))
    # Gauss–Markov: 0.9² of the last value two ticks on, growth 1 + 0.81
    assert prediction(10.0, 3.0, 2, (0.9, 0.0)) == pytest.approx((8.1, 1.81))
    # the clamp: no explosive law (φ₂ ≤ 1 − |φ₁|)
    phi1, phi2 = yule_walker(0.99, 0.5)
    assert phi2 >= -1.0 and abs(phi1) <= 1.0 - phi2 + 1e-12


def test_dynamics_until_enough_triplets_is_the_change() -> None:
    """Fewer than DYNAMICS triplets: (1, 0), the plain change since the last tick; then the
    pooled Yule–Walker of the triplets of a sinusoid at θ = π/3."""
    dyn = Dynamics()
    x = [math.sin(k * math.pi / 3) for k in range(DYNAMICS + 2)]

    def north(k: int) -> tuple[float, None, None]:
        return (x[k], None, None)

    spread = (1.0, None, None)  # x over √1: as it is
    for k in range(2, DYNAMICS + 1):
        dyn.add(north(k), north(k - 1), north(k - 2), spread)
    assert dyn.coefficients(0) == (1.0, 0.0)  # DYNAMICS − 1 triplets
    dyn.add(north(DYNAMICS + 1), north(DYNAMICS), north(DYNAMICS - 1), spread)
    assert dyn.coefficients(0) == pytest.approx((1.0, -1.0), abs=0.05)
    assert dyn.coefficients(1) == (1.0, 0.0)  # each channel apart


def test_thresholds_are_scipys_ufuncs_bit_for_bit() -> None:
    """The thresholds call scipy.special's scalar kernels: the same doubles as its ufuncs."""
    from scipy import special

    for alpha in (1e-3 / 18, 1e-3 / 6, 1e-3 / 2, 1e-4):
        for n_eff in [1.0, 1.5, 2.0, 3.3, 10.0, 57.1, 144.0, 999.9, 86400.0, 1e7]:
            for kurt in (0.0, 0.4, 3.0):
                p = 1.0 - alpha / 2.0
                tails = max(pearson_quantile(1.0 - alpha, kurt) / float(special.ndtri(p)), 1.0)
                one = float(special.stdtrit(n_eff, p)) * tails
                two = math.sqrt(2.0 * float(special.fdtri(2.0, n_eff, 1.0 - alpha))) * tails
                assert struct.pack("d", threshold(alpha, n_eff, kurt)) == struct.pack("d", one)
                assert struct.pack("d", threshold_2d(alpha, n_eff, kurt)) == struct.pack("d", two)


def test_two_channel_threshold_by_hand() -> None:
    """P(F₂,ν > f) = (1 + 2f/ν)^(−ν/2), so K₂ = √(2f) with f = (ν/2)(α^(−2/ν) − 1): at
    α = 10⁻⁴, ν = 10: f = 5·(10^0.8 − 1) = 26.548, K₂ = 7.2867; many samples: the χ² with
    two degrees of freedom, √(−2 ln 10⁻⁴) = 4.2919.  Heavy tails widen it, a bounded law
    does not narrow it."""
    assert threshold_2d(1e-4, 10.0, 0.0) == pytest.approx(math.sqrt(10.0 * (10**0.8 - 1.0)), rel=1e-6)
    assert threshold_2d(1e-4, 10.0, 0.0) == pytest.approx(7.2867, abs=1e-4)
    assert threshold_2d(1e-4, 1e9, 0.0) == pytest.approx(math.sqrt(-2.0 * math.log(1e-4)), rel=1e-5)
    assert threshold_2d(1e-4, 1e9, -1.2) == threshold_2d(1e-4, 1e9, 0.0)
    assert threshold_2d(1e-4, 1e9, 3.0) > threshold_2d(1e-4, 1e9, 0.0)


@pytest.mark.timeout(240)
def test_a_step_on_slowly_varying_errors_is_held_until_it_ends_through_trinav_analyze(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Gauss–Markov errors (τ = 200 s, σ 5 m) at 1 s ticks, a 1200 s window, a 5 σ step on
    INS-3 for the last 1200 s.  The prediction from before the fault decorrelates over τ,
    and the level's threshold is wide (the window holds a few effective samples): judged by
    the level alone, INS-3 was valid again 302 s into the fault.  It comes back only once
    its fault is seen to end, a step back: V to the end, and the others are never marked."""
    rng = np.random.default_rng(0)
    seconds, onset, sigma, tau = 2500, 1300, 5.0, 200.0
    errors = gauss_markov_errors(rng, seconds, sigma, tau, onset, 5.0)
    st = _analyze_statuses(tmp_path, _write_logs(tmp_path, errors), window=1200)
    first = next(k for k in range(onset, seconds) if st[3][k] == "V")
    assert first <= onset + 6, first
    assert all(s == "V" for s in st[3][first:]), [k for k in range(first, seconds) if st[3][k] != "V"][:5]
    for ins in (1, 2):
        marked = [k for k, s in enumerate(st[ins]) if k >= 20 and s in ("D", "V")]
        assert marked == [], (ins, marked[:5])


def test_round1_is_pythons_round_to_one_decimal() -> None:
    """round1(x) is round(x, 1) bit for bit, at and beside the ties x.x5 too."""
    rng = np.random.default_rng(3)
    values = [float(v) for v in rng.uniform(-50.0, 50.0, 20000)] + [
        float(v) for v in rng.uniform(0.0, 1e7, 2000)
    ]
    for k in range(-2000, 2000):
        tie = (k + 0.5) / 10.0
        values += [tie, math.nextafter(tie, math.inf), math.nextafter(tie, -math.inf)]
    values += [0.0, -0.0, -0.04, 0.04, 2.675, 1e12, -1e12, math.inf, -math.inf]
    for v in values:
        assert struct.pack("d", round1(v)) == struct.pack("d", round(v, 1)), v
    assert math.isnan(round1(math.nan))


def test_whiten_is_baardas_w_test_on_the_full_covariance() -> None:
    """(w_i² = (a_i'S⁻¹d)² / a_i'S⁻¹a_i for a = (1, 0), (0, 1), (−1, −1), trace S) against
    numpy's solve over random pairs' second moments and differences."""
    rng = np.random.default_rng(9)
    for _ in range(200):
        sigma2 = rng.uniform(0.1, 10.0, 3)  # σ_a², σ_b², σ_c²
        v_ac, v_bc, v_ab = sigma2[0] + sigma2[2], sigma2[1] + sigma2[2], sigma2[0] + sigma2[1]
        growth = float(rng.uniform(1.0, 2.0))
        d = rng.normal(0.0, 3.0, 2)
        out = _whiten(v_ac, v_bc, v_ab, float(d[0]), float(d[1]), growth)
        assert out is not None
        s = np.array([[v_ac, sigma2[2]], [sigma2[2], v_bc]]) * growth
        inv_d = np.linalg.solve(s, d)
        for a, w in zip(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]]), out[0], strict=True):
            assert w == pytest.approx((a @ inv_d) ** 2 / (a @ np.linalg.solve(s, a)), rel=1e-9)
        assert out[1] == pytest.approx(np.trace(s), rel=1e-12)
    assert _whiten(None, 1.0, 1.0, 0.0, 1.0, 1.0) is None


def test_residual_against_two_is_the_weighted_sum() -> None:
    """Three INS: INS j less the weighted mean of the other two, Σ w_k·(y_j − y_k) / Σ w_k
    summed by math.fsum (exactly rounded), channel by channel, with a missing value, a
    missing weight (equal weights) and a missing INS value (the other alone)."""
    rng = np.random.default_rng(4)
    for _ in range(500):
        dev = [tuple(float(v) for v in rng.normal(0.0, 5.0, 3)) for _ in range(3)]
        weights = [tuple(float(v) for v in rng.uniform(0.01, 4.0, 3)) for _ in range(3)]
        dev[2] = (dev[2][0], None, dev[2][2])  # INS c has no east
        weights[1] = (weights[1][0], weights[1][1], None)  # INS b's heading weight unknown
        for j in range(3):
            others = [k for k in range(3) if k != j]
            got = _residual(dev, j, others, weights)  # type: ignore[arg-type]
            for c in range(3):
                x = dev[j][c]
                terms = [(weights[k][c], dev[k][c]) for k in others if dev[k][c] is not None]
                if x is None:
                    assert got[c] is None
                    continue
                if any(w is None for w, _ in terms):
                    terms = [(1.0, y) for _, y in terms]
                want = math.fsum(w * (x - y) for w, y in terms) / math.fsum(w for w, _ in terms)  # type: ignore[operator, misc]
                assert got[c] == want, (j, c)


def test_one_tick_prediction_is_the_ar2_step() -> None:
    """k = 1: φ₁·ref + φ₂·prev, the variance not grown; k = 2 the same law applied twice."""
    assert prediction(2.0, 1.0, 1, (0.5, -0.25)) == (0.5 * 2.0 - 0.25 * 1.0, 1.0)
    assert prediction(2.0, 1.0, 2, (0.5, -0.25)) == (0.5 * 0.75 - 0.25 * 2.0, 1.0 + 0.25)
