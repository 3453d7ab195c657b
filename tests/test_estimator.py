"""The estimator's per-channel caches hold nothing stale: at every tick, whatever ν and E_h
did (stay, rise, fall, change together or apart), L is K_P1E(P, E_h)·T(P, ν)·m_y of the
indices it is returned with, to the bit."""

from __future__ import annotations

import random

import pytest

from trinav.config import parse
from trinav.core.estimator import Estimator, pearson_quantile, prediction_factor
from trinav.core.records import InsFix, InsIndices, Sample

LAT0, LON0 = 54.3, 10.1
DEG_LAT = 1.0 / 111_000.0  # about a metre of latitude, in degrees


def estimator(**estimator_options: object) -> Estimator:
    cfg = parse(
        {
            "sampling": {"interval": 1.0, "window": 40.0, "max_age": 0.5, "min_samples": 5},
            "estimator": {"kurtosis_horizon": 25.0, **estimator_options},
            "ins": [{"driver": "nmea0183", "port": f"/dev/ttyUSB{i}"} for i in range(3)],
        }
    )
    return Estimator(3, cfg.estimator, cfg.sampling, [(1.0, 2.0, 0.1), (2.0, 1.0, 0.2), (None, None, None)])


def ticks(seed: int, count: int = 400) -> list[tuple[Sample, set[int]]]:
    """Three INS with errors of unequal spread; stretches with an INS silent (two-INS shares),
    a heading missing, an INS excluded, and a quiet stretch where E_h falls as the large
    errors leave its horizon."""
    rng = random.Random(seed)
    out = []
    for i in range(count):
        scale = 0.05 if 250 <= i < 320 else 1.0
        fixes = []
        for j in range(3):
            north, east, head = (rng.gauss(0.0, (j + 1) * scale) for _ in range(3))
            heading = (90.0 + 0.1 * head) % 360.0
            fixes.append(InsFix(LAT0 + north * DEG_LAT, LON0 + east * DEG_LAT, heading))
        if 100 <= i < 130:
            fixes[2] = InsFix(None, None, None)
        if 160 <= i < 175:
            fixes[1] = InsFix(fixes[1].lat, fixes[1].lon, None)
        excluded = {0} if 200 <= i < 215 else set()
        out.append((Sample(float(i), tuple(fixes)), excluded))
    return out


def check(indices: list[InsIndices], probability: float) -> int:
    """Assert L = K_P1E(P, E_h)·T(P, ν)·m_y on every channel that has one; how many had one."""
    checked = 0
    for ix in indices:
        for ch in (ix.lat, ix.lon, ix.hdg):
            if ch.limiting_error is None:
                continue
            assert ch.rmse is not None and ch.kurtosis_bound is not None and ch.dof is not None
            factor = pearson_quantile(probability, ch.kurtosis_bound) * prediction_factor(probability, ch.dof)
            assert ch.limiting_error == factor * ch.rmse
            checked += 1
    return checked


@pytest.mark.parametrize(
    "options",
    [{}, {"correlation_interval": 7.0}, {"method": "grubbs"}],
    ids=["autocorrelation", "correlation-interval", "grubbs"],
)
def test_limiting_error_is_the_formula_at_every_tick(options: dict[str, object]) -> None:
    est = estimator(**options)
    probability = est.cfg.probability
    checked, bounds, dofs = 0, set(), set()
    for sample, excluded in ticks(seed=11):
        indices = est.update(sample, excluded)
        checked += check(indices, probability)
        bounds.update(ix.lat.kurtosis_bound for ix in indices)
        dofs.update(ix.hdg.dof for ix in indices)
    # the run moved both keys of the cache many times, and L was checked throughout
    assert checked > 2000 and len(bounds) > 50 and len(dofs) > 20


def test_a_tick_with_one_position_feeds_no_window() -> None:
    est = estimator()
    alone = (InsFix(LAT0, LON0, 10.0), InsFix(None, None, None), InsFix(None, None, None))
    for t in range(3):
        indices = est.update(Sample(float(t), alone))
    assert [ix.n for ix in indices] == [0, 0, 0] and [ix.hdg.n for ix in indices] == [0, 0, 0]
    assert indices[0].deviation == (None, None, None) and not indices[0].valid
