"""The project's INS simulator: a ship's true track and three INS that err around it.

Used by ``trinav demo``, ``trinav simulate``, the tests, the benchmark and the Monte-Carlo validation.

Each INS's error in north and east (metres) and heading (degrees) is the sum of

* a Schuler oscillation (period 84.4 min, random phase),
* an Earth-rate ("24 h") oscillation (random phase),
* a first-order Gauss-Markov drift (sigma, tau),
* white noise (Gaussian; Student-t for the ``heavy`` and ``student`` laws; uniform for the
  ``uniform`` law),

as in the seed's Figure 1 (errors of three INS of one type over a day, INS-2 the least
precise).  North and east oscillations of one INS are in quadrature, as in a real INS where
the horizontal error circles (Foucault-modulated Schuler loop); their drift and noise can be
correlated (``ne_corr``).  The three INS are independent of each other, as the method assumes,
unless ``simulate(common=ρ)`` gives them a common-mode part: each INS's error is then
√(1-ρ)·(its own error) + √ρ·(an error of the same model drawn once for all INS), so any two
INS's errors correlate with ρ and each keeps its RMS.  ``simulate(faults=…)`` adds a step,
ramp or standing offset (:class:`Fault`) to one INS's position error.

Everything is vectorised with numpy; one day at 1 Hz for three INS takes well under a second
to simulate.  Rendering NMEA lines is the slow part (a few microseconds a line).

Randomness comes from one seed: every (INS, channel, component) has its own stream
``SeedSequence(seed, spawn_key=(ins, channel, component))``, so a longer voyage with the same
seed and rate starts with the same errors as a shorter one, and adding a fourth INS does not
change the first three.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter  # type: ignore[import-untyped]  # scipy ships no stubs

from trinav.core.geometry import meridian_radius, prime_vertical_radius, wrap_hdg, wrap_lon
from trinav.core.sentences import ddmmyy, frame, hhmmss

Array = npt.NDArray[np.float64]

# --- constants --------------------------------------------------------------------------------

SCHULER_PERIOD_S: Final = 84.4 * 60.0  # 2π·sqrt(R/g)
EARTH_RATE_PERIOD_S: Final = 86_164.1  # the INS "24 h" oscillation runs at Earth rate: a sidereal day
KNOT_MS: Final = 1852.0 / 3600.0

LAWS: Final = ("mixed", "gaussian", "schuler", "heavy", "white", "gauss_markov", "student", "uniform")
_T_NOISE: Final = ("heavy", "student")  # laws whose white noise is Student-t
COMMON_STREAM: Final = 1_000  # the stream index of the common-mode error (no INS has it)
SENTENCES: Final = ("RMC", "GGA", "HDT", "GLL", "ZDA", "THS")

_CHUNK = 4096  # epochs rendered at a time: bounds memory for multi-day voyages


# --- error models -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ErrorModel:
    """The error of one INS: amplitudes of the four components, per channel.

    Position figures apply to north; east is ``east_scale`` times north (the seed's Table 1
    has longitude errors larger than latitude errors).  Sinusoid figures are amplitudes
    (RMS = amplitude/√2); Gauss-Markov and noise figures are standard deviations.

    ``law`` reshapes the same total variance per channel (see :meth:`under`):
    ``mixed`` as configured; ``gaussian`` GM + Gaussian noise only; ``schuler`` a pure Schuler
    sinusoid + noise (arcsine-like, excess kurtosis ≈ -1.5); ``heavy`` GM + Student-t noise
    with ``df`` degrees of freedom.  The pure laws put the whole variance into one component:
    ``white`` Gaussian white noise, ``gauss_markov`` the GM drift (time constants ``gm_tau_s``,
    ``gm_tau_hdg_s``), ``student`` Student-t white noise (``df``, scaled to the same σ),
    ``uniform`` uniform white noise (±σ√3).
    """

    schuler_m: float = 50.0
    daily_m: float = 120.0
    gm_sigma_m: float = 40.0
    gm_tau_s: float = 4 * 3600.0  # the seed's correlation interval of INS errors: 4…6 h
    noise_m: float = 2.0
    east_scale: float = 1.4
    schuler_deg: float = 0.015
    daily_deg: float = 0.04
    gm_sigma_deg: float = 0.02
    gm_tau_hdg_s: float = 2 * 3600.0
    noise_deg: float = 0.003
    ne_corr: float = 0.0  # correlation of north and east drift and noise (sinusoids are in quadrature)
    law: str = "mixed"
    df: float = 5.0  # Student-t degrees of freedom for the heavy law (> 2: finite variance)

    def __post_init__(self) -> None:
        amplitudes = (
            self.schuler_m,
            self.daily_m,
            self.gm_sigma_m,
            self.noise_m,
            self.east_scale,
            self.schuler_deg,
            self.daily_deg,
            self.gm_sigma_deg,
            self.noise_deg,
        )
        if not all(math.isfinite(a) and a >= 0.0 for a in amplitudes):
            raise ValueError(f"error amplitudes must be finite and >= 0: {self}")
        if not (self.gm_tau_s > 0.0 and self.gm_tau_hdg_s > 0.0):
            raise ValueError("Gauss-Markov time constants must be > 0")
        if not -1.0 <= self.ne_corr <= 1.0:
            raise ValueError(f"ne_corr must be in [-1, 1], got {self.ne_corr}")
        if self.law not in LAWS:
            raise ValueError(f"unknown error law {self.law!r}; one of {', '.join(LAWS)}")
        if not self.df > 2.0:
            raise ValueError(f"Student-t df must be > 2 (finite variance), got {self.df}")

    def scaled(self, factor: float) -> ErrorModel:
        """The same INS type, ``factor`` times less precise in every component."""
        return replace(
            self,
            schuler_m=self.schuler_m * factor,
            daily_m=self.daily_m * factor,
            gm_sigma_m=self.gm_sigma_m * factor,
            noise_m=self.noise_m * factor,
            schuler_deg=self.schuler_deg * factor,
            daily_deg=self.daily_deg * factor,
            gm_sigma_deg=self.gm_sigma_deg * factor,
            noise_deg=self.noise_deg * factor,
        )

    def under(self, law: str) -> ErrorModel:
        """This model reshaped to ``law`` with the same RMS per channel (idempotent).

        gaussian: the sinusoids' variance goes into the GM drift; schuler: the sinusoids' and
        the drift's variance go into the Schuler sinusoid; heavy: the sinusoids' variance goes
        into the (Student-t) noise.
        """
        if law not in LAWS:
            raise ValueError(f"unknown error law {law!r}; one of {', '.join(LAWS)}")
        if law == "mixed":
            return replace(self, law=law)

        def sin_var(s: float, d: float) -> float:
            return s * s / 2.0 + d * d / 2.0

        vm, vh = sin_var(self.schuler_m, self.daily_m), sin_var(self.schuler_deg, self.daily_deg)

        def pooled(into: str, drop: tuple[str, ...]) -> ErrorModel:
            """The sinusoids' variance, and that of the components in ``drop``, folded into
            the component ``into`` (gm_sigma or noise): the others are zero."""
            fields = {f"{c}_{u}": 0.0 for c in ("schuler", "daily", *drop) for u in ("m", "deg")}
            for u, v in (("m", vm), ("deg", vh)):
                for c in ("gm_sigma", "noise"):  # in this order, as the RMS is defined
                    if c == into or c in drop:
                        v += getattr(self, f"{c}_{u}") ** 2
                fields[f"{into}_{u}"] = math.sqrt(v)
            return replace(self, law=law, **fields)

        if law == "schuler":
            return replace(
                self,
                law=law,
                daily_m=0.0,
                daily_deg=0.0,
                gm_sigma_m=0.0,
                gm_sigma_deg=0.0,
                schuler_m=math.sqrt(2.0 * (vm + self.gm_sigma_m**2)),
                schuler_deg=math.sqrt(2.0 * (vh + self.gm_sigma_deg**2)),
            )
        if law == "gaussian":
            return pooled("gm_sigma", ())
        if law == "gauss_markov":  # the pure laws: the whole variance in one component
            return pooled("gm_sigma", ("noise",))
        if law in ("white", "student", "uniform"):
            return pooled("noise", ("gm_sigma",))
        return pooled("noise", ())  # heavy: the sinusoids' variance into the Student-t noise

    def _components(self, channel: str) -> tuple[float, float, float, float]:
        """(schuler, daily, gm_sigma, noise) of ``channel`` after the law is applied."""
        m = self.under(self.law)
        if channel in ("north", "lat"):
            return m.schuler_m, m.daily_m, m.gm_sigma_m, m.noise_m
        if channel in ("east", "lon"):
            k = m.east_scale
            return k * m.schuler_m, k * m.daily_m, k * m.gm_sigma_m, k * m.noise_m
        if channel == "hdg":
            return m.schuler_deg, m.daily_deg, m.gm_sigma_deg, m.noise_deg
        raise ValueError(f"unknown channel {channel!r}; one of north/lat, east/lon, hdg")

    def rms(self, channel: str) -> float:
        """Ensemble RMS of the error in ``channel`` (north/lat, east/lon in m; hdg in degrees)."""
        s, d, g, w = self._components(channel)
        return math.sqrt(s * s / 2.0 + d * d / 2.0 + g * g + w * w)

    def kurtosis(self, channel: str) -> float:
        """Ensemble excess kurtosis E of the error in ``channel``: fourth cumulants add.

        A sinusoid of random phase has E = -1.5, Gaussian parts 0, Student-t noise 6/(df-4)
        (infinite for df <= 4; its sample kurtosis converges slowly for df <= 8), uniform
        noise -1.2.
        """
        s, d, _g, w = self._components(channel)
        var = s * s / 2.0 + d * d / 2.0 + _g * _g + w * w
        if var == 0.0:
            return math.nan
        k4 = -1.5 * ((s * s / 2.0) ** 2 + (d * d / 2.0) ** 2)
        if self.law == "uniform":
            k4 += -1.2 * w**4  # north and east noise mixed by ne_corr: exact only for ne_corr = 0
        if self.law in _T_NOISE and w > 0.0:
            t_kurt = 6.0 / (self.df - 4.0) if self.df > 4.0 else math.inf
            mix = 1.0
            if channel in ("east", "lon"):  # east noise = rho·(north t) + √(1-rho²)·(own t)
                rho = self.ne_corr
                mix = rho**4 + (1.0 - rho * rho) ** 2
            k4 += t_kurt * mix * w**4
        return k4 / (var * var)

    def correlation(self) -> float:
        """Ensemble correlation of the north and east errors (the seed's r, eq. 7)."""
        s, d, g, w = self._components("north")
        var = s * s / 2.0 + d * d / 2.0 + g * g + w * w
        return self.ne_corr * (g * g + w * w) / var if var > 0.0 else math.nan


_BASE = ErrorModel()
DEFAULT_MODELS: tuple[ErrorModel, ErrorModel, ErrorModel] = (
    _BASE,
    _BASE.scaled(1.8),  # INS-2, the least precise device (the seed's Table 1)
    _BASE.scaled(1.1),
)


# --- faults -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Fault:
    """A fault of one INS's position: from ``start`` seconds after the voyage's first epoch on,
    ``north_m + north_m_per_s·(elapsed − start)`` is added to its north error, and likewise
    east.  A step has rates 0, a ramp offsets 0, a standing offset starts at 0."""

    ins: int  # 0-based
    start: float = 0.0  # s after the first epoch
    north_m: float = 0.0
    east_m: float = 0.0
    north_m_per_s: float = 0.0
    east_m_per_s: float = 0.0

    def __post_init__(self) -> None:
        values = (self.start, self.north_m, self.east_m, self.north_m_per_s, self.east_m_per_s)
        if self.ins < 0 or not all(math.isfinite(v) for v in values) or self.start < 0.0:
            raise ValueError(f"a fault needs ins >= 0, start >= 0 and finite figures: {self}")

    def offset(self, elapsed: Array) -> tuple[Array, Array]:
        """(north m, east m) added at ``elapsed`` seconds after the first epoch."""
        since = elapsed - self.start
        on = since >= -1e-9 * max(1.0, self.start)  # the epoch at ``start`` itself is faulty
        since = np.where(on, np.maximum(since, 0.0), 0.0)
        north = np.where(on, self.north_m + self.north_m_per_s * since, 0.0)
        east = np.where(on, self.east_m + self.east_m_per_s * since, 0.0)
        return north, east


# --- the voyage -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class Voyage:
    """A simulated voyage: the true track and what each INS says about it.

    Arrays are read-only.  ``lat``/``lon``/``hdg`` and the errors have shape (n_ins, len(t));
    ``lat = true_lat + err_north/M``, ``lon = true_lon + err_east/(N·cos φ)`` (wrapped to
    [-180, 180)), ``hdg = true_hdg + err_hdg`` (wrapped to [0, 360)).
    """

    t: Array  # UTC seconds since the UNIX epoch
    true_lat: Array  # degrees
    true_lon: Array
    true_hdg: Array  # degrees true, [0, 360); the ship steers its course (no leeway, no current)
    lat: Array  # (n_ins, n)
    lon: Array
    hdg: Array
    err_north_m: Array  # (n_ins, n): the true errors
    err_east_m: Array
    err_hdg_deg: Array
    speed_kn: float = 12.0
    rate: float = 1.0  # epochs per second
    models: tuple[ErrorModel, ...] = DEFAULT_MODELS  # as applied (law already reshaped)
    common: float = 0.0  # ρ, the correlation of any two INS's errors through their common mode
    faults: tuple[Fault, ...] = ()  # included in the errors above

    @property
    def n_ins(self) -> int:
        return int(self.lat.shape[0])

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _stream(seed: int, ins: int, channel: int, component: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(ins, channel, component)))


