"""Grubbs' three-cornered hat beside the seed's fixed k: closer to the truth for unequal INS,
the same as k = 1/√(2/3) = 1.2247 for equal ones; negative estimates clamped and flagged."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from trinav.config import parse
from trinav.core.estimator import GRUBBS_FLOOR, Estimator, grubbs_sigmas
from trinav.core.pipeline import OfflineRun, Pipeline
from trinav.core.records import InsFix, Reading, ReadingBlock, Sample
from trinav.core.sentences import ALR
from trinav.tools.simulator import ErrorModel, Voyage, simulate

START = 1765584000.0
K_EQUAL = 1.0 / math.sqrt(2.0 / 3.0)


def white(sigma_m: float) -> ErrorModel:
    """Independent errors from epoch to epoch (white noise only), sigma metres north and east."""
    return replace(
        ErrorModel().scaled(0.0), noise_m=sigma_m, east_scale=1.0, noise_deg=sigma_m * 0.01, law="gaussian"
    )


def estimator_config(method: str, n: int, k: float | None = None) -> dict:
    est: dict = {"method": method, "correlation_interval": 1.0}
    if k is not None:
        est.update(k_lat=k, k_lon=k, k_hdg=k)
    return {
        "sampling": {"interval": 1.0, "window": float(n + 1), "max_age": 0.5, "min_samples": 10},
        "estimator": est,
        "ins": [{"driver": "nmea0183", "port": "/dev/null"} for _ in range(3)],
    }


def last_indices(voyage: Voyage, method: str, k: float | None = None):
    cfg = parse(estimator_config(method, len(voyage), k))
    est = Estimator(3, cfg.estimator, cfg.sampling)
    out = None
    for i in range(len(voyage)):
        fixes = tuple(
            InsFix(float(voyage.lat[j, i]), float(voyage.lon[j, i]), float(voyage.hdg[j, i]))
            for j in range(3)
        )
        out = est.update(Sample(float(voyage.t[i]), fixes))
    assert out is not None
    return out


def relative_errors(voyage: Voyage, indices) -> list[float]:
    """|m_y / true RMS − 1| per INS and channel, the truth being the realised RMS of the errors."""
    out = []
    for j, ix in enumerate(indices):
        for ch, err in (
            ("lat", voyage.err_north_m[j]),
            ("lon", voyage.err_east_m[j]),
            ("hdg", voyage.err_hdg_deg[j]),
        ):
            true = math.sqrt(float((err**2).mean()))
            out.append(abs(getattr(ix, ch).rmse / true - 1.0))
    return out


@pytest.mark.timeout(60)
def test_unequal_ins_grubbs_beats_the_fixed_k() -> None:
    voyage = simulate(START, 1500.0, 1.0, seed=11, models=(white(1.0), white(2.0), white(1.3)), speed_kn=0.0)
    paper = relative_errors(voyage, last_indices(voyage, "paper"))
    grubbs_ix = last_indices(voyage, "grubbs")
    grubbs = relative_errors(voyage, grubbs_ix)
    assert sum(grubbs) < 0.5 * sum(paper), (grubbs, paper)
    assert max(grubbs) < 0.15  # n = 1500: a few per cent of statistical error
    assert max(paper[:3]) > 0.25  # the best INS: k = 1.32 takes it for as bad as the others
    assert not any(getattr(ix, c).clamped for ix in grubbs_ix for c in ("lat", "lon", "hdg"))


@pytest.mark.timeout(60)
def test_equal_ins_grubbs_agrees_with_k_1_2247() -> None:
    voyage = simulate(START, 2000.0, 1.0, seed=12, models=(white(1.5),) * 3, speed_kn=0.0)
    paper = last_indices(voyage, "paper", k=K_EQUAL)
    grubbs = last_indices(voyage, "grubbs")
    for p, g in zip(paper, grubbs, strict=True):
        for c in ("lat", "lon", "hdg"):
            assert getattr(g, c).rmse == pytest.approx(getattr(p, c).rmse, rel=0.08)
    for e in relative_errors(voyage, grubbs) + relative_errors(voyage, paper):
        assert e < 0.1


def test_grubbs_formula_by_hand() -> None:
    # m_u² = 1, 2, 3 (n − 1.45 = 10): σ² = 3·m_uj² − ½·6 = 0, 3, 6; 0 is below the floor
    s2 = [10.0, 20.0, 30.0]
    out = grubbs_sigmas(s2, 11, 1.45, 10)
    mu2 = [v / (11 - 1.45) for v in s2]
    expect = [3 * m - 0.5 * sum(mu2) for m in mu2]
    assert out[1] == pytest.approx((math.sqrt(expect[1]), False))
    assert out[2] == pytest.approx((math.sqrt(expect[2]), False))
    assert out[0] == pytest.approx((GRUBBS_FLOOR * math.sqrt(mu2[0]), True))  # clamped, flagged
    assert grubbs_sigmas(s2, 9, 1.45, 10) == [None, None, None]  # too few samples


@pytest.mark.timeout(60)
def test_clamped_estimate_is_flagged_and_alerted() -> None:
    # a much better INS beside two worse ones: its σ² comes out ≈ 0 or negative
    voyage = simulate(START, 120.0, 1.0, seed=13, models=(white(0.05), white(3.0), white(3.0)), speed_kn=0.0)
    cfg = estimator_config("grubbs", 200)
    cfg["output"] = [{"driver": "stdout", "sentences": ["TNVA", "ALR"]}]
    config = parse(cfg)
    pipeline = Pipeline(config)
    run = OfflineRun(pipeline, config.sampling.max_age)  # as analyze runs recorded data
    results = []
    for i in range(len(voyage)):
        t = float(voyage.t[i])
        epoch = [
            Reading(j, t, float(voyage.lat[j, i]), float(voyage.lon[j, i]), float(voyage.hdg[j, i]))
            for j in range(3)
        ]
        results.extend(run.feed(ReadingBlock.of(epoch)))
    results.extend(run.finish())
    last = pipeline.last
    assert last is not None and last.indices[0].lat.clamped and not last.indices[1].lat.clamped
    alr = [ALR.parse(s.text)[1] for r in results for s in r.sentences if s.kind == "ALR"]
    assert any(a["id"] == 41 and a["condition"] == "A" for a in alr)
