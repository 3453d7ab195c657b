"""``trinav simulate``: simulated INS logs for ``analyze``, ``replay`` and ``report``.

The voyage and the INS errors are the project's simulator's (``trinav.tools.simulator``): a ship
on a constant course (or weaving about it), each INS erring around it with Schuler and
Earth-rate oscillations, a Gauss–Markov drift and white noise (or one of the pure error
laws), faults added to one INS's position from a given time.  What this module adds is the
command: options checked into one-line errors, and the files a user then runs the other
commands on:

* ``ins1.nmea`` … one raw NMEA 0183 log per INS, CRLF lines as the INS sent them, or with
  ``--tag-blocks`` one ``combined.nmea`` whose lines carry IEC 61162-450 TAG blocks
  (``s:`` the INS's name, ``c:`` the epoch's UNIX second);
* ``reference.nmea``, the true track (talker GP), what ``trinav report --reference`` reads;
* ``trinav.toml``, a configuration whose ``[[ins]]`` are these INS, in the logs' order;
* ``simulation.json``, the parameters and each INS's true error RMS over the voyage.
"""

from __future__ import annotations

import argparse
import calendar
import json
import math
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from trinav.tools.simulator import (
    DEFAULT_MODELS,
    LAWS,
    SENTENCES,
    ErrorModel,
    Fault,
    Voyage,
    simulate,
    write_logs,
    write_tagged_log,
)
from trinav.usage import one_line_errors

DEFAULT_START = "2026-01-01T00:00:00Z"
MIN_SAMPLES = 10  # [sampling] min_samples by default: ticks before the first indices
MAX_INS = 9  # the alert identifiers have one digit for the INS
MAX_EPOCHS = 1_000_000  # simulated in memory, about 0.35 kB an epoch: 11.5 days at 1 Hz, some 450 MB
FAULT_KINDS = ("step", "ramp", "offset")
_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|min|h|d)?\s*$")
_UNIT_S = {"s": 1.0, "min": 60.0, "h": 3600.0, "d": 86400.0}


class UsageError(ValueError):
    """An option the user gave that cannot be simulated: one line, exit status 2."""


# --- parsing the options ------------------------------------------------------------------------
def parse_start(text: str) -> float:
    """``YYYY-MM-DD`` or ``YYYY-MM-DDTHH:MM[:SS]`` (UTC, an optional ``Z``) → UNIX seconds."""
    value = text.strip().removesuffix("Z")
    for fmt in ("%Y-%m-%d", "%Y-%m-%dT%H:%M", "%Y-%m-%dT%H:%M:%S", "%Y-%m-%d %H:%M:%S"):
        try:
            return float(calendar.timegm(time.strptime(value, fmt)))
        except ValueError:
            continue
    raise UsageError(f"--start {text!r}: give a UTC date YYYY-MM-DD or YYYY-MM-DDTHH:MM:SS")


def parse_duration(text: str, what: str, plain_unit: float = 1.0) -> float:
    """Seconds from ``90``, ``90s``, ``15min``, ``3h`` or ``2d``; a number without a unit is
    ``plain_unit`` seconds each (``--days 2`` is two days)."""
    m = _DURATION.match(text)
    if m is None:
        raise UsageError(f"{what} {text!r}: give a number, or one with s, min, h or d (e.g. 3h)")
    unit = m.group(2)
    return float(m.group(1)) * (plain_unit if unit is None else _UNIT_S[unit])


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UsageError(f"{what}: {text!r} is not a finite number")
    return value


def parse_list(text: str, what: str, positive: bool = True) -> list[float]:
    """Comma-separated numbers (``> 0`` when ``positive``)."""
    values = [_number(part, what) for part in text.split(",")]
    if positive and any(v <= 0.0 for v in values):
        raise UsageError(f"{what} {text!r}: every value must be > 0")
    return values


def parse_fault(text: str, n_ins: int) -> Fault:
    """``KIND:INS:SIZE[:AT]``: ``step:2:50:3h``, ``ramp:1:0.01/0.02:1h``, ``offset:3:-30``.

    SIZE is north metres (m/s for a ramp), or ``NORTH/EAST``; AT is the time after the first
    epoch the fault starts (``parse_duration``); an offset is there from the first epoch."""
    parts = text.split(":")
    usage = (
        f"--fault {text!r}: give KIND:INS:SIZE[:AT], e.g. step:2:50:3h (KIND one of {', '.join(FAULT_KINDS)})"
    )
    if len(parts) not in (3, 4) or parts[0] not in FAULT_KINDS:
        raise UsageError(usage)
    kind, ins_text, size = parts[0], parts[1], parts[2]
    if not ins_text.isdigit() or not 1 <= int(ins_text) <= n_ins:
        raise UsageError(f"--fault {text!r}: INS must be 1…{n_ins}, got {ins_text!r}")
    sizes = [_number(v, f"--fault {text!r} SIZE") for v in size.split("/")]
    if len(sizes) not in (1, 2):
        raise UsageError(f"--fault {text!r}: SIZE is NORTH or NORTH/EAST")
    north, east = sizes[0], sizes[1] if len(sizes) == 2 else 0.0
    if kind == "offset" and len(parts) == 4:
        raise UsageError(f"--fault {text!r}: an offset is there from the first epoch; a step starts at AT")
    at = parse_duration(parts[3], f"--fault {text!r} AT") if len(parts) == 4 else 0.0
    ins = int(ins_text) - 1
    if kind == "ramp":
        return Fault(ins, start=at, north_m_per_s=north, east_m_per_s=east)
    return Fault(ins, start=at, north_m=north, east_m=east)