def _gauss_markov(unit_drive: Array, sigma: float, tau: float, dt: float) -> Array:
    """First-order GM x[k] = a·x[k-1] + sigma·√(1-a²)·w[k], a = exp(-dt/tau), started stationary."""
    a = math.exp(-dt / tau)
    drive = unit_drive * (sigma * math.sqrt(-math.expm1(-2.0 * dt / tau)))
    drive[0] = sigma * unit_drive[0]
    return np.asarray(lfilter([1.0], [1.0, -a], drive), dtype=np.float64)


def _errors(model: ErrorModel, elapsed: Array, dt: float, seed: int, ins: int) -> tuple[Array, Array, Array]:
    """(north m, east m, heading deg) errors of one INS at ``elapsed`` seconds since the start."""
    n = int(elapsed.shape[0])
    rho = model.ne_corr
    law = model.law
    w_schuler = 2.0 * math.pi / SCHULER_PERIOD_S * elapsed
    w_daily = 2.0 * math.pi / EARTH_RATE_PERIOD_S * elapsed

    def unit_noise(rng: np.random.Generator) -> Array:
        if law in _T_NOISE:
            return np.asarray(rng.standard_t(model.df, n) * math.sqrt((model.df - 2.0) / model.df))
        if law == "uniform":
            return rng.uniform(-math.sqrt(3.0), math.sqrt(3.0), n)
        return rng.standard_normal(n)

    # channel 0 north, 1 east, 2 heading; component 0 phases, 1 GM drive, 2 noise
    phases_n = _stream(seed, ins, 0, 0).uniform(0.0, 2.0 * math.pi, 2)
    phases_h = _stream(seed, ins, 2, 0).uniform(0.0, 2.0 * math.pi, 2)
    drive_n = _stream(seed, ins, 0, 1).standard_normal(n)
    drive_e = _stream(seed, ins, 1, 1).standard_normal(n)
    noise_n, noise_e = unit_noise(_stream(seed, ins, 0, 2)), unit_noise(_stream(seed, ins, 1, 2))
    if rho != 0.0:
        c = math.sqrt(1.0 - rho * rho)
        drive_e = rho * drive_n + c * drive_e
        noise_e = rho * noise_n + c * noise_e

    s, d, g, w = model._components("north")
    k = model.east_scale
    gm_n = _gauss_markov(drive_n, g, model.gm_tau_s, dt)
    gm_e = _gauss_markov(drive_e, k * g, model.gm_tau_s, dt)
    north = s * np.sin(w_schuler + phases_n[0]) + d * np.sin(w_daily + phases_n[1]) + gm_n + w * noise_n
    east = k * (s * np.cos(w_schuler + phases_n[0]) + d * np.cos(w_daily + phases_n[1]) + w * noise_e) + gm_e

    s, d, g, w = model._components("hdg")
    gm_h = _gauss_markov(_stream(seed, ins, 2, 1).standard_normal(n), g, model.gm_tau_hdg_s, dt)
    hdg = s * np.sin(w_schuler + phases_h[0]) + d * np.sin(w_daily + phases_h[1]) + gm_h
    hdg += w * unit_noise(_stream(seed, ins, 2, 2))
    return north, east, hdg


