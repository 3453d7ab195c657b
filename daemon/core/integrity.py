"""Integrity marks of each INS: valid, doubtful, invalid (IEC 61924-2's marking).

Pure: one tick's indices in, one mark per INS out; no I/O, no clock.

Fault detection and isolation on statistics whose no-fault distribution is observed, not
assumed, and which are the same whatever ``[estimator] method`` is:

* **Leave-one-out.**  INS j's residual from the weighted mean of the others, r_j, is
  tested three ways, each against its own spread learnt from consistent ticks, north and
  east together (a χ² of two channels), heading alone: its level; its innovation, r_j
  less its prediction from its last two consistent values by the AR(2) law of the
  differences between INS (``Dynamics``: a step inside a slowly varying or a Schuler
  oscillating error shows at once, where the level's few effective samples give a wide
  threshold and the shared oscillation hides which INS stepped); and its mean over the
  last ``SHORT_MEAN`` ticks (a persistent step √3 × clearer by its third tick).
* **Isolation.**  Over a fault episode each INS collects Baarda's w-test of a fault on it,
  w_i² = (a_i'S⁻¹d)² / a_i'S⁻¹a_i on the pairs' full covariance S (``_w_tests``): the
  likelihood ratio of a fault on that INS, right also where the INS's errors are
  correlated (a shared Schuler frequency).  Only an INS whose own test failed in the
  episode may be excluded, and only once its summed w² leads every other INS's by
  ``isolation_margin`` (Wald's test of one hypothesis against the other) at two ticks in
  a row (a fault persists, a noise peak does not); until then nobody is marked and
  nothing is learnt.
* **Pairs.**  d_jk = y_j − y_k, with its spread learnt the same way, tests what is left
  once the worst INS is set aside (a second fault), and is the only test with two INS:
  a pair that disagrees at two ticks in a row marks both (which one is wrong cannot be
  told, and a single noise peak over a long stretch is the likelier cause).
* **Threshold** from ``false_alarm``, the probability per tick that a test of healthy INS
  fails: each of the T statistics of the tick gets α = false_alarm / T, at the Student-t
  quantile (heading, two-sided) or its two-channel form (``threshold_2d``, the position)
  for the effective number of samples behind s (n_eff from the lag-one autocorrelation of
  the statistic, so slowly varying errors count as fewer samples), widened for heavy
  tails (the Pearson quantile of the kurtosis pooled over every INS and the voyage,
  ``Tails``, never narrowed below the normal law).
* **Learning only from consistent ticks.**  A tick at which an INS is suspect, was suspect
  within the last ``recover_after`` ticks (quarantine) or is invalid adds nothing to the
  statistics it enters, so a fault never widens its own threshold nor its kurtosis.  A
  doubtful INS stays suspect while its statistic is above ``HOLD`` of the threshold
  (hysteresis: a fault near the threshold does not flicker D, A, D and never reach V).
  The statistics of an INS that failed do not expire until it is consistent again: it is
  judged against the spread its residual had while healthy (not against its own limiting
  error), so a fault that outlasts a window is not re-admitted, and a healthy INS comes
  back after ``recover_after`` ticks in a row below ``HOLD`` of the threshold.
* **A priori.**  Where ``apriori_*`` is configured, an INS whose σ from the pairwise
  spreads (σ_j² = (V_jk + V_jl − V_kl)/2, second moments about zero over every tick the
  pair delivered, so a standing offset counts, also while the INS is excluded) exceeds
  ``apriori_factor`` × its a priori RMSE is doubtful.  Without a priori RMSE a fault
  present from the start, or one that grows slower than the windows learn, cannot be told
  from the INS's own error.
* The INS that failed are left out of the mean the estimator's windows learn from
  (daemon/core/pipeline.py ``assess``), so a fault does not enter the others' accuracy.
* Marks: a suspect INS is doubtful; doubtful ``fail_after`` ticks in a row, or no longer
  delivering a position (once it has delivered one), invalid.  Invalid INS are still
  tested; one that failed is valid again after ``recover_after`` ticks in a row below
  ``HOLD`` of the threshold once its fault is seen to end (``_returned``: a step back, or
  a residual nearer 0 than the fault while the prediction from before it still holds; a
  fault inside a slowly varying error would otherwise be re-admitted after about τ), one
  that was only silent at its first consistent tick.

The marks select the INS of the fused position (daemon/core/fusion.py) and the status letter of
$PTNVA/$PTNVL (A valid, D doubtful, V invalid or not yet estimated).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from itertools import combinations

# the scalar entry points of scipy.special's kernels: the same doubles as its ufuncs, at a
# third of a ufunc's call (a tick meets about three new thresholds while the windows fill)
from scipy.special import cython_special  # type: ignore[import-untyped]  # no stubs

from trinav.config import IntegrityConfig
from trinav.core.estimator import pearson_quantile
from trinav.core.records import DOUBTFUL, INVALID, VALID, InsIndices
from trinav.core.windows import ScalarWindow

Apriori = tuple[float | None, float | None, float | None]  # lat m, lon m, hdg deg
Values = tuple[float | None, float | None, float | None]  # north m, east m, heading deg
N_CHANNELS = 3
GROUPS = ((0, 1), (2,))  # channels tested together: the position (north, east), the heading
# of three INS, for each j the pairs (j, k), (j, l) and (k, l), k < l the other two
PAIRS_OF = (((0, 1), (0, 2), (1, 2)), ((0, 1), (1, 2), (0, 2)), ((0, 2), (1, 2), (0, 1)))
HOLD = 0.7  # a doubtful INS stays suspect while its leave-one-out q is above this
TESTS = 3  # statistics per INS and channel: level, change, mean of the last SHORT_MEAN ticks
SHORT_MEAN = 3  # ticks of the short mean: a persistent step at the third tick, √3 × clearer
TAIL_SAMPLES = 500  # standardised values a pool of tails needs before it replaces the window's
TAIL_START = TAIL_SAMPLES // 10  # values a window needs before its values' z enter the pool
DYNAMICS = 50  # triplets of pair differences before their AR(2) law replaces the plain change
NO_GROWTH = (1.0,) * N_CHANNELS  # the growth of the change's variance one tick on
WEIGHT_FLOOR = 0.05  # σ_j² from the pairs is at least this share of its smaller pair spread


def isolation_margin(false_alarm: float) -> float:
    """How far the summed w² of the most likely faulty INS must exceed every other INS's
    before it is marked: 2·ln(1/false_alarm), Wald's sequential test of the two hypotheses
    (a fault on this INS or on that one) at error probability ``false_alarm``, the sum
    of w² over the episode being twice the log-likelihood ratio."""
    return 2.0 * math.log(1.0 / false_alarm)


# The quantiles are cached on what they depend on: the tails on (alpha, kurtosis), a few
# hundred values (kurtosis rounded to 0.1), the t and F quantiles on (alpha, n_eff), n_eff
# rounded to 0.1 and moving slowly from tick to tick, so a few hundred recent ones serve and
# the caches are full within minutes (the live daemon's memory flat once its window is);
# the thresholds on all three, so that a tick's eighteen find theirs in one look-up.
QUANTILE_CACHE = 512


@lru_cache(maxsize=QUANTILE_CACHE)
def tail_widening(alpha: float, kurtosis: float) -> float:
    """The heavy-tail widening of a statistic at two-sided probability ``alpha``: the
    Pearson law's quantile for the kurtosis over the normal one, never below 1."""
    tails = pearson_quantile(1.0 - alpha, max(kurtosis, 0.0)) / float(cython_special.ndtri(1.0 - alpha / 2.0))
    return max(tails, 1.0)


