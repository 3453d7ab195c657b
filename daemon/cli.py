"""The ``trinav`` command."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Collection, Sequence

from trinav import __version__
from trinav.errors import ConfigError, TrinavError
from trinav.usage import EXIT_CONFIG, one_line_errors, positive, unreadable_log, why_no_tick

log = logging.getLogger("trinav")

LOG_LEVELS = ["debug", "info", "warning", "error"]


def _setup_logging(level: str) -> None:
    try:
        from trinav.service.logs import setup_logging
    except ImportError:  # pragma: no cover - logs.py arrives with the service work
        logging.basicConfig(level=level.upper(), format="%(levelname)s %(name)s: %(message)s")
        return
    setup_logging(level)


def cmd_check_config(args: argparse.Namespace) -> int:
    from trinav.config import load

    config = load(args.config)
    print(f"{config.path}: OK ({len(config.ins)} INS, {len(config.outputs)} outputs)")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from trinav.config import load
    from trinav.service.daemon import run

    return run(load(args.config))


def cmd_analyze(args: argparse.Namespace) -> int:
    from trinav.config import load
    from trinav.service.outputs import make_outputs
    from trinav.tools.analyze import analyze

    config = load(args.config)
    for path in args.logs:
        problem = unreadable_log(path)
        if problem is not None:
            print(f"trinav analyze: {problem}", file=sys.stderr)
            return EXIT_CONFIG
    outputs = make_outputs(config.outputs)
    if args.stdout or not outputs:
        from trinav.config import OutputConfig
        from trinav.service.outputs import StdoutOutput

        kinds = sorted({k for o in config.outputs for k in o.sentences}) or None
        stdout = (
            OutputConfig(driver="stdout", queue=1)
            if kinds is None
            else OutputConfig("stdout", 1, tuple(kinds))
        )
        outputs = [StdoutOutput("stdout", stdout)]
    from trinav.tools.progress import Progress, count_lines

    try:
        # a bar on stderr only when it is a terminal and the run takes more than ~2 s
        total = count_lines(args.logs) if sys.stderr.isatty() else None
        read_any = False

        def progress(done: int) -> None:
            nonlocal read_any
            read_any = True  # called after each block of readings
            bar.update(done)

        with Progress(total, "analyze") as bar:
            ticks, rejects = analyze(config, args.logs, outputs, default_date=args.date, progress=progress)
    except OSError as err:  # a file that went away or failed while read or written
        print(f"trinav analyze: {err.filename or 'input'}: {err.strerror or err}", file=sys.stderr)
        return EXIT_CONFIG
    finally:
        for out in outputs:
            out.shutdown()
    counts = ", ".join(f"{k} {v}" for k, v in sorted(rejects.snapshot().items())) or "none"
    if not ticks:  # say why, in the one line
        why = why_no_tick(
            rejects.snapshot(), len(args.logs), len(config.ins), read_any, config.sampling.interval
        )
        print(f"trinav analyze: no tick: {why}; lines rejected or ignored: {counts}", file=sys.stderr)
        return 0 if read_any else EXIT_CONFIG
    print(f"trinav analyze: {ticks} ticks; lines rejected or ignored: {counts}", file=sys.stderr)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from trinav.tools.demo import demo
    from trinav.tools.simulate import UsageError, parse_fault

    try:
        faults = [parse_fault(text, 3) for text in args.fault or ()]
    except UsageError as err:
        print(f"trinav demo: {err}", file=sys.stderr)
        return EXIT_CONFIG
    return demo(
        duration=args.duration,
        interval=args.interval,
        rate=args.rate,
        speed=args.speed,
        ticks=args.ticks,
        nmea=args.nmea,
        cold=args.cold,
        seed=args.seed,
        faults=faults,
    )


# Commands that live in their own module: each has add_arguments(parser) and main(args) -> int.
MODULE_COMMANDS = {
    "status": (
        "trinav.service.status",
        "what the running daemon (or its state database) says: ages, indices, rejects",
    ),
    "replay": ("trinav.tools.replay", "replay recorded logs into serial ports or ptys, like gpsfake"),
    "report": ("trinav.tools.report.command", "the seed's Table 1 and Figure 1 for your own logs"),
    "validate": (
        "trinav.tools.validate",
        "the validation matrix: the pipeline on simulated faults and error laws",
    ),
    "simulate": (
        "trinav.tools.simulate",
        "write simulated INS logs (days, rate, error law, faults) for analyze, replay and report",
    ),
}


def _module_commands(
    sub: argparse._SubParsersAction,  # type: ignore[type-arg]  # generic in typeshed only
    only: Collection[str] | None,
) -> None:
    """The module commands; only those named in ``only`` (None: all) import their module for
    its arguments: ``trinav --help`` or ``trinav run`` must not import numpy and scipy (0.5 s)
    for ``report``'s options."""
    import importlib
    import importlib.util

    for name, (module_name, help_text) in MODULE_COMMANDS.items():
        if importlib.util.find_spec(module_name) is None:
            continue  # not built yet
        p = sub.add_parser(name, help=help_text)
        if only is None or name in only:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(func=module.main)