def _cumtrapz(y: Array, dt: float) -> Array:
    out = np.empty_like(y)
    out[0] = 0.0
    np.cumsum((y[1:] + y[:-1]) * (dt / 2.0), out=out[1:])
    return out


def _track(
    elapsed: Array, dt: float, lat0: float, lon0: float, speed_kn: float, course: Array
) -> tuple[Array, Array]:
    """Dead-reckon the true track on WGS-84: dφ = v_N/M dt, dλ = v_E/(N cos φ) dt."""
    v = speed_kn * KNOT_MS
    c = np.radians(course)
    v_north, v_east = v * np.cos(c), v * np.sin(c)
    lat = lat0 + np.degrees(_cumtrapz(v_north, dt) / meridian_radius(lat0))
    lat = lat0 + np.degrees(_cumtrapz(v_north / meridian_radius(lat), dt))  # second pass: M at φ(t)
    if np.any(np.abs(lat) > 89.0):
        raise ValueError("the track comes within 1° of a pole; shorten the voyage or change course")
    phi = np.radians(lat)
    lon = lon0 + np.degrees(_cumtrapz(v_east / (prime_vertical_radius(lat) * np.cos(phi)), dt))
    return lat, wrap_lon(lon)


def simulate(
    start: float,
    duration: float,
    rate: float = 1.0,
    *,
    seed: int = 0,
    models: Sequence[ErrorModel] = DEFAULT_MODELS,
    lat0: float = 58.0,  # mid-Skagerrak, bound WSW into the North Sea: open water for a day at 12 kn
    lon0: float = 9.5,
    speed_kn: float = 12.0,
    course_deg: float = 250.0,
    turn_deg: float = 0.0,
    turn_period_s: float = 6 * 3600.0,
    law: str | None = None,
    common: float = 0.0,
    faults: Sequence[Fault] = (),
) -> Voyage:
    """Simulate ``duration`` seconds from ``start`` (UTC epoch seconds) at ``rate`` epochs/s.

    The epochs are ``start + i/rate`` for ``i < floor(duration·rate)``.  The ship steers
    ``course_deg + turn_deg·sin(2π·elapsed/turn_period_s)`` (gentle weaving when
    ``turn_deg`` > 0).  ``law``, when given, reshapes every model (see ``ErrorModel.under``).
    ``common`` = ρ in [0, 1) mixes a common-mode error into every INS (module docstring);
    ``faults`` are added to the position errors.  With ρ = 0 and no faults the errors are
    exactly those of the same seed without these arguments.
    """
    if not (rate > 0.0 and math.isfinite(rate)):
        raise ValueError(f"rate must be > 0, got {rate}")
    if not (duration > 0.0 and math.isfinite(duration)):
        raise ValueError(f"duration must be > 0, got {duration}")
    if not models:
        raise ValueError("at least one error model is needed")
    if abs(lat0) >= 89.0:
        raise ValueError(f"lat0 must be within 89° of the equator, got {lat0}")
    if speed_kn < 0.0 or turn_period_s <= 0.0:
        raise ValueError("speed_kn must be >= 0 and turn_period_s > 0")
    if not 0.0 <= common < 1.0:
        raise ValueError(f"common must be in [0, 1), got {common}")
    if any(f.ins >= len(models) for f in faults):
        raise ValueError(f"a fault names an INS beyond the {len(models)} simulated")
    applied = tuple(m.under(law if law is not None else m.law) for m in models)

    n = max(1, math.floor(duration * rate + 1e-9))
    dt = 1.0 / rate
    elapsed = np.arange(n, dtype=np.float64) * dt
    t = start + elapsed
    course = course_deg + turn_deg * np.sin(2.0 * math.pi / turn_period_s * elapsed)
    true_lat, true_lon = _track(elapsed, dt, lat0, lon0, speed_kn, course)
    true_hdg = wrap_hdg(course)

    errs = [_errors(m, elapsed, dt, seed, j) for j, m in enumerate(applied)]
    if common > 0.0:
        # one draw for all INS (the same streams), scaled by each INS's own model
        shared = [_errors(m, elapsed, dt, seed, COMMON_STREAM) for m in applied]
        own, mode = math.sqrt(1.0 - common), math.sqrt(common)
        errs = [
            (own * n + mode * cn, own * e + mode * ce, own * h + mode * ch)
            for (n, e, h), (cn, ce, ch) in zip(errs, shared, strict=True)
        ]
    err_n = np.stack([e[0] for e in errs])
    err_e = np.stack([e[1] for e in errs])
    err_h = np.stack([e[2] for e in errs])
    for fault in faults:
        north, east = fault.offset(elapsed)
        err_n[fault.ins] += north
        err_e[fault.ins] += east
    rad_m, rad_n = meridian_radius(true_lat), prime_vertical_radius(true_lat)
    lat = true_lat + np.degrees(err_n / rad_m)
    lon = wrap_lon(true_lon + np.degrees(err_e / (rad_n * np.cos(np.radians(true_lat)))))
    hdg = wrap_hdg(true_hdg + err_h)

    arrays = (t, true_lat, true_lon, true_hdg, lat, lon, hdg, err_n, err_e, err_h)
    for a in arrays:
        a.flags.writeable = False
    return Voyage(
        *arrays,
        speed_kn=float(speed_kn),
        rate=float(rate),
        models=applied,
        common=float(common),
        faults=tuple(faults),
    )


