"""The running sums of the windows: pinned to hand-computed numbers and to exact sums over the
samples, across gaps, expiries, exact recomputations and ring growth."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import numpy.typing as npt
import pytest

from trinav.core.estimator import autocorrelation_dof
from trinav.core.windows import DOF_REFRESH, RECOMPUTE_EVERY, MomentWindow, ScalarWindow


def test_effective_samples_by_hand() -> None:
    w = ScalarWindow(100.0)
    for t, x in enumerate((2.0, 1.0, 1.0, 2.0, -1.0)):
        w.push(float(t), x)
    # Σx² = 11, Σx·x_next = 2 + 1 + 2 − 2 = 3: ρ₁ = (3/4)/(11/5) = 0.340909
    # n_eff = 5·(1 − ρ₁)/(1 + ρ₁) = 2.457627
    assert w.effective_samples() == pytest.approx(2.457627, abs=1e-6)
    w.expire(100.5)  # the first sample leaves: 1, 1, 2, −1: Σx² = 7, lag 1 + 2 − 2 = 1
    assert w.lag == pytest.approx(1.0) and w.count == 4
    rho = (1.0 / 3) / (7.0 / 4)
    assert w.effective_samples() == pytest.approx(4 * (1 - rho) / (1 + rho), abs=1e-9)
    w.recompute()
    assert w.lag == pytest.approx(1.0)
    w.expire(300.0)  # all leave
    assert (w.count, w.s2, w.s4, w.lag, w.effective_samples()) == (0, 0.0, 0.0, 0.0, 1.0)


def test_dof_is_refreshed_at_every_change_of_a_small_window() -> None:
    w = ScalarWindow(3.5)
    for t, x in enumerate((5.0, 1.0, 0.0, 2.0, -1.0)):
        w.expire(float(t))
        w.push(float(t), x)
    # (1, 4]: 1, 0, 2, −1 is the window; the ν of those values, not a stale one
    assert w.count == 4 and w.dof(autocorrelation_dof) == pytest.approx(108 / 53, rel=1e-12)
    w.expire(4.6)  # 1 leaves: 0, 2, −1
    assert w.dof(autocorrelation_dof) == pytest.approx(autocorrelation_dof([0.0, 2.0, -1.0]), rel=1e-12)


def test_dof_is_refreshed_once_n_over_64_samples_came_or_went() -> None:
    """ν is estimated afresh when ⌊n/DOF_REFRESH⌋ (at least one) samples were pushed or
    expired since the last estimate, counted across the exact recomputations of the sums,
    and each estimate is of the values in the window then."""
    w = ScalarWindow(3000.0)
    calls: list[int] = []
    seen: list[list[float]] = []

    def estimate(values: npt.NDArray[np.float64]) -> float:
        calls.append(step)
        seen.append(values.tolist())
        return float(len(values))

    changes, cached, expected = 0, None, []
    for step in range(3 * RECOMPUTE_EVERY):
        t = float(step) if step < 2 * RECOMPUTE_EVERY else 2.0 * step  # a gap, then 2 s ticks
        before = w.count
        w.expire(t)
        w.push(t, math.sin(step))
        changes += before - w.count + 2  # the expired, and the one pushed
        if cached is None or changes - cached >= max(1, w.count // DOF_REFRESH):
            cached = changes
            expected.append(step)
        assert w.dof(estimate) == float(len(seen[-1]))
    assert calls == expected and len(calls) > 200
    assert seen[-1] == [x for _, x in w.entries]


def test_correlation_by_hand() -> None:
    w = MomentWindow(10.0)
    for t, (x, y) in enumerate([(1.0, 2.0), (-1.0, -1.0), (2.0, 1.0)]):
        w.push(float(t), (x, y))
    # Σxy = 2 + 1 + 2 = 5, Σx² = 6, Σy² = 6 → r = 5/6
    assert w.sxy / math.sqrt(w.x.s2 * w.y.s2) == pytest.approx(5 / 6)
    w.expire(10.0)  # (1, 2) leaves: Σxy = 3
    assert w.count == 2 and w.sxy == pytest.approx(3.0)
    w.expire(30.0)
    assert (w.count, w.sxy, w.x.s2, w.y.s4) == (0, 0.0, 0.0, 0.0)


def test_running_sums_equal_exact_sums_after_many_updates() -> None:
    rng = random.Random(4)
    w = MomentWindow(100.0)
    values = []
    for t in range(20_000):
        v = (rng.gauss(0, 1e3), rng.gauss(0, 1e-3))
        values.append((t, v))
        w.expire(float(t))
        w.push(float(t), v)
    kept = [v for (t, v) in values if t > 19_999 - 100]
    assert w.count == len(kept) == 100
    assert w.x.s2 == pytest.approx(math.fsum(x * x for x, _ in kept), rel=1e-12)
    assert w.y.s4 == pytest.approx(math.fsum((y * y) ** 2 for _, y in kept), rel=1e-9)


def test_ring_buffer_keeps_the_samples_in_order_across_growth_and_wrap() -> None:
    w = MomentWindow(5.0)
    for k in range(200):  # capacity 64 at first: grows once the window is wider, wraps always
        w.expire(float(k))
        w.push(float(k), (float(k), -2.0 * k))
    assert w.count == 5
    assert w.entries == [(float(k), (float(k), -2.0 * k)) for k in range(195, 200)]
    assert w.y.s2 == pytest.approx(math.fsum((2.0 * k) ** 2 for k in range(195, 200)), rel=1e-12)
    big = MomentWindow(1e9)
    for k in range(1000):
        big.push(float(k), (float(k), 0.5 * k))
    assert big.count == 1000 and big.entries == [(float(k), (float(k), 0.5 * k)) for k in range(1000)]
    # both channels still read one ring of tick times after growing from 64 to 1024 slots
    assert big.x._times is big.y._times and len(big.x._times) == 1024


@pytest.mark.parametrize("channels", [1, 2])
def test_running_sums_with_irregular_expiries_equal_a_recomputation(channels: int) -> None:
    """Σx², Σx⁴, Σx·y and the lag-one Σx_i·x_{i+1}, kept by push and expire over ticks that
    come irregularly (several samples leave at once, the window empties and refills), equal
    their sums over the samples in the window, from scratch."""
    rng = random.Random(channels)
    pair = MomentWindow(50.0)
    single = ScalarWindow(50.0)
    kept: list[tuple[float, tuple[float, ...]]] = []
    t = 0.0
    for step in range(6000):
        t += rng.choice([0.5, 1.0, 1.0, 7.0, 60.0 if rng.random() < 0.01 else 2.0])
        if channels == 2:
            pair.expire(t)
        else:
            single.expire(t)
        kept = [(s, v) for s, v in kept if s > t - 50.0]
        if rng.random() < 0.9:
            v = tuple(rng.gauss(0.0, rng.choice([0.5, 1.0, 3.0])) for _ in range(channels))
            if channels == 2:
                pair.push(t, (v[0], v[1]))
            else:
                single.push(t, v[0])
            kept.append((t, v))
        windows = [pair.x, pair.y] if channels == 2 else [single]
        assert all(w.count == len(kept) for w in windows)
        if step % 97 or not kept:
            continue
        for d, w in enumerate(windows):
            xs = [v[d] for _, v in kept]
            assert w.s2 == pytest.approx(math.fsum(x * x for x in xs), rel=1e-12, abs=1e-300)
            assert w.s4 == pytest.approx(math.fsum(x**4 for x in xs), rel=1e-12, abs=1e-300)
            lag = math.fsum(a * b for a, b in itertools.pairwise(xs))
            assert w.lag == pytest.approx(lag, rel=1e-12, abs=1e-12 * w.s2)
        if channels == 2:
            sxy = math.fsum(v[0] * v[1] for _, v in kept)
            assert pair.sxy == pytest.approx(sxy, rel=1e-12, abs=1e-12 * math.sqrt(pair.x.s2 * pair.y.s2))
    if channels == 2:
        assert pair.entries == kept
    else:
        assert single.entries == [(s, v[0]) for s, v in kept]


def test_a_moment_window_s_channels_are_scalar_windows_to_the_bit() -> None:
    """Each channel of a MomentWindow holds, to the bit, the Σx², Σx⁴, lag-one sum, n_eff
    and ν of a ScalarWindow fed that channel alone, over a random sequence with gaps and
    expiries, past several exact recomputations and ring growths; Σx·y is within 1e-12 of
    its exact sum, and exactly it right after a recomputation."""
    rng = np.random.default_rng(7)
    width = 300.0
    pair, north, east = MomentWindow(width), ScalarWindow(width), ScalarWindow(width)
    t, recomputations = 0.0, 0
    for step in range(4 * RECOMPUTE_EVERY):  # 4 of 5 ticks push: three recomputations
        t += float(rng.choice([1.0, 1.0, 1.0, 0.5, 7.0, 400.0]))  # a gap empties the window
        for w in (pair, north, east):
            w.expire(t)
        if step % 5:  # some ticks expire without a push
            x, y = float(rng.normal(0.0, 3.0)), float(rng.normal(0.0, 1e-2))
            pair.push(t, (x, y))
            north.push(t, x)
            east.push(t, y)
        for channel, alone in ((pair.x, north), (pair.y, east)):
            assert (channel.count, channel.s2, channel.s4, channel.lag) == (
                alone.count,
                alone.s2,
                alone.s4,
                alone.lag,
            )
            assert channel.effective_samples() == alone.effective_samples()
            assert channel.dof(autocorrelation_dof) == alone.dof(autocorrelation_dof)
        entries = pair.entries
        exact = math.fsum(a * b for _, (a, b) in entries)
        if step % 5 and north._pushes == 0:  # recomputed at this push
            recomputations += 1
            assert pair.sxy == exact
        assert abs(pair.sxy - exact) <= 1e-12 * math.fsum(abs(a * b) for _, (a, b) in entries)
        if step % 97 == 0:
            assert [(s, x) for s, (x, _) in entries] == north.entries
            assert all(t - width < s <= t for s, _ in entries)
    assert recomputations >= 3