@lru_cache(maxsize=QUANTILE_CACHE)
def _student(alpha: float, n_eff: float) -> float:
    return float(cython_special.stdtrit(max(n_eff, 1.0), 1.0 - alpha / 2.0))


@lru_cache(maxsize=QUANTILE_CACHE)
def _hotelling(alpha: float, n_eff: float) -> float:
    return math.sqrt(2.0 * float(cython_special.fdtri(2.0, max(n_eff, 1.0), 1.0 - alpha)))


@lru_cache(maxsize=QUANTILE_CACHE)
def threshold(alpha: float, n_eff: float, kurtosis: float) -> float:
    """|x|/s above which a statistic is suspect at two-sided probability ``alpha``: the
    Student-t quantile with n_eff degrees of freedom (s estimated from n_eff samples),
    times the heavy-tail widening of the Pearson law of the window's kurtosis."""
    return _student(alpha, n_eff) * tail_widening(alpha, kurtosis)


@lru_cache(maxsize=QUANTILE_CACHE)
def threshold_2d(alpha: float, n_eff: float, kurtosis: float) -> float:
    """|z| = √(z_N² + z_E²) above which a pair of channels is suspect at probability
    ``alpha``: √(2·F⁻¹_{2,n_eff}(1 − alpha)) (Hotelling's T² of two independent channels,
    each s from n_eff samples; √(−2 ln alpha), the χ² with 2 degrees of freedom, for many
    samples), times the heavy-tail widening of one channel at the same ``alpha``."""
    return _hotelling(alpha, n_eff) * tail_widening(alpha, kurtosis)


class Tails:
    """The excess kurtosis of one kind of statistic (the INS's residuals, their changes, the
    pairs), pooled over every INS and over the voyage so far, position channels apart from
    heading: each learnt value is divided by its own statistic's spread first, so INS of
    different accuracy pool.  One window's sample kurtosis understates heavy tails (Student
    t, ν = 5: median 0.9 at 144 samples where the law's is 3) and scatters on normal errors
    (±0.4), both of which a pool of thousands of samples does far less."""

    __slots__ = ("_rounded", "count", "s2", "s4")

    def __init__(self) -> None:
        self.count = [0, 0]
        self.s2 = [0.0, 0.0]
        self.s4 = [0.0, 0.0]
        # (count, round1(kurtosis)) per group: valid while the count is the same (each value
        # added changes it), so the statistics that share the pool compute it once a tick
        self._rounded: list[tuple[int, float | None]] = [(-1, None), (-1, None)]

    def add(self, values: Values, windows: Sequence[ScalarWindow]) -> None:
        """Each value into its group's pool (``_enter``'s z), the windows left as they are."""
        _enter(windows, values, self, None)

    def kurtosis(self, c: int) -> float | None:
        g = 1 if c == 2 else 0
        n = self.count[g]
        if n < TAIL_SAMPLES or self.s2[g] <= 0.0:
            return None
        return n * self.s4[g] / (self.s2[g] * self.s2[g]) - 3.0

    def rounded_kurtosis(self, g: int) -> float | None:
        """``round1(kurtosis)`` of group g (0 the position channels, 1 the heading): the
        kurtosis the thresholds are taken at."""
        count, rounded = self._rounded[g]
        if count != self.count[g]:
            kurt = self.kurtosis(2 * g)  # channel 0 is of group 0, channel 2 of group 1
            rounded = None if kurt is None else round1(kurt)
            self._rounded[g] = (self.count[g], rounded)
        return rounded


