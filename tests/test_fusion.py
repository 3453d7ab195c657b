"""The fused fix: inverse-variance weights, its covariance and error ellipse, by hand."""

from __future__ import annotations

import math

import pytest

from trinav.core.fusion import Fusion, ellipse, ellipse_factor, fuse, pooled_dof, slew, slew_plane
from trinav.core.geometry import DEG, radii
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
    """One position weight per INS, w ∝ 1/(m_lat² + m_lon²): m = (1, 2), (2, 2), (2, 4) give
    1/5, 1/8, 1/20 = (8, 5, 2)/40, so w = (8, 5, 2)/15 for north and east alike; the
    covariance is Σ w²·m² per channel and Σ w²·r·m_lat·m_lon across."""
    indices = [ix(0, 1.0, 2.0, 0.1, r=0.5), ix(1, 2.0, 2.0, 0.2), ix(2, 2.0, 4.0, 0.2, r=-0.5)]
    fix = fuse(10.0, FIXES, [VALID] * 3, indices, 10)
    assert fix is not None and fix.cov_ne is not None
    w = [8 / 15, 5 / 15, 2 / 15]
    lat = sum(wj * f.lat for wj, f in zip(w, FIXES, strict=True))
    lon = sum(wj * f.lon for wj, f in zip(w, FIXES, strict=True))
    assert fix.lat == pytest.approx(lat, abs=1e-12) and fix.lon == pytest.approx(lon, abs=1e-12)
    var_n, var_e, cov = fix.cov_ne
    assert var_n == pytest.approx((64 * 1 + 25 * 4 + 4 * 4) / 225)  # 0.8
    assert var_e == pytest.approx((64 * 4 + 25 * 4 + 4 * 16) / 225)  # 28/15
    assert cov == pytest.approx((64 * 0.5 * 1 * 2 - 4 * 0.5 * 2 * 4) / 225)  # 48/225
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
    # v = w²σ² with w = (8, 5, 2)/15: north σ 1, 2, 2: (64, 100, 16)/225; east σ 2, 2, 4:
    # (256, 100, 64)/225; ν = (Σv)² / Σ(v²/4) each
    v_n = [64 / 225, 100 / 225, 16 / 225]
    v_e = [256 / 225, 100 / 225, 64 / 225]
    nu_n = sum(v_n) ** 2 / (sum(v * v for v in v_n) / 4.0)
    nu_e = sum(v_e) ** 2 / (sum(v * v for v in v_e) / 4.0)
    c_n = 2 * stats.f.ppf(0.95, 2, nu_n) / stats.chi2.ppf(0.95, 2)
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


U = 1e-5  # degrees: the unit of the slew tests' coordinates


def _fixes(north: tuple[float, ...]) -> list[InsFix]:
    """INS at ``north`` units in every channel: latitude from 58°, longitude from 179.9997°
    (across the antimeridian), heading from 359.9997° (across north)."""
    return [
        InsFix(58.0 + v * U, (179.9997 + v * U + 180.0) % 360.0 - 180.0, (359.9997 + v * U) % 360.0)
        for v in north
    ]


def _units(fix) -> tuple[float, float, float]:  # type: ignore[no-untyped-def]
    """The fused fix back in units (latitude, longitude, heading)."""
    return (
        (fix.lat - 58.0) / U,
        ((fix.lon - 179.9997 + 180.0) % 360.0 - 180.0) / U,
        ((fix.heading - 359.9997 + 180.0) % 360.0 - 180.0) / U,
    )


