"""Every formula of the estimator pinned to numbers computed by hand (issue 2)."""

from __future__ import annotations

import math

import pytest

from trinav.config import parse
from trinav.core.estimator import (
    Estimator,
    MaxHistory,
    autocorrelation_dof,
    deviations,
    effective_dof,
    fft_length,
    grubbs_sigmas,
    hat_dof_factor,
    pearson_quantile,
    prediction_factor,
    radii,
    wrap180,
)
from trinav.core.records import InsFix, Sample


def config(**sampling: float):
    s = {"interval": 3600.0, "window": 4 * 3600.0, "max_age": 2.0, "min_samples": 4, **sampling}
    return parse(
        {
            "sampling": s,
            "ins": [{"driver": "nmea0183", "port": f"/dev/ttyUSB{i}"} for i in range(3)],
        }
    )


# --- K_P1E and K_hm: the issue's table --------------------------------------------------------
@pytest.mark.parametrize(
    ("kurtosis", "expected"),
    [(-1.5, 1.410), (-1.2, 1.645), (0.0, 1.960), (3.0, 1.998)],
)
def test_pearson_quantile_matches_the_issue(kurtosis: float, expected: float) -> None:
    assert round(pearson_quantile(0.95, kurtosis), 3) == expected


def test_pearson_quantile_closed_forms() -> None:
    # arcsine (E = −1.5): P(|X| ≤ x) = (2/π)·asin(x/R), σ = R/√2 → K = √2·sin(0.95·π/2)
    assert pearson_quantile(0.95, -1.5) == pytest.approx(
        math.sqrt(2) * math.sin(0.95 * math.pi / 2), rel=1e-9
    )
    # uniform (E = −1.2): K = 0.95·√3
    assert pearson_quantile(0.95, -1.2) == pytest.approx(0.95 * math.sqrt(3), rel=1e-9)
    # semicircle (E = −1, beta(1.5, 1.5)): hand value 1.75668
    assert pearson_quantile(0.95, -1.0) == pytest.approx(1.756679, abs=1e-6)
    # t with ν = 6 (E = 3): t₀.₉₇₅(6) = 2.446912 scaled by √(4/6)
    assert pearson_quantile(0.95, 3.0) == pytest.approx(2.446912 * math.sqrt(4 / 6), abs=1e-6)
    # below −2 is clamped, never a math error
    assert 1.0 < pearson_quantile(0.95, -5.0) < 1.05


def test_prediction_factor_by_hand() -> None:
    # T = t_ν(0.975) / z(0.975), z = 1.959964: t₁ = 12.706205, t₆ = 2.446912, t₁₄₄ = 1.976575
    assert prediction_factor(0.95, 1.0) == pytest.approx(12.706205 / 1.959964, abs=1e-5)
    assert prediction_factor(0.95, 6.0) == pytest.approx(2.446912 / 1.959964, abs=1e-6)
    assert prediction_factor(0.95, 144.0) == pytest.approx(1.976575 / 1.959964, abs=1e-6)
    assert prediction_factor(0.95, 0.2) == prediction_factor(0.95, 1.0)  # ν ≥ 1
    assert prediction_factor(0.95, 1e9) == pytest.approx(1.0, abs=1e-6)  # σ known: K_P1E alone


def test_prediction_factor_gives_content_p_on_average() -> None:
    # the β-expectation reading: for a normal error and s² ~ σ²χ²_ν/ν, the mean over s of
    # P(|e| ≤ z·T·s) is P; here by quadrature over the χ² law of s, ν = 4
    from scipy import integrate, special, stats

    nu, z = 4.0, 1.959964
    k = z * prediction_factor(0.95, nu)
    content = integrate.quad(
        lambda q: stats.chi2.pdf(q, nu) * (2.0 * special.ndtr(k * math.sqrt(q / nu)) - 1.0), 0.0, math.inf
    )[0]
    assert content == pytest.approx(0.95, abs=1e-6)


