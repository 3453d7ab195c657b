"""``trinav report``: the seed's Table 1 and Figure 1 for the user's own logs.

The logs go through the pipeline exactly as in ``trinav analyze`` (the same reader, sampler
and estimator, the same data clock; the first tick samples the first reading); the reference
track, when given, is one more stream through the same NMEA 0183 reader, sampled at the same
ticks by a sampler of its own.  For Figure 1 the same readings are sampled a second time at
the readings' own period (the *trace*), so a day shows what the INS did between the ticks
(an 84.4 min Schuler oscillation sampled hourly would show as a false ~3.5 h wave).  What
this module adds is bookkeeping over the ticks and the seed's comparison of the estimates
with the true errors:

per period (a UTC day, or ``--window`` seconds), INS j and channel c, over the ticks where the
INS has a deviation u (and, with a reference, an error x = INS − reference):
    m_u = √(Σu² / (n − 1.45)),  m_x = √(Σx² / (n − 1.45))     (3,b); x in place of u for m_x
    k*  = m_x / m_u                                             Table 1, "Compar."
    E_u = n·Σu⁴/(Σu²)² − 3, E_x likewise                         (6), the project's normalisation
    "+" when k* ≤ k_c (the configured k): k·m_u does not understate the RMSE; else "−"
    "<" when E_u < E_x (to 0.1, the table's precision): the limiting error from deviations is
        understated; ">" overstated; "=" equal
    exceeded = share of ticks with status A whose |x| > L
A period with fewer than ``min_samples`` ticks (a trailing tick after midnight) is left out
of the table and the averages: its m and E are noise (one tick gives E = −2 exactly).
The last rows: the "weighted average", m̄ = √(Σ n_d·m_d² / Σ n_d), k̄* = m̄_x / m̄_u,
Ē = Σ n_d·E_d / Σ n_d; and the "equal-weight mean" of the periods, m̄ = √(Σ m_d² / D),
Ē = Σ E_d / D (the two agree when every period has the same n).
lat and lon are metres (north, east on the local plane, the estimator's radii), hdg degrees.
"""

from __future__ import annotations

import csv
import io
import itertools
import logging
import math
import time
from array import array
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from trinav.config import Config, InsConfig
from trinav.core.estimator import deviations
from trinav.core.geometry import DEG, radii
from trinav.core.pipeline import EpochResult, OfflineRun, Pipeline, TickResult, merged_blocks
from trinav.core.records import CHANNELS, InsFix, Reading, ReadingBlock, Sample
from trinav.core.sampler import Sampler
from trinav.drivers.base import RejectCounter, read_log_blocks
from trinav.tools.progress import Progress

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

log = logging.getLogger("trinav.tools.report.voyage")

Array = npt.NDArray[np.float64]
UNITS = {"lat": "m", "lon": "m", "hdg": "°"}
NAMES = {"lat": "latitude", "lon": "longitude", "hdg": "heading"}
AXES = {"lat": "north error, m", "lon": "east error, m", "hdg": "heading error, °"}
WHAT = {"lat": "north (latitude)", "lon": "east (longitude)", "hdg": "heading"}
PERIOD_PROBE = 256  # readings looked at to find the logs' own reading period
TRACE_MIN_INTERVAL = 10.0  # s: a day is 1500 pixels wide (58 s a pixel): finer logs are drawn every 10 s
WEIGHTED = "weighted average"
EQUAL = "equal-weight mean"
SUMMARY_ROWS = (WEIGHTED, EQUAL)
FORMATS = ("png", "svg")
DPI = 150
PNG_COLOURS = 48
LOG_AXIS_RATIO = 8.0  # L's 90th percentile over the median |error| beyond which the axis is log


# --- collecting the ticks ---------------------------------------------------------------------
@dataclass(slots=True)
class Trace:
    """The INS at the readings' own period, for Figure 1: arrays (n_ins, 3 channels, n)."""

    time: Array  # (n,)
    interval: float  # s between points
    deviation: Array  # INS − mean of the INS delivering at that time
    error: Array  # INS − reference (NaN without a reference)


@dataclass(slots=True)
class Ticks:
    """Everything the report needs, per tick: arrays of shape (n_ins, 3 channels, n_ticks)."""

    names: tuple[str, ...]
    tick: Array  # (T,)
    deviation: Array  # u: m, m, deg (NaN: no deviation at that tick)
    error: Array  # x = INS − reference (NaN: no reference, or INS or reference missing)
    rmse: Array  # m_y = k·m_u as emitted (NaN when the status is V)
    limiting: Array  # L as emitted (NaN when the status is V)
    has_reference: bool
    rejects: dict[str, int]
    trace: Trace | None = None
    readings: int = 0  # of the INS, accepted