def test_slew_by_hand() -> None:
    """λ = room / shift: own steps (1, 2, −1) at weights (1/3, 1/3, 1/3) move the fused fix
    by 2/3; a shift of −89/6 has room down to −1, λ = (−5/3)/(−89/6) = 10/89; a shift of
    +3 has room up to 2, λ = (4/3)/3 = 4/9; a small shift is taken whole."""
    third = [1 / 3] * 3
    assert slew(-89 / 6, [1.0, 2.0, -1.0], third) == pytest.approx(10 / 89)
    assert slew(3.0, [1.0, 2.0, -1.0], third) == pytest.approx(4 / 9)
    assert slew(0.5, [1.0, 2.0, -1.0], third) == 1.0
    assert slew(0.0, [], []) == 1.0 and slew(1.0, [], []) == 0.0
    assert slew(1.0, [0.5, 0.5], [0.5, 0.5]) == 0.0  # INS moving together leave no room


def test_slew_plane_by_hand() -> None:
    """λ: the fused step a + λ·shift stays inside the hull of the own steps.  Own steps
    (1, 0), (0, 1), (−1, −1) m at weights 1/3 each: a = (0, 0), the triangle's sides
    x + y ≤ 1, x − 2y ≤ 1, −2x + y ≤ 1.  A shift (2, 0) meets x + y = 1 at λ = 1/2, (0, −4)
    meets x − 2y = 1 at λ = 1/8, (0.3, 0.3) stays inside (λ = 1).  Two own steps are a
    segment: a shift across it leaves no room, one along it the room to its end."""
    tri = [(1.0, 0.0), (0.0, 1.0), (-1.0, -1.0)]
    third = [1 / 3] * 3
    # (the hull is HULL_SLACK = 1 µm wider: λ within 1e-6)
    assert slew_plane((2.0, 0.0), tri, third) == pytest.approx(0.5, abs=1e-5)
    assert slew_plane((0.0, -4.0), tri, third) == pytest.approx(1 / 8, abs=1e-5)
    assert slew_plane((0.3, 0.3), tri, third) == 1.0
    # a = (0.5, 0.5), the segment from (1, 0) to (0, 1): across, none; along, to (1, 0)
    seg, half = [(1.0, 0.0), (0.0, 1.0)], [0.5, 0.5]
    assert slew_plane((1.0, 1.0), seg, half) == pytest.approx(0.0, abs=1e-5)
    assert slew_plane((1.0, -1.0), seg, half) == pytest.approx(0.5, abs=1e-5)
    assert slew_plane((0.0, 0.0), [], []) == 1.0 and slew_plane((1.0, 0.0), [], []) == 0.0
    assert slew_plane((1.0, 0.0), [(0.5, 0.5)] * 2, half) == 0.0  # INS moving together


def test_one_position_weight_keeps_the_plane_step_within_the_ins_own() -> None:
    """INS 1 precise north (m = 1, 10 m), INS 2 precise east (m = 10, 1 m), weights at
    their targets from the first epoch on (nothing to blend from), unchanged after.  INS 1
    steps 1 m north, INS 2 1 m east.  Per-channel weights (100/101 on INS 1's north and on
    INS 2's east) would step the fused fix by (100/101, 100/101) m, 1.40 m: √2 × either
    INS.  One weight per INS, ∝ 1/(1 + 100) for both, is 1/2 each: the step is (1/2, 1/2) m,
    0.71 m, within the INS's own 1 m."""
    m_radius, n_radius = radii(LAT0)
    deg_n, deg_e = 1 / (DEG * m_radius), 1 / (DEG * n_radius * math.cos(LAT0 * DEG))
    indices = [ix(0, 1.0, 10.0, 1.0), ix(1, 10.0, 1.0, 1.0)]
    fusion = Fusion(2, 600.0, 10)
    first = fusion.update(0.0, [InsFix(LAT0, LON0, 0.0), InsFix(LAT0, LON0, 0.0)], [VALID] * 2, indices)
    moved = [InsFix(LAT0 + deg_n, LON0, 0.0), InsFix(LAT0, LON0 + deg_e, 0.0)]
    second = fusion.update(1.0, moved, [VALID] * 2, indices)
    assert first is not None and second is not None
    north = (second.lat - first.lat) / deg_n  # type: ignore[operator]
    east = (second.lon - first.lon) / deg_e  # type: ignore[operator]
    assert (north, east) == pytest.approx((0.5, 0.5), abs=1e-6)
    assert math.hypot(north, east) <= 1.0