def test_confidence_of_the_rms_bound_in_the_docs() -> None:
    # docs/method.md: T·m_y bounds the RMS from above with confidence γ = P(χ²_ν/ν ≥ 1/T²)
    from scipy import stats

    table = {1: 0.88, 2: 0.81, 3: 0.77, 4: 0.74, 6: 0.70, 10: 0.65, 30: 0.59, 144: 0.54}
    for nu, gamma in table.items():
        t = prediction_factor(0.95, float(nu))
        assert round(float(stats.chi2.sf(nu / t**2, nu)), 2) == gamma, nu


def test_autocorrelation_dof_by_hand() -> None:
    # x = 1, 0, 2, −1: c₀ = 6, c₁ = −2, c₂ = 2, c₃ = −1; Σ (c_k/c₀)²/(1 − k/4)
    # = (1/9)/(3/4) + (1/9)/(1/2) + (1/36)/(1/4) = 13/27, D = 1 + 26/27, ν = 4/D = 108/53
    assert autocorrelation_dof([1.0, 0.0, 2.0, -1.0]) == pytest.approx(108 / 53, rel=1e-12)
    assert autocorrelation_dof([3.0, 0.0, 6.0, -3.0]) == pytest.approx(108 / 53, rel=1e-12)  # scale-free
    # a constant: ρ_k = 1 at every lag, D = 1 + 2·Σ (1 − k/n) = n, ν = 1
    assert autocorrelation_dof([2.0] * 5) == pytest.approx(5 / (1 + 2 * (4 + 3 + 2 + 1) / 5))
    assert autocorrelation_dof([0.0, 0.0, 0.0]) == 3.0 and autocorrelation_dof([1.0, 2.0]) == 2.0


def test_autocorrelation_dof_of_white_and_correlated_values() -> None:
    import numpy as np

    rng = np.random.default_rng(5)
    # independent values: the noise of the squared autocorrelations, about 1/n a lag, gives ν ≈ n/3
    white = [autocorrelation_dof(rng.standard_normal(144).tolist()) for _ in range(50)]
    assert 40.0 < float(np.mean(white)) < 60.0
    # a sinusoid of random phase: ρ_k = cos ωk, Σ (1 − k/n)·cos² ωk ≈ n/4, ν ≈ 2
    t = np.arange(144)
    assert autocorrelation_dof(np.sin(2 * math.pi * t / 8.44 + 1.0).tolist()) == pytest.approx(2.0, abs=0.1)


def test_hat_dof_factor_by_hand() -> None:
    # N = 3: g_j = 2σ_j⁴ / (2σ_j⁴ + σ_j²(σ_k² + σ_l²) + σ_k²σ_l²)
    assert hat_dof_factor([1.0, 1.0, 1.0], 0) == pytest.approx(2 / 5)
    assert hat_dof_factor([1.0, 4.0, 16.0], 0) == pytest.approx(2 / (2 + 20 + 64))
    assert hat_dof_factor([1.0, 4.0, 16.0], 2) == pytest.approx(512 / (512 + 16 * 5 + 4))
    # N = 4, equal: 2 / (2 + 4·3/9 + 4·3/(9·4)) = 2 / (2 + 4/3 + 1/3)
    assert hat_dof_factor([1.0] * 4, 1) == pytest.approx(2 / (2 + 4 / 3 + 1 / 3))


def test_effective_dof() -> None:
    assert effective_dof(24, 3600, 18000) == pytest.approx(4.8)  # 24 hourly samples, 5 h correlation
    assert effective_dof(24, 36000, 18000) == 24.0  # never more than n
    assert effective_dof(2, 1, 18000) == 1.0  # at least 1


# --- geometry ---------------------------------------------------------------------------------
def test_radii_and_wrap() -> None:
    m, n = radii(0.0)
    assert m == pytest.approx(6335439.327, abs=1e-3)  # a(1 − e²)
    assert n == pytest.approx(6378137.0, abs=1e-6)
    assert wrap180(190.0) == -170.0 and wrap180(-180.0) == 180.0 and wrap180(180.0) == 180.0