class _Recorder:
    def __init__(self, n_ins: int, min_samples: int) -> None:
        self.n_ins = n_ins
        self.min_samples = min_samples
        self.tick: list[float] = []
        self.fix = array("d")  # per tick: n_ins·3 values lat, lon, heading (NaN: missing)
        self.dev: list[list[float]] = []  # per tick: n_ins·3 values
        self.rmse: list[list[float]] = []
        self.lim: list[list[float]] = []

    def add(self, result: TickResult) -> None:
        nan = math.nan
        dev: list[float] = []
        rmse: list[float] = []
        lim: list[float] = []
        for ix in result.indices:
            dev.extend(nan if v is None else v for v in ix.deviation)
            for channel in (ix.lat, ix.lon, ix.hdg):
                # the emitter's rule: numbers only with status A (heading also needs its own n)
                shown = ix.valid and (channel is not ix.hdg or channel.n >= self.min_samples)
                rmse.append(channel.rmse if shown and channel.rmse is not None else nan)
                lim.append(channel.limiting_error if shown and channel.limiting_error is not None else nan)
        self.tick.append(result.tick)
        self.fix.extend(_fix_values(result.sample.fixes))
        self.dev.append(dev)
        self.rmse.append(rmse)
        self.lim.append(lim)

    def arrays(self) -> tuple[Array, Array, Array, Array, Array]:
        shape = (len(self.tick), self.n_ins, 3)

        def cube(rows: list[list[float]] | array[float]) -> Array:
            if not len(rows):
                return np.empty((self.n_ins, 3, 0))
            return np.asarray(rows, dtype=np.float64).reshape(shape).transpose(1, 2, 0)

        tick = np.asarray(self.tick, dtype=np.float64)
        return tick, cube(self.fix), cube(self.dev), cube(self.rmse), cube(self.lim)


def _fix_values(fixes: Iterable[InsFix]) -> list[float]:
    nan = math.nan
    out: list[float] = []
    for f in fixes:
        out += (nan if f.lat is None else f.lat, nan if f.lon is None else f.lon,
                nan if f.heading is None else f.heading)  # fmt: skip
    return out


class _TraceRecorder:
    """The trace: the INS and the reference sampled at the readings' own period."""

    def __init__(self, n_ins: int, interval: float) -> None:
        self.n_ins = n_ins
        self.interval = interval
        self.time = array("d")
        self.fix = array("d")  # n_ins·3 per point
        self.dev = array("d")  # n_ins·3 per point
        self.ref_time = array("d")
        self.ref_fix = array("d")  # 3 per point

    def add(self, sample: Sample) -> None:
        ne, dh, _, _ = deviations(sample.fixes)  # the estimator's rule, at every point
        nan = math.nan
        self.time.append(sample.tick)
        self.fix.extend(_fix_values(sample.fixes))
        for pos, head in zip(ne, dh, strict=True):
            self.dev.extend((nan, nan) if pos is None else pos)
            self.dev.append(nan if head is None else head)

    def add_reference(self, sample: Sample) -> None:
        self.ref_time.append(sample.tick)
        self.ref_fix.extend(_fix_values(sample.fixes))

    def trace(self, has_reference: bool) -> Trace:
        n = len(self.time)
        t = np.asarray(self.time, dtype=np.float64)
        fix = np.asarray(self.fix, dtype=np.float64).reshape(n, self.n_ins, 3).transpose(1, 2, 0)
        dev = np.asarray(self.dev, dtype=np.float64).reshape(n, self.n_ins, 3).transpose(1, 2, 0)
        err = np.full_like(dev, np.nan)
        if has_reference and len(self.ref_time):
            ref_t = np.asarray(self.ref_time, dtype=np.float64)
            ref = np.asarray(self.ref_fix, dtype=np.float64).reshape(-1, 3).T
            err = errors(fix, _aligned(t, ref_t, ref))
        return Trace(t, self.interval, dev, err)


def _aligned(t: Array, ref_t: Array, ref: Array) -> Array:
    """The reference's values (3, len(ref_t)) at the times t (NaN where it has no sample)."""
    out = np.full((3, t.size), np.nan)
    at = np.clip(np.searchsorted(ref_t, t), 0, max(ref_t.size - 1, 0))
    hit = ref_t[at] == t
    out[:, hit] = ref[:, at[hit]]
    return out


_RADII = np.vectorize(radii, otypes=[np.float64, np.float64])


