"""``trinav validate``: the validation matrix (trinav.tools.montecarlo) as a command.

The harness is imported when the command runs, not when ``trinav`` builds its parser: the
simulator pulls in scipy.signal, which every other command would pay for at start-up.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
import tomllib
from typing import Any

from trinav import __version__
from trinav.errors import ConfigError

LAWS = ("white", "gauss_markov", "schuler", "student", "uniform")
QUICK_LAWS = ("white", "schuler")
QUICK_RATIO = "1:2:4"
QUICK_FAULTS = ("none", "step 5x INS3", "offset 5x INS3")
QUICK_RUNS = 4
FULL_RUNS = 20

DESCRIPTION = """\
The validation matrix: the pipeline `trinav analyze` runs, on simulated voyages whose true
errors are known.  Rows: error law (white Gaussian, Gauss-Markov tau = 4 h, Schuler-dominated
with one phase per voyage, Student t nu = 5, uniform; each scaled to the INS's sigma) x sigma
ratio of the three INS (1:1:1, 1:2:1.3, 1:2:4) x common-mode correlation rho (0, 0.3) x method
(paper, grubbs) x fault (none; a step of 3, 5 and 10 x the INS's RMSE on each INS in turn; a
ramp of 1 x RMSE per hour; a standing offset of 5 x RMSE from the start).  Ticks of 600 s, a
24 h window, voyages of 3 days; faults begin at 36 h.  Every figure is a mean over the runs
± its standard error from the spread between runs.  docs/validation.md defines each column."""

EPILOG = """\
modes:
  --quick   laws white and schuler, ratio 1:2:4, rho 0, both methods, faults none, step 5x INS3
            and offset 5x INS3, 4 runs: about 5 s of CPU, for CI
  (default) the full matrix, 20 runs: 60 settings x 16 fault cases (about 20 min of CPU;
            --jobs to use more cores)

examples:
  trinav validate --quick
  trinav validate --runs 40 --laws schuler --methods grubbs --format csv > schuler.csv
  trinav validate --config /etc/trinav/trinav.toml --faults none   # its [integrity] etc."""


def _list(choices: tuple[str, ...] | None = None) -> Any:
    def parse(text: str) -> list[str]:
        items = [x.strip() for x in text.split(",") if x.strip()]
        bad = [x for x in items if choices is not None and x not in choices]
        if not items or bad:
            raise argparse.ArgumentTypeError(f"must be a comma-separated list of {', '.join(choices or ())}")
        return items

    return parse


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be an integer >= 2, not {text!r}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = DESCRIPTION
    p.epilog = EPILOG
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("--quick", action="store_true", help="the CI subset (see modes below)")
    p.add_argument(
        "--runs",
        type=_positive_int,
        default=None,
        help=f"voyages per row (default {FULL_RUNS}, --quick {QUICK_RUNS})",
    )
    p.add_argument(
        "--seed", type=int, default=1000, help="run r of every row uses seed SEED + r (default 1000)"
    )
    p.add_argument("--format", choices=("markdown", "csv"), default="markdown", help="default markdown")
    p.add_argument("--laws", type=_list(LAWS), default=None, help="comma-separated subset of the laws")
    p.add_argument("--ratios", type=_list(), default=None, help="e.g. 1:2:4,1:1:1")
    p.add_argument("--rhos", type=_list(), default=None, help="e.g. 0,0.3")
    p.add_argument("--methods", type=_list(("paper", "grubbs")), default=None, help="paper,grubbs")
    p.add_argument(
        "--faults",
        type=_list(),
        default=None,
        help="fault cases by name, e.g. 'none,step 5x INS3' (names as in the table)",
    )
    p.add_argument(
        "--apriori",
        action="store_true",
        help="configure each INS's a priori RMSE (apriori_lat/lon/hdg) as its true RMSE",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="take [estimator], [integrity], [fusion], [alerts] from FILE "
        "(the matrix sets sampling interval/window, method and the INS)",
    )
    p.add_argument(
        "--epochs-per-tick",
        type=int,
        default=1,
        metavar="N",
        help="fusion epochs per 600 s tick (default 1: the fused fix at the ticks only; "
        "N > 1 shows a blend shorter than a tick, at N times the fusion cost)",
    )
    p.add_argument("--csv", metavar="FILE", help="also write the CSV table to FILE")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")


def _ratio(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(":"))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(v > 0 for v in values):
        raise ConfigError(f"--ratios: {text!r} is not three positive numbers a:b:c")
    return values


def main(args: argparse.Namespace) -> int:
    from trinav.tools import montecarlo as mc
    from trinav.tools.progress import Progress

    quick = bool(args.quick)
    laws = args.laws or (list(QUICK_LAWS) if quick else list(LAWS))
    if args.ratios:
        ratios = [_ratio(r) for r in args.ratios]
    else:
        ratios = [_ratio(QUICK_RATIO)] if quick else list(mc.RATIOS)
    try:
        rhos = [float(r) for r in (args.rhos or (["0"] if quick else ["0", "0.3"]))]
    except ValueError as err:
        raise ConfigError(f"--rhos: {err}") from err
    if not all(0.0 <= r < 1.0 for r in rhos):
        raise ConfigError("--rhos: each rho must be in [0, 1)")
    methods = args.methods or list(mc.METHODS)
    every_case = {c.name: c for c in mc.fault_cases()}
    names = args.faults or (list(QUICK_FAULTS) if quick else list(every_case))
    unknown = [x for x in names if x not in every_case]
    if unknown:
        raise ConfigError(f"--faults: unknown case {unknown[0]!r} (known: {', '.join(every_case)})")
    cases = [every_case[x] for x in names]
    runs = args.runs or (QUICK_RUNS if quick else FULL_RUNS)
    sections: dict[str, Any] | None = None
    if args.config:
        try:
            with open(args.config, "rb") as fh:
                raw = tomllib.load(fh)
        except OSError as err:
            raise ConfigError(f"{args.config}: cannot read: {err.strerror}") from err
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{args.config}: not valid TOML: {err}") from err
        sections = {k: v for k, v in raw.items() if k in ("estimator", "integrity", "fusion", "alerts")}
    if args.jobs < 1:
        raise ConfigError("--jobs must be >= 1")

    settings = [
        mc.Setting(law, ratio, rho, method)
        for law in laws
        for ratio in ratios
        for rho in rhos
        for method in methods
    ]
    if args.epochs_per_tick < 1:
        raise ConfigError("--epochs-per-tick must be >= 1")
    geometry = mc.Geometry(epochs_per_tick=args.epochs_per_tick)
    # the configuration is checked once here, so that a bad --config is one clear line
    from trinav.config import parse

    parse(mc.config_dict("paper", geometry, 3, sections), args.config or "<validate>")
    started = time.time()
    with Progress(len(settings) * runs, "validate", unit=" voyages") as bar:
        rows = mc.matrix(
            settings, cases, runs, args.seed, geometry, sections, args.apriori, args.jobs, progress=bar.update
        )
    if args.csv:
        try:
            with open(args.csv, "w", encoding="utf-8", newline="") as fh:
                csv.writer(fh, lineterminator="\n").writerows(mc.csv_rows(rows))
        except OSError as err:
            raise ConfigError(f"--csv {args.csv}: cannot write: {err.strerror}") from err
    if args.format == "csv":
        csv.writer(sys.stdout, lineterminator="\n").writerows(mc.csv_rows(rows))
        return 0
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(started))
    print(
        f"trinav {__version__} validate{' --quick' if quick else ''}: {stamp}, {runs} runs per row, "
        f"seed {args.seed}, ticks {geometry.interval:g} s, window {geometry.window / 3600:g} h, "
        f"voyages {geometry.days:g} d ({geometry.ticks} ticks), warm-up {geometry.warmup} ticks, "
        f"faults from tick {geometry.onset} (offsets from tick 0), "
        f"{geometry.epochs_per_tick} fusion epoch{'s' if geometry.epochs_per_tick > 1 else ''} a tick"
        f"{', a priori RMSE configured' if args.apriori else ''}"
        f"{', config ' + args.config if args.config else ''}; {time.time() - started:.0f} s"
    )
    print()
    print(mc.markdown(rows))
    return 0
