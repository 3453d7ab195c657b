"""The exact recomputation of a window's sums: the same doubles as math.fsum over the
products that Python forms one sample at a time, x·x, (x·x)**2 and x_i·x_{i+1}, on a ring
that wraps, with values whose (x·x)**2 is not (x·x)·(x·x) to the last bit."""

from __future__ import annotations

import math
import random
from itertools import pairwise

from trinav.core.windows import ScalarWindow


def _by_python(xs: list[float]) -> tuple[float, float, float]:
    return (
        math.fsum(x * x for x in xs),
        math.fsum((x * x) ** 2 for x in xs),
        math.fsum(a * b for a, b in pairwise(xs)),
    )


def test_recompute_is_fsum_of_pythons_products_on_a_wrapped_ring() -> None:
    rng = random.Random(5)
    w = ScalarWindow(300.0)
    values: dict[float, float] = {}
    for t in range(1100):  # 300 s window at 1 s ticks: the ring of 512 wraps
        w.expire(float(t))
        x = rng.gauss(0.0, 1.0) * 10.0 ** rng.uniform(-3.0, 3.0)
        w.push(float(t), x)
        values[float(t)] = x
    assert w._head + w.count > w._capacity  # the live samples wrap round the ring's end
    xs = [values[tick] for tick, _ in w.entries]
    assert any((x * x) ** 2 != (x * x) * (x * x) for x in xs)  # pow, not the product
    w.recompute()
    assert (w.s2, w.s4, w.lag) == _by_python(xs)


def test_recompute_of_one_sample() -> None:
    w = ScalarWindow(10.0)
    w.push(0.0, 3.0)
    w.recompute()
    assert (w.s2, w.s4, w.lag) == (9.0, 81.0, 0.0)


def test_recompute_takes_the_fourth_power_as_pow_of_the_square() -> None:
    """A sample whose (x·x)**2 (C's pow) differs from (x·x)·(x·x) in the last bit: Σx⁴
    is the former, as the recomputation always took it."""
    rng = random.Random(7)
    xs = [x for x in (rng.uniform(1.0, 2.0) for _ in range(20000)) if (x * x) ** 2 != (x * x) * (x * x)][:1]
    w = ScalarWindow(10.0)
    for t, x in enumerate(xs):
        w.push(float(t), x)
    w.recompute()
    assert w.s4 == math.fsum((x * x) ** 2 for x in xs) != math.fsum((x * x) * (x * x) for x in xs)