def errors(fix: Array, reference: Array) -> Array:
    """x = INS − reference: north, east metres at the reference's latitude (the estimator's
    WGS-84 radii), heading degrees wrapped to (−180, 180].  ``fix`` (n_ins, 3, T) and
    ``reference`` (3, T) hold lat, lon, heading in degrees, NaN where missing."""
    out = np.full(fix.shape, np.nan)
    if not fix.shape[-1]:
        return out
    ref_lat, ref_lon, ref_hdg = reference
    with np.errstate(invalid="ignore"):
        m, n = _RADII(np.nan_to_num(ref_lat))
    east_scale = n * np.cos(ref_lat * DEG) * DEG
    out[:, 0] = (fix[:, 0] - ref_lat) * m * DEG
    out[:, 1] = _wrap180(fix[:, 1] - ref_lon) * east_scale
    out[:, 2] = _wrap180(fix[:, 2] - ref_hdg)
    return out


def _wrap180(angle: Array) -> Array:
    """estimator.wrap180 over arrays: degrees to (−180, 180]."""
    return 180.0 - np.mod(180.0 - angle, 360.0)


def reading_period(readings: Sequence[Reading], fallback: float) -> float:
    """The logs' own period: the median spacing of one INS's successive position times."""
    times: dict[int, list[float]] = {}
    for r in readings:
        if r.lat is not None:
            own = times.setdefault(r.ins, [])
            if not own or r.time > own[-1]:
                own.append(r.time)
    steps = [b - a for own in times.values() for a, b in itertools.pairwise(own)]
    return float(np.median(steps)) if steps else fallback


def collect(
    config: Config,
    logs: Sequence[str],
    reference: str | None = None,
    default_date: str | None = None,
    progress: Progress | None = None,
    with_trace: bool = True,
) -> Ticks:
    """Run the pipeline over the logs (as ``analyze`` does) and record every tick, and, with
    ``with_trace``, the INS at the readings' own period for Figure 1.  The INS readings go
    through the pipeline and the trace's sampler; the reference through its own samplers,
    scheduled from the INS' first reading and clocked by the reference's own time."""
    from trinav.drivers.nmea0183 import read_log_blocks as read_nmea_blocks

    rejects = RejectCounter()
    pipeline = Pipeline(config)
    pipeline.select(())  # render nothing, fuse nothing: indices only
    max_age = config.sampling.max_age
    n_ins = len(config.ins)
    recorder = _Recorder(n_ins, config.sampling.min_samples)
    blocks: Iterator[ReadingBlock] = iter(
        merged_blocks(read_log_blocks(config.ins, logs, rejects, default_date))
    )
    head: list[ReadingBlock] = []  # the first PERIOD_PROBE readings, for the logs' own period
    while sum(len(b) for b in head) < PERIOD_PROBE and (block := next(blocks, None)) is not None:
        head.append(block)
    ins_blocks = itertools.chain(head, blocks)
    first = next((float(b.time[0]) for b in head if len(b)), None)
    runs: list[OfflineRun[TickResult | EpochResult]] = [OfflineRun(pipeline, max_age)]
    trace: _TraceRecorder | None = None
    trace_run: OfflineRun[Sample] | None = None
    fine = config.sampling
    if with_trace:
        probe = [r for b in head for r in b.take(slice(0, PERIOD_PROBE)).readings()][:PERIOD_PROBE]
        period = reading_period(probe, config.sampling.interval)
        interval = min(max(period, TRACE_MIN_INTERVAL), config.sampling.interval)
        # wait for the next reading across one reading period: sparse logs interpolate too
        fine = replace(config.sampling, interval=interval, max_age=max(config.sampling.max_age, 1.5 * period))
        trace = _TraceRecorder(n_ins, interval)
        trace_run = OfflineRun(Sampler(n_ins, fine), fine.max_age)
    readings = 0
    for block in ins_blocks:
        readings += len(block)
        if progress is not None:
            progress.update(readings + sum(rejects.counts.values()))
        for result in runs[0].feed(block):
            if isinstance(result, TickResult):
                recorder.add(result)
        if trace_run is not None and trace is not None:
            for sample in trace_run.feed(block):
                trace.add(sample)
    for result in runs[0].finish():
        if isinstance(result, TickResult):
            recorder.add(result)
    if trace_run is not None and trace is not None:
        for sample in trace_run.finish():
            trace.add(sample)
    ref_fix: dict[float, InsFix] = {}
    if reference is not None and first is not None:
        ref_entry = InsConfig(name="reference", driver="nmea0183", options={"port": reference})
        ref_run = OfflineRun(Sampler(1, config.sampling), max_age, start=first)
        ref_trace = OfflineRun(Sampler(1, fine), fine.max_age, start=first) if trace is not None else None
        for block in read_nmea_blocks([(0, ref_entry)], reference, RejectCounter(), default_date):
            for sample in ref_run.feed(block):
                ref_fix[sample.tick] = sample.fixes[0]
            if ref_trace is not None and trace is not None:
                for sample in ref_trace.feed(block):
                    trace.add_reference(sample)
        for sample in ref_run.finish():
            ref_fix[sample.tick] = sample.fixes[0]
        if ref_trace is not None and trace is not None:
            for sample in ref_trace.finish():
                trace.add_reference(sample)
    tick, fix, dev, rmse, lim = recorder.arrays()
    if reference is not None:
        ref = np.full((3, tick.size), np.nan)
        for i, t in enumerate(recorder.tick):
            f = ref_fix.get(t)
            if f is not None:
                ref[:, i] = _fix_values((f,))
        err = errors(fix, ref)
    else:
        err = np.full_like(dev, np.nan)
    return Ticks(
        names=tuple(e.name for e in config.ins),
        tick=tick,
        deviation=dev,
        error=err,
        rmse=rmse,
        limiting=lim,
        has_reference=reference is not None,
        rejects=rejects.snapshot(),
        trace=trace.trace(reference is not None) if trace is not None else None,
        readings=readings,
    )


