"""The fused fix: inverse-variance weights, its covariance and error ellipse, by hand."""

from __future__ import annotations

import math
from itertools import pairwise

import pytest

from trinav.core.fusion import ellipse, ellipse_factor, fuse, pooled_dof
from trinav.core.records import INVALID, VALID, ChannelIndices, InsFix, InsIndices

LAT0, LON0 = 58.0, 9.5


def ix(
    j: int,
    m_lat: float,
    m_lon: float,
    m_hdg: float,
    r: float = 0.0,
    valid: bool = True,
    n: int = 50,
    dof: float | None = None,
):
    def ch(m: float) -> ChannelIndices:
        return ChannelIndices(n=n, rmse=m, kurtosis=0.0, kurtosis_bound=0.0, limiting_error=2 * m, dof=dof)

    return InsIndices(
        ins=j, tick=0.0, n=n, valid=valid, lat=ch(m_lat), lon=ch(m_lon), hdg=ch(m_hdg), correlation=r
    )


FIXES = [InsFix(58.0001, 9.5002, 359.0), InsFix(58.0004, 9.5001, 1.0), InsFix(58.0, 9.5, 2.0)]


def test_equal_weights_until_the_estimates_are_valid() -> None:
    fix = fuse(10.0, FIXES, [VALID] * 3, [None, None, None], 10)
    assert fix is not None and fix.cov_ne is None and fix.var_hdg is None
    assert fix.lat == pytest.approx((58.0001 + 58.0004 + 58.0) / 3, abs=1e-12)
    assert fix.lon == pytest.approx((9.5002 + 9.5001 + 9.5) / 3, abs=1e-12)
    assert fix.heading == pytest.approx(2.0 / 3.0, abs=1e-9)  # (−1 + 1 + 2)/3 across 0/360
    assert fix.used_position == (0, 1, 2)


def test_inverse_variance_weights_and_covariance() -> None:
    indices = [ix(0, 1.0, 2.0, 0.1, r=0.5), ix(1, 2.0, 2.0, 0.2), ix(2, 2.0, 4.0, 0.2, r=-0.5)]
    fix = fuse(10.0, FIXES, [VALID] * 3, indices, 10)
    assert fix is not None and fix.cov_ne is not None
    w_n = [1.0, 0.25, 0.25]
    w_e = [0.25, 0.25, 1 / 16]
    lat = sum(w * f.lat for w, f in zip(w_n, FIXES, strict=True)) / sum(w_n)
    lon = sum(w * f.lon for w, f in zip(w_e, FIXES, strict=True)) / sum(w_e)
    assert fix.lat == pytest.approx(lat, abs=1e-12) and fix.lon == pytest.approx(lon, abs=1e-12)
    var_n, var_e, cov = fix.cov_ne
    assert var_n == pytest.approx(1 / 1.5) and var_e == pytest.approx(1 / (0.5625))
    # Σ w_N w_E r σ_N σ_E / (W_N W_E) = (0.5/(1·2) − 0.5/(2·4)) / (1.5 · 0.5625)
    assert cov == pytest.approx((0.25 - 0.0625) / (1.5 * 0.5625))
    assert fix.heading == pytest.approx((100 * -1 + 25 * 1 + 25 * 2) / 150 % 360.0)
    assert fix.var_hdg == pytest.approx(1 / 150)


def test_ellipse_factor_is_the_f_law_over_chi_square() -> None:
    from scipy import stats

    # eᵀĈ⁻¹e = 2·F(2, ν) when Ĉ = C·χ²_ν/ν: its 0.95-quantile over χ²₂'s, 5.991465
    for nu in (1.0, 3.0, 8.0, 144.0):
        assert ellipse_factor(0.95, nu) == pytest.approx(
            2 * stats.f.ppf(0.95, 2, nu) / stats.chi2.ppf(0.95, 2), rel=1e-9
        )
    assert ellipse_factor(0.95, 8.0) == pytest.approx(8 * (0.05 ** (-2 / 8) - 1) / (-2 * math.log(0.05)))
    assert ellipse_factor(0.95, math.inf) == 1.0 and ellipse_factor(0.95, 0.5) == ellipse_factor(0.95, 1.0)
    assert pooled_dof([1.0, 1.0], [4.0, 4.0]) == pytest.approx(8.0)  # (Σv)²/Σv²/ν
    assert pooled_dof([1.0, 3.0], [math.inf, 6.0]) == pytest.approx(16 / (9 / 6))
    assert pooled_dof([1.0], [math.inf]) == math.inf


