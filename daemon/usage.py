"""The command line's user errors: one clear line on stderr and exit status 2, never a
traceback.  Shared by the ``trinav`` command (daemon/cli.py) and the commands that live in
their own module (report, simulate, …), which cli imports: so these rules live here, below
both, and no command module imports cli."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import NoReturn

EXIT_CONFIG = 2  # a user error: a bad configuration, argument or log


def unreadable_log(path: str) -> str | None:
    """Why ``path`` cannot be analyzed (one line), or None."""
    import os

    if not os.path.lexists(path):
        return f"{path}: no such log"
    if os.path.isdir(path):
        return f"{path}: is a directory, not a log"
    try:
        with open(path, "rb") as fh:
            if not fh.read(1):
                return f"{path}: the log is empty"
    except OSError as err:
        return f"{path}: cannot read the log: {err.strerror or err}"
    return None


def why_no_tick(rejects: dict[str, int], n_logs: int, n_ins: int, read_any: bool, interval: float) -> str:
    """What an analyze run that gave no tick says about it."""
    if read_any:
        return f"the readings of the logs span no tick (every {interval:g} s on UTC multiples)"
    if rejects.get("no_date"):
        return "the logs carry no date (no RMC or ZDA before their positions): give --date YYYY-MM-DD"
    if n_logs == 1 and n_ins > 1 and rejects.get("unsupported"):
        return (
            f"one log for {n_ins} [[ins]] needs TAG blocks whose s: names each [[ins]] (its tag_source,"
            " by default its name); or give one log per [[ins]], in their order"
        )
    return "no timed position sentence (GGA, RMC, GLL, GNS, 129025/129029) was read from the logs"


def one_line_errors(parser: argparse.ArgumentParser) -> None:
    """A usage error of this command in one line on stderr (no usage block), exit status 2."""

    def error(message: str) -> NoReturn:
        parser.exit(EXIT_CONFIG, f"{parser.prog}: {message} (see --help)\n")

    parser.error = error  # type: ignore[method-assign]  # argparse has no hook for its message


def positive(kind: type[float] | type[int]) -> Callable[[str], float]:
    """An argparse type: a finite number > 0 of ``kind``."""

    def convert(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
        return value

    convert.__name__ = kind.__name__  # argparse names the type in its message
    return convert