# --- the table --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Row:
    """One cell group of Table 1: a period, an INS, a channel."""

    period: str  # "2024-03-01", "2024-03-01 06:00", "weighted average" or "equal-weight mean"
    start: float  # UTC seconds (NaN for the summary rows)
    ins: str
    channel: str
    n: int
    m_x: float  # NaN without a reference
    m_u: float
    k_star: float
    k_mark: str  # "+", "−" or ""
    e_x: float
    e_u: float
    e_mark: str  # "<", ">", "=" or ""
    checked: int  # ticks with a limiting error and an error
    exceeded: float  # share of them with |x| > L (NaN when none)


@dataclass(frozen=True, slots=True)
class Dropped:
    """A period left out of the table: fewer ticks than ``min_samples``."""

    period: str
    ins: str
    channel: str
    n: int


def rms(values: Array, dof_correction: float) -> float:
    """(3,b): √(Σv² / (n − 1.45))."""
    n = values.size
    return (
        math.sqrt(float(np.sum(values * values)) / (n - dof_correction)) if n > dof_correction else math.nan
    )


def kurtosis(values: Array) -> float:
    """(6): n·Σv⁴/(Σv²)² − 3 (moments about zero, as the estimator)."""
    s2 = float(np.sum(values * values))
    return values.size * float(np.sum(values**4)) / (s2 * s2) - 3.0 if s2 > 0 else math.nan


def k_mark(k_star: float, k: float) -> str:
    if not math.isfinite(k_star):
        return ""
    return "+" if k_star <= k else "−"


def e_mark(e_u: float, e_x: float) -> str:
    if not (math.isfinite(e_u) and math.isfinite(e_x)):
        return ""
    a, b = round(e_u, 1), round(e_x, 1)
    return "=" if a == b else ("<" if a < b else ">")


def period_label(start: float, window: float) -> str:
    fmt = "%Y-%m-%d" if window % 86400 == 0 else "%Y-%m-%d %H:%M"
    return time.strftime(fmt, time.gmtime(start))


def table(
    ticks: Ticks, config: Config, window: float = 86400.0, dropped: list[Dropped] | None = None
) -> list[Row]:
    """Rows per period, INS and channel, then the two summary rows per INS and channel.

    A period with fewer than ``min_samples`` ticks is not a row and enters no average; it is
    appended to ``dropped`` when that is given."""
    dof = config.estimator.dof_correction
    minimum = config.sampling.min_samples
    periods = np.floor(ticks.tick / window) * window
    rows: list[Row] = []
    for j, name in enumerate(ticks.names):
        for c, channel in enumerate(CHANNELS):
            k = float(getattr(config.estimator, f"k_{channel}"))
            per: list[Row] = []
            for start in np.unique(periods):
                sel = periods == start
                u = ticks.deviation[j, c, sel]
                x = ticks.error[j, c, sel]
                both = np.isfinite(u) & (np.isfinite(x) if ticks.has_reference else True)
                u, x = u[both], x[both]
                label = period_label(float(start), window)
                if u.size < minimum:
                    if dropped is not None:
                        dropped.append(Dropped(label, name, channel, int(u.size)))
                    continue
                m_u = rms(u, dof)
                m_x = rms(x, dof) if ticks.has_reference else math.nan
                e_u = kurtosis(u)
                e_x = kurtosis(x) if ticks.has_reference else math.nan
                lim = ticks.limiting[j, c, sel]
                xe = ticks.error[j, c, sel]
                ok = np.isfinite(lim) & np.isfinite(xe)
                checked = int(ok.sum())
                exceeded = float(np.mean(np.abs(xe[ok]) > lim[ok])) if checked else math.nan
                k_star = m_x / m_u if m_u > 0 else math.nan
                per.append(
                    Row(label, float(start), name, channel, int(u.size), m_x, m_u, k_star,
                        k_mark(k_star, k), e_x, e_u, e_mark(e_u, e_x), checked, exceeded)
                )  # fmt: skip
            if per:
                rows.extend(per)
                rows.append(weighted(per, k))
                rows.append(equal_weight(per, k))
    return rows


