"""The validation harness (trinav.tools.montecarlo): its figures pinned on a hand-made trace, the
fault cases' shortcut equal to separate runs, and what the matrix says about the estimator
where that does not depend on the integrity rules (coverage of L on Gaussian laws, the
bias of each method).  A few seconds: voyages of 3 days at 600 s ticks."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from trinav.config import parse
from trinav.core.geometry import meridian_radius
from trinav.core.pipeline import Pipeline
from trinav.tools import validate
from trinav.tools.montecarlo import (
    CHI2_2DOF_95,
    ERROR_LAWS,
    START,
    FaultCase,
    Geometry,
    Setting,
    Trace,
    config_dict,
    drive,
    fault_cases,
    markdown,
    matrix,
    run_figures,
    run_voyage,
)
from trinav.tools.simulator import ErrorModel, simulate

SMALL = Geometry(interval=600.0, window=6000.0, days=40 * 600.0 / 86_400.0)  # 40 ticks, warm-up 10


def test_geometry_of_the_matrix() -> None:
    g = Geometry()
    assert (g.ticks, g.warmup, g.onset) == (432, 144, 216)  # 3 days, 24 h, faults from 36 h
    assert (SMALL.ticks, SMALL.warmup, SMALL.onset) == (40, 10, 17)
    names = [c.name for c in fault_cases()]
    assert len(names) == 16 and len(set(names)) == 16
    assert names[0] == "none" and "step 10x INS2" in names and "ramp 1x/h INS3" in names
    assert "offset 5x INS1" in names
    # the command lists the laws without importing the harness (and scipy) at start-up
    assert validate.LAWS == ERROR_LAWS and set(validate.QUICK_LAWS) <= set(ERROR_LAWS)
    assert set(validate.QUICK_FAULTS) <= set(names)


def test_figures_of_a_hand_made_trace() -> None:
    white = replace(ErrorModel().scaled(0.0), noise_m=10.0, noise_deg=0.01, law="white")
    models = (white, white.scaled(2.0), white.scaled(4.0))
    voyage = simulate(START, SMALL.ticks * 600.0, 1 / 600.0, seed=3, models=models)
    case = FaultCase("step", 2, 5.0)  # INS 3 from tick 17
    ticks, n = SMALL.ticks, 3
    tr = Trace.empty(ticks, n)
    truth = np.array([[m.rms(c) for c in ("lat", "lon", "hdg")] for m in models])
    tr.rmse[:] = truth * (1.0 + 0.1 * np.arange(1, 4))[:, None]  # bias +0.1, +0.2, +0.3
    errors = np.stack([voyage.err_north_m, voyage.err_east_m, voyage.err_hdg_deg], axis=-1).transpose(1, 0, 2)
    inside = (np.arange(ticks) % 2 == 0) | (np.arange(ticks) >= 30)  # windows 10-19, 20-29: half; 30-39 all
    tr.limit[:] = np.abs(errors) * np.where(inside, 2.0, 0.5)[:, None, None]
    for k, j, mark in ((5, 0, 2), (12, 0, 1), (14, 2, 1), (19, 2, 1), (20, 2, 2), (20, 1, 1), (25, 1, 1)):
        tr.marks[k, j] = mark
    north = np.zeros(ticks)
    north[19] = 500.0  # at exclusions (INS 3 marked at 19, INS 2 at 20): not counted
    north[30:] += 50.0  # the one step that counts
    north[35:] += 80.0  # INS 3 leaves the fused position at 35: not counted
    tr.used[:] = True
    tr.used[35:, 2] = False
    tr.fused[:, 0] = voyage.true_lat + np.degrees(north / meridian_radius(voyage.true_lat))
    tr.fused[:, 1] = voyage.true_lon
    tr.cov[:] = (100.0, 400.0, 0.0)
    tr.cov[10] = np.nan

    f = run_figures(tr, voyage, case, SMALL, 0.95)
    for j in range(3):
        for ch in ("lat", "lon", "hdg"):
            assert f[f"bias_{ch}_ins{j + 1}"] == pytest.approx(0.1 * (j + 1))
    assert f["coverage"] == pytest.approx(20 / 30) and f["coverage_hdg"] == pytest.approx(20 / 30)
    assert f["below_p"] == pytest.approx(2 / 3)  # two of three windows, every INS and channel
    # 30 scored ticks × 3 INS, less INS 3's 23 faulty ticks; marks at 12, 14, 20 (INS 2), 25
    assert f["false_marks"] == pytest.approx(4 / 67)
    assert f["misattributed_ticks"] == pytest.approx(1 / 23)  # tick 25: INS 2 marked, INS 3 not
    assert f["misattributed_run"] == 1.0
    assert (f["delay"], f["detected"], f["within_3"]) == (2.0, 1.0, 1.0)
    dn, de = np.diff(voyage.err_north_m, axis=1), np.diff(voyage.err_east_m, axis=1)
    own = np.hypot(dn, de).max(axis=0)  # the INS the fused fix used at both epochs: all three at 29
    assert f["fused_step_m"] == pytest.approx(50.0, abs=1e-6)
    assert f["fused_step_ratio"] == pytest.approx(50.0 / own[29], rel=1e-6)
    # GST: inside while |north| ≤ √(5.991·100) m: ticks 11-18 and 20-29 of the 29 with a covariance
    assert math.sqrt(CHI2_2DOF_95 * 100.0) < 50.0
    assert f["gst_coverage"] == pytest.approx(18 / 29) and f["gst_available"] == pytest.approx(29 / 30)

    quiet = run_figures(tr, voyage, FaultCase("none"), SMALL, 0.95)
    assert math.isnan(quiet["delay"]) and math.isnan(quiet["misattributed_ticks"])
    assert quiet["false_marks"] == pytest.approx(6 / 90)  # every INS healthy: all six scored marks


@pytest.mark.timeout(60)
def test_fault_cases_equal_separate_runs() -> None:
    # the step and ramp cases continue a copy of the no-fault pipeline from the onset
    geometry = Geometry(days=1.5, window=43_200.0)
    setting = Setting("gauss_markov", (1.0, 2.0, 1.3), 0.3, "paper")
    cases = (
        FaultCase("none"),
        FaultCase("step", 1, 5.0),
        FaultCase("ramp", 0, 1.0),
        FaultCase("offset", 2, 5.0),
    )
    shortcut = run_voyage(setting, cases, run=2, seed=80, geometry=geometry)
    config = parse(config_dict("paper", geometry))
    models = setting.models()
    rmse = np.array([[m.rms("north"), m.rms("east")] for m in models])
    signs = np.random.default_rng(np.random.SeedSequence(82, spawn_key=(7,))).choice([-1.0, 1.0], 2)
    for case in cases:
        fault = case.fault(rmse, signs, geometry)
        voyage = simulate(
            START,
            geometry.ticks * geometry.interval,
            1 / geometry.interval,
            seed=82,
            models=models,
            common=0.3,
            faults=() if fault is None else (fault,),
        )
        trace = Trace.empty(geometry.ticks, 3)
        drive(Pipeline(config, kinds=()), voyage, 0, geometry.ticks, trace)
        alone = run_figures(trace, voyage, case, geometry, 0.95)
        assert alone.keys() == shortcut[case].keys()
        for key, value in alone.items():
            assert value == pytest.approx(shortcut[case][key], nan_ok=True), (case.name, key)
    assert shortcut[cases[1]]["bias_lat_ins2"] > shortcut[cases[0]]["bias_lat_ins2"]  # the fault is there


@pytest.mark.timeout(120)
@pytest.mark.parametrize("law", ["white", "gauss_markov"])
def test_coverage_of_the_limiting_error_on_gaussian_laws(law: str) -> None:
    rows = matrix([Setting(law, (1.0, 2.0, 1.3), 0.0, "paper")], [FaultCase("none")], runs=8, seed=50_000)
    row = rows[0]
    mean, se = row.mean("coverage"), row.se("coverage")
    assert mean + 3.0 * se >= 0.95, (mean, se)
    if law == "white":  # content P on average: not the 0.99+ of an upper confidence factor on the RMS
        assert mean - 3.0 * se <= 0.985, (mean, se)


@pytest.mark.timeout(120)
def test_grubbs_limiting_error_and_gst_are_calibrated_on_unequal_white_ins() -> None:
    # the best of σ 1 : 2 : 4 has a Grubbs σ of few degrees of freedom (g = 0.023 of the
    # window's): L and the fused covariance widen by them, where an L from the window's ν
    # covered 0.94 and the GST ellipse 0.83
    (row,) = matrix(
        [Setting("white", (1.0, 2.0, 4.0), 0.0, "grubbs")], [FaultCase("none")], runs=8, seed=60_000
    )
    mean, se = row.mean("coverage"), row.se("coverage")
    assert mean + 3.0 * se >= 0.95 and mean - 3.0 * se <= 0.985, (mean, se)
    gst, gse = row.mean("gst_coverage"), row.se("gst_coverage")
    assert gst + 3.0 * gse >= 0.95, (gst, gse)


@pytest.mark.timeout(120)
def test_bias_fixed_k_versus_grubbs_on_unequal_ins() -> None:
    settings = [Setting("white", (1.0, 2.0, 1.3), 0.0, m) for m in ("paper", "grubbs")]
    paper, grubbs = matrix(settings, [FaultCase("none")], runs=8, seed=70_000)
    for j in (1, 2, 3):
        key = f"bias_lat_ins{j}"
        assert abs(grubbs.mean(key)) <= 3.0 * grubbs.se(key) + 0.05, (key, grubbs.mean(key), grubbs.se(key))
    # the seed's fixed k (1.32 lat, 1.49 lon) takes the best INS (1 : 2 : 1.3) for worse than it is
    assert paper.mean("bias_lat_ins1") > 0.15 and paper.mean("bias_lon_ins1") > 0.25
    table = markdown([paper, grubbs]).splitlines()
    assert len(table) == 4 and all(line.count(" | ") == 16 for line in table[2:])
