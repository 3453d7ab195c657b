"""``trinav report``: the seed's Table 1 and Figure 1 for the user's own logs.

The logs go through the pipeline exactly as in ``trinav analyze`` (the same reader, sampler
and estimator, the same data clock); the reference track, when given, is one more stream
through the same NMEA 0183 reader, sampled at the same ticks by a sampler of its own.  What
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
    exceeded = share of ticks with status A whose |x| > L (should be about 1 − P)
and the last row, as the seed's "weighted average": m̄ = √(Σ n_d·m_d² / Σ n_d) (the seed's
row is this quadratic mean of its days), k̄* = m̄_x / m̄_u, Ē = Σ n_d·E_d / Σ n_d.
lat and lon are metres (north, east on the local plane, the estimator's radii), hdg degrees.
"""

from __future__ import annotations

import argparse
import csv
import heapq
import logging
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from trinav.clock import DataClock
from trinav.config import Config, InsConfig, load
from trinav.drivers.base import RejectCounter, read_logs
from trinav.errors import ConfigError
from trinav.estimator import DEG, radii, wrap180
from trinav.pipeline import Pipeline, TickResult, merged
from trinav.progress import Progress, count_lines
from trinav.records import CHANNELS, InsFix, Reading
from trinav.sampler import Sampler

log = logging.getLogger("trinav.report")

Array = npt.NDArray[np.float64]
UNITS = {"lat": "m", "lon": "m", "hdg": "°"}
NAMES = {"lat": "latitude", "lon": "longitude", "hdg": "heading"}
PROGRESS_EVERY = 4096  # readings between progress updates


# --- collecting the ticks ---------------------------------------------------------------------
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


class _Recorder:
    def __init__(self, n_ins: int, min_samples: int) -> None:
        self.n_ins = n_ins
        self.min_samples = min_samples
        self.tick: list[float] = []
        self.fix: list[tuple[InsFix, ...]] = []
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
        self.fix.append(result.sample.fixes)
        self.dev.append(dev)
        self.rmse.append(rmse)
        self.lim.append(lim)

    def arrays(self) -> tuple[Array, Array, Array, Array]:
        shape = (len(self.tick), self.n_ins, 3)

        def cube(rows: list[list[float]]) -> Array:
            if not rows:
                return np.empty((self.n_ins, 3, 0))
            return np.asarray(rows, dtype=np.float64).reshape(shape).transpose(1, 2, 0)

        return np.asarray(self.tick, dtype=np.float64), cube(self.dev), cube(self.rmse), cube(self.lim)


def errors(fixes: Sequence[tuple[InsFix, ...]], reference: Sequence[InsFix | None], n_ins: int) -> Array:
    """x = INS − reference at each tick: north, east metres at the reference's latitude, heading
    degrees wrapped to (−180, 180]."""
    out = np.full((n_ins, 3, len(fixes)), np.nan)
    for i, (row, ref) in enumerate(zip(fixes, reference, strict=True)):
        if ref is None:
            continue
        if ref.lat is not None and ref.lon is not None:
            m, n = radii(ref.lat)
            east_scale = n * math.cos(ref.lat * DEG) * DEG
            for j, fix in enumerate(row):
                if fix.lat is not None and fix.lon is not None:
                    out[j, 0, i] = (fix.lat - ref.lat) * m * DEG
                    out[j, 1, i] = wrap180(fix.lon - ref.lon) * east_scale
        if ref.heading is not None:
            for j, fix in enumerate(row):
                if fix.heading is not None:
                    out[j, 2, i] = wrap180(fix.heading - ref.heading)
    return out


def _tagged(stream: Iterable[Reading], tag: int) -> Iterator[tuple[float, int, Reading]]:
    for r in stream:
        yield r.time, tag, r