def _summary(rows: Sequence[Row], k: float, label: str, weight: str) -> Row:
    """Quadratic means of the RMSEs and means of E over the periods, each period weighted by
    its n (``weight="n"``) or alike (``weight="equal"``)."""

    def mean(attr: str, power: int) -> float:
        """(Σ w·v^power / Σ w)^(1/power) over the rows where the value is known."""
        pairs = [(r.n if weight == "n" else 1, getattr(r, attr)) for r in rows]
        pairs = [(w, v) for w, v in pairs if w > 0 and math.isfinite(v)]
        total = sum(w for w, _ in pairs)
        if not total:
            return math.nan
        value = sum(w * v**power for w, v in pairs) / total
        return math.sqrt(value) if power == 2 else value

    m_x, m_u = mean("m_x", 2), mean("m_u", 2)
    e_x, e_u = mean("e_x", 1), mean("e_u", 1)
    checked = sum(r.checked for r in rows)
    if weight == "n":  # every checked tick alike
        hits = sum(r.exceeded * r.checked for r in rows if r.checked)
        exceeded = hits / checked if checked else math.nan
    else:
        exceeded = mean("exceeded", 1)
    k_star = m_x / m_u if m_u > 0 else math.nan
    return Row(label, math.nan, rows[0].ins, rows[0].channel, sum(r.n for r in rows), m_x, m_u,
               k_star, k_mark(k_star, k), e_x, e_u, e_mark(e_u, e_x), checked, exceeded)  # fmt: skip


def weighted(rows: Sequence[Row], k: float) -> Row:
    """The table's "weighted average" row: m̄ = √(Σ n_d·m_d² / Σ n_d), Ē = Σ n_d·E_d / Σ n_d."""
    return _summary(rows, k, WEIGHTED, "n")


def equal_weight(rows: Sequence[Row], k: float) -> Row:
    """Every period alike: m̄ = √(Σ m_d² / D), Ē = Σ E_d / D (the exceeded shares averaged)."""
    return _summary(rows, k, EQUAL, "equal")


def summaries_differ(a: Row, b: Row, decimals: int) -> bool:
    """Whether the two summary rows print differently (m to ``decimals``, k* and E to 0.01, 0.1)."""
    pairs = ((a.m_x, b.m_x, decimals), (a.m_u, b.m_u, decimals), (a.k_star, b.k_star, 2),
             (a.e_x, b.e_x, 1), (a.e_u, b.e_u, 1))  # fmt: skip
    return any(_num(x, d) != _num(y, d) for x, y, d in pairs)


# --- output -----------------------------------------------------------------------------------
def _num(v: float, decimals: int) -> str:
    if not math.isfinite(v):
        return ""
    text = f"{v:.{decimals}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text  # no "-0.0"


def decimals(channel: str) -> int:
    return 3 if channel == "hdg" else 2


CSV_FIELDS = (
    "period",
    "ins",
    "channel",
    "n",
    "m_x",
    "m_u",
    "k_star",
    "k_mark",
    "e_x",
    "e_u",
    "e_mark",
    "checked",
    "exceeded",
)


def write_csv(rows: Sequence[Row], path: Path) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_FIELDS)
        for r in rows:
            w.writerow(
                [
                    r.period,
                    r.ins,
                    r.channel,
                    r.n,
                    _num(r.m_x, 6),
                    _num(r.m_u, 6),
                    _num(r.k_star, 6),
                    r.k_mark,
                    _num(r.e_x, 6),
                    _num(r.e_u, 6),
                    r.e_mark,
                    r.checked,
                    _num(r.exceeded, 6),
                ]
            )


# --- the figures ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Figures:
    """The files of one INS and channel: the whole voyage, the indices, one Figure 1 a day."""

    voyage: str
    indices: str
    days: tuple[tuple[str, str], ...]  # (YYYY-MM-DD, file)


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)


def day_starts(ticks: Ticks) -> list[float]:
    """The UTC days (their midnights) that hold ticks."""
    return [float(d) for d in np.unique(np.floor(ticks.tick / 86400.0) * 86400.0)]


def day_label(start: float) -> str:
    return time.strftime("%Y-%m-%d", time.gmtime(start))


def _dates(t: Array) -> npt.NDArray[np.datetime64]:
    return (t * 1000.0).astype("datetime64[ms]")