def test_covariance_is_widened_by_the_estimates_degrees_of_freedom() -> None:
    from scipy import stats

    plain = [ix(0, 1.0, 2.0, 0.1, r=0.5), ix(1, 2.0, 2.0, 0.2), ix(2, 2.0, 4.0, 0.2, r=-0.5)]
    given = [
        ix(0, 1.0, 2.0, 0.1, r=0.5, dof=4.0),
        ix(1, 2.0, 2.0, 0.2, dof=4.0),
        ix(2, 2.0, 4.0, 0.2, r=-0.5, dof=4.0),
    ]
    before = fuse(10.0, FIXES, [VALID] * 3, plain, 10)
    after = fuse(10.0, FIXES, [VALID] * 3, given, 10)
    assert before is not None and after is not None and before.cov_ne and after.cov_ne
    assert after.lat == before.lat and after.lon == before.lon  # the weights do not change
    # north: v = w²σ² = (1/1.5)²·1, (0.25/1.5)²·4 twice = 4/9, 1/9, 1/9: ν = (2/3)² / (18/81 / 4) = 8
    # east: w = 0.25, 0.25, 1/16 over 0.5625, σ 2, 2, 4
    v_e = [(0.25 / 0.5625 * 2) ** 2, (0.25 / 0.5625 * 2) ** 2, (0.0625 / 0.5625 * 4) ** 2]
    nu_e = sum(v_e) ** 2 / (sum(v * v for v in v_e) / 4.0)
    c_n = 2 * stats.f.ppf(0.95, 2, 8.0) / stats.chi2.ppf(0.95, 2)
    c_e = 2 * stats.f.ppf(0.95, 2, nu_e) / stats.chi2.ppf(0.95, 2)
    (a0, b0, x0), (a1, b1, x1) = before.cov_ne, after.cov_ne
    assert a1 == pytest.approx(c_n * a0, rel=1e-9) and b1 == pytest.approx(c_e * b0, rel=1e-9)
    assert x1 == pytest.approx(math.sqrt(c_n * c_e) * x0, rel=1e-9)
    # heading: 1-D, σ² × (t_ν(0.975)/z(0.975))², v = w²σ² with w 100, 25, 25 over 150, σ 0.1, 0.2, 0.2
    v_h = [(100 / 150 * 0.1) ** 2, (25 / 150 * 0.2) ** 2, (25 / 150 * 0.2) ** 2]
    nu_h = sum(v_h) ** 2 / (sum(v * v for v in v_h) / 4.0)
    t = stats.t.ppf(0.975, nu_h) / stats.norm.ppf(0.975)
    assert after.var_hdg == pytest.approx(t * t * before.var_hdg, rel=1e-9)  # type: ignore[operator]


def test_invalid_ins_is_excluded_and_one_left_is_no_fusion() -> None:
    indices = [ix(j, 2.0, 2.0, 0.1) for j in range(3)]
    fix = fuse(10.0, FIXES, [VALID, INVALID, VALID], indices, 10)
    assert fix is not None and fix.used_position == (0, 2) and fix.used_heading == (0, 2)
    assert fix.lat == pytest.approx((58.0001 + 58.0) / 2, abs=1e-12)
    assert fuse(10.0, FIXES, [INVALID, INVALID, VALID], indices, 10) is None


def test_one_estimate_not_valid_means_equal_weights_for_all() -> None:
    indices = [ix(0, 1.0, 1.0, 0.1), ix(1, 5.0, 5.0, 0.5, valid=False), ix(2, 2.0, 2.0, 0.1)]
    fix = fuse(10.0, FIXES, [VALID] * 3, indices, 10)
    assert fix is not None and fix.cov_ne is None
    assert fix.lat == pytest.approx((58.0001 + 58.0004 + 58.0) / 3, abs=1e-12)


def test_ellipse_by_hand() -> None:
    assert ellipse((9.0, 4.0, 0.0)) == pytest.approx((3.0, 2.0, 0.0))
    assert ellipse((4.0, 9.0, 0.0)) == pytest.approx((3.0, 2.0, 90.0))
    # equal variances, positive covariance: the major axis points NE (45°)
    major, minor, theta = ellipse((5.0, 5.0, 3.0))
    assert (major, minor, theta) == pytest.approx((math.sqrt(8.0), math.sqrt(2.0), 45.0))
    major, minor, theta = ellipse((5.0, 5.0, -3.0))
    assert theta == pytest.approx(135.0)