# --- NMEA rendering ---------------------------------------------------------------------------


def _shift(t: Array, y: Array, skew: float, period: float | None = None) -> Array:
    """``y`` at ``t + skew`` by linear interpolation (extrapolating past the ends).

    ``period`` (360 for angles) unwraps before and wraps after.
    """
    if skew == 0.0 or t.shape[0] < 2:
        return y
    yu = np.unwrap(y, period=period) if period is not None else y
    tq = t + skew
    out = np.interp(tq, t, yu)
    lo, hi = tq < t[0], tq > t[-1]
    if lo.any():
        out[lo] = yu[0] + (tq[lo] - t[0]) * (yu[1] - yu[0]) / (t[1] - t[0])
    if hi.any():
        out[hi] = yu[-1] + (tq[hi] - t[-1]) * (yu[-1] - yu[-2]) / (t[-1] - t[-2])
    return out


def _coord(x: Array, deg_digits: int, pos: str, neg: str) -> list[str]:
    """'ddmm.mmmmmm,N' fields: rounded in integer micro-minutes so 59.9999996' carries into a degree."""
    q = np.rint(np.abs(x) * 60e6).astype(np.int64)
    deg, rest = np.divmod(q, 60_000_000)
    mins, frac = np.divmod(rest, 1_000_000)
    hemi = np.where((x < 0.0) & (q > 0), neg, pos)
    if deg_digits == 2:
        return [
            f"{d:02d}{m:02d}.{f:06d},{h}"
            for d, m, f, h in zip(deg.tolist(), mins.tolist(), frac.tolist(), hemi.tolist(), strict=True)
        ]
    return [
        f"{d:03d}{m:02d}.{f:06d},{h}"
        for d, m, f, h in zip(deg.tolist(), mins.tolist(), frac.tolist(), hemi.tolist(), strict=True)
    ]