def collect(
    config: Config,
    logs: Sequence[str],
    reference: str | None = None,
    default_date: str | None = None,
    progress: Progress | None = None,
) -> Ticks:
    """Run the pipeline over the logs (as ``analyze`` does) and record every tick."""
    from trinav.drivers.nmea0183 import read_logs as read_nmea_log

    rejects = RejectCounter()
    pipeline = Pipeline(config)
    if hasattr(pipeline, "select"):  # (issue 6's pipeline) render nothing, fuse nothing: indices only
        pipeline.select(())
    clock = DataClock()  # the INS data's clock, exactly as in analyze
    recorder = _Recorder(len(config.ins), config.sampling.min_samples)
    ins_stream: Iterable[Reading] = merged(read_logs(config.ins, logs, rejects, default_date))
    ref_sampler: Sampler | None = None
    ref_fix: dict[float, InsFix] = {}
    if reference is not None:
        ref_sampler = Sampler(1, config.sampling)
        ref_entry = InsConfig(name="reference", driver="nmea0183", options={"port": reference})
        ref_rejects = RejectCounter()
        ref_stream = read_nmea_log([(0, ref_entry)], reference, ref_rejects, default_date)
        events: Iterable[tuple[float, int, Reading]] = heapq.merge(
            _tagged(ins_stream, 0), _tagged(ref_stream, 1), key=lambda e: e[0]
        )
    else:
        events = _tagged(ins_stream, 0)
    ref_latest: float | None = None
    started = False
    for count, (_, is_ref, reading) in enumerate(events, start=1):
        if progress is not None and count % PROGRESS_EVERY == 0:
            progress.update(count + sum(rejects.counts.values()))
        if is_ref:
            ref_latest = reading.time if ref_latest is None else max(ref_latest, reading.time)
            assert ref_sampler is not None
            ref_sampler.add(reading)
            if started:  # clocked by the reference's own time, as the pipeline by the INS'
                for sample in ref_sampler.due(reading.time):
                    ref_fix[sample.tick] = sample.fixes[0]
        else:
            clock.observe(reading)
            pipeline.add(reading)
            if not started:
                pipeline.sampler.start(reading.time)
                if ref_sampler is not None:
                    ref_sampler.start(reading.time)  # the same tick schedule
                started = True
            for result in pipeline.advance(clock.now()):
                if isinstance(result, TickResult):
                    recorder.add(result)
    if clock.latest is not None:  # the end of the data resolves the ticks still waiting
        for result in pipeline.advance(clock.latest + config.sampling.max_age):
            if isinstance(result, TickResult):
                recorder.add(result)
    if ref_sampler is not None and ref_latest is not None and started:
        for sample in ref_sampler.due(ref_latest + config.sampling.max_age):
            ref_fix[sample.tick] = sample.fixes[0]
    tick, dev, rmse, lim = recorder.arrays()
    n_ins = len(config.ins)
    if reference is not None:
        err = errors(recorder.fix, [ref_fix.get(t) for t in recorder.tick], n_ins)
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
    )


# --- the table --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Row:
    """One cell group of Table 1: a period, an INS, a channel."""

    period: str  # "2024-03-01", "2024-03-01 06:00", or "weighted average"
    start: float  # UTC seconds (NaN for the average row)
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


def table(ticks: Ticks, config: Config, window: float = 86400.0) -> list[Row]:
    """Rows per period, INS and channel, then one weighted-average row per INS and channel."""
    dof = config.estimator.dof_correction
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
                    Row(
                        period_label(float(start), window),
                        float(start),
                        name,
                        channel,
                        int(u.size),
                        m_x,
                        m_u,
                        k_star,
                        k_mark(k_star, k),
                        e_x,
                        e_u,
                        e_mark(e_u, e_x),
                        checked,
                        exceeded,
                    )
                )
            rows.extend(per)
            rows.append(weighted(per, k))
    return rows


def weighted(rows: Sequence[Row], k: float) -> Row:
    """The table's last row: quadratic means of the RMSEs and means of E, weighted by n."""

    def weighted_mean(attr: str, power: int) -> float:
        """Σ n·v^power / Σ n over the rows where the value is known."""
        pairs = [(r.n, getattr(r, attr)) for r in rows if r.n > 0 and math.isfinite(getattr(r, attr))]
        total = sum(n for n, _ in pairs)
        return sum(n * v**power for n, v in pairs) / total if total else math.nan

    def mean_sq(attr: str) -> float:
        return math.sqrt(weighted_mean(attr, 2))

    def mean(attr: str) -> float:
        return weighted_mean(attr, 1)

    m_x, m_u = mean_sq("m_x"), mean_sq("m_u")
    e_x, e_u = mean("e_x"), mean("e_u")
    checked = sum(r.checked for r in rows)
    hits = sum(r.exceeded * r.checked for r in rows if r.checked)
    k_star = m_x / m_u if m_u > 0 else math.nan
    first = rows[0] if rows else None
    return Row(
        "weighted average",
        math.nan,
        first.ins if first else "",
        first.channel if first else "",
        sum(r.n for r in rows),
        m_x,
        m_u,
        k_star,
        k_mark(k_star, k),
        e_x,
        e_u,
        e_mark(e_u, e_x),
        checked,
        hits / checked if checked else math.nan,
    )