def models_for(
    sigmas: Sequence[float] | None, sigmas_hdg: Sequence[float] | None, law: str, df: float
) -> tuple[ErrorModel, ...]:
    """One error model per INS: the simulator's own three, or the first of them scaled so that
    the north error's RMS is each ``sigmas`` (east is ``east_scale`` times it, heading scaled
    alike); ``sigmas_hdg`` then sets the heading's RMS (degrees) on its own."""
    base = DEFAULT_MODELS[0]
    if sigmas is None:
        n = len(sigmas_hdg) if sigmas_hdg is not None else len(DEFAULT_MODELS)
        if n != len(DEFAULT_MODELS):
            raise UsageError(f"--sigma-hdg gives {n} INS: give --sigma with as many values")
        models = list(DEFAULT_MODELS)
    else:
        models = [base.scaled(s / base.under(law).rms("north")) for s in sigmas]
    if sigmas_hdg is not None:
        if len(sigmas_hdg) != len(models):
            raise UsageError(f"--sigma-hdg needs one value per INS ({len(models)}), got {len(sigmas_hdg)}")
        rescaled = []
        for m, s in zip(models, sigmas_hdg, strict=True):
            k = s / m.under(law).rms("hdg")
            rescaled.append(
                replace(
                    m,
                    schuler_deg=m.schuler_deg * k,
                    daily_deg=m.daily_deg * k,
                    gm_sigma_deg=m.gm_sigma_deg * k,
                    noise_deg=m.noise_deg * k,
                )
            )
        models = rescaled
    if not 2 <= len(models) <= MAX_INS:
        raise UsageError(f"--sigma: between 2 and {MAX_INS} INS, got {len(models)}")
    return tuple(replace(m, law=law, df=df) for m in models)


# --- what is written ------------------------------------------------------------------------------
def config_text(names: Sequence[str], interval: float) -> str:
    """A configuration for the logs: their INS in order, the ticks every ``interval`` s."""
    lines = [
        "# Written by `trinav simulate` for the logs beside it.  analyze and report read the logs",
        "# given on their command line, never the ports: after `trinav replay --link PATH …`, set",
        "# each port to its link for `trinav run`.",
        "[sampling]",
        f"interval = {interval:g}",
        f"window = {max(86400.0, interval):g}",
        "",
    ]
    for name in names:
        lines += ["[[ins]]", f'name = "{name}"', 'driver = "nmea0183"', 'port = "/dev/null"', ""]
    return "\n".join(lines)


def summary(
    voyage: Voyage, seed: int, law: str, sentences: Sequence[str], names: Sequence[str]
) -> dict[str, Any]:
    """simulation.json: how the logs were made and what their errors really are."""
    rms = {
        "north_m": np.sqrt(np.mean(voyage.err_north_m**2, axis=1)).tolist(),
        "east_m": np.sqrt(np.mean(voyage.err_east_m**2, axis=1)).tolist(),
        "hdg_deg": np.sqrt(np.mean(voyage.err_hdg_deg**2, axis=1)).tolist(),
    }
    return {
        "start": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(float(voyage.t[0]))),
        "duration_s": len(voyage) / voyage.rate,
        "rate_hz": voyage.rate,
        "epochs": len(voyage),
        "seed": seed,
        "law": law,
        "common": voyage.common,
        "sentences": list(sentences),
        "names": list(names),
        "models": [asdict(m) for m in voyage.models],
        "faults": [{**asdict(f), "ins": f.ins + 1} for f in voyage.faults],
        "true_error_rms": rms,  # over every epoch, faults included
    }