def build_parser(only: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The whole command line; ``only`` the words of an argv, to set up only the command used."""
    parser = argparse.ArgumentParser(
        prog="trinav", description="Accuracy of three INS from their redundancy, as NMEA 0183 sentences."
    )
    parser.add_argument("--version", action="version", version=f"trinav {__version__}")
    parser.add_argument(
        "--log-level",
        default="info",
        choices=LOG_LEVELS,
        help="log threshold (default info); also after COMMAND",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="the daemon, in the foreground")
    p.add_argument("--config", "-c", required=True, help="the configuration file (TOML)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("analyze", help="the same pipeline over recorded logs, clocked by their time")
    p.add_argument("--config", "-c", required=True, help="the configuration file (TOML)")
    p.add_argument("--date", help="YYYY-MM-DD for logs with no RMC/ZDA date")
    p.add_argument("--stdout", action="store_true", help="write to stdout instead of the configured outputs")
    p.add_argument("logs", nargs="+", help="one log per [[ins]] in order, or one combined log")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("check-config", help="validate a configuration file and exit")
    p.add_argument("config", help="the configuration file (TOML)")
    p.set_defaults(func=cmd_check_config)

    p = sub.add_parser(
        "demo",
        help="three simulated INS on virtual serial ports, the daemon on them, a live table",
        description="Three simulated INS write NMEA 0183 into ptys and the daemon reads them. At each"
        " tick a table shows per INS its status, n, the RMSE m and the limiting error L (lat/lon in"
        " metres, heading in degrees), the fused fix and the active alerts. The windows start full:"
        " a window of simulated history is replayed first (--cold: start empty).",
    )
    one_line_errors(p)
    p.add_argument(
        "--duration", type=positive(float), default=None, help="seconds to run (default: until Ctrl-C)"
    )
    p.add_argument(
        "--ticks", type=positive(int), default=None, metavar="N", help="stop after N ticks (default: none)"
    )
    p.add_argument(
        "--nmea", action="store_true", help="the emitted NMEA 0183 sentences on stdout instead of the table"
    )
    p.add_argument(
        "--cold", action="store_true", help="start with empty windows (the table says when the indices come)"
    )
    p.add_argument(
        "--interval", type=positive(float), default=60.0, help="tick interval, s of voyage time (default 60)"
    )
    p.add_argument(
        "--rate", type=positive(float), default=5.0, help="epochs per INS per wall-clock second (default 5)"
    )
    p.add_argument(
        "--speed",
        type=positive(float),
        default=60.0,
        help="voyage seconds per wall-clock second (default 60; 1 = real time)",
    )
    p.add_argument("--seed", type=int, default=None, help="random seed of the voyage (default: the clock's)")
    p.add_argument(
        "--fault",
        action="append",
        metavar="KIND:INS:SIZE[:AT]",
        help="a fault of one INS's position, AT in voyage time after the start, as in `trinav simulate`:"
        " step:2:3000:5min; repeatable",
    )
    p.set_defaults(func=cmd_demo)
    _module_commands(sub, only)
    for p in sub.choices.values():  # also after COMMAND; SUPPRESS keeps a value given before it
        p.add_argument("--log-level", default=argparse.SUPPRESS, choices=LOG_LEVELS, help="as before COMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(only=set(argv))
    args = parser.parse_args(argv)
    _setup_logging(args.log_level)
    try:
        return int(args.func(args))
    except ConfigError as err:
        print(f"trinav: configuration error: {err}", file=sys.stderr)
        return EXIT_CONFIG
    except TrinavError as err:
        print(f"trinav: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