def figures(
    ticks: Ticks,
    config: Config,
    out: Path,
    fmt: str = "png",
    days: Sequence[str] | None = None,
) -> dict[tuple[str, str], Figures]:
    """Per INS and channel: Figure 1 of each day (``days``: YYYY-MM-DD; None: every day) and
    of the whole voyage (errors solid, deviations dashed, at the readings' own period when
    the trace is there), and the indices (the RMSE estimate, L and |error| over time)."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display, no GUI toolkit
    import matplotlib.pyplot as plt

    made: dict[tuple[str, str], Figures] = {}
    if ticks.tick.size == 0:
        return made
    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "svg.hashsalt": "trinav"})
    trace = ticks.trace
    if trace is not None and trace.time.size:
        t_fig, dev_fig, err_fig = trace.time, trace.deviation, trace.error
        rate = f"every {trace.interval:g} s (the readings' own period)"
    else:
        t_fig, dev_fig, err_fig = ticks.tick, ticks.deviation, ticks.error
        rate = f"at the ticks, every {config.sampling.interval:g} s"
    chosen = [d for d in day_starts(ticks) if days is None or day_label(d) in days]
    probability = config.estimator.probability
    min_samples = config.sampling.min_samples
    for j, name in enumerate(ticks.names):
        for c, channel in enumerate(CHANNELS):
            unit = UNITS[channel]
            stem = f"{_slug(name)}_{channel}"

            fig, ax = plt.subplots(figsize=(10, 4.0))
            error = err_fig[j, c] if ticks.has_reference else None
            _figure1(ax, _dates(t_fig), error, dev_fig[j, c], channel)
            _utc_axis(ax)
            ax.set_xlabel(f"UTC; a point {rate}")
            ax.set_title(
                f"{name}, {WHAT[channel]}: errors (solid), deviations (dashed), {unit}; "
                f"{day_label(float(t_fig[0]))} to {day_label(float(t_fig[-1]))}"
            )
            voyage = _save(fig, out, f"figure1_{stem}", fmt)

            day_files: list[tuple[str, str]] = []
            for start in chosen:
                sel = (t_fig >= start) & (t_fig < start + 86400.0)
                if not sel.any():
                    continue
                fig, ax = plt.subplots(figsize=(10, 4.0))
                error = err_fig[j, c, sel] if ticks.has_reference else None
                _figure1(ax, (t_fig[sel] - start) / 3600.0, error, dev_fig[j, c, sel], channel)
                ax.set_xlim(0.0, 24.0)
                ax.set_xticks(np.arange(0.0, 24.1, 3.0))
                ax.set_xlabel(f"hours of {day_label(start)}, UTC; a point {rate}")
                ax.set_title(
                    f"{name}, {WHAT[channel]}: errors (solid), deviations (dashed), {unit}; "
                    f"{day_label(start)} (UTC)"
                )
                day = day_label(start)
                day_files.append((day, _save(fig, out, f"figure1_{stem}_{day}", fmt)))

            fig, ax = plt.subplots(figsize=(10, 4.0))
            x = _dates(ticks.tick)
            valid = np.flatnonzero(np.isfinite(ticks.limiting[j, c]))
            warm_end = ticks.tick[valid[0]] if valid.size else ticks.tick[-1]
            if warm_end > ticks.tick[0]:
                ax.axvspan(x[0], _dates(np.array([warm_end]))[0], color="0.85", lw=0,
                           label=f"warm-up: n < min_samples = {min_samples}")  # fmt: skip
            if ticks.has_reference:
                ax.plot(x, np.abs(ticks.error[j, c]), "o", ms=2.6, color="black", alpha=0.75,
                        label="|error| at the ticks")  # fmt: skip
            ax.plot(x, ticks.rmse[j, c], "-", lw=1.4, color="tab:blue", label="RMSE estimate m = k·m_u")
            ax.plot(x, ticks.limiting[j, c], "-", lw=1.6, color="tab:red",
                    label=f"limiting error L (P = {probability:g})")  # fmt: skip
            _utc_axis(ax)
            ax.set_xlabel("UTC")
            ax.set_ylabel(f"|{AXES[channel]}".replace(", ", "|, ", 1))
            scale = ""
            if _wide_range(np.abs(ticks.error[j, c]), ticks.rmse[j, c], ticks.limiting[j, c]):
                ax.set_yscale("log")  # L far above the errors: a linear axis would flatten them
                scale = " (log scale)"
            else:
                ax.set_ylim(bottom=0.0)
            ax.set_title(
                f"{name}, {WHAT[channel]}: RMSE estimate and limiting error against |error|, {unit}{scale}"
            )
            _legend(ax)
            indices = _save(fig, out, f"indices_{stem}", fmt)
            made[(name, channel)] = Figures(voyage, indices, tuple(day_files))
    return made


def _figure1(
    ax: Axes, x: npt.NDArray[np.generic], error: Array | None, deviation: Array, channel: str
) -> None:
    """The seed's Figure 1 on ``ax``: the error solid, the deviation dashed."""
    if error is not None:
        ax.plot(x, error, "-", lw=1.0, color="black", label="error x = INS − reference")
    ax.plot(x, deviation, "--", lw=1.0, color="tab:blue", label="deviation u = INS − mean of the INS")
    ax.axhline(0.0, color="grey", lw=0.6)
    ax.set_ylabel(AXES[channel])
    _legend(ax)