class Dynamics:
    """The AR(2) law of the differences between INS per channel, x_t = φ₁x_{t−1} + φ₂x_{t−2}
    + e_t, from Yule–Walker on their lag-0/1/2 moments pooled over every pair and the
    voyage (each difference divided by its pair's spread): the errors of INS of one type
    share their dynamics.  The change test predicts a statistic from its last two
    consistent values with it: white errors give φ ≈ 0 (the prediction is 0, the test is
    the level's), Gauss–Markov φ₁ ≈ e^(−Δ/τ) (the change since the last tick), a Schuler
    oscillation of period T φ₁ = 2cos(2πΔ/T), φ₂ = −1, which predicts the oscillation
    exactly: what is left is the INS's white noise, independent between INS, so a step
    is seen at once and on the right INS even where the oscillations of the INS are
    nearly in phase."""

    __slots__ = ("_phi", "count", "s00", "s01", "s02")

    def __init__(self) -> None:
        self.count = [0] * N_CHANNELS
        self.s00 = [0.0] * N_CHANNELS
        self.s01 = [0.0] * N_CHANNELS
        self.s02 = [0.0] * N_CHANNELS
        # (φ₁, φ₂) per channel until the next triplet: a tick asks for them about 30 times
        self._phi: list[tuple[float, float] | None] = [None] * N_CHANNELS

    def add(self, now: Values, last: Values, first: Values, spreads: Values) -> None:
        """One triplet of a pair's difference at consecutive consistent ticks (``now`` the
        newest), each channel divided by its pair's spread √V where all four are known."""
        count, s00, s01, s02, phi = self.count, self.s00, self.s01, self.s02, self._phi
        for c in range(N_CHANNELS):
            spread, y0, y1, y2 = spreads[c], now[c], last[c], first[c]
            if spread is None or y0 is None or y1 is None or y2 is None:
                continue
            s = math.sqrt(spread)
            x0, x1, x2 = y0 / s, y1 / s, y2 / s
            count[c] += 1
            s00[c] += (x0 * x0 + x1 * x1 + x2 * x2) / 3.0
            s01[c] += (x0 * x1 + x1 * x2) / 2.0
            s02[c] += x0 * x2
            phi[c] = None

    def coefficients(self, c: int) -> tuple[float, float]:
        """(φ₁, φ₂) of channel c; (1, 0), the change since the last tick, until DYNAMICS
        triplets are in.  Clamped to the stable (or, at φ₂ = −1, the oscillating) region."""
        phi = self._phi[c]
        if phi is None:
            if self.count[c] < DYNAMICS or self.s00[c] <= 0.0:
                phi = (1.0, 0.0)
            else:
                phi = yule_walker(self.s01[c] / self.s00[c], self.s02[c] / self.s00[c])
            self._phi[c] = phi
        return phi

    def laws(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """``coefficients`` of the three channels (in one call: about seven times a tick)."""
        north, east, heading = self._phi
        if north is None or east is None or heading is None:
            return self.coefficients(0), self.coefficients(1), self.coefficients(2)
        return north, east, heading


def yule_walker(rho1: float, rho2: float) -> tuple[float, float]:
    """AR(2) coefficients from the lag-one and lag-two autocorrelations:
    φ₁ = ρ₁(1 − ρ₂)/(1 − ρ₁²), φ₂ = (ρ₂ − ρ₁²)/(1 − ρ₁²), clamped to the triangle
    φ₂ ≥ −1, φ₂ ≤ 1 − |φ₁| (no explosive prediction)."""
    # max(a, b) as ``b if b > a else a`` and min(a, b) as ``b if b < a else a``, what the
    # builtins return, without their calls (nine times a tick)
    den = 1.0 - rho1 * rho1
    den = 1e-6 if den < 1e-6 else den
    phi1 = rho1 * (1.0 - rho2) / den
    phi2 = (rho2 - rho1 * rho1) / den
    phi2 = -1.0 if phi2 < -1.0 else phi2
    phi2 = 1.0 if phi2 > 1.0 else phi2
    low, high = -(1.0 - phi2), 1.0 - phi2
    phi1 = low if low > phi1 else phi1
    phi1 = high if high < phi1 else phi1
    return phi1, phi2


def prediction(ref: float, prev: float, k: int, phi: tuple[float, float]) -> tuple[float, float]:
    """(the k-tick prediction of an AR(2) series from its last two values ``ref``, ``prev``
    (``prev`` one tick before ``ref``), Σ_{i<k} ψ_i² the growth of its error variance over
    one tick's, ψ₀ = 1, ψ₁ = φ₁, ψ_i = φ₁ψ_{i−1} + φ₂ψ_{i−2})."""
    phi1, phi2 = phi
    if k == 1:  # the common case, the loop below once
        return phi1 * ref + phi2 * prev, 1.0
    p1, p0 = prev, ref
    s1, s0 = 0.0, 1.0
    growth = 0.0
    for _ in range(k):
        growth += s0 * s0
        p1, p0 = p0, phi1 * p0 + phi2 * p1
        s1, s0 = s0, phi1 * s0 + phi2 * s1
    return p0, growth


def round1(x: float) -> float:
    """``round(x, 1)``, Python's exact rounding to one decimal, without its decimal
    conversion wherever 10·x is more than 1e-6 from a tie: there the rounding of 10·x to a
    double cannot move it across, and d/10 is the double nearest the decimal d/10."""
    y = x * 10.0
    if -1e9 < y < 1e9:
        i = y // 1.0  # ⌊y⌋, a float (exact below 1e9), without math.floor's call
        d = (y - i) - 0.5  # |d| > 1e-6: no tie, round(y) is the nearer of i and i + 1
        if d > 1e-6 or d < -1e-6:
            r = (i + 1.0 if d > 0.0 else i) / 10.0
            return r if r != 0.0 else math.copysign(0.0, x)
    return round(x, 1)


class Statistic:
    """The no-fault spread of one statistic (u_j or d_jk) per channel, learnt from
    consistent ticks over ``width`` seconds; its tails from the pool it shares with the
    statistics of its kind (``tails``), else from its own window."""

    __slots__ = ("tails", "windows")

    def __init__(self, width: float, tails: Tails | None = None) -> None:
        self.windows = [ScalarWindow(width) for _ in range(N_CHANNELS)]
        self.tails = tails

    def expire(self, t: float) -> None:
        _expire(self.windows, t)

    def learn(self, t: float, values: Values) -> None:
        _enter(self.windows, values, self.tails, t)

    def second_moment(self, c: int, min_samples: int) -> float | None:
        w = self.windows[c]
        return w.s2 / w.count if w.count >= min_samples and w.s2 > 0.0 else None

    def second_moments(self, min_samples: int) -> tuple[float | None, float | None, float | None]:
        """``second_moment`` of the three channels."""
        second_moment = self.second_moment
        return second_moment(0, min_samples), second_moment(1, min_samples), second_moment(2, min_samples)

    def exceedance(
        self, values: Values, alpha: float, min_samples: int, inflation: Sequence[float] | None = None
    ) -> float | None:
        """max over the groups of channels (north and east together, heading) of |z| / K,
        z the values over their spreads s (s² times ``inflation`` of the channel where
        given), K the threshold at ``alpha`` for as many dimensions as channels are ready;
        None when no channel is ready.  A position fault moves north and east: tested
        together they need a step √2 × smaller than either alone."""
        q: float | None = None
        windows, tails = self.windows, self.tails
        for g, group in enumerate(GROUPS):
            z2, n_eff, kurt_sum, ready = 0.0, math.inf, 0.0, 0
            # one pool per group; the mean over the channels of one pooled value is that value
            pooled = None if tails is None else tails.rounded_kurtosis(g)
            for c in group:
                x = values[c]
                if x is None:
                    continue
                w = windows[c]
                n, s2 = w.count, w.s2
                if n < min_samples or s2 <= 0.0:
                    continue
                z2 += x * x / (s2 / n if inflation is None else s2 / n * inflation[c])
                n_w = w.effective_samples()
                n_eff = n_w if n_w < n_eff else n_eff  # min(n_eff, n_w)
                if pooled is None:
                    kurt_sum += n * w.s4 / (s2 * s2) - 3.0
                ready += 1
            if not ready:
                continue
            kurt = round1(kurt_sum / ready) if pooled is None else pooled
            k = (threshold if ready == 1 else threshold_2d)(alpha, round1(n_eff), kurt)
            v = math.sqrt(z2) / k
            q = q or 0.0
            q = v if v > q else q  # max(q, v)
        return q


def _enter(windows: Sequence[ScalarWindow], values: Values, tails: Tails | None, tick: float | None) -> None:
    """Each value, z = x / √(Σx²/n) over its channel's window as it is before x enters it
    (once the window holds TAIL_START values), into its group's pool of ``tails``; then, at
    a ``tick``, x into the window.  One loop for both: a statistic learns 15 times a tick."""
    for c in range(N_CHANNELS):
        x = values[c]
        if x is None:
            continue
        w = windows[c]
        if tails is not None:
            n = w.count
            if n >= TAIL_START and w.s2 > 0.0:
                z = x / math.sqrt(w.s2 / n)
                z2 = z * z
                g = 1 if c == 2 else 0
                tails.count[g] += 1
                tails.s2[g] += z2
                tails.s4[g] += z2 * z2
        if tick is not None:
            w.push(tick, x)


def _expire(windows: Sequence[ScalarWindow], t: float) -> None:
    """The windows' samples older than their width out."""
    for w in windows:
        if w.first <= t - w.width:  # the window's own test, without a call for nothing
            w.expire(t)


def _residual(dev: list[Values], j: int, others: Sequence[int], weights: list[Values]) -> Values:
    """INS j less the weighted mean of ``others`` (weights 1/σ², equal where unknown), per
    channel: Σ_k w_k·(y_j − y_k) / Σ_k w_k."""
    if len(others) == 2:
        a, b = others
        return _residual_of_two(dev[j], dev[a], dev[b], weights[a], weights[b])
    out: list[float | None] = []
    for c in range(N_CHANNELS):
        x = dev[j][c]
        terms = [(weights[k][c], dev[k][c]) for k in others if dev[k][c] is not None]
        if x is None or not terms:
            out.append(None)
            continue
        if any(w is None for w, _ in terms):
            terms = [(1.0, y) for _, y in terms]
        total = math.fsum(w for w, _ in terms)  # type: ignore[misc]  # None ruled out just before; mypy does not narrow indexed or generated values
        out.append(math.fsum(w * (x - y) for w, y in terms) / total)  # type: ignore[operator]  # None ruled out just before; mypy does not narrow indexed or generated values
    return tuple(out)  # type: ignore[return-value]  # None ruled out just before; mypy does not narrow indexed or generated values


def _residual_of_two(y: Values, ya: Values, yb: Values, wa: Values, wb: Values) -> Values:
    """``_residual`` against two INS a and b (three INS): the sums of one or two terms,
    which ``math.fsum`` rounds once as a plain sum does."""
    out: list[float | None] = []
    for c in range(N_CHANNELS):
        x, a, b = y[c], ya[c], yb[c]
        if x is None or (a is None and b is None):
            out.append(None)
        elif b is None:
            w = wa[c]
            w = 1.0 if w is None else w
            out.append(w * (x - a) / w)  # type: ignore[operator]  # a is not None when b is
        elif a is None:
            w = wb[c]
            w = 1.0 if w is None else w
            out.append(w * (x - b) / w)
        else:
            u, v = wa[c], wb[c]
            if u is None or v is None:
                u = v = 1.0
            out.append((u * (x - a) + v * (x - b)) / (u + v))
    return out[0], out[1], out[2]


def _mean(values: list[Values]) -> Values:
    n, fsum = len(values), math.fsum
    north, east, heading = zip(*values, strict=True)
    return (
        None if None in north else fsum(north) / n,
        None if None in east else fsum(east) / n,
        None if None in heading else fsum(heading) / n,
    )


def _difference(a: Values, b: Values) -> Values:
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (
        None if a0 is None or b0 is None else a0 - b0,
        None if a1 is None or b1 is None else a1 - b1,
        None if a2 is None or b2 is None else a2 - b2,
    )


def _sigma2(v_jk: float | None, v_jl: float | None, v_kl: float | None) -> float | None:
    """σ_j² = (V_jk + V_jl − V_kl)/2 from the pairs' second moments; None while one is unknown."""
    if v_jk is None or v_jl is None or v_kl is None:
        return None
    # a negative estimate (a much better INS beside two worse) is floored: it still weighs most;
    # max(estimate, floor) and min(v_jk, v_jl) as the builtins return them, without their calls
    estimate = (v_jk + v_jl - v_kl) / 2.0
    floor = WEIGHT_FLOOR * (v_jl if v_jl < v_jk else v_jk)
    return floor if floor > estimate else estimate


def _whiten(
    v_ac: float | None, v_bc: float | None, v_ab: float | None, x1: float, x2: float, growth: float
) -> tuple[tuple[float, float, float], float] | None:
    """``Integrity._whitened`` of the pairs' second moments V_ac, V_bc, V_ab: (w_a², w_b², w_c²)
    of d = (x1, x2) against S = [[V_ac, cov], [cov, V_bc]] × ``growth``, cov = (V_ac + V_bc −
    V_ab)/2, and S's trace; None while a moment is unknown or S singular.  a'S⁻¹a for
    a = (1, 0), (0, 1), (−1, −1) is s₂₂/det, s₁₁/det, (s₂₂ − 2s₁₂ + s₁₁)/det."""
    if v_ac is None or v_bc is None or v_ab is None:
        return None
    s11, s22 = v_ac * growth, v_bc * growth
    s12 = (v_ac + v_bc - v_ab) / 2.0 * growth
    det = s11 * s22 - s12 * s12
    if det <= 1e-9 * s11 * s22:
        return None
    i1, i2 = (s22 * x1 - s12 * x2) / det, (s11 * x2 - s12 * x1) / det  # S⁻¹d
    i3 = i1 + i2
    w = (i1 * i1 / (s22 / det), i2 * i2 / (s11 / det), i3 * i3 / ((s22 - 2.0 * s12 + s11) / det))
    return w, s11 + s22


class WTests:
    """Baarda's w-test of a fault on each of three INS, squared, on the level or on the
    change since the last consistent tick, summed over channels (the likelihood ratio of
    a fault on that INS; a channel whose covariance is nearly singular adds nearly the
    same to every INS and does not decide the ranking); None until the
    covariances are learnt.  The two differences d = (y_a − y_c, y_b − y_c) have the
    covariance S from the pairs' second moments (cov = (V_ac + V_bc − V_ab)/2), and a
    fault f on INS i moves d by f·a_i, a = (1, 0), (0, 1), (−1, −1): w_i = a_i'S⁻¹d /
    √(a_i'S⁻¹a_i), the most likely faulty INS the largest |w_i| whatever the INS's
    errors' correlation (INS that share a Schuler frequency are correlated over a
    window by the cosine of their phase difference; independent errors make w the
    normalised leave-one-out residual).

    Computed when first asked for (``value``), from the inputs of the tick they are of:
    only an episode that is open or opens within SHORT_MEAN − 1 ticks takes them in."""

    __slots__ = ("_done", "_inputs", "_value")

    def __init__(
        self,
        members: tuple[int, int, int],
        diffs: dict[tuple[int, int], Values],
        moments: dict[tuple[int, int], Values],
        references: tuple[dict[tuple[int, int], Values], dict[tuple[int, int], Values]] | None,
        k: int,
        phis: list[tuple[float, float]] | None,
        changes: list[Values] | None,
    ) -> None:
        """``members`` sorted; the tick's pair ``diffs`` and second ``moments``; the pair
        differences at the last consistent tick and the one before (``references``, None
        when there are none: the level alone), k ticks ago, the dynamics' (φ₁, φ₂) per
        channel and the second moments of the changes of the pairs (a, c), (b, c), (a, b)."""
        self._inputs = (members, diffs, moments, references, k, phis, changes)
        self._value: dict[int, float] | None = None
        self._done = False  # _value computed

    def value(self) -> dict[int, float] | None:
        """w_i² summed over the channels, per INS; None until the covariances are learnt."""
        if self._done:
            return self._value
        self._done = True
        (a, b, c), diffs, moments, references, k, phis, changes = self._inputs
        out = {a: 0.0, b: 0.0, c: 0.0}
        ready = False
        d_ac, d_bc = diffs[(a, c)], diffs[(b, c)]
        v_ac, v_bc, v_ab = moments[(a, c)], moments[(b, c)], moments[(a, b)]
        last = (
            None
            if references is None
            else (references[0][(a, c)], references[0][(b, c)], references[1][(a, c)], references[1][(b, c)])
        )
        for ch in range(N_CHANNELS):
            d1, d2 = d_ac[ch], d_bc[ch]
            if d1 is None or d2 is None:
                continue
            level = _whiten(v_ac[ch], v_bc[ch], v_ab[ch], d1, d2, 1.0)
            if level is None:
                continue
            chosen = level
            if last is not None and phis is not None and changes is not None:
                ra, rb, pa, pb = last[0][ch], last[1][ch], last[2][ch], last[3][ch]
                if ra is not None and rb is not None and pa is not None and pb is not None:
                    r1, growth = prediction(ra, pa, k, phis[ch])
                    r2, _ = prediction(rb, pb, k, phis[ch])
                    v0, v1 = v_ac[ch], changes[0][ch]
                    if v0 is not None and v1 is not None:
                        growth = max(1.0, min(growth, 2.0 * v0 / v1))  # as in _residual_test
                        change = _whiten(
                            changes[0][ch], changes[1][ch], changes[2][ch], d1 - r1, d2 - r2, growth
                        )
                        # the more precise of the two observations of a fault: the change where
                        # the errors vary slowly (its variance below the level's), else the level
                        if change is not None and change[1] < level[1]:
                            chosen = change
            for j, v in zip((a, b, c), chosen[0], strict=True):
                out[j] += v
            ready = True
        self._value = out if ready else None
        return self._value


class Integrity:
    """The marks of N INS, updated once per accuracy tick."""

    def __init__(
        self,
        n_ins: int,
        config: IntegrityConfig,
        width: float = 86400.0,
        min_samples: int = 10,
        apriori: Sequence[Apriori] | None = None,
    ) -> None:
        self.cfg = config
        self.n_ins = n_ins
        self.min_samples = min_samples
        self.apriori: list[Apriori] = list(apriori) if apriori is not None else [(None, None, None)] * n_ins
        self.with_apriori = [any(prior is not None for prior in a) for a in self.apriori]
        self.marks: list[str] = [VALID] * n_ins
        self.doubtful_run = [0] * n_ins  # doubtful ticks in a row
        self.consistent_run = [0] * n_ins  # consistent ticks in a row while invalid
        self.exceedance: list[float] = [0.0] * n_ins  # the largest q of the tick's tests on INS j
        self.seen = [False] * n_ins  # has delivered a position since start
        self.failed = [False] * n_ins  # invalid through doubtful marks (not merely silent)
        self.suspect: list[bool] = [False] * n_ins  # suspect at the last tick (for status)
        self.evidence = [0.0] * n_ins  # Σ q² of the leave-one-out over the current episode
        self.fired = [False] * n_ins  # its own test failed in the current episode
        self.undecided: set[int] = set()  # failed a test at the last tick, no INS blamed yet
        self.leader: int | None = None  # the most likely faulty INS of this tick's episode
        # a failed INS comes back once its fault is seen to end: the innovation at which it
        # failed (the fault), its residuals since (with the INS they were taken against),
        # whether a step back has been seen, when it failed; this tick's innovations
        self.width = width
        self.fault_step: list[Values | None] = [None] * n_ins
        self.track: list[tuple[tuple[int, ...], int, list[Values]]] = [((), 0, []) for _ in range(n_ins)]
        self.returned = [True] * n_ins
        self.failed_at = [0.0] * n_ins
        self.innovations: list[Values | None] = [None] * n_ins
        self.growths: list[Sequence[float]] = [NO_GROWTH] * n_ins
        self.leader_before: int | None = None  # and of the last tick's
        # the w-tests of the last SHORT_MEAN − 1 ticks (with their INS) and of this tick
        self.w_recent: list[tuple[tuple[int, ...], WTests | None]] = []
        self.w_pending: tuple[tuple[int, ...], WTests | None] | None = None
        self.quiet = [config.recover_after] * n_ins  # ticks since the INS was last suspect
        self.tails = {kind: Tails() for kind in ("residual", "change", "short", "pair")}
        self.leave_one_out = [Statistic(width, self.tails["residual"]) for _ in range(n_ins)]
        # the tick-to-tick change of the leave-one-out residual: its spread, learnt from
        # consecutive consistent ticks, and the residual at the INS's last consistent tick
        self.change = [Statistic(width, self.tails["change"]) for _ in range(n_ins)]
        self.reference: list[Values | None] = [None] * n_ins
        self.reference_prev: list[Values | None] = [None] * n_ins  # one tick before the reference
        self.reference_tick = [0] * n_ins
        self.dynamics = Dynamics()
        self.tick_count = 0
        # the short mean: its spread, and each INS's last residuals (with the INS they were
        # taken against and whether the tick was consistent); the residual of this tick
        self.short_mean = [Statistic(width, self.tails["short"]) for _ in range(n_ins)]
        self.history: list[list[tuple[tuple[int, ...], Values, bool]]] = [[] for _ in range(n_ins)]
        self.pending: list[tuple[tuple[int, ...], Values] | None] = [None] * n_ins
        # the others of each INS, the leave-one-out key when every INS is tested
        self.others_of = [tuple(k for k in range(n_ins) if k != j) for j in range(n_ins)]
        # pairs that disagreed with nobody else to judge them, at this tick and the last
        self.lone_pairs: set[tuple[int, int]] = set()
        self.lone_pairs_before: set[tuple[int, int]] = set()
        self.pairs = {pair: Statistic(width, self.tails["pair"]) for pair in combinations(range(n_ins), 2)}
        # the same pairs learning from every tick both deliver: the σ held against a priori RMSE
        # must include what the INS does while excluded (a standing offset stays out); only
        # the a priori test reads them, so without a priori RMSE (fixed here) there are none
        self.spreads = (
            {pair: Statistic(width) for pair in combinations(range(n_ins), 2)}
            if any(self.with_apriori)
            else {}
        )
        # one tick's change of each pair's difference at consecutive consistent ticks, and the
        # deviations at the last consistent tick: the covariance the isolation whitens with
        self.pair_changes = {pair: Statistic(width) for pair in combinations(range(n_ins), 2)}
        # the pair differences at the last consistent tick and the one before (for the
        # isolation's change and the pairs' innovations)
        self.reference_diffs: dict[tuple[int, int], Values] | None = None
        self.reference_diffs_prev: dict[tuple[int, int], Values] | None = None
        self.reference_dev_tick = 0
        # this tick's: every pair's difference, the pairs' second moments (they learn only at
        # the end of the tick), and what each residual test computed that learning reuses
        self.diffs: dict[tuple[int, int], Values] = {}
        self.pair_moments: dict[tuple[int, int], Values] = {}
        self.tested: dict[tuple[int, tuple[int, ...]], tuple[Values, Values | None, Values | None]] = {}
        # the windows that expire together (see ``update``): each INS's, each pair's, and all
        self.ins_windows = [
            [*self.leave_one_out[j].windows, *self.change[j].windows, *self.short_mean[j].windows]
            for j in range(n_ins)
        ]
        self.pair_windows = {
            pair: [*stat.windows, *self.pair_changes[pair].windows] for pair, stat in self.pairs.items()
        }
        self.spread_windows = [w for stat in self.spreads.values() for w in stat.windows]
        self.all_windows = [
            *(w for ws in self.ins_windows for w in ws),
            *(w for ws in self.pair_windows.values() for w in ws),
            *self.spread_windows,
        ]

    def update(self, fixes: Sequence[object], indices: Sequence[InsIndices]) -> list[str]:
        """The marks at this tick from every INS's deviation from the mean of the delivering
        INS (``InsIndices.deviation``); ``fixes`` is accepted for the callers' symmetry."""
        n = self.n_ins
        t = indices[0].tick if indices else 0.0
        self.undecided = set()  # this tick's; kept after it for the fusion's hold
        # a failed INS is judged against what it was like while consistent until it is so
        # again: its statistics do not expire meanwhile (else a fault that outlasts one
        # window would be re-admitted, judged afresh)
        self.tick_count += 1
        failed = self.failed
        if not any(failed):  # the common case: every window
            _expire(self.all_windows, t)
        else:
            for j, windows in enumerate(self.ins_windows):
                if not failed[j]:
                    _expire(windows, t)
            for (a, b), windows in self.pair_windows.items():
                if not (failed[a] or failed[b]):
                    _expire(windows, t)
            _expire(self.spread_windows, t)
        dev: list[Values] = [ix.deviation for ix in indices]
        self.diffs = {(a, b): _difference(dev[a], dev[b]) for a, b in self.pairs}
        self.pair_moments = {pair: stat.second_moments(self.min_samples) for pair, stat in self.pairs.items()}
        self.tested = {}
        delivering = [d[0] is not None and d[1] is not None for d in dev]
        weights = self._weights()
        trusted = [j for j in range(n) if delivering[j] and self.marks[j] != INVALID]
        candidates = [j for j in range(n) if delivering[j] and self.marks[j] == INVALID]
        q = [0.0] * n
        suspects = self._isolate(dev, trusted, weights, q)
        reference = [j for j in trusted if j not in suspects]
        if candidates and len(reference) >= 2:
            alpha = self.cfg.false_alarm / (TESTS * n * len(GROUPS))
            for c in candidates:
                residual = _residual(dev, c, reference, weights)
                v = self._residual_test(c, residual, alpha, reference)
                q[c] = v or 0.0
                # hysteresis as for a doubtful INS: one that failed is consistent again only
                # below HOLD of the threshold, so a fault that fades into the INS's own
                # drift is not re-admitted at the first tick it is within the threshold
                if v is not None and v > (HOLD if self.failed[c] else 1.0):
                    suspects.add(c)
                if self.failed[c] and not self._returned(c, t, residual, tuple(reference)):
                    suspects.add(c)
        elif candidates:  # nobody to compare with but themselves (e.g. all back from a gap)
            suspects |= self._isolate(dev, sorted(candidates + reference), weights, q) - set(reference)
        if self.spreads:  # kept where some INS has a priori RMSE
            for j in trusted + candidates:
                if self.with_apriori[j] and j not in suspects and self._beyond_apriori(j):
                    suspects.add(j)
        before = list(self.marks)
        for j in range(n):
            self._step(j, delivering[j], j in suspects)
            if self.marks[j] == INVALID and before[j] != INVALID and self.failed[j]:
                self.fault_step[j], self.returned[j] = self.innovations[j], self.innovations[j] is None
                self.track[j], self.failed_at[j] = ((), 0, []), t
        self.innovations = [None] * n
        back = INVALID in before and any(
            m != INVALID for b, m in zip(before, self.marks, strict=True) if b == INVALID
        )
        if back:
            # an INS is back: the residuals' references were of another set of INS (a fault
            # it carried is in the others' references), so the change tests start afresh
            self.reference = [None] * n
            self.reference_prev = [None] * n
            self.reference_diffs = None
            self.reference_diffs_prev = None
        self.exceedance = q
        self.lone_pairs_before, self.lone_pairs = self.lone_pairs, set()
        self.suspect = [j in suspects for j in range(n)]
        self.quiet = [0 if self.suspect[j] or j in self.undecided else self.quiet[j] + 1 for j in range(n)]
        self.leader_before, self.leader = self.leader, None
        recent = [*self.w_recent, self.w_pending] if self.w_pending is not None else []
        self.w_recent, self.w_pending = recent[-(SHORT_MEAN - 1) :], None
        if min(self.quiet) >= self.cfg.recover_after:  # no episode open: evidence starts afresh
            self.evidence = [0.0] * n
            self.fired = [False] * n
        self._learn(t, dev, [j for j in range(n) if delivering[j]], weights)
        return list(self.marks)

    def _isolate(
        self, dev: list[Values], members: list[int], weights: list[Values], q: list[float]
    ) -> set[int]:
        """The suspect INS among ``members``: the worst leave-one-out statistic when it is too
        large, then pairs among the rest (a second fault); pairs alone when the leave-one-out
        cannot be used (fewer than three, or not yet learnt).  Fills each INS's exceedance."""
        n, min_n, pfa = self.n_ins, self.min_samples, self.cfg.false_alarm
        suspects: set[int] = set()
        rest = list(members)
        tested = False
        if len(members) >= 3:
            alpha = pfa / (TESTS * n * len(GROUPS))  # level, change and short mean per INS and group
            every = len(members) == n
            loo: dict[int, float | None] = {}
            for j in members:
                others = self.others_of[j] if every else tuple(k for k in members if k != j)
                loo[j] = self._residual_test(j, _residual(dev, j, others, weights), alpha, others)
            if None not in loo.values():
                tested = True
                for j, v in loo.items():
                    q[j] = max(q[j], v or 0.0)
                # hysteresis: a doubtful INS stays suspect while its statistic is above HOLD
                # of the threshold, so a fault near the threshold does not flicker D, A, D
                marks = self.marks
                holding = DOUBTFUL in marks and any(
                    marks[j] == DOUBTFUL and (loo[j] or 0.0) > HOLD for j in members
                )
                w_tests = self._w_tests(members) if len(members) == 3 else None
                key = tuple(members)
                self.w_pending = (key, w_tests)
                if holding or max(v or 0.0 for v in loo.values()) > 1.0:
                    # a fault persists and noise does not: over the ticks of one episode the
                    # squared statistics add up, which separates an INS from a neighbour whose
                    # statistic is correlated with its own (three INS of unequal accuracy);
                    # an episode that opens takes in the w-tests of the SHORT_MEAN − 1 ticks
                    # before it, as the short mean does (a step found at its third tick has
                    # three ticks of evidence)
                    if not any(self.evidence):
                        for past_key, past_tests in self.w_recent:
                            past = None if past_tests is None or past_key != key else past_tests.value()
                            if past is not None:
                                for j in members:
                                    self.evidence[j] += past[j]
                    w = None if w_tests is None else w_tests.value()
                    for j, v in loo.items():
                        self.evidence[j] += (v or 0.0) ** 2 if w is None else w[j]
                    # only an INS whose own test failed in this episode (or holds) may be
                    # excluded: where the ranking has little to go on (a marginal exceedance,
                    # or a fault along a direction all hypotheses share) it is noise
                    for j, v in loo.items():
                        fired = (v or 0.0) > 1.0 or (self.marks[j] == DOUBTFUL and (v or 0.0) > HOLD)
                        self.fired[j] = self.fired[j] or fired
                    ranked = sorted(members, key=lambda j: (not self.fired[j], -self.evidence[j]))
                    # exclusion: the most likely INS whose removal leaves the others consistent
                    worst = next(
                        (j for j in ranked if self._consistent(dev, [k for k in members if k != j])),
                        ranked[0],
                    )
                    rival = max((self.evidence[k] for k in members if k != worst), default=0.0)
                    # marked when the evidence names it beyond the margin at the second tick
                    # in a row it leads: a fault persists, one noise peak (heavy tails) does not
                    self.leader = worst
                    named = self.evidence[worst] - rival >= isolation_margin(pfa)
                    if self.marks[worst] == DOUBTFUL or (named and self.leader_before == worst):
                        suspects.add(worst)
                        rest.remove(worst)
                    else:
                        # which INS is at fault is not yet clear: nobody is marked (a healthy
                        # INS would be), and no statistic learns from the tick
                        self.undecided.update(members)
                        return suspects

        if tested and not suspects:  # the common case: every INS consistent
            return suspects
        pairs = list(combinations(sorted(rest), 2))
        if not pairs:
            return suspects
        alpha = pfa / (len(pairs) * len(GROUPS))
        pq: dict[tuple[int, int], float] = {}
        for a, b in pairs:
            v = self.pairs[(a, b)].exceedance(self.diffs[(a, b)], alpha, min_n)
            if v is not None:
                pq[(a, b)] = v
                q[a], q[b] = max(q[a], v), max(q[b], v)
        while True:
            failing = [p for p, v in pq.items() if v > 1.0 and p[0] in rest and p[1] in rest]
            if not failing:
                break
            if len(rest) <= 2:
                # two that disagree: which one is wrong cannot be told, and marking both
                # stops the fused fix, so it takes two ticks in a row (a noise peak, the
                # more likely cause over a long stretch with one INS out, does not persist)
                pair = tuple(sorted(failing[0]))
                self.lone_pairs.add(pair)  # type: ignore[arg-type]  # None ruled out just before; mypy does not narrow indexed or generated values
                if pair in self.lone_pairs_before:
                    suspects.update(pair)
                break

            # the INS in the most failing pairs, then the one whose failing pairs fail worst
            scores = {j: (sum(j in p for p in failing), sum(pq[p] for p in failing if j in p)) for j in rest}
            worst = max(rest, key=scores.__getitem__)
            suspects.add(worst)
            rest.remove(worst)
        return suspects

    def _residual_test(self, j: int, residual: Values, alpha: float, others: Sequence[int]) -> float | None:
        """The larger exceedance of INS j's leave-one-out residual: its level against its
        learnt spread, and its change since the INS's last consistent tick (k ticks ago)
        against the learnt spread of one tick's change, whose variance is taken to grow as
        k (a slowly varying error) up to twice the level's (the change of an uncorrelated
        one).  The change test finds a step inside a slowly varying error at once, where
        the level's few effective samples give a wide threshold."""
        min_n = self.min_samples
        level = self.leave_one_out[j].exceedance(residual, alpha, min_n)
        key = tuple(others)
        self.pending[j] = (key, residual)
        recent = self._recent(j, key)
        mean = None
        if recent is not None:
            mean = _mean([*recent, residual])
            short = self.short_mean[j].exceedance(mean, alpha, min_n)
            if short is not None:
                level = short if level is None or short > level else level  # max(level, short)
        ref, prev = self.reference[j], self.reference_prev[j]
        k = self.tick_count - self.reference_tick[j]
        if ref is None or prev is None or k < 1:
            self.tested[(j, key)] = (residual, mean, None)
            return level
        if k == 1:  # the common case: the inflation is max(1, min(1, cap)) = 1 whatever the cap
            innovations = self._innovation(residual, ref, prev)
            self.innovations[j] = innovations
            self.growths[j] = NO_GROWTH
            # the innovation is the one the change statistic learns from
            self.tested[(j, key)] = (residual, mean, innovations)
            step = self.change[j].exceedance(innovations, alpha, min_n)  # s² × 1 is s²
        else:
            self.tested[(j, key)] = (residual, mean, None)
            step = self._change_test(j, residual, ref, prev, k, alpha)
        if step is None:
            return level
        return step if level is None or step > level else level  # max(level, step)

    def _change_test(
        self, j: int, residual: Values, ref: Values, prev: Values, k: int, alpha: float
    ) -> float | None:
        """``_residual_test``'s change of INS j, k > 1 ticks after its last consistent one."""
        min_n = self.min_samples
        inflation: list[float] = []
        innovation: list[float | None] = []
        for c in range(N_CHANNELS):
            x, r, p = residual[c], ref[c], prev[c]
            if x is None or r is None or p is None:
                innovation.append(None)
                inflation.append(1.0)
                continue
            predicted, growth = prediction(r, p, k, self.dynamics.coefficients(c))
            innovation.append(x - predicted)
            v1 = self.change[j].second_moment(c, min_n)
            v0 = self.leave_one_out[j].second_moment(c, min_n)
            cap = 2.0 * v0 / v1 if v1 is not None and v0 is not None else growth
            inflation.append(max(1.0, min(growth, cap)))
        innovations: Values = (innovation[0], innovation[1], innovation[2])
        self.innovations[j] = innovations
        self.growths[j] = inflation
        return self.change[j].exceedance(innovations, alpha, min_n, inflation)

    def _w_tests(self, members: list[int]) -> WTests:
        """This tick's ``WTests`` of three INS: what they are computed from, taken now."""
        a, b, c = sorted(members)
        ref, prev = self.reference_diffs, self.reference_diffs_prev
        k = self.tick_count - self.reference_dev_tick
        moments = self.pair_moments
        if ref is None or k < 1 or prev is None:
            return WTests((a, b, c), self.diffs, moments, None, k, None, None)
        # the change's inputs too: the dynamics and the changes' spreads learn at the tick's end
        phis = list(self.dynamics.laws())
        changes = [self.pair_changes[p].second_moments(self.min_samples) for p in ((a, c), (b, c), (a, b))]
        return WTests((a, b, c), self.diffs, moments, (ref, prev), k, phis, changes)

    def _whitened(
        self,
        stats: dict[tuple[int, int], Statistic],
        members: tuple[int, int, int],
        ch: int,
        x1: float,
        x2: float,
        growth: float,
    ) -> tuple[tuple[float, float, float], float] | None:
        """(w_a², w_b², w_c²) of d = (x1, x2) against the covariance S (× ``growth``) of the
        pairs' learnt second moments, and S's trace; None while S is unknown or singular."""
        a, b, c = members
        return _whiten(
            stats[(a, c)].second_moment(ch, self.min_samples),
            stats[(b, c)].second_moment(ch, self.min_samples),
            stats[(a, b)].second_moment(ch, self.min_samples),
            x1,
            x2,
            growth,
        )

    def _consistent(self, dev: list[Values], members: list[int]) -> bool:
        """No pair among ``members`` disagrees (unlearnt pairs count as agreeing)."""
        pairs = list(combinations(sorted(members), 2))
        alpha = self.cfg.false_alarm / (max(len(pairs), 1) * len(GROUPS))
        for a, b in pairs:
            v = self.pairs[(a, b)].exceedance(self.diffs[(a, b)], alpha, self.min_samples)
            if v is not None and v > 1.0:
                return False
        return True

    def _sigma2(self, j: int, c: int, moments: dict[tuple[int, int], Values] | None = None) -> float | None:
        """σ_j² of channel c from the pairwise spreads, V_jk = σ_j² + σ_k² (three INS); of
        the consistent ticks unless other pairs' second ``moments`` are given."""
        if self.n_ins != 3:
            return None
        stats = self.pair_moments if moments is None else moments
        jk, jl, kl = PAIRS_OF[j]
        return _sigma2(stats[jk][c], stats[jl][c], stats[kl][c])

    def _weights(self) -> list[Values]:
        """1/σ_j² per INS and channel for the leave-one-out means; None (equal) until known."""
        if self.n_ins != 3:
            return [(None, None, None)] * self.n_ins
        out: list[Values] = []
        moments = self.pair_moments
        for jk, jl, kl in PAIRS_OF:
            north, east, heading = map(_sigma2, moments[jk], moments[jl], moments[kl])
            out.append(
                (
                    None if north is None or north <= 0.0 else 1.0 / north,
                    None if east is None or east <= 0.0 else 1.0 / east,
                    None if heading is None or heading <= 0.0 else 1.0 / heading,
                )
            )
        return out

    def _beyond_apriori(self, j: int) -> bool:
        """σ of INS j from the pairwise spreads above apriori_factor × its a priori RMSE."""
        spreads: dict[tuple[int, int], Values] | None = None
        for c, prior in enumerate(self.apriori[j]):
            if prior is None:
                continue
            if spreads is None:
                spreads = {pair: stat.second_moments(self.min_samples) for pair, stat in self.spreads.items()}
            var = self._sigma2(j, c, spreads)
            if var is not None and var > (self.cfg.apriori_factor * prior) ** 2:
                return True
        return False

    def _recent(self, j: int, key: tuple[int, ...], clean_only: bool = False) -> list[Values] | None:
        """INS j's residuals of the last SHORT_MEAN − 1 ticks, taken against the same INS
        (and at consistent ticks only, for learning); None if there are fewer."""
        past = self.history[j]  # the last SHORT_MEAN − 1 at most (``_remember``)
        if len(past) < SHORT_MEAN - 1:
            return None
        for k, _, ok in past:
            if k != key or (clean_only and not ok):
                return None
        return [r for _, r, _ in past]

    def _remember(self, clean: list[int]) -> None:
        """This tick's residuals into each INS's history; a tick without one breaks it."""
        for j in range(self.n_ins):
            entry = self.pending[j]
            if entry is None:
                self.history[j] = []
                continue
            key, residual = entry
            consistent = j in clean and len(clean) == self.n_ins
            self.history[j] = [*self.history[j][-(SHORT_MEAN - 2) :], (key, residual, consistent)]
        self.pending = [None] * self.n_ins

    def _learn(self, t: float, dev: list[Values], present: list[int], weights: list[Values]) -> None:
        """Statistics learn from the ticks at which none of their INS is suspect, recently
        suspect or invalid."""
        # an INS suspect within the last recover_after ticks is in quarantine: a fault that
        # flickers below the threshold must not teach its own spread (nor its kurtosis) in
        quiet, marks, n = self.cfg.recover_after, self.marks, self.n_ins
        clean = [j for j in present if self.quiet[j] >= quiet and marks[j] != INVALID]
        diffs, tick_count = self.diffs, self.tick_count
        if len(clean) == n >= 3:
            # the reference of the change test moves only at such ticks too: an outlier that
            # was blamed on a neighbour must not become the INS's reference
            tested = self.tested
            for j in clean:
                key = self.others_of[j]  # clean is every INS
                # this tick's test of j against the same INS computed the same values
                residual, mean, innovation = tested.get((j, key)) or (
                    _residual(dev, j, key, weights),
                    None,
                    None,
                )
                self.leave_one_out[j].learn(t, residual)
                recent = self._recent(j, key, clean_only=True)
                if recent is not None:
                    self.short_mean[j].learn(t, _mean([*recent, residual]) if mean is None else mean)
                ref, prev = self.reference[j], self.reference_prev[j]
                consecutive = ref is not None and tick_count - self.reference_tick[j] == 1
                if consecutive and prev is not None:
                    if innovation is None:
                        innovation = self._innovation(residual, ref, prev)  # type: ignore[arg-type]  # ref is not None when consecutive
                    self.change[j].learn(t, innovation)
                self.reference_prev[j] = ref if consecutive else None
                self.reference[j] = residual
                self.reference_tick[j] = tick_count
            before, earlier = self.reference_diffs, self.reference_diffs_prev
            consecutive = before is not None and tick_count - self.reference_dev_tick == 1
            if consecutive and earlier is not None:
                moments, add = self.pair_moments, self.dynamics.add  # the pairs learn below
                for pair, stat in self.pair_changes.items():
                    now = diffs[pair]
                    last = before[pair]  # type: ignore[index]  # before is not None when consecutive
                    first = earlier[pair]
                    stat.learn(t, self._innovation(now, last, first))
                    add(now, last, first, moments[pair])
            self.reference_diffs_prev = before if consecutive else None
            self.reference_diffs = diffs
            self.reference_dev_tick = tick_count
        self._remember(clean)
        every = self.pairs.keys()  # combinations(range(n), 2), as of every INS sorted
        pairs = self.pairs
        for pair in every if len(clean) == n else combinations(sorted(clean), 2):
            pairs[pair].learn(t, diffs[pair])
        spreads = self.spreads
        if spreads:
            for pair in every if len(present) == n else combinations(sorted(present), 2):
                spreads[pair].learn(t, diffs[pair])

    def _returned(self, j: int, t: float, residual: Values, key: tuple[int, ...]) -> bool:
        """Whether the fault of failed INS j is seen to have ended, in units of the
        innovation's spread s, f the innovation at which it failed (the fault): at some tick
        since, either the innovation of its residual from its own last two (its one-tick
        AR(2) prediction) was nearer −f than 0 (a step back: Σ (2·i·f + f²)/s² < 0), or,
        while the prediction from before the fault still holds (its variance grown less
        than twice, white errors), its innovation from that prediction was nearer 0 than f
        (Σ (f² − 2·i·f)/s² > 0).  A fault inside a slowly varying error decorrelates from
        the reference before the fault, so the level alone would re-admit it after about
        τ; its end is a step back.  A window after it failed the INS is judged by the level
        alone again (its old statistics describe it no more)."""
        if self.returned[j] or t - self.failed_at[j] >= self.width:
            self.returned[j] = True
            return True
        fault = self.fault_step[j]
        last_key, last_tick, track = self.track[j]
        following = last_key == key and last_tick == self.tick_count - 1  # consecutive, same INS
        back = ended = 0.0
        since = self.innovations[j]
        for c in range(N_CHANNELS):
            f = None if fault is None else fault[c]
            v1 = self.change[j].second_moment(c, self.min_samples)
            if f is None or v1 is None:
                continue
            x = residual[c]
            if following and len(track) == 2 and x is not None:
                r, p = track[1][c], track[0][c]
                if r is not None and p is not None:
                    i = x - prediction(r, p, 1, self.dynamics.coefficients(c))[0]
                    back += (2.0 * i * f + f * f) / v1
            i0 = None if since is None else since[c]
            if i0 is not None and self.growths[j][c] <= 2.0:
                ended += (f * f - 2.0 * i0 * f) / v1
        self.returned[j] = back < 0.0 or ended > 0.0
        self.track[j] = (key, self.tick_count, [*track[-1:], residual] if following else [residual])
        return self.returned[j]

    def _innovation(self, x: Values, ref: Values, prev: Values) -> Values:
        """x less its one-tick AR(2) prediction from the two consistent values before it."""
        laws = self.dynamics.laws()
        out: list[float | None] = []
        for c in range(N_CHANNELS):
            v, r, p = x[c], ref[c], prev[c]
            if v is None or r is None or p is None:
                out.append(None)
            else:
                phi1, phi2 = laws[c]
                out.append(v - (phi1 * r + phi2 * p))  # prediction(r, p, 1, φ), six times a tick
        return out[0], out[1], out[2]

    def _step(self, j: int, delivering: bool, suspect: bool) -> None:
        cfg = self.cfg
        self.seen[j] = self.seen[j] or delivering
        if not delivering:
            if not self.seen[j]:
                return
            self.marks[j] = INVALID
            self.doubtful_run[j] = 0
            self.consistent_run[j] = 0
            return
        if self.marks[j] == INVALID:
            self.consistent_run[j] = 0 if suspect else self.consistent_run[j] + 1
            # an INS that was only silent (unplugged, a gap) is back at its first consistent
            # tick; one that failed through doubtful marks must stay consistent for a while
            needed = cfg.recover_after if self.failed[j] else 1
            if self.consistent_run[j] >= needed:
                self.failed[j] = False
                self.marks[j] = VALID
                self.consistent_run[j] = 0
                self.doubtful_run[j] = 0
            return
        if suspect:
            self.doubtful_run[j] += 1
            self.marks[j] = INVALID if self.doubtful_run[j] >= cfg.fail_after else DOUBTFUL
            if self.marks[j] == INVALID:
                self.failed[j] = True
                self.doubtful_run[j] = 0
                self.consistent_run[j] = 0
        else:
            self.doubtful_run[j] = 0
            self.marks[j] = VALID