def _angle(x: Array, decimals: int) -> list[str]:
    """Angles in [0, 360) with ``decimals``; rounding up to 360 wraps to 0."""
    scale = 10**decimals
    q = np.rint(np.mod(x, 360.0) * scale).astype(np.int64) % (360 * scale)
    whole, frac = np.divmod(q, scale)
    return [f"{w}.{f:0{decimals}d}" for w, f in zip(whole.tolist(), frac.tolist(), strict=True)]


def _check(sentences: Sequence[str], talker: str) -> None:
    """Refuse unknown sentences or talkers when the lines are asked for, not when first read."""
    if not sentences or any(s not in SENTENCES for s in sentences):
        raise ValueError(f"sentences must be some of {', '.join(SENTENCES)}; got {list(sentences)}")
    if len(talker) != 2 or not talker.isascii() or not talker.isalnum():
        raise ValueError(f"talker must be two letters or digits, got {talker!r}")


def _render(
    t: Array,
    lat: Array,
    lon: Array,
    hdg: Array,
    cog: Array,
    speed_kn: float,
    sentences: Sequence[str],
    talker: str,
    quality: int,
) -> Iterator[tuple[float, str]]:
    sog = f"{speed_kn:.1f}"
    for i0 in range(0, t.shape[0], _CHUNK):
        tt = t[i0 : i0 + _CHUNK]
        times = tt.tolist()
        tms = [hhmmss(x) for x in times]
        # the date of the rounded time, so 23:59:59.996 is 00:00:00.00 of the next day
        day = np.floor_divide(np.rint(tt * 100.0).astype(np.int64), 8_640_000)
        days = {int(k): int(k) * 86400.0 for k in np.unique(day)}
        need = set(sentences)
        if need & {"RMC", "GGA", "GLL"}:
            la = _coord(lat[i0 : i0 + _CHUNK], 2, "N", "S")
            lo = _coord(lon[i0 : i0 + _CHUNK], 3, "E", "W")
        if need & {"HDT", "THS"}:
            hd = _angle(hdg[i0 : i0 + _CHUNK], 3)
        columns: list[list[str]] = []
        for kind in sentences:
            if kind == "RMC":
                ddmm = {k: ddmmyy(v) for k, v in days.items()}
                dates = [ddmm[k] for k in day.tolist()]
                cg = _angle(cog[i0 : i0 + _CHUNK], 1)
                bodies = [
                    f"{talker}RMC,{tm},A,{a},{o},{sog},{c},{d},,,A"
                    for tm, a, o, c, d in zip(tms, la, lo, cg, dates, strict=True)
                ]
            elif kind == "GGA":
                bodies = [
                    f"{talker}GGA,{tm},{a},{o},{quality},08,1.0,0.0,M,0.0,M,,"
                    for tm, a, o in zip(tms, la, lo, strict=True)
                ]
            elif kind == "GLL":
                bodies = [f"{talker}GLL,{a},{o},{tm},A,A" for tm, a, o in zip(tms, la, lo, strict=True)]
            elif kind == "HDT":
                bodies = [f"{talker}HDT,{h},T" for h in hd]
            elif kind == "THS":
                bodies = [f"{talker}THS,{h},A" for h in hd]
            else:  # ZDA: hhmmss.ss,dd,mm,yyyy,zone hours,zone minutes
                dmy = {k: time.strftime("%d,%m,%Y", time.gmtime(v)) for k, v in days.items()}
                bodies = [f"{talker}ZDA,{tm},{dmy[k]},00,00" for tm, k in zip(tms, day.tolist(), strict=True)]
            columns.append([frame(b) for b in bodies])
        for row in zip(times, *columns, strict=True):
            tk = row[0]
            for line in row[1:]:
                yield tk, line