def test_deviations_by_hand() -> None:
    # at the equator 1e-5° of latitude is 1e-5·π/180·M = 1.105742 m
    fixes = (
        InsFix(1e-5, 0.0, 359.0),
        InsFix(0.0, 0.0, 1.0),
        InsFix(-1e-5, 0.0, 0.0),
    )
    ne, dh, n_pos, n_hdg = deviations(fixes)
    assert (n_pos, n_hdg) == (3, 3)
    assert ne[0][0] == pytest.approx(1.105742, abs=1e-6) and ne[1][0] == pytest.approx(0.0, abs=1e-12)
    # headings 359, 1, 0 → mean 0 across north: deviations −1, +1, 0
    assert dh == pytest.approx([-1.0, 1.0, 0.0])


def test_deviations_across_the_antimeridian() -> None:
    fixes = (InsFix(0.0, 179.99999, None), InsFix(0.0, -179.99999, None), InsFix(0.0, 180.0, None))
    ne, dh, _, n_hdg = deviations(fixes)
    east = 1e-5 * math.pi / 180 * 6378137.0
    assert ne[0][1] == pytest.approx(-east, rel=1e-6) and ne[1][1] == pytest.approx(east, rel=1e-6)
    assert n_hdg == 0 and dh == [None, None, None]


# --- the estimator on a hand example ----------------------------------------------------------
HAND = [  # headings of INS-1..3 at four hourly ticks; INS-1's deviations: 1, 0, 2, −1
    (11.0, 10.0, 9.0),
    (10.0, 10.0, 10.0),
    (13.0, 10.0, 10.0),
    (9.0, 11.0, 10.0),
]


def _run(est: Estimator, rows, t0: float = 0.0):
    out = None
    for i, row in enumerate(rows):
        fixes = tuple(InsFix(0.0, 0.0, h) for h in row)
        out = est.update(Sample(t0 + (i + 1) * 3600.0, fixes))
    return out


def test_estimator_heading_by_hand() -> None:
    cfg = config()
    est = Estimator(3, cfg.estimator, cfg.sampling)
    ix = _run(est, HAND)[0]
    # Σu² = 6, n = 4: m_u = √(6 / 2.55) = 1.533930, m_y = 1.49·m_u = 2.285556
    assert ix.hdg.n == 4
    assert ix.hdg.rmse == pytest.approx(2.285556, abs=1e-6)
    # Σu⁴ = 18: E = 4·18/36 − 3 = −1
    assert ix.hdg.kurtosis == pytest.approx(-1.0, abs=1e-12)
    assert ix.hdg.kurtosis_bound == pytest.approx(-1.0, abs=1e-12)
    # x = 1.49·(1, 0, 2, −1): ν = 108/53 (test_autocorrelation_dof_by_hand), t_ν(0.975) = 4.227192:
    # L = 1.756679 · (4.227192 / 1.959964) · 2.285556 = 8.659407
    assert ix.hdg.dof == pytest.approx(108 / 53, rel=1e-9)
    assert ix.hdg.limiting_error == pytest.approx(8.659407, abs=1e-5)
    assert ix.valid is True and ix.lat.rmse == 0.0  # equal positions: zero deviations, still valid
    assert ix.n == 4


def test_correlation_interval_overrides_the_effective_samples() -> None:
    raw = {
        "sampling": {"interval": 3600.0, "window": 4 * 3600.0, "max_age": 2.0, "min_samples": 4},
        "estimator": {"correlation_interval": 18000.0},
        "ins": [{"driver": "nmea0183", "port": f"/dev/ttyUSB{i}"} for i in range(3)],
    }
    cfg = parse(raw)
    ix = _run(Estimator(3, cfg.estimator, cfg.sampling), HAND)[0]
    # ν = min(4, 4·3600/18000) → 1: L = 1.756679 · (12.706205 / 1.959964) · 2.285556 = 26.02867
    assert ix.hdg.dof == 1.0
    assert ix.hdg.limiting_error == pytest.approx(26.02867, abs=1e-4)