def test_fused_step_is_clipped_to_the_ins_own_steps_by_hand() -> None:
    """Three INS at 0, 30, 60 units (1 unit = 1e-5°) in latitude, longitude (across ±180°)
    and heading (across 360°): in the plane on one line, so the hull of their own steps is
    the segment of that line from the lowest to the highest, as for the heading.  Epoch 1:
    equal weights, fused at 30.  Epoch 2, 10 s later with blend_time 10 (the whole way):
    the INS step (+1, +2, −1) to (1, 32, 59) and the targets become 1/m² (position:
    1/(m² + m²), the same) of m = (1, 2, 2), (2/3, 1/6, 1/6).  At once the fused fix would
    go to (2/3 + 32/6 + 59/6) = 15.83, a step of −14.2; the INS's own steps move it by
    +2/3 and the weight change's shift is 1/3·1 − 1/6·32 − 1/6·59 = −89/6, of which
    λ = 10/89 keeps it at the lowest own step: fused 92/3 − 5/3 = 29, a step of −1.
    The weights are (1/3 + (10/89)/3, 1/3 − (10/89)/6, …) = (33, 28, 28)/89."""
    indices = [ix(0, 1.0, 1.0, 1.0), ix(1, 2.0, 2.0, 2.0), ix(2, 2.0, 2.0, 2.0)]
    fusion = Fusion(3, 10.0, 10)
    first = fusion.update(0.0, _fixes((0.0, 30.0, 60.0)), [VALID] * 3, [None] * 3)
    assert first is not None and _units(first) == pytest.approx((30.0, 30.0, 30.0), abs=1e-6)
    second = fusion.update(10.0, _fixes((1.0, 32.0, 59.0)), [VALID] * 3, indices)
    assert second is not None and _units(second) == pytest.approx((29.0, 29.0, 29.0), abs=1e-6)
    # (the position's hull is HULL_SLACK = 1 µm wider, 1e-6 of a unit: λ within ~1e-7)
    assert list(fusion.heading.values()) == pytest.approx([33 / 89, 28 / 89, 28 / 89], abs=1e-9)
    assert list(fusion.position.values()) == pytest.approx([33 / 89, 28 / 89, 28 / 89], abs=1e-6)
    # without a step of its own in that channel the weight change costs nothing: at once
    still = Fusion(3, 10.0, 10)
    still.update(0.0, _fixes((0.0, 30.0, 60.0)), [VALID] * 3, [None] * 3)
    moved = still.update(10.0, _fixes((0.0, 30.0, 60.0)), [VALID] * 3, indices)
    assert moved is not None and _units(moved)[0] == pytest.approx(30.0, abs=1e-6)  # λ = 0: no room
    assert fusion.position[0] != still.position[0] == pytest.approx(1 / 3)