def nmea_lines(
    voyage: Voyage,
    ins: int,
    sentences: Sequence[str] = ("RMC", "GGA", "HDT"),
    talker: str = "IN",
    skew: float = 0.0,
) -> Iterator[tuple[float, str]]:
    """(time, line) for INS ``ins`` (0-based), epoch by epoch, sentences in the given order.

    Lines are CRLF-terminated and checksummed: RMC (with date), GGA (quality 1), HDT, and on
    request GLL, ZDA, THS; lat/lon with 6 decimals of minutes, headings with 3 decimals,
    times hhmmss.ss.  ``skew`` seconds shift the INS's epochs (their clocks are not aligned
    with each other): it reports its state at ``t + skew``, interpolated between simulated
    epochs, stamped ``t + skew``.  SOG/COG in RMC are the true track's.
    """
    if not 0 <= ins < voyage.n_ins:
        raise ValueError(f"ins must be in 0..{voyage.n_ins - 1}, got {ins}")
    _check(sentences, talker)
    t = voyage.t
    return _render(
        t + skew,
        _shift(t, voyage.lat[ins], skew),
        wrap_lon(_shift(t, voyage.lon[ins], skew, 360.0)),
        wrap_hdg(_shift(t, voyage.hdg[ins], skew, 360.0)),
        wrap_hdg(_shift(t, voyage.true_hdg, skew, 360.0)),
        voyage.speed_kn,
        sentences,
        talker,
        quality=1,
    )