def test_fused_position_across_the_antimeridian() -> None:
    fixes = [InsFix(10.0, 179.9999, 0.0), InsFix(10.0, -179.9999, 0.0), InsFix(10.0, 179.9999, 0.0)]
    fix = fuse(0.0, fixes, [VALID] * 3, [None] * 3, 10)
    assert fix is not None and fix.lon == pytest.approx(179.9999 + 0.0002 / 3, abs=1e-9)


def test_pipeline_epochs_at_position_rate_between_ticks() -> None:
    from trinav.config import parse
    from trinav.core.pipeline import EpochResult, OfflineRun, Pipeline, TickResult
    from trinav.core.records import Reading, ReadingBlock

    cfg = parse(
        {
            "sampling": {"interval": 5.0, "window": 60.0, "max_age": 0.3, "min_samples": 3},
            "fusion": {"position_rate": 2.0},
            "ins": [{"driver": "nmea0183", "port": "/dev/null"} for _ in range(3)],
            "output": [{"driver": "stdout", "sentences": ["GGA", "HDT", "TNVA"]}],
        }
    )
    run = OfflineRun(Pipeline(cfg), cfg.sampling.max_age)  # as analyze runs recorded data
    t0 = 1765620000.0
    results = []
    for k in range(80):  # 20 s of readings at 4 Hz
        t = t0 + k * 0.25
        results.extend(
            run.feed(ReadingBlock.of([Reading(j, t, LAT0 + 1e-5 * j, LON0, 10.0 + j) for j in range(3)]))
        )
    results.extend(run.finish())
    epochs = [r for r in results if isinstance(r, EpochResult)]
    ticks = [r for r in results if isinstance(r, TickResult)]
    assert [r.tick - t0 for r in epochs] == [0.5 * i for i in range(1, len(epochs) + 1)]
    # a tick on the first reading is sampled (recorded data); none at 20 s, after the last reading
    assert len(epochs) >= 38 and [r.tick - t0 for r in ticks] == [0.0, 5.0, 10.0, 15.0]
    assert [r.tick for r in results] == sorted(r.tick for r in results)  # one time order
    at_tick = [i for i, r in enumerate(results) if isinstance(r, TickResult)]
    # each tick comes before its epoch; the first, on the first reading, has none (the epochs
    # start after the first reading, as the daemon's do after its start)
    assert at_tick[0] == 0 and all(results[i + 1].tick == results[i].tick for i in at_tick[1:])
    kinds = [s.kind for s in epochs[3].sentences]
    assert kinds == ["GGA", "HDT"]  # what the outputs take, nothing else rendered
    assert epochs[3].fused is not None and epochs[3].fused.lat == pytest.approx(LAT0 + 1e-5, abs=1e-12)


def _logs(tmp_path, seconds: int, offsets, noise, seed: int = 7):  # type: ignore[no-untyped-def]
    """Three logs of a ship at rest at LAT0, LON0: INS j reads ``offsets[j]`` m north plus white
    noise of ``noise[j]`` m; returns the paths and each INS's north error per second."""
    import numpy as np
    from expected import gga, hdt, rmc, written

    from trinav.core.estimator import radii

    m_radius, _ = radii(LAT0)
    deg_n = math.degrees(1.0 / m_radius)
    rng = np.random.default_rng(seed)
    paths, errors = [], []
    for j, (off, sd) in enumerate(zip(offsets, noise, strict=True)):
        path = tmp_path / f"ins{j + 1}.nmea"
        err = []
        with open(path, "w", newline="") as fh:
            for k in range(seconds):
                north, east = off + rng.normal(0.0, sd), rng.normal(0.0, sd)
                lat, lon = LAT0 + north * deg_n, LON0 + east * deg_n / math.cos(math.radians(LAT0))
                err.append((written(lat, lon)[0] - LAT0) / deg_n)
                fh.write(rmc(START + k, lat, lon) + gga(START + k, lat, lon) + hdt(90.0))
        paths.append(str(path))
        errors.append(err)
    return paths, errors, deg_n


START = 1765620000.0