def test_fused_step_stays_in_the_hull_of_the_own_steps_by_hand() -> None:
    """In the plane, by hand (metres north, east): INS at (0, 0), (30, 0), (0, 30), equal
    weights, fused at (10, 10).  10 s later (blend_time 10: the whole way) they step
    (1, 0), (0, 1), (−1, −1) (a = (0, 0) at weights 1/3) and the targets become
    1/(m_lat² + m_lon²) of m = 1, 2, 2: (2/3, 1/6, 1/6), Δw = (1/3, −1/6, −1/6), whose shift
    is b = 1/3·(1, 0) − 1/6·(30, 1) − 1/6·(−1, 29) = (−4.5, −5).  The triangle of own steps
    has the sides x + y ≤ 1, −2x + y ≤ 1, x − 2y ≤ 1; along λ·b they give −9.5λ ≤ 1,
    4λ ≤ 1, 5.5λ ≤ 1: λ = 2/11, the step (−9/11, −10/11) m (1.22 m, INS 3 moved 1.41 m),
    the fix at (101/11, 100/11), the weights (13, 10, 10)/33."""
    m_radius, n_radius = radii(LAT0)
    deg_n, deg_e = 1 / (DEG * m_radius), 1 / (DEG * n_radius * math.cos(LAT0 * DEG))

    def at(points):  # type: ignore[no-untyped-def]
        return [InsFix(LAT0 + n * deg_n, LON0 + e * deg_e, 0.0) for n, e in points]

    indices = [ix(0, 1.0, 1.0, 1.0), ix(1, 2.0, 2.0, 2.0), ix(2, 2.0, 2.0, 2.0)]
    fusion = Fusion(3, 10.0, 10)
    first = fusion.update(0.0, at([(0.0, 0.0), (30.0, 0.0), (0.0, 30.0)]), [VALID] * 3, [None] * 3)
    second = fusion.update(10.0, at([(1.0, 0.0), (30.0, 1.0), (-1.0, 29.0)]), [VALID] * 3, indices)
    assert first is not None and second is not None
    place = ((second.lat - LAT0) / deg_n, (second.lon - LON0) / deg_e)  # type: ignore[operator]
    assert place == pytest.approx((101 / 11, 100 / 11), abs=1e-5)  # within the 1 µm slack
    assert list(fusion.position.values()) == pytest.approx([13 / 33, 10 / 33, 10 / 33], abs=1e-6)


def test_an_ins_returning_starts_at_weight_zero_and_its_step_counts() -> None:
    """INS 3 invalid at epoch 2 (an exclusion: the fused fix jumps to the mean of 1 and 2),
    back at epoch 3 at weight 0 (the fused fix is that of 1 and 2), and at epoch 4 its own
    step (+3) is among those the fused step may reach: own steps (1, 1, 3) at weights
    (1/2, 1/2, 0) move it by 1 to 11, the equal targets' shift −1/6·1 − 1/6·21 + 1/3·63 =
    52/3 is clipped to the room up to 3 (λ = 2/(52/3)): fused 13, a step of 3."""
    fusion = Fusion(3, 1.0, 10)
    fusion.update(0.0, _fixes((0.0, 20.0, 60.0)), [VALID] * 3, [None] * 3)
    out = fusion.update(1.0, _fixes((0.0, 20.0, 60.0)), [VALID, VALID, INVALID], [None] * 3)
    assert out is not None and _units(out)[0] == pytest.approx(10.0, abs=1e-6)  # the exclusion
    back = fusion.update(2.0, _fixes((0.0, 20.0, 60.0)), [VALID] * 3, [None] * 3)
    assert back is not None and _units(back)[0] == pytest.approx(10.0, abs=1e-6)
    assert fusion.position[2] == 0.0
    step = fusion.update(3.0, _fixes((1.0, 21.0, 63.0)), [VALID] * 3, [None] * 3)
    assert step is not None and _units(step)[0] == pytest.approx(13.0, abs=1e-6)
    lam = 2.0 / (52 / 3)
    assert fusion.position[2] == pytest.approx(lam / 3, abs=1e-6)  # the 1 µm slack