def reference_lines(
    voyage: Voyage,
    sentences: Sequence[str] = ("RMC", "GGA", "HDT"),
    talker: str = "GP",
    skew: float = 0.0,
) -> Iterator[tuple[float, str]]:
    """The true track as NMEA: a reference GNSS (with a GNSS compass) for ``trinav report``."""
    _check(sentences, talker)
    t = voyage.t
    true_hdg = wrap_hdg(_shift(t, voyage.true_hdg, skew, 360.0))
    return _render(
        t + skew,
        _shift(t, voyage.true_lat, skew),
        wrap_lon(_shift(t, voyage.true_lon, skew, 360.0)),
        true_hdg,
        true_hdg,
        voyage.speed_kn,
        sentences,
        talker,
        quality=1,
    )


def all_lines(
    voyage: Voyage,
    sentences: Sequence[str] = ("RMC", "GGA", "HDT"),
    talker: str = "IN",
    skews: Sequence[float] | None = None,
) -> Iterator[tuple[float, int, str]]:
    """(time, ins, line) of every INS merged in time order (ties in INS order): a live feed."""
    skews = _skews(voyage, skews)

    def tagged(j: int) -> Iterator[tuple[float, int, str]]:
        for tk, line in nmea_lines(voyage, j, sentences, talker, skews[j]):
            yield tk, j, line

    return heapq.merge(*(tagged(j) for j in range(voyage.n_ins)), key=lambda item: (item[0], item[1]))


