"""``trinav report``: the command.  It runs the voyage's pipeline (voyage.collect), writes
table.csv, the figures, report.md (voyage) and report.html (html); a log that gives no tick
or no period long enough is a user error (one line, exit status 2)."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from trinav.config import Config, load
from trinav.errors import ConfigError
from trinav.tools.progress import Progress, count_lines
from trinav.tools.report.html import page
from trinav.tools.report.voyage import (
    FORMATS,
    Dropped,
    Row,
    Ticks,
    collect,
    day_label,
    day_starts,
    figures,
    markdown,
    table,
    write_csv,
)
from trinav.usage import EXIT_CONFIG, unreadable_log, why_no_tick


class NoTicks(ConfigError):
    """The logs gave no tick to report on (a user error: the message says why)."""


def report(
    config: Config,
    logs: Sequence[str],
    out: Path,
    reference: str | None = None,
    window: float = 86400.0,
    default_date: str | None = None,
    progress: Progress | None = None,
    with_figures: bool = True,
    fmt: str = "png",
    days: Sequence[str] | None = None,
    command: str = "",
) -> tuple[Ticks, list[Row]]:
    ticks = collect(config, logs, reference, default_date, progress, with_trace=with_figures)
    if ticks.tick.size == 0:
        read_any = ticks.readings > 0
        why = why_no_tick(ticks.rejects, len(logs), len(config.ins), read_any, config.sampling.interval)
        raise NoTicks(f"no tick to report on: {why}")
    dropped: list[Dropped] = []
    rows = table(ticks, config, window, dropped)
    if not rows:
        raise NoTicks(
            f"no period holds min_samples = {config.sampling.min_samples} ticks "
            f"({ticks.tick.size} ticks, every {config.sampling.interval:g} s): nothing to tabulate"
        )
    if days is not None:
        known = {day_label(d) for d in day_starts(ticks)}
        missing = [d for d in days if d not in known]
        if missing:
            span = f"{min(known)} to {max(known)}"
            raise NoTicks(f"--day {missing[0]}: no tick on that day (the ticks span {span})")
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "table.csv")
    made = figures(ticks, config, out, fmt, days) if with_figures else {}
    (out / "report.md").write_text(
        markdown(rows, ticks, config, logs, reference, made, dropped), encoding="utf-8"
    )
    html = page(rows, ticks, config, logs, reference, made, dropped, out, command)
    (out / "report.html").write_text(html, encoding="utf-8")
    return ticks, rows


# --- the command ------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", "-c", required=True, help="the configuration file (TOML)")
    parser.add_argument("--reference", help="NMEA 0183 log of a reference track (precise GNSS, GNSS compass)")
    parser.add_argument(
        "--out", required=True, help="directory for report.md, report.html, table.csv and the figures"
    )
    parser.add_argument(
        "--window", type=float, default=86400.0, help="seconds per table row (default: a UTC day)"
    )
    parser.add_argument("--date", help="YYYY-MM-DD for logs with no RMC/ZDA date")
    parser.add_argument(
        "--day",
        action="append",
        metavar="YYYY-MM-DD",
        help="draw Figure 1 of this UTC day only (repeatable; default: every day)",
    )
    parser.add_argument(
        "--format", choices=FORMATS, default="png", help="figures as PNG (150 dpi, default) or SVG"
    )
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    parser.add_argument("logs", nargs="+", help="one log per [[ins]] in order, or one combined log")


def main(args: argparse.Namespace) -> int:
    config = load(args.config)
    if not args.window > 0:
        raise ConfigError(f"--window must be > 0 seconds, not {args.window:g}")
    for day in args.day or ():
        try:
            time.strptime(day, "%Y-%m-%d")
        except ValueError:
            raise ConfigError(f"--day {day}: not a YYYY-MM-DD date") from None
    for path in [*args.logs, *([args.reference] if args.reference else [])]:
        problem = unreadable_log(path)
        if problem is not None:
            print(f"trinav report: {problem}", file=sys.stderr)
            return EXIT_CONFIG
    total = count_lines([*args.logs, *([args.reference] if args.reference else [])])
    command = shlex.join(["trinav", *sys.argv[1:]]) if sys.argv[1:] else ""
    try:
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
                args.format,
                args.day,
                command,
            )
    except NoTicks as err:
        print(f"trinav report: {err}", file=sys.stderr)
        return EXIT_CONFIG
    print(
        f"trinav report: {ticks.tick.size} ticks, {len(rows)} rows → {Path(args.out) / 'report.md'}, "
        f"{Path(args.out) / 'report.html'}",
        file=sys.stderr,
    )
    return 0