def run(args: argparse.Namespace) -> tuple[list[Path], float, float]:
    """Check the options, simulate, write; (the logs, the voyage's seconds, the tick interval)."""
    start = parse_start(args.start)
    if args.hours is not None:
        duration = parse_duration(args.hours, "--hours", plain_unit=3600.0)
    else:
        duration = parse_duration(args.days, "--days", plain_unit=86400.0)
    rate = _number(args.rate, "--rate")
    if not duration > 0.0:
        raise UsageError("the voyage must last more than 0 s")
    if not rate > 0.0:
        raise UsageError(f"--rate {args.rate}: must be > 0 epochs per second")
    epochs = duration * rate
    if epochs > MAX_EPOCHS:
        raise UsageError(
            f"{epochs:.0f} epochs ({duration / 86400:g} days at {rate:g} Hz) is more than the"
            f" {MAX_EPOCHS} simulated in memory: lower --rate or shorten the voyage"
        )
    if epochs < 1.0:
        raise UsageError(f"at {rate:g} Hz a voyage of {duration:g} s has no epoch")
    sigmas = parse_list(args.sigma, "--sigma") if args.sigma else None
    sigmas_hdg = parse_list(args.sigma_hdg, "--sigma-hdg") if args.sigma_hdg else None
    df = _number(args.df, "--df")
    if not df > 2.0:
        raise UsageError(f"--df {args.df}: Student t needs more than 2 degrees of freedom")
    models = models_for(sigmas, sigmas_hdg, args.law, df)
    n = len(models)
    faults = [parse_fault(text, n) for text in args.fault or ()]
    for f in faults:
        if f.start >= duration:
            raise UsageError(f"a fault starts at {f.start:g} s, after the voyage's end ({duration:g} s)")
    common = _number(args.common, "--common")
    if not 0.0 <= common < 1.0:
        raise UsageError(f"--common {args.common}: must be in [0, 1)")
    position = parse_list(args.position, "--position", positive=False)
    if len(position) != 2 or not (abs(position[0]) < 89.0 and abs(position[1]) <= 180.0):
        raise UsageError(f"--position {args.position!r}: give LAT,LON in degrees, |LAT| < 89")
    sentences = [s.strip().upper() for s in args.sentences.split(",")]
    bad = [s for s in sentences if s not in SENTENCES]
    if bad or not sentences:
        raise UsageError(f"--sentences: {', '.join(bad) or 'none'}: choose among {', '.join(SENTENCES)}")
    if not any(s in ("RMC", "GGA", "GLL") for s in sentences):
        raise UsageError("--sentences: give at least one position sentence (RMC, GGA or GLL)")
    if "RMC" not in sentences and "ZDA" not in sentences:
        raise UsageError("--sentences: RMC or ZDA is needed for the date (the readers take it from them)")
    talker = args.talker
    if len(talker) != 2 or not talker.isascii() or not talker.isalnum():
        raise UsageError(f"--talker {talker!r}: two letters or digits, e.g. IN")
    names = (
        [name.strip() for name in args.names.split(",")] if args.names else [f"INS-{j + 1}" for j in range(n)]
    )
    if len(names) != n or len(set(names)) != n or not all(re.fullmatch(r"[A-Za-z0-9_.-]+", s) for s in names):
        raise UsageError(f"--names: {n} distinct names of letters, digits, '-', '_' or '.'")
    interval = parse_duration(args.interval, "--interval")
    if not interval > 0.0:
        raise UsageError("--interval must be > 0")

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    logs = [out / "combined.nmea"] if args.tag_blocks else [out / f"ins{j + 1}.nmea" for j in range(n)]
    written = [*logs, out / "reference.nmea", out / "trinav.toml", out / "simulation.json"]
    there = [p.name for p in written if p.exists()]
    if there and not args.force:
        raise UsageError(f"--out {out}: {', '.join(there)} already there (--force overwrites)")

    try:
        voyage = simulate(
            start,
            duration,
            rate,
            seed=args.seed,
            models=models,
            lat0=position[0],
            lon0=position[1],
            speed_kn=_number(args.speed, "--speed"),
            course_deg=_number(args.course, "--course"),
            turn_deg=_number(args.weave, "--weave"),
            common=common,
            faults=faults,
        )
    except ValueError as err:  # a track too near a pole, a negative speed…
        raise UsageError(str(err)) from None
    try:
        out.mkdir(parents=True, exist_ok=True)
        if args.tag_blocks:
            write_tagged_log(voyage, logs[0], names, sentences=sentences, talker=talker)
            write_logs(voyage, out, sentences=sentences, talker=talker, reference=True, ins_logs=False)
        else:
            write_logs(voyage, out, sentences=sentences, talker=talker, reference=True)
        (out / "trinav.toml").write_text(config_text(names, interval), encoding="utf-8")
        text = json.dumps(summary(voyage, args.seed, args.law, sentences, names), indent=2)
        (out / "simulation.json").write_text(text + "\n", encoding="utf-8")
    except OSError as err:
        raise UsageError(f"{err.filename or out}: {err.strerror or err}") from None
    return logs, duration, interval