def _skews(voyage: Voyage, skews: Sequence[float] | None) -> tuple[float, ...]:
    if skews is None:
        return (0.0,) * voyage.n_ins
    if len(skews) != voyage.n_ins:
        raise ValueError(f"need one skew per INS ({voyage.n_ins}), got {len(skews)}")
    return tuple(float(s) for s in skews)


def _write(lines: Iterable[tuple[float, str]], path: Path) -> Path:
    with path.open("w", encoding="ascii", newline="") as fh:  # newline="": keep the CRLF as sent
        fh.writelines(line for _t, line in lines)
    return path


def write_logs(
    voyage: Voyage,
    directory: str | Path,
    *,
    sentences: Sequence[str] = ("RMC", "GGA", "HDT"),
    talker: str = "IN",
    skews: Sequence[float] | None = None,
    reference: bool = False,
    ins_logs: bool = True,
) -> list[Path]:
    """Write ``ins1.nmea`` … one raw NMEA log per INS (CRLF lines, as the INS sent them).

    With ``reference``, also ``reference.nmea`` (the true track, talker GP), listed last;
    ``ins_logs=False`` writes that one only (beside a ``write_tagged_log``).
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    skews = _skews(voyage, skews)
    paths = [
        _write(nmea_lines(voyage, j, sentences, talker, skews[j]), out / f"ins{j + 1}.nmea")
        for j in range(voyage.n_ins if ins_logs else 0)
    ]
    if reference:
        paths.append(_write(reference_lines(voyage), out / "reference.nmea"))
    return paths


def tagged_lines(
    voyage: Voyage,
    names: Sequence[str],
    sentences: Sequence[str] = ("RMC", "GGA", "HDT"),
    talker: str = "IN",
    skews: Sequence[float] | None = None,
) -> Iterator[tuple[float, str]]:
    """``all_lines`` as one combined log: each line behind an IEC 61162-450 TAG block whose
    ``s:`` is its INS's name (what a combined log's ``tag_source`` matches) and ``c:`` the
    UNIX second of its epoch."""
    from trinav.service.outputs import LINE_COUNT_MAX, tag_block  # the one TAG-block writer

    if len(names) != voyage.n_ins:
        raise ValueError(f"need one name per INS ({voyage.n_ins}), got {len(names)}")
    for k, (t, ins, line) in enumerate(all_lines(voyage, sentences, talker, skews)):
        yield t, tag_block(names[ins], t, k % LINE_COUNT_MAX + 1) + line


def write_tagged_log(
    voyage: Voyage,
    path: str | Path,
    names: Sequence[str],
    *,
    sentences: Sequence[str] = ("RMC", "GGA", "HDT"),
    talker: str = "IN",
    skews: Sequence[float] | None = None,
) -> Path:
    """Write the ``tagged_lines`` of every INS into one log (CRLF lines)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    return _write(tagged_lines(voyage, names, sentences, talker, skews), target)
