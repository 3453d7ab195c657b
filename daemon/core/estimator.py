"""The seed's method: accuracy indices of each INS from its deviations from the mean of all.

Pure: samples in, indices out; no I/O, no clock, no logging.  Equation numbers refer to
the paper (docs/method.md: the equations, and where we read the paper differently).

Per INS j and channel c (lat, lon in metres on the local plane; hdg in degrees):
    y*  = mean of the valid INS at the tick                                  (1,b)
    u_j = y_j − y*                                                           (1,a)
    m_u = √(Σu² / (n − 1.45))                                                (3,b)
    m_y = k·m_u, k = 1.32 lat, 1.49 lon and hdg                              (5,b) and conclusions
    E   = n·Σu⁴ / (Σu²)² − 3                                                 (6)
    r   = Σu_lat·u_lon / √(Σu_lat² · Σu_lon²)                                 (7)
    L   = K_P1E(P, E_h) · T(P, ν) · m_y                                      (8)
with T = t_ν((1 + P)/2) / z((1 + P)/2), ν the effective degrees of freedom of m_y
(docs/method.md: L is a P-content bound on average, a β-expectation tolerance bound).
The window stores x = k·u (k of the number of INS valid at that tick, the two-INS
rule of docs/method.md), so m_y = √(Σx² / (n − 1.45)) whatever the mix of 3- and 2-INS ticks.

``method = "grubbs"`` replaces m_y = k·m_u by Grubbs' three-cornered hat, which
needs no equal-accuracy assumption: with m_uj² = Σu_j² / (n − 1.45) over the ticks at which
all N INS delivered (N = 3: σ_j² = 3·m_uj² − ½·Σ_k m_uk²; in general, from
E[u_j²] = (1 − 2/N)·σ_j² + Σσ²/N², σ_j² = (m_uj² − S/N²) / (1 − 2/N), S = Σ_k m_uk² / (1 − 1/N)).
An estimate below the floor (GRUBBS_FLOOR·m_uj, e.g. a negative σ² for a much better INS
beside two worse ones, or few samples) is raised to it and flagged (ChannelIndices.clamped).
Until that window holds min_samples ticks, and with two INS, the seed's k·m_u stands.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Collection, Sequence
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from trinav.config import EstimatorConfig, SamplingConfig
from trinav.core.geometry import DEG, radii, wrap180
from trinav.core.records import ChannelIndices, InsFix, InsIndices, Sample
from trinav.core.windows import MomentWindow, ScalarWindow

# deviations in metres use WGS-84's radii of curvature at the mean latitude of the tick

KURTOSIS_MIN = -1.98  # E_h is clamped above −2 (the two-point law, a = 0)
GRUBBS_FLOOR = 0.25  # σ_j ≥ m_uj/4: a clamped estimate still weighs an INS at most ~16× its k·m_u peer
UNSCALED = (1.0, 1.0, 1.0)  # the shares of a channel left as it is (lat, lon, hdg)
NO_HAT: list[tuple[float, bool] | None] = [None, None, None]  # no Grubbs σ: k·m_u stands


# not cached here: the estimator's E_h is a float each INS channel keeps its factor for
# (``_Channel``), and integrity caches its widening on the kurtosis rounded
def pearson_quantile(probability: float, kurtosis: float) -> float:
    """K_P1E: two-sided P-quantile, in units of σ, of the symmetric Pearson law with excess
    kurtosis E (docs/method.md): E < 0 → beta(a, a), a = (−6/E − 3)/2; E = 0 → normal;
    E > 0 → Student t with ν = 4 + 6/E scaled to unit variance."""
    # scipy (0.25 s to import) where it is used: the C inverse CDFs under scipy.stats' ppf,
    # through their scalar (Cython) entry points, the same functions without a ufunc's overhead
    from scipy.special import cython_special as special  # type: ignore[import-untyped]  # no stubs

    p = (1.0 + probability) / 2.0
    e = max(kurtosis, KURTOSIS_MIN)
    if abs(e) < 1e-6:
        return float(special.ndtri(p))  # norm.ppf
    if e < 0:
        a = (-6.0 / e - 3.0) / 2.0
        half_width = float(special.betaincinv(a, a, p)) - 0.5  # beta(a, a).ppf on [0, 1]
        return half_width * 2.0 * math.sqrt(2.0 * a + 1.0)  # σ = 1 / (2√(2a + 1))
    nu = 4.0 + 6.0 / e
    return float(special.stdtrit(nu, p)) * math.sqrt((nu - 2.0) / nu)  # t.ppf


# not cached: ν is a float that differs at nearly every call (no hit in 3,753 calls over the
# 3 h head, none in 31,221 with a 600 s window), and each INS channel keeps its last T with
# the ν it is of (``_Channel``); a cache would only grow the live daemon's memory for an hour
def prediction_factor(probability: float, dof: float) -> float:
    """T = t_ν((1 + P)/2) / z((1 + P)/2), ν at least 1: how much wider than its known-σ
    value a two-sided P bound must be when σ is an RMS estimated with ν degrees of freedom,
    for its content to be P on average (for a normal error e and s² ~ σ²·χ²_ν/ν, e/s ~ t_ν)."""
    from scipy.special import cython_special as special

    p = (1.0 + probability) / 2.0
    return float(special.stdtrit(max(dof, 1.0), p)) / float(special.ndtri(p))


@lru_cache(maxsize=1024)
def fft_length(minimum: int) -> int:
    """The smallest 2^a·3^b·5^c at or above ``minimum``: a length pocketfft transforms in
    its fast radices (a length with a large prime factor takes it ten times longer)."""
    best = 1 << max(minimum - 1, 0).bit_length()
    threes = 1
    while threes < best:
        fives = threes
        while fives < best:
            size = fives
            while size < minimum:
                size *= 2
            best = min(best, size)
            fives *= 5
        threes *= 3
    return best


def autocorrelation_dof(values: Sequence[float] | npt.NDArray[np.float64]) -> float:
    """ν = n / D: the degrees of freedom of Σx² over a window of correlated values (the
    variance of a sum of squares: D = 1 + 2·Σ_k (1 − k/n)·ρ_k², n/(1 + 2Σρ_k) being that of
    a mean), between 1 and n.

    ρ_k from the autocovariance about zero c_k = Σ_i x_i·x_{i+k} (all lags, by FFT):
    (1 − k/n)·ρ_k² is estimated by (c_k/c_0)²/(1 − k/n).  Its sampling noise (about 1/n a
    lag on independent values, so D ≈ 3 and ν ≈ n/3 there) is not subtracted: subtracting it
    also removes the real correlation of a coherent (Schuler) error, and leaves L short of P
    there (docs/method.md)."""
    n = len(values)
    x = np.asarray(values, dtype=np.float64)
    # Σx² by numpy's own pairwise sum, not BLAS: OpenBLAS's ddot splits a window of over
    # 10,000 values across its threads (waking them costs 8–14 ms a call on a loaded
    # machine, against 0.05 ms on one) and its last bits depend on the thread count
    c0 = float(np.add.reduce(x * x))
    if n < 3 or c0 <= 0.0:
        return float(max(n, 1))
    size = fft_length(2 * n - 1)  # zeros past 2n − 1 leave every lag's sum as it is
    spectrum = np.fft.rfft(x, size)
    c = np.fft.irfft(spectrum.real**2 + spectrum.imag**2, size)[1:n] / c0
    lags = np.arange(1, n, dtype=np.float64)
    d = 1.0 + 2.0 * float(np.sum(c * c / (1.0 - lags / n)))
    return n / max(d, 1.0)


def hat_dof_factor(variances: Sequence[float], j: int) -> float:
    """g_j: the share of the window's degrees of freedom left to Grubbs' σ_j² (N INS).

    σ̂_j² = S_jj − Σ_{i≠j} 2·S_ij/(N − 1) + Σ_{i<l; i,l≠j} 2·S_il/((N − 1)(N − 2)) in the
    sample cross-products S_il of the INS's errors, which are uncorrelated, with variances
    2σ_i⁴/ν and σ_i²σ_l²/ν; so Var σ̂_j² = (2σ_j⁴ + 4σ_j²Σ_{i≠j}σ_i²/(N − 1)²
    + 4Σ_{i<l≠j}σ_i²σ_l²/((N − 1)²(N − 2)²))/ν and g_j = 2σ_j⁴ / that·ν.  N = 3:
    g_j = 2σ_j⁴ / (2σ_j⁴ + σ_j²(σ_k² + σ_l²) + σ_k²σ_l²), 0.4 for equal INS and 0.023 for
    the best of σ 1 : 2 : 4."""
    count = len(variances)
    vj = variances[j]
    others = [v for i, v in enumerate(variances) if i != j]
    cross = math.fsum(a * b for i, a in enumerate(others) for b in others[i + 1 :])
    var = (
        2.0 * vj * vj
        + 4.0 * vj * math.fsum(others) / (count - 1) ** 2
        + 4.0 * cross / ((count - 1) ** 2 * (count - 2) ** 2)
    )
    return 2.0 * vj * vj / var if var > 0.0 else 1.0


def effective_dof(n: int, interval: float, correlation_interval: float) -> float:
    """ν = min(n, n·interval / correlation_interval), at least 1: correlated samples count less."""
    return max(1.0, min(float(n), n * interval / correlation_interval))


def deviations(
    fixes: Sequence[InsFix],
) -> tuple[list[tuple[float, float] | None], list[float | None], int, int]:
    """Deviations of each INS from the mean of the valid ones at one tick.

    Returns (north/east metres per INS or None, heading degrees per INS or None,
    number of INS in the position mean, number in the heading mean).  Longitude and heading
    are averaged as differences from the first valid INS, wrapped, so ±180° and 0/360° work."""
    count = len(fixes)
    ne: list[tuple[float, float] | None] = [None] * count
    dh: list[float | None] = [None] * count
    pos: list[int] = []  # the INS with a position, and their latitudes and longitudes
    lats: list[float] = []
    lons: list[float] = []
    hdg: list[int] = []
    heads: list[float] = []
    for i, f in enumerate(fixes):
        lat, lon, heading = f.lat, f.lon, f.heading
        if lat is not None and lon is not None:
            pos.append(i)
            lats.append(lat)
            lons.append(lon)
        if heading is not None:
            hdg.append(i)
            heads.append(heading)
    n_pos, n_hdg = len(pos), len(hdg)
    if n_pos >= 2:
        lat_mean = math.fsum(lats) / n_pos
        lon_ref = lons[0]
        dlon = [wrap180(lon - lon_ref) for lon in lons]
        dlon_mean = math.fsum(dlon) / n_pos
        m, n = radii(lat_mean)
        east_scale = n * math.cos(lat_mean * DEG) * DEG
        for i, lat, dl in zip(pos, lats, dlon, strict=True):
            ne[i] = ((lat - lat_mean) * m * DEG, (dl - dlon_mean) * east_scale)
    if n_hdg >= 2:
        ref = heads[0]
        dhead = [wrap180(h - ref) for h in heads]
        mean = math.fsum(dhead) / n_hdg
        for i, d in zip(hdg, dhead, strict=True):
            dh[i] = wrap180(d - mean)
    return ne, dh, n_pos, n_hdg


def _excluding(
    ne: list[tuple[float, float] | None], dh: list[float | None], excluded: Collection[int]
) -> tuple[list[tuple[float, float] | None], list[float | None], int, int]:
    """The deviations from the mean of the INS not ``excluded`` (None for the excluded), and
    how many are left per kind; unchanged when fewer than two would be left."""
    pos = [j for j, d in enumerate(ne) if d is not None]
    hdg = [j for j, h in enumerate(dh) if h is not None]
    keep_pos = [j for j in pos if j not in excluded]
    keep_hdg = [j for j in hdg if j not in excluded]
    if excluded and len(keep_pos) >= 2 and len(keep_pos) < len(pos):
        sn = math.fsum(ne[j][0] for j in keep_pos) / len(keep_pos)  # type: ignore[index]  # None ruled out just before; mypy does not narrow indexed or generated values
        se = math.fsum(ne[j][1] for j in keep_pos) / len(keep_pos)  # type: ignore[index]  # None ruled out just before; mypy does not narrow indexed or generated values
        ne = [(ne[j][0] - sn, ne[j][1] - se) if j in keep_pos else None for j in range(len(ne))]  # type: ignore[index]  # None ruled out just before; mypy does not narrow indexed or generated values
        pos = keep_pos
    if excluded and len(keep_hdg) >= 2 and len(keep_hdg) < len(hdg):
        sh = math.fsum(dh[j] for j in keep_hdg) / len(keep_hdg)  # type: ignore[misc]  # None ruled out just before; mypy does not narrow indexed or generated values
        dh = [dh[j] - sh if j in keep_hdg else None for j in range(len(dh))]  # type: ignore[operator]  # None ruled out just before; mypy does not narrow indexed or generated values
        hdg = keep_hdg
    return ne, dh, len(pos), len(hdg)


class MaxHistory:
    """Largest value over the last ``horizon`` seconds (monotonic deque, O(1) amortised)."""

    __slots__ = ("entries", "horizon")

    def __init__(self, horizon: float) -> None:
        self.horizon = horizon
        self.entries: deque[tuple[float, float]] = deque()

    def push(self, t: float, value: float) -> None:
        entries = self.entries
        while entries and entries[-1][1] <= value:
            entries.pop()
        entries.append((t, value))

    def maximum(self, now: float) -> float | None:
        entries = self.entries
        while entries and entries[0][0] <= now - self.horizon:
            entries.popleft()
        return entries[0][1] if entries else None


class _Channel:
    """One INS's channel as each tick reads it: its window, its E history, and L's factor
    K_P1E(P, E_h)·T(P, ν) with the (ν, E_h) it is of (stale once either differs: the
    functions are pure in them, so a differing value is the only thing that changes it)."""

    __slots__ = ("bound", "factor", "history", "nu", "widening", "window")

    def __init__(self, window: ScalarWindow, history: MaxHistory) -> None:
        self.window = window
        self.history = history
        self.nu: float | None = None  # ν of ``widening``
        self.widening = 1.0  # T(P, ν)
        self.bound: float | None = None  # E_h of ``factor`` (with ``nu``)
        self.factor = 1.0  # K_P1E(P, E_h)·T(P, ν)


class Estimator:
    """Per INS: a position window (x_north, x_east) and a heading window (x_hdg), and the
    kurtosis history of each channel over ``kurtosis_horizon``."""

    def __init__(
        self,
        n_ins: int,
        estimator: EstimatorConfig,
        sampling: SamplingConfig,
        apriori: Sequence[tuple[float | None, float | None, float | None]] | None = None,
    ) -> None:
        self.cfg = estimator
        self.apriori = list(apriori) if apriori is not None else [(None, None, None)] * n_ins
        # m_y of each INS (lat, lon, hdg) at the last tick all INS delivered (two-INS shares)
        self.three_ins_sigma: list[list[float | None]] = [[None, None, None] for _ in range(n_ins)]
        self.sampling = sampling
        self.n_ins = n_ins
        self.position = [MomentWindow(sampling.window) for _ in range(n_ins)]
        self.heading = [ScalarWindow(sampling.window) for _ in range(n_ins)]
        self.kurtosis_history = {
            (j, c): MaxHistory(estimator.kurtosis_horizon)
            for j in range(n_ins)
            for c in ("lat", "lon", "hdg")
        }
        # the channels by INS in channel order, and k by the INS counts of a tick
        history = self.kurtosis_history
        self._channels = [
            (
                _Channel(self.position[j].x, history[(j, "lat")]),
                _Channel(self.position[j].y, history[(j, "lon")]),
                _Channel(self.heading[j], history[(j, "hdg")]),
            )
            for j in range(n_ins)
        ]
        self._k: dict[tuple[int, int], tuple[float, float, float]] = {}
        # the configuration each channel reads, as plain attributes (one lookup, not two, a tick)
        self._dof_correction = estimator.dof_correction
        self._probability = estimator.probability
        self._correlation_interval = estimator.correlation_interval
        self._interval = sampling.interval
        self._min_samples = sampling.min_samples
        # Grubbs: raw deviations u at the ticks when all INS delivered (the hat needs one n)
        self.grubbs = estimator.method == "grubbs" and n_ins >= 3
        self.raw_position = [MomentWindow(sampling.window) for _ in range(n_ins)] if self.grubbs else []
        self.raw_heading = [ScalarWindow(sampling.window) for _ in range(n_ins)] if self.grubbs else []

    def update(self, sample: Sample, excluded: Collection[int] = ()) -> list[InsIndices]:
        """Add one tick's sample to the windows and return every INS's indices at that tick.

        ``excluded`` INS (marked invalid) leave the mean the windows are taken from, so that a
        faulty INS does not enter the others' windows by a share of its fault; their own
        windows take nothing meanwhile.  ``InsIndices.deviation`` stays the deviation from
        the mean of all delivering INS (what the integrity test learns)."""
        t = sample.tick
        n_ins = self.n_ins
        all_ne, all_dh, n_pos, n_hdg = deviations(sample.fixes)
        if excluded:
            ne, dh, n_pos, n_hdg = _excluding(all_ne, all_dh, excluded)
        else:  # what _excluding gives for no exclusion: no deviations from fewer than two
            ne, dh = all_ne, all_dh
            if n_pos < 2:
                n_pos = 0
            if n_hdg < 2:
                n_hdg = 0
        k = self._k.get((n_pos, n_hdg))
        if k is None:
            cfg = self.cfg
            k = self._k[(n_pos, n_hdg)] = (cfg.k("lat", n_pos), cfg.k("lon", n_pos), cfg.k("hdg", n_hdg))
        k_lat, k_lon, k_hdg = k
        pair = n_ins >= 3 and (n_pos == 2 or n_hdg == 2)
        share = self._pair_shares(ne, dh, n_pos, n_hdg) if pair else None
        position, heading = self.position, self.heading
        for j in range(n_ins):
            pw, hw = position[j], heading[j]
            pw.expire(t)
            hw.expire(t)
            d = ne[j]
            h = dh[j]
            f = UNSCALED if share is None else share[j]  # k·1.0·x is k·x to the bit
            if d is not None:
                pw.push(t, (k_lat * f[0] * d[0], k_lon * f[1] * d[1]))
            if h is not None:
                hw.push(t, k_hdg * f[2] * h)
        if self.grubbs:
            hat = self._grubbs_update(t, ne, dh, n_pos, n_hdg)
            shares = _hat_shares(hat)
        else:
            hat, shares = [NO_HAT] * n_ins, [UNSCALED] * n_ins
        indices = self._indices
        out = [indices(j, t, all_ne[j], all_dh[j], pair, hat[j], shares[j]) for j in range(n_ins)]
        three_ins_sigma = self.three_ins_sigma
        if n_pos == n_ins >= 3:  # the ratio a later two-INS stretch is apportioned by
            for ix in out:
                if ix.valid:
                    sigma = three_ins_sigma[ix.ins]
                    sigma[0], sigma[1] = ix.lat.rmse, ix.lon.rmse
        if n_hdg == n_ins >= 3:
            for ix in out:
                if ix.valid and ix.hdg.rmse is not None and ix.hdg.n >= self._min_samples:
                    three_ins_sigma[ix.ins][2] = ix.hdg.rmse
        return out

    def _pair_shares(
        self, ne: list[tuple[float, float] | None], dh: list[float | None], n_pos: int, n_hdg: int
    ) -> list[tuple[float, float, float]]:
        """Two INS left: u = ±d/2 for both, whatever their accuracies.  Each INS's deviation is
        scaled by √(2·σ_j²/(σ_j² + σ_k²)), σ from the last three-INS estimates (else the a
        priori RMSE), so that its x² estimates its own σ_j² and not the pair's mean; equal
        σ (or none known) leaves the two-INS rule k2·u unchanged."""
        out = [[1.0, 1.0, 1.0] for _ in range(self.n_ins)]
        for c, members in (
            (0, [j for j in range(self.n_ins) if ne[j] is not None] if n_pos == 2 else []),
            (1, [j for j in range(self.n_ins) if ne[j] is not None] if n_pos == 2 else []),
            (2, [j for j in range(self.n_ins) if dh[j] is not None] if n_hdg == 2 else []),
        ):
            if len(members) != 2:
                continue
            sig = [self.three_ins_sigma[j][c] or self.apriori[j][c] for j in members]
            if any(x is None or x <= 0.0 for x in sig):
                continue
            total = sig[0] ** 2 + sig[1] ** 2  # type: ignore[operator]  # None ruled out just before; mypy does not narrow indexed or generated values
            for j, x in zip(members, sig, strict=True):
                out[j][c] = math.sqrt(2.0 * x * x / total)  # type: ignore[operator]  # None ruled out just before; mypy does not narrow indexed or generated values
        return [tuple(f) for f in out]  # type: ignore[misc]  # None ruled out just before; mypy does not narrow indexed or generated values

    def _grubbs_update(
        self,
        t: float,
        ne: list[tuple[float, float] | None],
        dh: list[float | None],
        n_pos: int,
        n_hdg: int,
    ) -> list[list[tuple[float, bool] | None]]:
        """Push the raw deviations of a tick where all INS delivered; σ_j per INS and channel
        (lat, lon, hdg) as (σ, clamped), or None while the window is short."""
        n_ins = self.n_ins
        for j in range(n_ins):
            self.raw_position[j].expire(t)
            self.raw_heading[j].expire(t)
        if n_pos == n_ins:
            for j in range(n_ins):
                self.raw_position[j].push(t, ne[j])  # type: ignore[arg-type]  # None ruled out just before; mypy does not narrow indexed or generated values
        if n_hdg == n_ins:
            for j in range(n_ins):
                self.raw_heading[j].push(t, dh[j])  # type: ignore[arg-type]  # None ruled out just before; mypy does not narrow indexed or generated values
        out: list[list[tuple[float, bool] | None]] = [[None, None, None] for _ in range(n_ins)]
        for c, windows in enumerate(
            ([w.x for w in self.raw_position], [w.y for w in self.raw_position], self.raw_heading)
        ):
            for j, sigma in enumerate(
                grubbs_sigmas(
                    [w.s2 for w in windows],
                    windows[0].count,
                    self.cfg.dof_correction,
                    self.sampling.min_samples,
                )
            ):
                out[j][c] = sigma
        return out

    def _indices(
        self,
        j: int,
        t: float,
        ne: tuple[float, float] | None,
        dh: float | None,
        pair: bool,
        hat: list[tuple[float, bool] | None],
        shares: tuple[float, float, float],
    ) -> InsIndices:
        """INS j's indices at tick t from its windows; ``ne`` and ``dh`` its deviations from
        the mean of all delivering INS (None: not delivering); ``hat`` its Grubbs σ per
        channel (None: k·m_u stands) and ``shares`` the share of ν left to them."""
        lat_ch, lon_ch, hdg_ch = self._channels[j]
        has_position = ne is not None
        channel = self._channel
        lat = channel(lat_ch, t, has_position, hat[0], shares[0])
        lon = channel(lon_ch, t, has_position, hat[1], shares[1])
        hdg = channel(hdg_ch, t, dh is not None, hat[2], shares[2])
        north, east = lat_ch.window, lon_ch.window
        n = north.count
        min_n = self._min_samples
        s2_north, s2_east = north.s2, east.s2
        r = None
        if n >= min_n and s2_north > 0 and s2_east > 0:
            r = self.position[j].sxy / math.sqrt(s2_north * s2_east)
            # max(−1, min(1, r)) as comparisons (the builtins' calls cost more; NaN → 1 alike)
            if not r < 1.0:
                r = 1.0
            elif not r > -1.0:
                r = -1.0
        return InsIndices(
            j,
            t,
            n,
            has_position and n >= min_n,
            lat,
            lon,
            hdg,
            r,
            (ne[0], ne[1], dh) if ne is not None else (None, None, dh),
            pair and (has_position or dh is not None),
        )

    def _channel(
        self,
        channel: _Channel,
        t: float,
        present: bool,
        hat: tuple[float, bool] | None,
        dof_share: float,
    ) -> ChannelIndices:
        window = channel.window
        n, s2 = window.count, window.s2
        dof = n - self._dof_correction
        # max(s2, 0.0) as a comparison (the builtin's call costs more; NaN and −0.0 alike)
        rmse = math.sqrt((0.0 if s2 < 0.0 else s2) / dof) if dof > 0 else None
        clamped = False
        if hat is not None:
            rmse, clamped = hat
        kurtosis = n * window.s4 / (s2 * s2) - 3.0 if s2 > 0 and n >= 2 else None
        history = channel.history
        if present and kurtosis is not None and n >= self._min_samples:
            history.push(t, kurtosis)
        bound = history.maximum(t)
        limiting = nu = None
        if rmse is not None and bound is not None:
            if self._correlation_interval is not None:
                nu = effective_dof(n, self._interval, self._correlation_interval)
            else:
                nu = window.dof(autocorrelation_dof)
            nu *= dof_share
            if nu != channel.nu or bound != channel.bound:  # as the functions' caches compare
                if nu != channel.nu:
                    channel.widening = prediction_factor(self._probability, nu)
                    channel.nu = nu
                channel.factor = pearson_quantile(self._probability, bound) * channel.widening
                channel.bound = bound
            limiting = channel.factor * rmse
        return ChannelIndices(n, rmse, kurtosis, bound, limiting, clamped, nu)


def _hat_shares(hat: list[list[tuple[float, bool] | None]]) -> list[tuple[float, float, float]]:
    """g_j per INS and channel (:func:`hat_dof_factor`) where the hat gave every INS a σ, else 1
    (k·m_u stands: its ν is the window's)."""
    out = [[1.0, 1.0, 1.0] for _ in hat]
    for c in range(3):
        sigmas = [row[c] for row in hat]
        if all(x is not None for x in sigmas):
            variances = [x[0] * x[0] for x in sigmas]  # type: ignore[index]  # None ruled out just before; mypy does not narrow indexed or generated values
            for j in range(len(hat)):
                out[j][c] = hat_dof_factor(variances, j)
    return [(a, b, c) for a, b, c in out]


def grubbs_sigmas(
    s2: Sequence[float], n: int, dof_correction: float, min_samples: int
) -> list[tuple[float, bool] | None]:
    """Grubbs' N-cornered hat: each INS's own error σ from the Σu² of the deviations from the
    mean of all N (same n ticks), as (σ, clamped); None for all while n < min_samples.

    E[u_j²] = (1 − 2/N)·σ_j² + S/N² with S = Σσ²; summing, Σ_k E[u_k²] = (1 − 1/N)·S.
    N = 3: σ_j² = 3·m_uj² − ½·Σ_k m_uk² (Grubbs' three-cornered hat, docs/method.md)."""
    count = len(s2)
    dof = n - dof_correction
    if count < 3 or n < min_samples or dof <= 0:
        return [None] * count
    mu2 = [max(v, 0.0) / dof for v in s2]
    total = math.fsum(mu2) / (1.0 - 1.0 / count)
    out: list[tuple[float, bool] | None] = []
    for m2 in mu2:
        var = (m2 - total / (count * count)) / (1.0 - 2.0 / count)
        floor = GRUBBS_FLOOR * GRUBBS_FLOOR * m2
        out.append((math.sqrt(floor), True) if var < floor else (math.sqrt(var), False))
    return out
