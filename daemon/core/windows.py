"""Running moments of the values in a time window: Σx², Σx⁴, the lag-one Σx_i·x_{i+1} and,
for two channels pushed together, Σx·y, over the samples with tick time in (t − width, t].

Pure: numbers in, sums out.  Each sum is kept in O(1) per sample (added at a push,
subtracted at an expiry) and recomputed exactly once per window turnover, so that the
subtractions never drift.  The samples live in ring buffers of C doubles (``array('d')``),
8 bytes a value: a 72 h window at 1 s ticks holds 259,200 samples per INS, which as deque
entries of tuples took ~400 bytes each (318 MiB for three INS, bench/README.md).

``ScalarWindow`` is the one channel that every window is made of: the estimator's heading
windows and the integrity statistics' channels are one each, and ``MomentWindow`` (the
estimator's north and east) is two of them on one ring of tick times.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from itertools import repeat

import numpy as np
import numpy.typing as npt

RECOMPUTE_EVERY = 4096  # pushes between exact recomputations of the running sums
DOF_REFRESH = 64  # a cached ν is recomputed once n/64 samples came or went


class ScalarWindow:
    """Running Σx², Σx⁴ and Σx_i·x_{i+1} of one channel's values with tick time in
    (t − width, t].  Written out for one channel, without loops over channels: the
    integrity statistics push 54 values a tick, and the loops cost more than the sums."""

    __slots__ = (
        "_capacity", "_dof", "_head", "_pushed", "_pushes", "_times", "_values", "count", "first", "lag",
        "s2", "s4", "width",
    )  # fmt: skip

    def __init__(self, width: float) -> None:
        self.width = width
        self._capacity = 64
        self._times = array("d", bytes(8 * self._capacity))
        self._values = array("d", bytes(8 * self._capacity))
        self._head = 0  # index of the oldest sample
        self.count = 0
        self.first = math.inf  # tick time of the oldest sample
        self.s2 = 0.0
        self.s4 = 0.0
        self.lag = 0.0  # Σ x_i·x_{i+1} over consecutive samples
        self._pushes = 0  # since the last recomputation
        self._pushed = 0  # before it
        self._dof: tuple[int, float] | None = None  # ν with the number of changes it is of

    @property
    def entries(self) -> list[tuple[float, float]]:
        """The samples, oldest first (for tests; not on the hot path)."""
        return list(zip(self._live(self._times), self._live(self._values), strict=True))

    def _live(self, buf: array[float]) -> list[float]:
        end = self._head + self.count
        if end <= self._capacity:
            return buf[self._head : end].tolist()
        return buf[self._head :].tolist() + buf[: end - self._capacity].tolist()

    def _grow(self, times: array[float] | None = None) -> None:
        """Twice the capacity of the full ring, the samples from slot 0, copied as C doubles
        (not as a list of floats, 4 × their size); ``times``, the grown ring of tick times of
        the window this one shares it with, instead of a copy of its own."""
        head, pad = self._head, array("d", bytes(8 * self._capacity))
        if times is None:
            times = self._times[head:] + self._times[:head] + pad
        self._times = times
        self._values = self._values[head:] + self._values[:head] + pad
        self._capacity *= 2
        self._head = 0

    def push(self, tick: float, x: float) -> None:
        count, capacity = self.count, self._capacity
        if count == capacity:
            self._grow()
            capacity = self._capacity
        i = self._head + count
        if i >= capacity:
            i -= capacity
        values = self._values
        if count:
            self.lag += values[i - 1] * x  # i − 1 = −1 is the ring's last slot
        else:
            self.first = tick
        self._times[i] = tick
        values[i] = x
        self.count = count = count + 1
        x2 = x * x
        self.s2 += x2
        self.s4 += x2 * x2
        self._pushes = pushes = self._pushes + 1
        if pushes >= RECOMPUTE_EVERY and pushes >= count:  # once per window turnover
            self.recompute()

    def expire(self, now: float) -> None:
        oldest = now - self.width
        if self.first > oldest:
            return  # nothing leaves (the common case: at most one sample a tick does)
        times, values, cap = self._times, self._values, self._capacity
        i, count = self._head, self.count
        s2, s4, lag = self.s2, self.s4, self.lag
        while count and times[i] <= oldest:
            x = values[i]
            x2 = x * x
            s2 -= x2
            s4 -= x2 * x2
            nxt = i + 1 if i + 1 < cap else 0
            if count >= 2:
                lag -= x * values[nxt]
            i = nxt
            count -= 1
        self._head, self.count = i, count
        self.s2, self.s4, self.lag = s2, s4, lag
        self.first = times[i] if count else math.inf
        if count == 0:
            self._head = 0
            self.s2 = self.s4 = self.lag = 0.0

    def recompute(self) -> None:
        """The sums afresh (exactly rounded), so that subtracting expired samples never drifts."""
        self._pushed += self._pushes
        self._pushes = 0
        live = self._live_array()
        # the products as numpy rounds them are Python's (x·x, a·b: one IEEE multiplication);
        # x⁴ is (x·x)**2, C's pow, which is not always (x·x)·(x·x) to the last bit
        squares = (live * live).tolist()
        self.s2 = math.fsum(squares)
        self.s4 = math.fsum(map(math.pow, squares, repeat(2.0)))
        self.lag = math.fsum((live[:-1] * live[1:]).tolist())

    def _live_array(self) -> npt.NDArray[np.float64]:
        """The values, oldest first, as a numpy array (a view where the ring does not wrap)."""
        buf = np.frombuffer(self._values, dtype=np.float64)
        end = self._head + self.count
        if end <= self._capacity:
            return buf[self._head : end]
        return np.concatenate((buf[self._head :], buf[: end - self._capacity]))

    def effective_samples(self) -> float:
        """n_eff = n·(1 − ρ₁)/(1 + ρ₁), ρ₁ the lag-one autocorrelation of the values about
        zero (an AR(1) reading of n / (1 + 2 Σ ρ_k)); between 1 and n."""
        n, s2 = self.count, self.s2
        if n < 3 or s2 <= 0.0:
            return float(max(n, 1))
        rho = (self.lag / (n - 1)) / (s2 / n)
        # min(max(ρ, 0), 0.999) and max(1, ·) as comparisons (the builtins' calls cost more)
        if rho < 0.0:
            rho = 0.0
        elif rho > 0.999:
            rho = 0.999
        n_eff = n * (1.0 - rho) / (1.0 + rho)
        return n_eff if n_eff > 1.0 else 1.0

    def dof(self, estimate: Callable[[npt.NDArray[np.float64]], float]) -> float:
        """ν of Σx² by ``estimate`` of the values (the estimator's autocorrelation ν),
        recomputed once ⌊n/DOF_REFRESH⌋ samples (at least one) came or went since: at every
        change while the window holds fewer than 2·DOF_REFRESH samples, and at every tick of a
        full window (one pushed, one expired) up to 3·DOF_REFRESH, then every n/128 ticks, an
        FFT of the window each time: about 0.3 ms a tick for nine channels whatever n (a 24 h
        window of 1 s ticks recomputes every 11 min)."""
        count = self.count
        changes = 2 * (self._pushed + self._pushes) - count  # pushes, and expiries: pushes less n
        cached = self._dof
        if cached is not None and changes - cached[0] < (count // DOF_REFRESH or 1):  # max(1, ·)
            return cached[1]
        nu = estimate(self._live_array())
        self._dof = (changes, nu)
        return nu


class MomentWindow:
    """Two channels pushed together (north and east of a position): a ``ScalarWindow`` each,
    ``x`` and ``y``, sharing one ring of tick times, and the running Σx·y of the two."""

    __slots__ = ("sxy", "x", "y")

    def __init__(self, width: float) -> None:
        self.x = ScalarWindow(width)
        self.y = ScalarWindow(width)
        self.y._times = self.x._times  # the same ticks: one ring, 8 bytes a sample less
        self.sxy = 0.0

    @property
    def count(self) -> int:
        return self.x.count

    @property
    def entries(self) -> list[tuple[float, tuple[float, float]]]:
        """The samples, oldest first (for tests; not on the hot path)."""
        return [(t, (a, b)) for (t, a), (_, b) in zip(self.x.entries, self.y.entries, strict=True)]

    def push(self, tick: float, values: tuple[float, float]) -> None:
        x, y = self.x, self.y
        if x.count == x._capacity:
            x._grow()
            y._grow(x._times)
        a, b = values
        x.push(tick, a)
        y.push(tick, b)
        if x._pushes:
            self.sxy += a * b
        else:  # both channels were recomputed at this push
            self.sxy = math.fsum(u * v for u, v in zip(x._live(x._values), y._live(y._values), strict=True))

    def expire(self, now: float) -> None:
        x, y = self.x, self.y
        if x.first > now - x.width:
            return
        i, before = x._head, x.count
        x.expire(now)
        y.expire(now)
        if not x.count:
            self.sxy = 0.0
            return
        xs, ys, cap = x._values, y._values, x._capacity
        sxy = self.sxy
        for _ in range(before - x.count):
            sxy -= xs[i] * ys[i]
            i = i + 1 if i + 1 < cap else 0
        self.sxy = sxy