def _analyze(tmp_path, paths, blend: float):  # type: ignore[no-untyped-def]
    from conftest import run_trinav

    cfg = tmp_path / "trinav.toml"
    cfg.write_text(
        "[sampling]\ninterval = 1\nwindow = 600\nmax_age = 0.5\nmin_samples = 10\n"
        f"[fusion]\nblend_time = {blend}\n"
        + "".join('[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n' for _ in range(3))
        + '[[output]]\ndriver = "stdout"\nsentences = ["GGA"]\n'
    )
    res = run_trinav("analyze", "--config", str(cfg), *paths)
    assert res.returncode == 0, res.stderr
    from trinav.core.sentences import GGA

    return [GGA.parse(x)[1] for x in res.stdout.splitlines() if x.startswith("$INGGA")]


@pytest.mark.timeout(120)
def test_fused_fix_does_not_step_when_the_estimates_turn_valid(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Standing offsets of +10, −40, +20 m: with equal weights the fused fix is at −3.3 m, with
    1/m² weights near the two that agree.  The change is blended in: no 1-s step of the fused
    fix exceeds the INS's own largest 1-s change, whereas without blending it steps by metres
    at the tick where the indices turn valid."""
    paths, errors, deg_n = _logs(tmp_path, 240, (10.0, -40.0, 20.0), (0.3, 0.3, 0.3))
    own = max(abs(e[k + 1] - e[k]) for e in errors for k in range(len(e) - 1))

    def steps(blend: float) -> list[float]:
        north = [(g["lat"] - LAT0) / deg_n for g in _analyze(tmp_path, paths, blend)]
        assert len(north) >= 200
        return [abs(b - a) for a, b in pairwise(north)]

    assert max(steps(0.0)) > 3.0 * own  # the jump that blending removes (the test can fail)
    assert max(steps(600.0)) <= own


def test_sog_cog_with_the_position_weights_by_hand() -> None:
    """w_j = (w_N + w_E)/2: w_N = (2/3, 1/6, 1/6) from m_lat (1, 2, 2), w_E = (4/9, 4/9, 1/9)
    from m_lon (2, 2, 4), so w = (5/9, 11/36, 5/36); SOG = Σ w·SOG = 372/36 kn; COG the
    direction of Σ w·SOG·(cos, sin) COG: north 9.0821, east 0.7831 → 4.9282°."""
    indices = [ix(0, 1.0, 2.0, 0.1), ix(1, 2.0, 2.0, 0.2), ix(2, 2.0, 4.0, 0.2)]
    moving = [
        InsFix(f.lat, f.lon, f.heading, sog, cog)
        for f, sog, cog in zip(FIXES, (10.0, 12.0, 8.0), (350.0, 10.0, 90.0), strict=True)
    ]
    fix = fuse(10.0, moving, [VALID] * 3, indices, 10)
    assert fix is not None
    assert fix.sog == pytest.approx(372.0 / 36.0, abs=1e-12)
    assert fix.cog == pytest.approx(4.92816, abs=1e-5)
    # an INS without SOG: the others' weights renormalised, (5/9·10 + 11/36·12) / (31/36)
    partial = [moving[0], moving[1], InsFix(58.0, 9.5, 2.0)]
    fix = fuse(10.0, partial, [VALID] * 3, indices, 10)
    assert fix is not None and fix.sog == pytest.approx(332.0 / 31.0, abs=1e-12)
    # a ship at rest has a speed of 0 and no course (its INS' courses are noise)
    resting = [
        InsFix(f.lat, f.lon, f.heading, 0.0, c) for f, c in zip(FIXES, (1.0, 120.0, 250.0), strict=True)
    ]
    fix = fuse(10.0, resting, [VALID] * 3, indices, 10)
    assert fix is not None and fix.sog == 0.0 and fix.cog is None
    # no INS gives them: none; an INS not used for the position does not count
    fix = fuse(10.0, FIXES, [VALID] * 3, indices, 10)
    assert fix is not None and fix.sog is None and fix.cog is None
    # INS 3 invalid: w_N = (4/5, 1/5), w_E = (1/2, 1/2), w = (0.65, 0.35)
    fix = fuse(10.0, moving, [VALID, VALID, INVALID], indices, 10)
    assert fix is not None and fix.sog == pytest.approx(0.65 * 10.0 + 0.35 * 12.0, abs=1e-12)
