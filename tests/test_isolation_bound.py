"""The information limit on isolating a step on the most precise of three INS, which
docs/validation.md ("What three ticks can tell") quotes against the matrix's detection rows.

Three INS with independent white errors σ_1, σ_2, σ_3 are seen only through their pairwise
differences.  A step b on INS j moves d_jk and d_jl; a step c on INS k moves d_jk and d_kl.
The one difference the two hypotheses do not share is d_jl, so the squared Mahalanobis
distance between "INS j stepped by b" and the nearest "INS k stepped by c" is, per channel
and tick, D² = b²/(σ_j² + σ_l²), l the third INS.  After N ticks on two channels the best
test (Neyman–Pearson) that names INS j wrongly with probability α when INS k stepped names
it rightly with probability at most Φ(√(2·N·D²) − z_α)."""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize, stats

SIGMAS = (1.0, 2.0, 4.0)  # the matrix's 1:2:4, INS 1 the most precise


def distance2(sigmas: tuple[float, float, float], j: int, k: int, b: float) -> float:
    """min over c of the Mahalanobis distance² between a step b on INS j and c on INS k, in
    the differences (d_12, d_13) of one channel at one tick, by numeric minimisation."""
    s2 = np.square(sigmas)
    cov = np.array([[s2[0] + s2[1], s2[0]], [s2[0], s2[0] + s2[2]]])
    inv = np.linalg.inv(cov)
    direction = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])  # a unit step on INS 1, 2, 3

    def q(c: float) -> float:
        v = b * direction[j] - c * direction[k]
        return float(v @ inv @ v)

    return float(optimize.minimize_scalar(q).fun)


def closed_form(sigmas: tuple[float, float, float], j: int, k: int, b: float) -> float:
    (third,) = {0, 1, 2} - {j, k}
    return b * b / (sigmas[j] ** 2 + sigmas[third] ** 2)


def test_the_distance_is_the_one_difference_not_shared() -> None:
    for sigmas in (SIGMAS, (1.0, 2.0, 1.3), (1.0, 1.0, 1.0), (3.0, 0.5, 2.0)):
        for j in range(3):
            for k in set(range(3)) - {j}:
                numeric, exact = distance2(sigmas, j, k, 5.0), closed_form(sigmas, j, k, 5.0)
                assert math.isclose(numeric, exact, rel_tol=1e-9), (sigmas, j, k)
    # hand values quoted in the docs: 5σ_1 on INS 1 of 1:2:4 against INS 2 and INS 3
    assert math.isclose(closed_form(SIGMAS, 0, 1, 5.0), 25 / 17)
    assert math.isclose(closed_form(SIGMAS, 0, 2, 5.0), 5.0)


def bound(n_ticks: int, d2: float, alpha: float) -> float:
    return float(stats.norm.cdf(math.sqrt(2 * n_ticks * d2) - stats.norm.ppf(1 - alpha)))


def test_the_best_test_reaches_the_bound_and_no_further() -> None:
    """The likelihood-ratio test of "INS 1 stepped by 5σ_1" against the nearest step on INS 2
    (c = −(16/17)·5σ_1, the least favourable), simulated: its power at its α is the bound."""
    rng = np.random.default_rng(7)
    b, n_ticks, runs = 5.0, 3, 400_000
    s2 = np.square(SIGMAS)
    cov = np.array([[s2[0] + s2[1], s2[0]], [s2[0], s2[0] + s2[2]]])
    inv = np.linalg.inv(cov)
    c = -b * 16.0 / 17.0
    mu1, mu2 = b * np.array([1.0, 1.0]), c * np.array([-1.0, 0.0])
    w = inv @ (mu1 - mu2)  # the LR statistic is linear in the differences

    def statistic(mean: np.ndarray) -> np.ndarray:
        e = rng.standard_normal((runs, 2 * n_ticks, 2)) @ np.linalg.cholesky(cov).T + mean
        return (e @ w).sum(axis=1)

    under_ins2, under_ins1 = statistic(mu2), statistic(mu1)
    d2 = closed_form(SIGMAS, 0, 1, b)
    for alpha in (0.05, 0.01, 0.001):
        threshold = np.quantile(under_ins2, 1 - alpha)
        power = float((under_ins1 > threshold).mean())
        assert abs(power - bound(n_ticks, d2, alpha)) < 0.01, (alpha, power)
    # the figures docs/validation.md gives: within 3 ticks (N = 3 and 4 ticks of data)
    assert round(bound(3, d2, 0.001), 2) == 0.45
    assert round(bound(4, d2, 0.001), 2) == 0.63
