"""``trinav demo``: the embedded default, no hardware.

Three simulated INS (trinav.simulator: Schuler and 24 h oscillations, Gauss–Markov drift and
noise, INS-2 the least precise) write NMEA 0183 in real time into three virtual serial
ports (ptys); the daemon — the same ``Daemon`` as ``trinav run`` — reads them and prints the
emitted sentences on stdout.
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

from trinav.config import parse
from trinav.service import Daemon
from trinav.simulator import all_lines, simulate
from trinav.status import demo_status_path

log = logging.getLogger("trinav.demo")

SIMULATED_HOURS = 6.0


def _feed(masters: list[int], rate: float, speed: float, stop: threading.Event) -> None:
    """Write the voyage's lines at ``rate`` lines per INS per wall second, the voyage's clock
    running ``speed`` times faster than the wall clock."""
    wall0 = math.ceil(time.time()) + 1.0
    start = wall0
    voyage = simulate(start, SIMULATED_HOURS * 3600.0, rate / speed, seed=int(start) % 100_000)
    for t, ins, line in all_lines(voyage):
        delay = wall0 + (t - start) / speed - time.time()
        if delay > 0 and stop.wait(delay):
            return
        try:
            os.write(masters[ins], line.encode("ascii"))
        except OSError:
            return
    stop.set()


def demo(
    duration: float | None = None, interval: float = 60.0, rate: float = 5.0, speed: float = 60.0
) -> int:
    ptys = [pty.openpty() for _ in range(3)]
    for master, slave in ptys:
        tty.setraw(master)
        tty.setraw(slave)
    ports = [os.ttyname(slave) for _, slave in ptys]
    config = parse(
        {
            # a short interval and window so that indices appear within a minute; the
            # correlation interval is shortened with them (the defaults are for hourly ticks)
            "sampling": {
                "interval": interval,
                "window": 300 * interval,
                "max_age": 2.0 * speed / rate,  # two epochs of the (accelerated) voyage
                "min_samples": 10,
            },
            "estimator": {"correlation_interval": 10 * interval},
            "ins": [
                {"name": f"SIM-{j + 1}", "driver": "nmea0183", "port": port, "baudrate": 115200}
                for j, port in enumerate(ports)
            ],
            "output": [{"driver": "stdout"}],
            "state": {"path": ""},  # never persist the simulation into a real installation
        },
        "<demo>",
    )
    print(
        f"trinav demo: simulated INS on {', '.join(ports)}; the voyage runs {speed:g}x faster than the wall"
        f" clock, a tick every {interval:g} s of voyage time",
        file=sys.stderr,
    )
    print("trinav demo: status A (valid) once 10 ticks are in the window; Ctrl-C stops", file=sys.stderr)
    daemon = Daemon(config)
    daemon.status_file = demo_status_path()  # `trinav status` finds the demo there
    print(f"trinav demo: `trinav status` reads {daemon.status_file}", file=sys.stderr)
    daemon.install_signal_handlers()
    feeder = threading.Thread(
        target=_feed, args=([m for m, _ in ptys], rate, speed, daemon.stop), name="demo-feeder", daemon=True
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