# --- the command -------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    one_line_errors(parser)
    parser.description = (
        "Write simulated INS logs (one NMEA 0183 log per INS, or one TAG-block log), the true "
        "track as reference.nmea, a trinav.toml for them and simulation.json; then run "
        "`trinav analyze`, `trinav report` or `trinav replay` on them."
    )
    parser.add_argument("--out", "-o", required=True, metavar="DIR", help="directory for the logs and files")
    parser.add_argument(
        "--start",
        default=DEFAULT_START,
        metavar="DATE",
        help=f"UTC start, YYYY-MM-DD or YYYY-MM-DDTHH:MM:SS (default {DEFAULT_START})",
    )
    span = parser.add_mutually_exclusive_group()
    span.add_argument("--days", default="1", metavar="D", help="days of voyage (default 1; or 12h, 90min…)")
    span.add_argument("--hours", default=None, metavar="H", help="hours of voyage, instead of --days")
    parser.add_argument("--rate", default="1", metavar="HZ", help="epochs per second of each INS (default 1)")
    parser.add_argument(
        "--sigma",
        metavar="M,M,…",
        help="RMS of each INS's north position error in metres, one per INS (2…9 INS; east is 1.4"
        " times it, heading scaled alike); default: the simulator's three INS, about 100, 181 and 110 m",
    )
    parser.add_argument(
        "--sigma-hdg",
        metavar="DEG,…",
        help="RMS of each INS's heading error in degrees (default: scaled as --sigma)",
    )
    parser.add_argument(
        "--law",
        default="mixed",
        choices=LAWS,
        help="error law, the same RMS reshaped: mixed (Schuler + 24 h + Gauss-Markov + noise, default),"
        " gaussian, schuler, heavy, white, gauss_markov, student, uniform",
    )
    parser.add_argument(
        "--df", default="5", metavar="N", help="Student t degrees of freedom of heavy and student (default 5)"
    )
    parser.add_argument(
        "--common",
        default="0",
        metavar="RHO",
        help="correlation of any two INS's errors through a common mode, [0, 1) (default 0)",
    )
    parser.add_argument(
        "--fault",
        action="append",
        metavar="KIND:INS:SIZE[:AT]",
        help="add a fault to one INS's position: step:2:50:3h (+50 m north from 3 h), step:2:50/-20:3h"
        " (north/east), ramp:1:0.01:1h (m/s), offset:3:30 (from the start); repeatable",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="random seed: the same seed, the same logs (default 0)"
    )
    parser.add_argument(
        "--sentences",
        default="RMC,GGA,HDT",
        metavar="LIST",
        help=f"sentences of each epoch, in order, among {','.join(SENTENCES)} (default RMC,GGA,HDT)",
    )
    parser.add_argument("--talker", default="IN", help="talker of the INS sentences (default IN)")
    parser.add_argument(
        "--names", metavar="A,B,…", help="INS names in trinav.toml and the TAG blocks (default INS-1,…)"
    )
    parser.add_argument(
        "--tag-blocks",
        action="store_true",
        help="one combined.nmea with TAG blocks (s: the INS's name, c: its time) instead of a log per INS",
    )
    parser.add_argument(
        "--interval",
        default="3600",
        metavar="S",
        help="tick interval written to trinav.toml (default 3600 s, as the daemon's)",
    )
    parser.add_argument(
        "--position", default="58,9.5", metavar="LAT,LON", help="start position, degrees (default 58,9.5)"
    )
    parser.add_argument("--speed", default="12", metavar="KN", help="the ship's speed in knots (default 12)")
    parser.add_argument(
        "--course", default="250", metavar="DEG", help="the ship's course, degrees true (default 250)"
    )
    parser.add_argument(
        "--weave",
        default="0",
        metavar="DEG",
        help="course swing, ± degrees over 6 h (default 0: a straight course)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite the files already in --out")


def main(args: argparse.Namespace) -> int:
    try:
        logs, duration, interval = run(args)
    except UsageError as err:
        print(f"trinav simulate: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    shown = " ".join(str(p) for p in logs)
    print(f"trinav simulate: {len(logs)} log(s), reference.nmea, trinav.toml and simulation.json in {out}")
    print(f"  trinav analyze --config {out / 'trinav.toml'} --stdout {shown}")
    config, reference = out / "trinav.toml", out / "reference.nmea"
    print(f"  trinav report --config {config} --reference {reference} --out {out / 'report'} {shown}")
    ticks = math.ceil(duration / interval)  # the first at the first reading (the voyage starts on a tick)
    if ticks < MIN_SAMPLES:
        print(
            f"  note: trinav.toml ticks every {interval:g} s, {max(ticks, 0)} tick(s) in this voyage and the"
            f" indices need {MIN_SAMPLES}: give a smaller --interval (e.g. {max(1.0, duration / 100):g})"
        )
    return 0