def _utc_axis(ax: Axes) -> None:
    """Dates, or hours within a day, as the span needs (matplotlib's concise formatter)."""
    import matplotlib.dates as mdates

    locator = mdates.AutoDateLocator(minticks=5, maxticks=12)  # type: ignore[no-untyped-call]  # matplotlib.dates has no annotations
    ax.xaxis.set_major_locator(locator)
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(locator, show_offset=False))  # type: ignore[no-untyped-call]  # matplotlib.dates has no annotations


def _legend(ax: Axes) -> None:
    """Below the axes, in one row: it never hides a curve."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=4, fontsize="small", frameon=False)


def _wide_range(error: Array, rmse: Array, limiting: Array) -> bool:
    """Whether L runs so far above the errors and m that only a log axis shows them all."""
    small = np.concatenate([v[np.isfinite(v) & (v > 0)] for v in (error, rmse)])
    large = limiting[np.isfinite(limiting) & (limiting > 0)]
    if not (small.size and large.size):
        return False
    return bool(np.percentile(large, 90) > LOG_AXIS_RATIO * np.median(small))


def _save(fig: Figure, out: Path, stem: str, fmt: str) -> str:
    import matplotlib.pyplot as plt

    name = f"{stem}.{fmt}"
    fig.tight_layout()
    if fmt == "png":
        from PIL import Image  # matplotlib's own dependency

        raw = io.BytesIO()
        fig.savefig(raw, format="png", dpi=DPI)
        raw.seek(0)
        # a palette of a few dozen colours: a third of the bytes, the same picture
        with Image.open(raw) as image:
            image.convert("RGB").quantize(PNG_COLOURS, method=Image.Quantize.MEDIANCUT).save(
                out / name, "PNG", optimize=True, dpi=(DPI, DPI)
            )
    else:
        fig.savefig(out / name, format="svg", metadata={"Date": None})  # no timestamp: same logs, same bytes
    plt.close(fig)
    return name


# --- the page ---------------------------------------------------------------------------------
def exceeded_expectation(config: Config) -> str:
    """What the *exceeded* column should read, from how L is built (one paragraph)."""
    p = config.estimator.probability
    return (
        f"*exceeded* is the share of the ticks with status A whose |error| exceeded the limiting error L. "
        f"It should be about 1 − P = {1 - p:.2f} or a little less: L = K_P1E(P, E_h)·T(P, ν)·m_y holds P "
        "of the errors on average when m_y is right (T widens it for m_y being estimated from ν effective "
        "samples, docs/method.md), and E_h, the largest kurtosis over the kurtosis horizon, can widen it "
        "more. On simulated voyages (docs/validation.md, “Calibrated limiting error”, no common "
        "mode) L covered 0.965–0.983 of the true errors on white errors, 0.959–0.979 on Student-t, "
        "0.992–0.995 on Gauss–Markov and 0.999–1.000 on uniform errors: an exceeded share of 0.02–0.04, "
        "under 0.01 on slowly varying or bounded errors; on errors dominated by a Schuler oscillation "
        '0.940–0.982 with `method = "paper"` and 0.893–0.926 with `"grubbs"`. A share well above 1 − P '
        "means L understates: m_y is too small, e.g. for an error common to the INS, which their "
        "deviations do not show."
    )


def weighting_note(config: Config) -> str:
    return (
        f"The “{WEIGHTED}” row weights each period by its n: m̄ = √(Σ n_d·m_d² / Σ n_d), "
        f"Ē = Σ n_d·E_d / Σ n_d, exceeded over all checked ticks; k̄* = m̄_x / m̄_u. The “{EQUAL}” row "
        "weights the periods alike, m̄ = √(Σ m_d² / D), Ē = Σ E_d / D, as a quadratic mean of the printed "
        "days would; it is shown only where it prints differently (periods of unequal n). Neither "
        "reproduces the paper's printed row from its printed days (equal weights give lat .120/.092 "
        "against its .124/.096)."
    )


def dropped_note(dropped: Sequence[Dropped], config: Config) -> str:
    if not dropped:
        return ""
    short = sorted({(d.period, d.n) for d in dropped})
    listed = ", ".join(f"{p} (n = {n})" for p, n in short)
    return (
        f"Left out of the table and the averages (fewer than min_samples = {config.sampling.min_samples} "
        f"ticks): {listed}."
    )


def header_lines(ticks: Ticks, config: Config, logs: Sequence[str], reference: str | None) -> list[str]:
    """The facts of the run, one a line (without list markers)."""
    est = config.estimator
    lines = [f"configuration: `{config.path}`; logs: {', '.join(f'`{p}`' for p in logs)}"]
    lines.append(f"reference track: `{reference}`" if reference else "no reference track: deviations only")
    first = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(float(ticks.tick[0])))
    last = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(float(ticks.tick[-1])))
    lines.append(
        f"ticks: {ticks.tick.size} from {first} to {last} UTC, every {config.sampling.interval:g} s; "
        f"window {config.sampling.window:g} s; status A from n ≥ min_samples = {config.sampling.min_samples}"
    )
    if ticks.trace is not None and ticks.trace.time.size:
        lines.append(f"Figure 1 drawn every {ticks.trace.interval:g} s (the readings' own period)")
    lines.append(
        f"k = {est.k_lat:g} (lat), {est.k_lon:g} (lon), {est.k_hdg:g} (hdg); P = {est.probability:g}; "
        f"n − {est.dof_correction:g} degrees of freedom; method {est.method}"
    )
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(ticks.rejects.items())) or "none"
    lines.append(f"lines rejected or ignored: {rejected}")
    return lines


COLUMNS = (
    "Columns as in the seed's Table 1: m_x RMSE of the error (INS − reference), m_u RMSE of the "
    "deviation (INS − mean of the INS), k* = m_x/m_u with “+” when k* ≤ k (k·m_u does not understate "
    "the RMSE) and “−” otherwise; E_x, E_u excess kurtosis of errors and deviations with “<” when "
    "E_u < E_x (the limiting error from deviations is understated), “>” overstated, “=” equal to 0.1. "
    "lat is the north error, lon the east error (metres on the local plane), hdg the heading error (°)."
)


def section_rows(rows: Sequence[Row], name: str, channel: str) -> list[Row]:
    """One INS and channel's rows, the equal-weight row only where it prints differently."""
    mine = [r for r in rows if r.ins == name and r.channel == channel]
    avg = {r.period: r for r in mine if r.period in SUMMARY_ROWS}
    both = WEIGHTED in avg and EQUAL in avg
    if both and not summaries_differ(avg[WEIGHTED], avg[EQUAL], decimals(channel)):
        mine = [r for r in mine if r.period != EQUAL]
    return mine