# --- output -----------------------------------------------------------------------------------
def _num(v: float, decimals: int) -> str:
    return f"{v:.{decimals}f}" if math.isfinite(v) else ""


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


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)


def figures(ticks: Ticks, out: Path) -> dict[tuple[str, str], list[str]]:
    """Per INS and channel: Figure 1 (error solid, deviation dashed) and the RMSE estimate
    and limiting error over time.  Returns the file names per (INS, channel)."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display, no GUI toolkit
    import matplotlib.pyplot as plt

    made: dict[tuple[str, str], list[str]] = {}
    if ticks.tick.size == 0:
        return made
    hours = (ticks.tick - ticks.tick[0]) / 3600.0
    origin = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(float(ticks.tick[0])))
    for j, name in enumerate(ticks.names):
        for c, channel in enumerate(CHANNELS):
            unit = UNITS[channel]
            files: list[str] = []
            fig, ax = plt.subplots(figsize=(10, 3.6))
            if ticks.has_reference:
                ax.plot(
                    hours, ticks.error[j, c], "-", lw=0.9, color="black", label="error x = INS − reference"
                )
            ax.plot(
                hours, ticks.deviation[j, c], "--", lw=0.9, color="tab:blue", label="deviation u = INS − mean"
            )
            ax.axhline(0.0, color="grey", lw=0.5)
            ax.set_xlabel(f"hours since {origin}")
            ax.set_ylabel(f"{NAMES[channel]}, {unit}")
            ax.set_title(f"{name}: {NAMES[channel]} errors (solid) and deviations (dashed)")
            ax.legend(loc="upper right", fontsize="small")
            fig.tight_layout()
            fname = f"figure1_{_slug(name)}_{channel}.png"
            fig.savefig(out / fname, dpi=100)
            plt.close(fig)
            files.append(fname)

            fig, ax = plt.subplots(figsize=(10, 3.6))
            if ticks.has_reference:
                ax.plot(hours, np.abs(ticks.error[j, c]), ".", ms=1.0, color="lightgrey", label="|error|")
            ax.plot(hours, ticks.rmse[j, c], "-", lw=1.0, color="tab:blue", label="RMSE estimate m = k·m_u")
            ax.plot(hours, ticks.limiting[j, c], "-", lw=1.0, color="tab:red", label="limiting error L(P)")
            ax.set_xlabel(f"hours since {origin}")
            ax.set_ylabel(f"{NAMES[channel]}, {unit}")
            ax.set_title(f"{name}: {NAMES[channel]} RMSE estimate and limiting error")
            ax.set_ylim(bottom=0.0)
            ax.legend(loc="upper right", fontsize="small")
            fig.tight_layout()
            fname = f"indices_{_slug(name)}_{channel}.png"
            fig.savefig(out / fname, dpi=100)
            plt.close(fig)
            files.append(fname)
            made[(name, channel)] = files
    return made


def markdown(
    rows: Sequence[Row],
    ticks: Ticks,
    config: Config,
    logs: Sequence[str],
    reference: str | None,
    made: dict[tuple[str, str], list[str]],
) -> str:
    est = config.estimator
    lines = ["# trinav report", ""]
    lines.append(f"- configuration: `{config.path}`; logs: {', '.join(f'`{p}`' for p in logs)}")
    lines.append(
        f"- reference track: `{reference}`" if reference else "- no reference track: deviations only"
    )
    if ticks.tick.size:
        first = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(float(ticks.tick[0])))
        last = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(float(ticks.tick[-1])))
        lines.append(
            f"- ticks: {ticks.tick.size} from {first} to {last} UTC, every {config.sampling.interval:g} s; "
            f"window {config.sampling.window:g} s"
        )
    lines.append(
        f"- k = {est.k_lat:g} (lat), {est.k_lon:g} (lon), {est.k_hdg:g} (hdg); P = {est.probability:g}; "
        f"n − {est.dof_correction:g} degrees of freedom"
    )
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(ticks.rejects.items())) or "none"
    lines.append(f"- lines rejected or ignored: {rejected}")
    lines += [
        "",
        "Columns as in the seed's Table 1: m_x RMSE of the error (INS − reference), m_u RMSE of the "
        "deviation (INS − mean of the INS), k* = m_x/m_u with “+” when k* ≤ k (k·m_u does not understate "
        "the RMSE) and “−” otherwise; E_x, E_u excess kurtosis of errors and deviations with “<” when "
        "E_u < E_x (the limiting error from deviations is understated), “>” overstated, “=” equal to 0.1. "
        "*exceeded* is the share of ticks with status A whose |error| exceeded the limiting error L "
        f"(expected about {1 - est.probability:.2f}). The last row of each table is the weighted average "
        "over the periods (RMSEs: quadratic mean weighted by n).",
        "",
    ]
    for name in ticks.names:
        for channel in CHANNELS:
            unit = UNITS[channel]
            lines.append(f"## {name}, {NAMES[channel]}")
            lines.append("")
            lines.append(f"| period | n | m_x, {unit} | m_u, {unit} | k* | ± | E_x | E_u | cmp | exceeded |")
            lines.append("|---|---:|---:|---:|---:|:-:|---:|---:|:-:|---:|")
            d = 3 if channel == "hdg" else 2
            for r in rows:
                if r.ins != name or r.channel != channel:
                    continue
                period = f"**{r.period}**" if r.period == "weighted average" else r.period
                exceeded = f"{r.exceeded:.3f} of {r.checked}" if math.isfinite(r.exceeded) else ""
                lines.append(
                    f"| {period} | {r.n} | {_num(r.m_x, d)} | {_num(r.m_u, d)} | {_num(r.k_star, 2)} "
                    f"| {r.k_mark} | {_num(r.e_x, 1)} | {_num(r.e_u, 1)} | {r.e_mark} | {exceeded} |"
                )
            lines.append("")
            for fname in made.get((name, channel), []):
                lines.append(f"![{name} {channel}]({fname})")
            lines.append("")
    lines.append("Machine-readable: [table.csv](table.csv).")
    return "\n".join(lines) + "\n"


def report(
    config: Config,
    logs: Sequence[str],
    out: Path,
    reference: str | None = None,
    window: float = 86400.0,
    default_date: str | None = None,
    progress: Progress | None = None,
    with_figures: bool = True,
) -> tuple[Ticks, list[Row]]:
    ticks = collect(config, logs, reference, default_date, progress)
    rows = table(ticks, config, window)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "table.csv")
    made = figures(ticks, out) if with_figures else {}
    (out / "report.md").write_text(markdown(rows, ticks, config, logs, reference, made), encoding="utf-8")
    return ticks, rows


# --- the command ------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", "-c", required=True, help="the configuration file (TOML)")
    parser.add_argument("--reference", help="NMEA 0183 log of a reference track (precise GNSS, GNSS compass)")
    parser.add_argument("--out", required=True, help="directory for report.md, table.csv and the figures")
    parser.add_argument(
        "--window", type=float, default=86400.0, help="seconds per table row (default: a UTC day)"
    )
    parser.add_argument("--date", help="YYYY-MM-DD for logs with no RMC/ZDA date")
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    parser.add_argument("logs", nargs="+", help="one log per [[ins]] in order, or one combined log")


def main(args: argparse.Namespace) -> int:
    config = load(args.config)
    if not args.window > 0:
        raise ConfigError(f"--window must be > 0 seconds, not {args.window:g}")
    for path in [*args.logs, *([args.reference] if args.reference else [])]:
        if not os.path.isfile(path):
            raise ConfigError(f"{path}: no such log")
    total = count_lines([*args.logs, *([args.reference] if args.reference else [])])
    with Progress(total, "report") as bar:
        ticks, rows = report(
            config,
            args.logs,
            Path(args.out),
            args.reference,
            args.window,
            args.date,
            bar,
            not args.no_figures,
        )
    print(
        f"trinav report: {ticks.tick.size} ticks, {len(rows)} rows → {Path(args.out) / 'report.md'}",
        file=sys.stderr,
    )
    return 0
