"""``trinav demo``: the embedded default, no hardware.

Three simulated INS (trinav.tools.simulator: Schuler and 24 h oscillations, Gauss–Markov drift and
noise, INS-2 the least precise) write NMEA 0183 in real time into three virtual serial
ports (ptys); the daemon — the same ``Daemon`` as ``trinav run`` — reads them.  At every
tick the demo shows a table a person can read (per INS status, n, m and L with their units,
the fused fix, the active alerts), redrawn in place on a terminal and one block of lines per
tick otherwise; ``--nmea`` shows the emitted sentences instead.

The voyage starts a window earlier than the wall clock: that history goes through the
daemon's pipeline at once before the ports open (``warm_up``), the way the daemon restores
its window from the state database after a restart, so the first tick shown already has a
full window.  ``--cold`` starts empty, and the table says how long until the indices come.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import pty
import sys
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import replace
from typing import TextIO

import numpy as np

from trinav.config import Config, parse
from trinav.core.alerts import AlertKind
from trinav.core.emitter import status_letter
from trinav.core.pipeline import OfflineRun, Pipeline, TickResult
from trinav.core.records import ChannelIndices, FusedFix, InsIndices, ReadingBlock
from trinav.service.daemon import Daemon
from trinav.service.status import demo_status_path
from trinav.tools.simulator import Fault, Voyage, all_lines, simulate

log = logging.getLogger("trinav.tools.demo")

SIMULATED_HOURS = 6.0  # of live voyage after the history
WINDOW_TICKS = 300  # the demo's window, in ticks
HISTORY_TICKS = WINDOW_TICKS + 2  # replayed before the start: the window full from the first tick
PRIORITY = {"A": "alarm", "W": "warning", "C": "caution"}
ALERT_LIMIT_M = 2000.0
CLEAR = "\x1b[H\x1b[J"  # cursor home, clear to the end of the screen


def demo_config(ports: Sequence[str], interval: float, rate: float, speed: float, nmea: bool) -> Config:
    return parse(
        {
            # a short interval and window: the defaults are for hourly ticks over a day; the
            # correlation interval is shortened with them
            "sampling": {
                "interval": interval,
                "window": WINDOW_TICKS * interval,
                # five epochs of the (accelerated) voyage, a second of wall time: an INS whose
                # reader thread runs late on a loaded machine still has its fix at the tick
                "max_age": 5.0 * speed / rate,
                "min_samples": 10,
            },
            "estimator": {"correlation_interval": 10 * interval},
            "ins": [
                {"name": f"SIM-{j + 1}", "driver": "nmea0183", "port": port, "baudrate": 115200}
                for j, port in enumerate(ports)
            ],
            # no output: the pipeline then renders (and fuses) everything, which the table shows
            # the simulated INS are of the paper's class (RMS about 100 to 250 m, L up to about 900 m):
            # above the default alert limit all the time; at 2 km an alert means something
            "alerts": {"alert_limit_m": ALERT_LIMIT_M},
            "output": [{"driver": "stdout"}] if nmea else [],
            "state": {"path": ""},  # never persist the simulation into a real installation
        },
        "<demo>",
    )


# --- the warm start ---------------------------------------------------------------------------
def readings(voyage: Voyage, until: float) -> ReadingBlock:
    """The voyage's epochs before ``until`` as the readers give them: per epoch and INS a
    position row (from RMC/GGA), then a heading row (from HDT)."""
    k = int(np.searchsorted(voyage.t, until, side="left"))
    shape = (k, voyage.n_ins, 2)  # epoch, INS, (position row, heading row)
    nan = np.full((k, voyage.n_ins), np.nan)

    def column(position: np.ndarray, heading: np.ndarray) -> np.ndarray:
        return np.stack([position, heading], axis=2).reshape(-1)

    return ReadingBlock(
        np.broadcast_to(np.arange(voyage.n_ins, dtype=np.int64)[None, :, None], shape).reshape(-1),
        np.broadcast_to(voyage.t[:k, None, None], shape).reshape(-1),
        column(voyage.lat[:, :k].T, nan),
        column(voyage.lon[:, :k].T, nan),
        column(nan, voyage.hdg[:, :k].T),
        np.zeros(k * voyage.n_ins * 2),
    )


def warm_up(pipeline: Pipeline, block: ReadingBlock, fuse_last: float) -> int:
    """Feed recorded readings through the pipeline as ``analyze`` does (``OfflineRun``: the
    data's own clock, the first reading starting the schedules); returns the ticks made.
    What the ticks emit is dropped: the history is not news.  Only the last ``fuse_last``
    seconds are fused and rendered (fusing every epoch of the history costs ten times the
    rest), so that the first tick shown has a fused fix."""
    if not len(block):
        return 0
    kinds = pipeline.kinds
    pipeline.select(())
    run = OfflineRun(pipeline, pipeline.config.sampling.max_age)
    cut = int(np.searchsorted(block.time, float(block.time[-1]) - fuse_last, side="left"))
    ticks = sum(isinstance(r, TickResult) for r in run.feed(block.take(slice(0, cut))))
    pipeline.select(kinds)
    if pipeline.epochs is not None and cut < len(block):
        pipeline.epochs.start(float(block.time[cut]), at_first_reading=True)
    ticks += sum(isinstance(r, TickResult) for r in run.feed(block.take(slice(cut, None))))
    return ticks


# --- the table --------------------------------------------------------------------------------
def _num(value: float | None, digits: int, unit: str, width: int) -> str:
    text = "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}{unit}"
    return f"{text:>{width}}"


def _dm(value: float, pos: str, neg: str, deg_digits: int) -> str:
    """58°01.2345'N: degrees and decimal minutes, as a chart shows them."""
    minutes = round(abs(value) * 60.0, 4)
    deg, mins = divmod(minutes, 60.0)
    return f"{int(deg):0{deg_digits}d}°{mins:07.4f}'{pos if value >= 0 else neg}"


def _utc(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(round(t))) + "Z"


def ins_row(name: str, ix: InsIndices, mark: str | None, min_samples: int, seconds_per_tick: float) -> str:
    status = status_letter(ix, mark)
    row = f"{name:<7} {status:<2} {ix.n:>4}"
    if status == "V":
        if ix.n < min_samples:
            wait = min_samples - ix.n
            return row + f"  warming up: indices in {wait} ticks (~{wait * seconds_per_tick:.0f} s)"
        return row + "  not valid (integrity, or no data)"
    channels: tuple[ChannelIndices, ...] = (ix.lat, ix.lon, ix.hdg)
    m = [c.rmse for c in channels]
    lim = [c.limiting_error for c in channels]
    return (
        row + f"  {_num(m[0], 2, ' m', 9)} {_num(m[1], 2, ' m', 9)} {_num(m[2], 3, '°', 7)}"
        f"  {_num(lim[0], 2, ' m', 9)} {_num(lim[1], 2, ' m', 9)} {_num(lim[2], 3, '°', 7)}"
    )


def fused_rows(fix: FusedFix | None) -> list[str]:
    if fix is None or fix.lat is None or fix.lon is None:
        return ["fused   no fused position yet"]
    clock = time.strftime("%H:%M:%S", time.gmtime(round(fix.time)))
    text = f"fused   {clock}Z {_dm(fix.lat, 'N', 'S', 2)} {_dm(fix.lon, 'E', 'W', 3)}"
    if fix.heading is not None:
        text += f"  hdg {fix.heading:.3f}°"
    used = ",".join(str(j + 1) for j in fix.used_position)
    rows = [text + f"  INS {used or '-'}"]
    if fix.cov_ne is not None:
        rows.append(
            f"        σ north {math.sqrt(fix.cov_ne[0]):.2f} m, east {math.sqrt(fix.cov_ne[1]):.2f} m"
        )
    return rows


def alert_rows(active: Sequence[AlertKind]) -> list[str]:
    if not active:
        return ["alerts  none"]
    return [
        f"alerts  ALR {k.alr_id:03d} {PRIORITY.get(k.priority, k.priority)}: {k.text}"
        if i == 0
        else f"        ALR {k.alr_id:03d} {PRIORITY.get(k.priority, k.priority)}: {k.text}"
        for i, k in enumerate(sorted(active, key=lambda k: k.alr_id))
    ]


def table(
    result: TickResult,
    names: Sequence[str],
    fused: FusedFix | None,
    active: Sequence[AlertKind],
    *,
    probability: float,
    min_samples: int,
    interval: float,
    speed: float,
) -> list[str]:
    """The lines shown for one tick."""
    marks: Sequence[str | None] = result.marks or [None] * len(result.indices)
    head = (
        f"{'INS':<7} {'st':<2} {'n':>4}  {'m lat':>9} {'m lon':>9} {'m hdg':>7}"
        f"  {'L lat':>9} {'L lon':>9} {'L hdg':>7}"
    )
    lines = [
        f"trinav demo  tick {_utc(result.tick)}  voyage at {speed:g}x, a tick per {interval:g} s",
        head,
    ]
    lines += [
        ins_row(name, ix, mark, min_samples, interval / speed)
        for name, ix, mark in zip(names, result.indices, marks, strict=True)
    ]
    lines += fused_rows(fused)
    lines += alert_rows(active)
    lines.append("st A valid, P valid from a pair, D doubtful, V not valid; n ticks in the window")
    lines.append(f"m RMSE, L limiting error at P = {probability:g}; lat, lon in metres, hdg in degrees")
    return lines


class TableView:
    """Shows the table at every tick: redrawn in place on a terminal, else one block each."""

    def __init__(self, daemon: Daemon, out: TextIO, speed: float) -> None:
        self.daemon = daemon
        self.out = out
        self.speed = speed
        self.redraw = out.isatty()

    def tick(self, result: TickResult) -> None:
        config, pipeline = self.daemon.config, self.daemon.pipeline
        lines = table(
            result,
            [e.name for e in config.ins],
            pipeline.fused,
            pipeline.alerts.active(),
            probability=config.estimator.probability,
            min_samples=config.sampling.min_samples,
            interval=config.sampling.interval,
            speed=self.speed,
        )
        text = (CLEAR if self.redraw else "") + "\n".join(lines) + "\n" + ("" if self.redraw else "\n")
        try:
            self.out.write(text)
            self.out.flush()
        except BrokenPipeError:  # `trinav demo | head`: the reader has seen enough
            os.dup2(os.open(os.devnull, os.O_WRONLY), self.out.fileno())  # no error again at exit
            self.daemon.stop.set()


def count_ticks(daemon: Daemon, ticks: int) -> None:
    """Stop the daemon after ``ticks`` live ticks."""
    seen = 0

    def hook(result: TickResult) -> None:
        nonlocal seen
        seen += 1
        if seen >= ticks:
            daemon.stop.set()

    daemon.on_tick.append(hook)


# --- the feed ----------------------------------------------------------------------------------
def _feed(masters: list[int], voyage: Voyage, start: float, speed: float, stop: threading.Event) -> None:
    """Write the voyage's lines from ``start`` on, the voyage's clock running ``speed`` times
    faster than the wall clock from now on (no burst of what fell due during the warm-up: the
    readers would get through it at different paces)."""
    wall0 = time.time()
    for t, ins, line in all_lines(voyage):
        if t < start:
            continue  # the history: the pipeline has it already
        delay = wall0 + (t - start) / speed - time.time()
        if delay > 0 and stop.wait(delay):
            return
        try:
            os.write(masters[ins], line.encode("ascii"))
        except OSError:
            return
    stop.set()


def demo(
    duration: float | None = None,
    interval: float = 60.0,
    rate: float = 5.0,
    speed: float = 60.0,
    *,
    ticks: int | None = None,
    nmea: bool = False,
    cold: bool = False,
    seed: int | None = None,
    faults: Sequence[Fault] = (),
) -> int:
    """Run the demo; ``faults`` start their time after the live start (not the history's)."""
    ptys = [pty.openpty() for _ in range(3)]
    for master, slave in ptys:
        tty.setraw(master)
        tty.setraw(slave)
    ports = [os.ttyname(slave) for _, slave in ptys]
    config = demo_config(ports, interval, rate, speed, nmea)
    # the live voyage starts on a tick: with a given seed the ticks then sample the same epochs
    # of the same voyage in every run (the data's time runs ahead of the wall clock anyway)
    start = math.ceil((time.time() + 1.0) / interval) * interval
    history = 0.0 if cold else HISTORY_TICKS * interval
    voyage = simulate(
        start - history,
        history + SIMULATED_HOURS * 3600.0,
        rate / speed,
        seed=int(start) % 100_000 if seed is None else seed,
        faults=[replace(f, start=f.start + history) for f in faults],
    )
    daemon = Daemon(config)
    daemon.status_file = demo_status_path()  # `trinav status` finds the demo there
    say = f"trinav demo: simulated INS on {', '.join(ports)}; the voyage runs {speed:g}x the wall clock,"
    print(f"{say} a tick every {interval:g} s of it ({interval / speed:g} s); Ctrl-C stops", file=sys.stderr)
    if cold:
        wait = config.sampling.min_samples * interval / speed
        print(f"trinav demo: cold start: the first indices in about {wait:.0f} s", file=sys.stderr)
    else:
        began = time.perf_counter()
        made = warm_up(daemon.pipeline, readings(voyage, start), fuse_last=2 * interval)
        print(
            f"trinav demo: {made} ticks of simulated history ({history / 3600:.1f} h) replayed in"
            f" {time.perf_counter() - began:.1f} s: the indices start warm",
            file=sys.stderr,
        )
    print(f"trinav demo: `trinav status` reads {daemon.status_file}", file=sys.stderr)
    if not nmea:
        daemon.on_tick.append(TableView(daemon, sys.stdout, speed).tick)
    if ticks is not None:
        count_ticks(daemon, ticks)
    daemon.install_signal_handlers()
    feeder = threading.Thread(
        target=_feed,
        args=([m for m, _ in ptys], voyage, start, speed, daemon.stop),
        name="demo-feeder",
        daemon=True,
    )
    daemon.start()
    feeder.start()
    timer = None
    if duration is not None:
        timer = threading.Timer(duration, daemon.stop.set)
        timer.name = "demo-duration"
        timer.daemon = True
        timer.start()
    try:
        daemon.run_forever()
    finally:
        daemon.shutdown()
        if timer is not None:
            timer.cancel()
        for master, slave in ptys:
            for fd in (master, slave):
                with contextlib.suppress(OSError):
                    os.close(fd)
    return 0