def test_grubbs_limiting_error_takes_the_hat_s_degrees_of_freedom() -> None:
    raw = {
        "sampling": {"interval": 3600.0, "window": 4 * 3600.0, "max_age": 2.0, "min_samples": 4},
        "estimator": {"method": "grubbs"},
        "ins": [{"driver": "nmea0183", "port": f"/dev/ttyUSB{i}"} for i in range(3)],
    }
    cfg = parse(raw)
    ix = _run(Estimator(3, cfg.estimator, cfg.sampling), HAND)
    # headings' deviations u of INS 1..3 over the four ticks, and Grubbs' σ² from them
    u = [[1.0, 0.0, 2.0, -1.0], [0.0, 0.0, -1.0, 1.0], [-1.0, 0.0, -1.0, 0.0]]
    s2 = [math.fsum(x * x for x in row) for row in u]
    hat = grubbs_sigmas(s2, 4, 1.45, 4)
    variances = [h[0] ** 2 for h in hat]
    for j in range(3):
        x = [1.49 * v for v in u[j]]  # the window stores k·u
        nu = autocorrelation_dof(x) * hat_dof_factor(variances, j)
        assert ix[j].hdg.dof == pytest.approx(nu, rel=1e-9)
        assert ix[j].hdg.rmse == pytest.approx(hat[j][0], rel=1e-12)
        expected = pearson_quantile(0.95, ix[j].hdg.kurtosis_bound) * prediction_factor(0.95, nu) * hat[j][0]
        assert ix[j].hdg.limiting_error == pytest.approx(expected, rel=1e-9)


def test_window_expires_old_samples() -> None:
    cfg = config(window=2 * 3600.0, min_samples=2)
    est = Estimator(3, cfg.estimator, cfg.sampling)
    ix = _run(est, HAND)[0]
    # window (t − 2 h, t]: the last two deviations 2, −1 → m_y = 1.49·√(5 / 0.55)
    assert ix.hdg.n == 2
    assert ix.hdg.rmse == pytest.approx(1.49 * math.sqrt(5 / 0.55), rel=1e-12)


def test_two_ins_coefficient() -> None:
    cfg = config(min_samples=2)
    est = Estimator(3, cfg.estimator, cfg.sampling)
    fixes = (InsFix(None, None, 11.0), InsFix(None, None, 9.0), InsFix(None, None, None))
    ix = None
    for i in range(3):
        ix = est.update(Sample((i + 1) * 3600.0, fixes))
    # two INS: u = ±1 each tick, k₂ = 1.49·√(4/3): m_y = k₂·√(3 / 1.55)
    assert ix[0].hdg.rmse == pytest.approx(1.49 * math.sqrt(4 / 3) * math.sqrt(3 / 1.55), rel=1e-12)
    assert ix[2].hdg.n == 0 and ix[2].hdg.rmse is None


def test_kurtosis_bound_is_the_max_over_the_horizon() -> None:
    h = MaxHistory(horizon=10.0)
    for t, e in [(1, -1.0), (2, 3.0), (3, 0.5), (11, 0.2)]:
        h.push(float(t), e)
    assert h.maximum(11.0) == 3.0  # the 3.0 of t = 2 is still inside (1, 11]
    assert h.maximum(12.0) == 0.5  # t = 2 has left (2, 12]
    assert h.maximum(30.0) is None


def test_fft_length_is_the_smallest_5_smooth_length_at_or_above() -> None:
    def smooth(x: int) -> bool:
        for p in (2, 3, 5):
            while x % p == 0:
                x //= p
        return x == 1

    for m in range(1, 3000):
        size = fft_length(m)
        assert size >= m and smooth(size) and not any(smooth(x) for x in range(m, size))
    assert fft_length(2 * 86_400 - 1) == 172_800 and fft_length(2 * 4_999 - 1) == 10_000


def test_autocorrelation_dof_equals_its_lag_sums_written_out() -> None:
    import random

    rng = random.Random(7)
    for n in (3, 10, 97, 500):
        x = [rng.gauss(0.0, 1.0) + (0.8 * math.sin(k / 9.0)) for k in range(n)]
        c0 = math.fsum(v * v for v in x)
        d = 1.0 + 2.0 * math.fsum(
            (math.fsum(x[i] * x[i + k] for i in range(n - k)) / c0) ** 2 / (1.0 - k / n) for k in range(1, n)
        )
        assert autocorrelation_dof(x) == pytest.approx(n / max(d, 1.0), rel=1e-12)