def test_undecided_holds_the_weights_and_covers_every_ins_by_hand() -> None:
    """The fault test undecided (``doubtful``): the weights hold at (33, 28, 28)/89 of the
    epoch before although they are short of their targets, the fused fix is their mean of
    the INS's new positions (1, 35, 60): 2693/89; its covariance gains Σ d·dᵀ (d each INS's
    offset from it, in metres), so every INS lies within the 1-σ ellipse."""
    indices = [ix(0, 1.0, 1.0, 1.0), ix(1, 2.0, 2.0, 2.0), ix(2, 2.0, 2.0, 2.0)]
    fusion = Fusion(3, 10.0, 10)
    fusion.update(0.0, _fixes((0.0, 30.0, 60.0)), [VALID] * 3, [None] * 3)
    fusion.update(10.0, _fixes((1.0, 32.0, 59.0)), [VALID] * 3, indices)
    held = fusion.update(20.0, _fixes((1.0, 35.0, 60.0)), [VALID] * 3, indices, doubtful=True)
    assert held is not None and held.cov_ne is not None and held.var_hdg is not None
    assert _units(held) == pytest.approx((2693 / 89,) * 3, abs=1e-6)
    assert fusion.position[0] == pytest.approx(33 / 89, abs=1e-6)  # the 1 µm slack
    m_radius, n_radius = radii(held.lat)
    w = (33 / 89, 28 / 89, 28 / 89)
    d_units = [v - 2693 / 89 for v in (1.0, 35.0, 60.0)]
    north = [d * U * DEG * m_radius for d in d_units]
    east = [d * U * DEG * n_radius * math.cos(held.lat * DEG) for d in d_units]
    base_n = w[0] ** 2 * 1.0 + (w[1] ** 2 + w[2] ** 2) * 4.0  # Σ w²m², m = 1, 2, 2 m
    var_n, var_e, cov = held.cov_ne  # (the position's weights within the hull's 1 µm slack)
    assert var_n == pytest.approx(base_n + sum(d * d for d in north), rel=1e-6)
    assert var_e == pytest.approx(base_n + sum(d * d for d in east), rel=1e-6)
    assert cov == pytest.approx(sum(a * b for a, b in zip(north, east, strict=True)), rel=1e-6)
    assert held.var_hdg == pytest.approx(base_n + sum((d * U) ** 2 for d in d_units), rel=1e-9)
    det = var_n * var_e - cov * cov
    for a, b in zip(north, east, strict=True):  # dᵀC⁻¹d ≤ 1: inside the 1-σ ellipse
        assert (var_e * a * a - 2 * cov * a * b + var_n * b * b) / det <= 1.0
    # decided again: the blend goes on from the held weights
    fusion.update(30.0, _fixes((2.0, 35.0, 61.0)), [VALID] * 3, indices)
    assert fusion.position[0] > 33 / 89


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


def _logs(tmp_path, seconds: int, offsets, noise, seed: int = 7, fault=None):  # type: ignore[no-untyped-def]
    """Three logs of a ship at rest at LAT0, LON0: INS j reads ``offsets[j]`` m north plus white
    noise of ``noise[j]`` m north and east; ``fault`` = (INS index, first second, metres north)
    a step from then on.  Returns the paths, each INS's (north, east) error per second as
    written (the 6-decimal minutes read back) and the degrees per metre (north, east)."""
    import numpy as np
    from expected import gga, hdt, rmc, written

    m_radius, n_radius = radii(LAT0)
    deg_n, deg_e = math.degrees(1.0 / m_radius), math.degrees(1.0 / (n_radius * math.cos(LAT0 * DEG)))
    rng = np.random.default_rng(seed)
    paths, errors = [], []
    for j, (off, sd) in enumerate(zip(offsets, noise, strict=True)):
        path = tmp_path / f"ins{j + 1}.nmea"
        err = []
        with open(path, "w", newline="") as fh:
            for k in range(seconds):
                north, east = off + rng.normal(0.0, sd), rng.normal(0.0, sd)
                if fault is not None and fault[0] == j and k >= fault[1]:
                    north += fault[2]
                lat, lon = LAT0 + north * deg_n, LON0 + east * deg_e
                back = written(lat, lon)
                err.append(((back[0] - LAT0) / deg_n, (back[1] - LON0) / deg_e))
                fh.write(rmc(START + k, lat, lon) + gga(START + k, lat, lon) + hdt(90.0))
        paths.append(str(path))
        errors.append(err)
    return paths, errors, (deg_n, deg_e)


START = 1765620000.0