def cells(r: Row, channel: str) -> list[str]:
    d = decimals(channel)
    exceeded = f"{r.exceeded:.3f} of {r.checked}" if math.isfinite(r.exceeded) else ""
    return [r.period, str(r.n), _num(r.m_x, d), _num(r.m_u, d), _num(r.k_star, 2), r.k_mark,
            _num(r.e_x, 1), _num(r.e_u, 1), r.e_mark, exceeded]  # fmt: skip


def column_heads(channel: str) -> list[str]:
    unit = UNITS[channel]
    return ["period", "n", f"m_x, {unit}", f"m_u, {unit}", "k*", "±", "E_x", "E_u", "cmp", "exceeded"]


def markdown(
    rows: Sequence[Row],
    ticks: Ticks,
    config: Config,
    logs: Sequence[str],
    reference: str | None,
    made: dict[tuple[str, str], Figures],
    dropped: Sequence[Dropped] = (),
) -> str:
    lines = ["# trinav report", ""]
    lines += [f"- {line}" for line in header_lines(ticks, config, logs, reference)]
    lines += ["", COLUMNS, "", exceeded_expectation(config), "", weighting_note(config), ""]
    note = dropped_note(dropped, config)
    if note:
        lines += [note, ""]
    lines += ["The same report with the figures embedded: [report.html](report.html).", ""]
    for name in ticks.names:
        for channel in CHANNELS:
            lines.append(f"## {name}, {NAMES[channel]}")
            lines.append("")
            lines.append("| " + " | ".join(column_heads(channel)) + " |")
            lines.append("|---|---:|---:|---:|---:|:-:|---:|---:|:-:|---:|")
            for r in section_rows(rows, name, channel):
                row = cells(r, channel)
                if r.period in SUMMARY_ROWS:
                    row[0] = f"**{row[0]}**"
                lines.append("| " + " | ".join(row) + " |")
            lines.append("")
            fig = made.get((name, channel))
            if fig is not None:
                lines.append(f"![{name} {channel}: Figure 1, the voyage]({fig.voyage})")
                lines.append(f"![{name} {channel}: RMSE estimate and limiting error]({fig.indices})")
                lines.append("")
                if fig.days:
                    lines.append(
                        "Figure 1 by day: " + ", ".join(f"[{day}]({file})" for day, file in fig.days) + "."
                    )
                    lines.append("")
    lines.append("Machine-readable: [table.csv](table.csv).")
    return "\n".join(lines) + "\n"
