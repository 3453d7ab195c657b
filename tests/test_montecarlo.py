"""Monte-Carlo validation on the simulator (known errors): the coverage of the limiting error
is at least P within its statistical margin, and the RMSE estimates' bias is what
the README reports.  Kept to a few seconds: 40-60 voyages of 24-96 hourly ticks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trinav.montecarlo import trial

RUNS = 40


@pytest.mark.timeout(60)
@pytest.mark.parametrize("law", ["gaussian", "heavy"])
@pytest.mark.parametrize("method", ["paper", "grubbs"])
def test_coverage_of_the_limiting_error(law: str, method: str) -> None:
    tr = trial(law, 96, RUNS, method, seed=50_000)
    cov, margin = tr.coverage(), tr.coverage_margin()
    assert np.all(cov + margin >= tr.probability), (cov, margin)


@pytest.mark.timeout(60)
def test_coverage_schuler_dominated_at_a_day() -> None:
    # arcsine-like errors; at n = 24 (one day) the seed's method still covers P, while longer
    # windows fall short (the three INS's Schuler oscillations share one period: see the docs)
    tr = trial("schuler", 24, 60, "paper", seed=60_000)
    cov, margin = tr.coverage(), tr.coverage_margin()
    assert np.all(cov + margin >= tr.probability), (cov, margin)


@pytest.mark.timeout(60)
def test_bias_fixed_k_versus_grubbs_on_unequal_ins() -> None:
    paper = trial("gaussian", 96, RUNS, "paper", seed=70_000)
    grubbs = trial("gaussian", 96, RUNS, "grubbs", seed=70_000)
    se = 3.0 * grubbs.spread() / math.sqrt(RUNS)
    assert np.all(np.abs(grubbs.bias()) <= se + 0.05), (grubbs.bias(), se)  # unbiased, within its noise
    # the seed's k (1.32/1.49) takes the best INS (1 : 1.8 : 1.1) for worse than it is
    assert paper.bias()[0, 0] > 0.15 and paper.bias()[0, 1] > 0.25