def _analyze(tmp_path, paths, blend: float, sentences=("GGA",), extra: str = ""):  # type: ignore[no-untyped-def]
    """``trinav analyze`` at 1 s ticks and epochs: its lines on stdout."""
    from conftest import run_trinav

    cfg = tmp_path / "trinav.toml"
    cfg.write_text(
        "[sampling]\ninterval = 1\nwindow = 600\nmax_age = 0.5\nmin_samples = 10\n"
        f"[fusion]\nblend_time = {blend}\n{extra}"
        + "".join('[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n' for _ in range(3))
        + f'[[output]]\ndriver = "stdout"\nsentences = {list(sentences)!r}\n'.replace("'", '"')
    )
    res = run_trinav("analyze", "--config", str(cfg), *paths)
    assert res.returncode == 0, res.stderr
    return res.stdout.splitlines()


def _second(hhmmss: str) -> int:
    """The second of the logs (0 at START) of a sentence's UTC time field."""
    return round(int(hhmmss[:2]) * 3600 + int(hhmmss[2:4]) * 60 + float(hhmmss[4:]) - START % 86400)


def _fused(lines, scale):  # type: ignore[no-untyped-def]
    """Second of the logs → the fused fix's (north, east) in m from the GGA lines."""
    from trinav.core.sentences import GGA

    out = {}
    for line in lines:
        if line.startswith("$INGGA"):
            g = GGA.parse(line)[1]
            out[_second(g["time"])] = ((g["lat"] - LAT0) / scale[0], (g["lon"] - LON0) / scale[1])
    return out


GGA_ROUNDING = 0.004  # m: two GGA positions of 6-decimal minutes, 1.9 mm each at most


@pytest.mark.timeout(120)
@pytest.mark.parametrize("blend", [0.0, 5.0])
def test_fused_fix_moves_within_the_ins_own_steps_through_trinav_analyze(tmp_path, blend: float) -> None:  # type: ignore[no-untyped-def]
    """Standing offsets of +10, −40, +20 m north: with equal weights the fused fix is at −3.3 m,
    with 1/m² weights (once the indices turn valid, at 10 s) near +8 m, by the two that
    agree.  At every 1-s epoch, in north and in east, the fused fix's step lies within the
    steps the three INS made themselves (computed here from what was written), and in the
    plane its length is within the longest of theirs (north and east have one weight per
    INS; weights of their own would not keep it there), whatever
    ``blend_time`` (0: as fast as that allows); and the blend finishes: the fused fix ends
    at the 1/m² weights' mean.  Switching the weights at once steps it by about 11 m, over
    5 s by about 2 m a second, where the INS step by 1.4 m at most."""
    paths, errors, scale = _logs(tmp_path, 240, (10.0, -40.0, 20.0), (0.3, 0.3, 0.3))
    fused = _fused(_analyze(tmp_path, paths, blend), scale)
    assert len(fused) >= 230
    for k in sorted(fused):
        if k - 1 not in fused:
            continue
        for c in (0, 1):
            step = fused[k][c] - fused[k - 1][c]
            own = [e[k][c] - e[k - 1][c] for e in errors]
            assert min(own) - GGA_ROUNDING <= step <= max(own) + GGA_ROUNDING, (k, c, step, own)
        # in the plane: the step vector's length within the longest of the INS's own
        plane = math.dist(fused[k], fused[k - 1])
        own_plane = max(math.dist(e[k], e[k - 1]) for e in errors)
        assert plane <= own_plane + math.hypot(GGA_ROUNDING, GGA_ROUNDING), (k, plane, own_plane)
    assert fused[11][0] < 0.0  # equal weights while the indices are not yet valid
    assert fused[max(fused)][0] > 6.0  # the 1/m² weights' mean, by the INS at +10 and +20


