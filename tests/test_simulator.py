"""The INS simulator: reproducible, statistically what it claims, and its NMEA parses back."""

from __future__ import annotations

import math
from dataclasses import replace
from decimal import Decimal
from pathlib import Path

import numpy as np
import pynmea2  # type: ignore[import-untyped]  # ships no py.typed
import pytest

from trinav.core.geometry import meridian_radius, prime_vertical_radius
from trinav.core.sentences import unframe
from trinav.tools.simulator import (
    DEFAULT_MODELS,
    SCHULER_PERIOD_S,
    ErrorModel,
    Fault,
    Voyage,
    all_lines,
    nmea_lines,
    reference_lines,
    simulate,
    tagged_lines,
    write_logs,
    write_tagged_log,
)

START = 1_734_048_000.0  # 2024-12-13 00:00:00 UTC
DAY = 86_400.0
LAT_TOL = 0.5e-6 / 60.0 + 1e-12  # half the last printed digit of minutes, in degrees
HDG_TOL = 0.5e-3 + 1e-9
PERFECT = ErrorModel().scaled(0.0)  # no error in any component


@pytest.fixture(scope="module")
def day_at_tenth_hz() -> Voyage:
    return simulate(START, DAY, 0.1, seed=7)


def _circular_diff(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    return np.asarray((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def _rms(x: np.ndarray) -> np.ndarray:
    return np.asarray(np.sqrt(np.mean(x**2, axis=-1)))


# --- shape and reproducibility ---------------------------------------------------------------


def test_shapes_and_epochs(day_at_tenth_hz: Voyage) -> None:
    v = day_at_tenth_hz
    assert len(v) == 8640 and v.n_ins == 3
    assert v.t[0] == START and v.t[1] - v.t[0] == pytest.approx(10.0)
    for a in (v.true_lat, v.true_lon, v.true_hdg):
        assert a.shape == (8640,)
    for a in (v.lat, v.lon, v.hdg, v.err_north_m, v.err_east_m, v.err_hdg_deg):
        assert a.shape == (3, 8640)
    assert np.all((v.hdg >= 0) & (v.hdg < 360)) and np.all((v.lon >= -180) & (v.lon < 180))
    with pytest.raises(ValueError):
        v.lat[0, 0] = 0.0  # read-only


def test_one_day_at_one_hz_has_86400_epochs() -> None:
    assert len(simulate(START, DAY, 1.0)) == 86_400


def test_same_seed_same_voyage_other_seed_other_errors() -> None:
    a, b, c = (simulate(START, 3600.0, seed=s) for s in (3, 3, 4))
    for name in ("lat", "lon", "hdg", "err_north_m", "err_east_m", "err_hdg_deg"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.err_north_m, c.err_north_m)
    np.testing.assert_array_equal(a.true_lat, c.true_lat)  # the track is not random


def test_longer_voyage_and_more_ins_keep_the_prefix() -> None:
    short = simulate(START, 600.0, seed=5)
    long = simulate(START, 1200.0, seed=5, models=(*DEFAULT_MODELS, DEFAULT_MODELS[0]))
    for name in ("err_north_m", "err_east_m", "err_hdg_deg"):
        np.testing.assert_allclose(getattr(long, name)[:3, :600], getattr(short, name), rtol=0, atol=1e-9)


def test_ins_are_independent() -> None:
    # The method assumes independent INS errors.  One day holds one cycle of the 24 h
    # oscillation, so a single day's cross-correlation can be large; the mean over days is not.
    pairs = np.triu_indices(3, 1)
    corr = []
    for seed in range(400):
        v = simulate(START, DAY, 1 / 60, seed=seed)
        corr.append([np.asarray(np.corrcoef(e))[pairs] for e in (v.err_north_m, v.err_east_m, v.err_hdg_deg)])
    assert np.all(np.abs(np.mean(corr, axis=0)) < 0.12)  # standard error ≈ 0.03
    short = simulate(
        START,
        DAY,
        1.0,
        seed=1,
        law="gaussian",
        models=[replace(m, gm_tau_s=60.0, gm_tau_hdg_s=60.0) for m in DEFAULT_MODELS],
    )
    for e in (short.err_north_m, short.err_east_m, short.err_hdg_deg):
        assert np.all(np.abs(np.asarray(np.corrcoef(e))[pairs]) < 0.15)


# --- the track and the error conversion ------------------------------------------------------


def test_track_speed_and_course() -> None:
    v = simulate(START, 3600.0, 1.0, lat0=10.0, lon0=20.0, speed_kn=12.0, course_deg=45.0)
    north = (v.true_lat[-1] - v.true_lat[0]) * math.pi / 180 * meridian_radius(10.0)
    east = (
        (v.true_lon[-1] - v.true_lon[0])
        * math.pi
        / 180
        * prime_vertical_radius(10.0)
        * math.cos(math.radians(10.0))
    )
    dist = 12.0 * 1852.0 * 3599.0 / 3600.0
    assert math.hypot(north, east) == pytest.approx(dist, rel=1e-3)
    assert math.degrees(math.atan2(east, north)) == pytest.approx(45.0, abs=0.1)
    assert np.all(v.true_hdg == 45.0)


def test_gentle_turns_stay_within_the_amplitude() -> None:
    v = simulate(START, 6 * 3600.0, 1.0, course_deg=10.0, turn_deg=15.0, turn_period_s=3 * 3600.0)
    dev = _circular_diff(v.true_hdg, 10.0)
    assert dev.max() == pytest.approx(15.0, abs=0.01) and dev.min() == pytest.approx(-15.0, abs=0.01)


def test_errors_convert_to_degrees_with_m_and_n(day_at_tenth_hz: Voyage) -> None:
    v = day_at_tenth_hz
    lat_rad = np.radians(v.true_lat)
    north = np.radians(v.lat - v.true_lat) * meridian_radius(v.true_lat)
    east = np.radians(_circular_diff(v.lon, v.true_lon)) * prime_vertical_radius(v.true_lat) * np.cos(lat_rad)
    np.testing.assert_allclose(north, v.err_north_m, atol=1e-6)
    np.testing.assert_allclose(east, v.err_east_m, atol=1e-6)
    np.testing.assert_allclose(_circular_diff(v.hdg, v.true_hdg), v.err_hdg_deg, atol=1e-9)


# --- statistics of the errors ----------------------------------------------------------------


def test_default_models_realistic_and_ins2_least_precise() -> None:
    for m in DEFAULT_MODELS:
        assert 20.0 < m.rms("north") < 400.0 and 20.0 < m.rms("east") < 400.0
        assert 0.01 < m.rms("hdg") < 0.1
    for ch in ("north", "east", "hdg"):
        r = [m.rms(ch) for m in DEFAULT_MODELS]
        assert r[1] >= 1.5 * max(r[0], r[2])


def test_ensemble_rms_matches_the_models() -> None:
    # one day's sample RMS spreads with the hours-long drift; the mean over days does not
    var = np.zeros((3, 3))
    seeds = range(24)
    for seed in seeds:
        v = simulate(START, DAY, 1 / 30, seed=seed)
        var += np.stack([np.mean(e**2, axis=1) for e in (v.err_north_m, v.err_east_m, v.err_hdg_deg)])
    rms = np.sqrt(var / len(seeds))
    for j, m in enumerate(DEFAULT_MODELS):
        for c, ch in enumerate(("north", "east", "hdg")):
            assert rms[c, j] == pytest.approx(m.rms(ch), rel=0.12), (j, ch)


def test_rms_of_each_component_and_law() -> None:
    # short drift time constant and many epochs: sample RMS within a few percent
    base = ErrorModel(gm_tau_s=60.0, gm_tau_hdg_s=60.0, ne_corr=0.5)
    for law in ("mixed", "gaussian", "schuler", "heavy"):
        v = simulate(START, DAY, 1.0, seed=11, models=(base,), law=law)
        for err, ch in ((v.err_north_m, "north"), (v.err_east_m, "east"), (v.err_hdg_deg, "hdg")):
            assert _rms(err[0]) == pytest.approx(base.rms(ch), rel=0.08), (law, ch)
        assert v.models[0].law == law
        assert v.models[0].rms("east") == pytest.approx(base.rms("east"))  # a law keeps the RMS


def test_ins2_has_the_largest_rms_in_every_channel(day_at_tenth_hz: Voyage) -> None:
    v = day_at_tenth_hz
    for err in (v.err_north_m, v.err_east_m, v.err_hdg_deg):
        r = _rms(err)
        assert int(np.argmax(r)) == 1


def test_schuler_period_is_the_spectral_peak() -> None:
    v = simulate(START, 2 * DAY, 1 / 10, seed=2, law="schuler")
    for err in (v.err_north_m[0], v.err_east_m[2], v.err_hdg_deg[1]):
        power = np.abs(np.fft.rfft(err - err.mean())) ** 2
        freqs = np.fft.rfftfreq(err.size, d=10.0)
        peak = freqs[1 + np.argmax(power[1:])]
        assert 1 / peak / 60 == pytest.approx(84.4, rel=0.01)


def test_schuler_oscillation_is_visible_in_the_mixed_model() -> None:
    v = simulate(START, 2 * DAY, 1 / 10, seed=2)
    err = v.err_north_m[1] - np.convolve(v.err_north_m[1], np.ones(2 * 507) / (2 * 507), mode="same")
    power = np.abs(np.fft.rfft(err[600:-600])) ** 2
    freqs = np.fft.rfftfreq(err[600:-600].size, d=10.0)
    band = (freqs > 1 / 3 / 3600) & (freqs < 1 / 600)
    peak = freqs[band][np.argmax(power[band])]
    assert 1 / peak == pytest.approx(SCHULER_PERIOD_S, rel=0.03)


def _excess_kurtosis(x: np.ndarray) -> float:
    x = x - x.mean()
    return float(np.mean(x**4) / np.mean(x**2) ** 2 - 3.0)


def test_laws_have_their_kurtosis() -> None:
    base = ErrorModel(gm_tau_s=60.0, gm_tau_hdg_s=60.0)
    sch = simulate(START, DAY, 1.0, seed=3, models=(base,), law="schuler")
    heavy = simulate(START, DAY, 1.0, seed=3, models=(replace(base, df=12.0),), law="heavy")
    gauss = simulate(START, DAY, 1.0, seed=3, models=(base,), law="gaussian")
    assert sch.models[0].kurtosis("north") == pytest.approx(-1.5, abs=0.01)
    assert _excess_kurtosis(sch.err_north_m[0]) == pytest.approx(sch.models[0].kurtosis("north"), abs=0.05)
    assert heavy.models[0].kurtosis("east") > 0.3
    assert _excess_kurtosis(heavy.err_east_m[0]) == pytest.approx(heavy.models[0].kurtosis("east"), abs=0.3)
    assert gauss.models[0].kurtosis("hdg") == 0.0
    assert abs(_excess_kurtosis(gauss.err_hdg_deg[0])) < 0.5  # ~720 independent samples
    # few degrees of freedom (the default df=5): clearly heavy tails
    heavy5 = simulate(START, DAY, 1.0, seed=3, models=(base,), law="heavy")
    assert _excess_kurtosis(heavy5.err_north_m[0]) > 1.0


def test_pure_laws_put_the_whole_variance_in_one_component() -> None:
    base = ErrorModel(gm_tau_hdg_s=4 * 3600.0)
    for law, kurt in (("white", 0.0), ("gauss_markov", 0.0), ("student", 6.0), ("uniform", -1.2)):
        m = base.under(law)
        for ch in ("north", "east", "hdg"):
            assert m.rms(ch) == pytest.approx(base.rms(ch))
            assert m.kurtosis(ch) == pytest.approx(kurt)
        assert m.under(law) == m  # idempotent
    white = simulate(START, DAY, 1 / 60, seed=21, models=(base,), law="white")
    e = white.err_north_m[0]
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 0.1  # white: no memory from epoch to epoch
    uniform = simulate(START, DAY, 1 / 60, seed=21, models=(base,), law="uniform")
    u = uniform.err_east_m[0]
    assert np.max(np.abs(u)) <= base.rms("east") * math.sqrt(3.0)  # bounded at ±σ√3
    assert _excess_kurtosis(u) == pytest.approx(-1.2, abs=0.15)
    gm = simulate(START, 10 * DAY, 1 / 600, seed=21, models=(base,), law="gauss_markov")
    g = gm.err_north_m[0]
    # lag-1 correlation of a GM process sampled every 600 s with τ = 4 h: exp(-600/14400) = 0.959
    assert np.corrcoef(g[1:], g[:-1])[0, 1] == pytest.approx(math.exp(-600 / 14400), abs=0.02)


def test_common_mode_correlates_the_ins_and_keeps_their_rms() -> None:
    models = tuple(replace(m, gm_tau_s=60.0, gm_tau_hdg_s=60.0) for m in DEFAULT_MODELS)
    v = simulate(START, DAY, 1.0, seed=31, models=models, law="white", common=0.3)
    alone = simulate(START, DAY, 1.0, seed=31, models=models, law="white")
    pairs = np.triu_indices(3, 1)
    for err, ch in ((v.err_north_m, "north"), (v.err_east_m, "east"), (v.err_hdg_deg, "hdg")):
        np.testing.assert_allclose(np.asarray(np.corrcoef(err))[pairs], 0.3, atol=0.02)
        for j, m in enumerate(v.models):
            assert _rms(err[j]) == pytest.approx(m.rms(ch), rel=0.02)
    # the INS's own part is the error it has without the common mode, scaled by √(1-ρ)
    resid = v.err_north_m - math.sqrt(0.7) * alone.err_north_m
    np.testing.assert_allclose(
        resid / resid[0:1] * models[0].rms("north"),
        np.array([[m.rms("north")] for m in models]) * np.ones_like(resid),
        rtol=1e-9,
    )
    assert v.common == 0.3 and alone.common == 0.0


def test_faults_add_a_step_a_ramp_and_an_offset() -> None:
    step = Fault(ins=1, start=600.0, north_m=300.0, east_m=-400.0)
    ramp = Fault(ins=2, start=1200.0, north_m_per_s=0.5)
    offset = Fault(ins=0, east_m=50.0)
    clean = simulate(START, 3600.0, 1 / 60, seed=41)
    v = simulate(START, 3600.0, 1 / 60, seed=41, faults=(step, ramp, offset))
    dn, de = v.err_north_m - clean.err_north_m, v.err_east_m - clean.err_east_m
    elapsed = v.t - START
    np.testing.assert_allclose(dn[1], np.where(elapsed >= 600.0, 300.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(de[1], np.where(elapsed >= 600.0, -400.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(dn[2], np.maximum(elapsed - 1200.0, 0.0) * 0.5, atol=1e-9)
    np.testing.assert_allclose(de[0], 50.0, atol=1e-9)
    assert np.all(dn[0] == 0.0) and np.all(de[2] == 0.0)
    np.testing.assert_array_equal(v.err_hdg_deg, clean.err_hdg_deg)  # position faults only
    # the positions carry the faulty errors
    north = np.radians(v.lat - v.true_lat) * meridian_radius(v.true_lat)
    np.testing.assert_allclose(north, v.err_north_m, atol=1e-6)
    assert v.faults == (step, ramp, offset)


def test_north_east_correlation_as_configured() -> None:
    m = ErrorModel(gm_tau_s=60.0, ne_corr=0.8, law="gaussian")
    v = simulate(START, DAY, 1.0, seed=9, models=(m,))
    r = np.corrcoef(v.err_north_m[0], v.err_east_m[0])[0, 1]
    assert m.correlation() == pytest.approx(0.8)
    assert r == pytest.approx(0.8, abs=0.04)


def test_bad_models_and_arguments_are_refused() -> None:
    with pytest.raises(ValueError):
        ErrorModel(law="cauchy")
    with pytest.raises(ValueError):
        ErrorModel(noise_m=-1.0)
    with pytest.raises(ValueError):
        ErrorModel(df=2.0)
    with pytest.raises(ValueError):
        simulate(START, DAY, 0.0)
    with pytest.raises(ValueError):
        simulate(START, DAY, law="cauchy")
    with pytest.raises(ValueError):
        simulate(START, DAY, common=1.0)
    with pytest.raises(ValueError):
        simulate(START, DAY, faults=(Fault(ins=3, north_m=1.0),))
    with pytest.raises(ValueError):
        Fault(ins=0, start=-1.0)
    with pytest.raises(ValueError):
        nmea_lines(simulate(START, 10.0), 0, sentences=("VTG",))
    with pytest.raises(ValueError):
        reference_lines(simulate(START, 10.0), talker="G")


# --- NMEA ------------------------------------------------------------------------------------


def _parse(line: str) -> pynmea2.NMEASentence:
    assert line.endswith("\r\n") and line.count("\r\n") == 1 and len(line) <= 82
    return pynmea2.parse(line, check=True)


def test_lines_parse_and_give_back_the_simulated_values() -> None:
    v = simulate(START + 0.25, 120.0, 2.0, seed=1)
    for ins in range(3):
        lines = list(nmea_lines(v, ins, sentences=("RMC", "GGA", "HDT", "GLL", "ZDA", "THS")))
        assert len(lines) == 6 * len(v)
        for i in range(len(v)):
            rows = lines[6 * i : 6 * i + 6]
            assert {tk for tk, _ in rows} == {v.t[i]}
            rmc, gga, hdt, gll, zda = (_parse(line) for _, line in rows[:5])
            for msg in (rmc, gga, gll):
                assert abs(msg.latitude - v.lat[ins, i]) <= LAT_TOL
                assert abs(_circular_diff(msg.longitude, v.lon[ins, i])) <= LAT_TOL
            assert msg.talker == "IN" and gga.gps_qual == 1
            assert abs(_circular_diff(float(hdt.heading), v.hdg[ins, i])) <= HDG_TOL
            assert rmc.datetime.timestamp() == pytest.approx(v.t[i], abs=0.005)
            assert zda.datetime.timestamp() == pytest.approx(v.t[i], abs=0.005)
            assert rmc.status == "A" and float(rmc.spd_over_grnd) == 12.0
            ths = unframe(rows[5][1]).split(",")  # pynmea2 does not know THS
            assert ths[0] == "INTHS" and ths[2] == "A" and ths[1] == hdt.data[0]


def test_date_follows_the_rounded_time_at_midnight() -> None:
    v = simulate(START - 0.004, 1.0, 1.0)  # 23:59:59.996 prints as 00:00:00.00 of 13 Dec
    _, rmc = next(nmea_lines(v, 0))
    assert ",000000.00,A," in rmc and ",131224," in rmc


def test_longitude_wraps_across_the_antimeridian() -> None:
    v = simulate(START, 3600.0, 1.0, seed=4, lat0=-20.0, lon0=179.95, course_deg=90.0)
    assert v.true_lon[0] > 179.9 and v.true_lon[-1] < -179.6  # 12 nmi east at 20°S crosses 180
    assert np.all((v.lon >= -180.0) & (v.lon < 180.0))
    for ins in range(3):
        for i, (_, line) in enumerate(nmea_lines(v, ins, sentences=("GGA",))):
            msg = _parse(line)
            assert abs(_circular_diff(msg.longitude, v.lon[ins, i])) <= LAT_TOL
            assert msg.lat_dir == "S" and msg.lon_dir == ("E" if v.lon[ins, i] >= 0 else "W")
    east = (
        np.radians(_circular_diff(v.lon, v.true_lon))
        * prime_vertical_radius(v.true_lat)
        * np.cos(np.radians(v.true_lat))
    )
    np.testing.assert_allclose(east, v.err_east_m, atol=1e-6)


def test_heading_wraps_across_north() -> None:
    v = simulate(START, 3600.0, 1.0, seed=6, course_deg=0.0)
    assert np.any(v.hdg > 359.0) and np.any(v.hdg < 1.0)
    assert np.all((v.hdg >= 0.0) & (v.hdg < 360.0))
    for ins in range(3):
        for i, (_, line) in enumerate(nmea_lines(v, ins, sentences=("HDT",), skew=0.5)):
            heading = _parse(line).heading
            assert Decimal(0) <= heading < Decimal(360)
            mid = math.degrees(
                math.atan2(
                    np.sin(np.radians(v.hdg[ins, i : i + 2])).mean(),
                    np.cos(np.radians(v.hdg[ins, i : i + 2])).mean(),
                )
            )
            if i < len(v) - 1:  # the half-second state lies between two epochs, across 0/360 too
                assert abs(_circular_diff(float(heading), mid)) < 0.05


def test_rounding_never_prints_360_or_60_minutes() -> None:
    v = simulate(
        START, 1.0, 1.0, lat0=10.0 - 1e-9, lon0=-(20.0 - 1e-9), course_deg=359.99999, models=(PERFECT,)
    )
    lines = [line for _, line in nmea_lines(v, 0, sentences=("GGA", "HDT"))]
    assert ",1000.000000,N,02000.000000,W," in lines[0]
    assert lines[1].startswith("$INHDT,0.000,T*")


def test_skew_shifts_the_times_and_interpolates_the_state() -> None:
    v = simulate(START, 60.0, 1.0, seed=8)
    skewed = list(nmea_lines(v, 2, sentences=("GGA",), skew=0.4))
    assert [tk for tk, _ in skewed] == pytest.approx(list(v.t + 0.4))
    assert ",000000.40," in skewed[0][1]
    for i in range(len(v) - 1):
        msg = _parse(skewed[i][1])
        expected = 0.6 * v.lat[2, i] + 0.4 * v.lat[2, i + 1]
        assert abs(msg.latitude - expected) <= LAT_TOL + 1e-12


def test_reference_lines_are_the_true_track() -> None:
    v = simulate(START, 30.0, 1.0, seed=1)
    lines = list(reference_lines(v))
    assert len(lines) == 3 * len(v)
    for i in range(len(v)):
        rmc, gga, hdt = (_parse(line) for _, line in lines[3 * i : 3 * i + 3])
        assert rmc.talker == "GP"
        assert abs(gga.latitude - v.true_lat[i]) <= LAT_TOL
        assert abs(_circular_diff(gga.longitude, v.true_lon[i])) <= LAT_TOL
        assert abs(_circular_diff(float(hdt.heading), v.true_hdg[i])) <= HDG_TOL


def test_all_lines_are_in_time_order() -> None:
    v = simulate(START, 20.0, 1.0)
    merged = list(all_lines(v, skews=(0.0, 0.3, 0.7)))
    assert len(merged) == 3 * 3 * len(v)
    assert [tk for tk, _, _ in merged] == sorted(tk for tk, _, _ in merged)
    assert [j for _, j, _ in merged[:9]] == [0, 0, 0, 1, 1, 1, 2, 2, 2]


def test_write_logs(tmp_path: Path) -> None:
    v = simulate(START, 100.0, 1.0, seed=2)
    paths = write_logs(v, tmp_path / "logs", skews=(0.0, 0.25, 0.5), reference=True)
    assert [p.name for p in paths] == ["ins1.nmea", "ins2.nmea", "ins3.nmea", "reference.nmea"]
    for j, path in enumerate(paths[:3]):
        raw = path.read_bytes()
        assert raw.count(b"\r\n") == 300 and b"\n" not in raw.replace(b"\r\n", b"")
        lines = raw.decode("ascii").splitlines(keepends=True)
        assert lines == [line for _, line in nmea_lines(v, j, skew=(0.0, 0.25, 0.5)[j])]
        for line in lines:
            _parse(line)


def _xor(text: str) -> str:
    x = 0
    for ch in text.encode("ascii"):
        x ^= ch
    return f"{x:02X}"


def test_tagged_lines_put_a_checked_tag_block_before_each_line_in_time_order(tmp_path: Path) -> None:
    v = simulate(START + 0.5, 4.0, 2.0, seed=3)
    names = ("ALPHA", "BRAVO", "CHARLIE")
    tagged = list(tagged_lines(v, names))
    plain = list(all_lines(v))
    assert len(tagged) == len(plain) == 3 * 3 * 8
    for k, ((t, text), (t0, ins, line)) in enumerate(zip(tagged, plain, strict=True)):
        assert t == t0 and text.endswith(line)
        block = text[: -len(line)]
        assert block.startswith("\\") and block.endswith("\\")
        body, _, given = block[1:-1].partition("*")
        assert given == _xor(body)  # IEC 61162-450: the XOR of the characters between \\ and *
        fields = dict(f.split(":", 1) for f in body.split(","))
        assert fields == {"s": names[ins], "c": str(math.floor(t)), "n": str(k % 999 + 1)}
    path = write_tagged_log(v, tmp_path / "one" / "combined.nmea", names)
    assert path.read_bytes() == "".join(text for _, text in tagged).encode("ascii")
    with pytest.raises(ValueError, match="one name per INS"):
        list(tagged_lines(v, names[:2]))


def test_write_logs_can_write_the_reference_alone(tmp_path: Path) -> None:
    v = simulate(START, 10.0, 1.0, seed=2)
    paths = write_logs(v, tmp_path, reference=True, ins_logs=False)
    assert paths == [tmp_path / "reference.nmea"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reference.nmea"]