def test_sog_cog_with_the_position_weights_by_hand() -> None:
    """The position weights, w ∝ 1/(m_lat² + m_lon²): m = (1, 2), (2, 2), (2, 4) give
    w = (8, 5, 2)/15; SOG = Σ w·SOG = (80 + 60 + 16)/15 = 10.4 kn; COG the direction of
    Σ w·SOG·(cos, sin) COG: north 9.1915, east 0.8351 → 5.1916°."""
    indices = [ix(0, 1.0, 2.0, 0.1), ix(1, 2.0, 2.0, 0.2), ix(2, 2.0, 4.0, 0.2)]
    moving = [
        InsFix(f.lat, f.lon, f.heading, sog, cog)
        for f, sog, cog in zip(FIXES, (10.0, 12.0, 8.0), (350.0, 10.0, 90.0), strict=True)
    ]
    fix = fuse(10.0, moving, [VALID] * 3, indices, 10)
    assert fix is not None
    assert fix.sog == pytest.approx(156.0 / 15.0, abs=1e-12)
    assert fix.cog == pytest.approx(5.19159, abs=1e-5)
    # an INS without SOG: the others' weights renormalised, (8·10 + 5·12) / 13
    partial = [moving[0], moving[1], InsFix(58.0, 9.5, 2.0)]
    fix = fuse(10.0, partial, [VALID] * 3, indices, 10)
    assert fix is not None and fix.sog == pytest.approx(140.0 / 13.0, abs=1e-12)
    # a ship at rest has a speed of 0 and no course (its INS' courses are noise)
    resting = [
        InsFix(f.lat, f.lon, f.heading, 0.0, c) for f, c in zip(FIXES, (1.0, 120.0, 250.0), strict=True)
    ]
    fix = fuse(10.0, resting, [VALID] * 3, indices, 10)
    assert fix is not None and fix.sog == 0.0 and fix.cog is None
    # no INS gives them: none; an INS not used for the position does not count
    fix = fuse(10.0, FIXES, [VALID] * 3, indices, 10)
    assert fix is not None and fix.sog is None and fix.cog is None
    # INS 3 invalid: w ∝ 1/5, 1/8 = (8, 5)/13
    fix = fuse(10.0, moving, [VALID, VALID, INVALID], indices, 10)
    assert fix is not None and fix.sog == pytest.approx((8 * 10.0 + 5 * 12.0) / 13, abs=1e-12)


@pytest.mark.timeout(120)
def test_an_undecided_fault_test_makes_the_fix_doubtful_through_trinav_analyze(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A 100 m step north on INS-2 at second 100 (σ 3, 4, 3.5 m): at that tick its test fails
    but nobody is blamed yet (INS-2 is A, then D at the next tick, when it leaves the fused
    fix).  At that tick's epoch the fused fix is doubtful: GST's σ of latitude reaches every
    INS's north offset from the fused fix (the covariance gains Σ d·dᵀ: 80 m where the
    largest offset is 65 m), where it is 2 m the second before and 5 m after the exclusion
    (the healthy INS's m_y carry their share of the fault while INS-2 is in their mean)."""
    from trinav.core.sentences import GST, TNVA

    onset = 100
    paths, errors, scale = _logs(tmp_path, 160, (0.0, 0.0, 0.0), (3.0, 4.0, 3.5), 3, (1, onset, 100.0))
    lines = _analyze(
        tmp_path, paths, 600.0, ("GGA", "GST", "TNVA"), "[estimator]\ncorrelation_interval = 1\n"
    )
    status = [
        TNVA.parse(x, "TNV")["status"] for x in lines if x.startswith("$PTNVA") and x.split(",")[2] == "2"
    ]
    assert status[onset - 1 : onset + 2] == ["A", "A", "D"]  # tick k is index k (the first on START)
    fused = _fused(lines, scale)
    lat_sd = {}
    for line in lines:
        if line.startswith("$INGST"):
            g = GST.parse(line)[1]
            second = round(
                int(g["time"][:2]) * 3600 + int(g["time"][2:4]) * 60 + float(g["time"][4:]) - START % 86400
            )
            lat_sd[second] = g["lat_sd"]
    offsets = [abs(e[onset][0] - fused[onset][0]) for e in errors]
    assert max(offsets) > 50.0
    assert lat_sd[onset] >= max(offsets) - 0.005  # GST's 2 decimals
    assert lat_sd[onset - 1] < 5.0 and lat_sd[onset + 1] < 10.0
