#!/usr/bin/env python3
"""The live daemon's memory over a long run: ``trinav run`` on ptys, three INS fed in real
time, 1 s ticks and a short window, its RSS sampled every minute.  Once the window is full
(``--window`` seconds after the first tick) the RSS should stay flat.  A figure, not an
assertion (bench/README.md).

    .venv/bin/python bench/live_rss.py --seconds 3600 --window 600 --json /tmp/rss.json
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import _proc_cpu, _proc_status, _pty, config, trinav

BATCH = 60.0  # s of voyage simulated at a time, so that an hour is never all in memory


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3600.0, help="length of the feed")
    parser.add_argument("--window", type=float, default=600.0, help="the estimator's window, s")
    parser.add_argument("--rate", type=float, default=20.0, help="epochs a second per INS")
    parser.add_argument("--every", type=float, default=60.0, help="s between two RSS samples")
    parser.add_argument("--json", type=Path, help="also write the samples here")
    args = parser.parse_args()

    from trinav.tools.simulator import nmea_lines, simulate

    with tempfile.TemporaryDirectory() as d:
        ours = [_pty() for _ in range(4)]
        cfg = config(
            Path(d) / "live.toml", 1, args.window, output=ours[3][2], max_age=0.2,
            ports=[p[2] for p in ours[:3]], out_driver="serial",
        )  # fmt: skip
        proc = subprocess.Popen(
            trinav("run", "--config", cfg), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        stop = threading.Event()
        ticks = [0]

        def drain_output() -> None:  # the serial output must be read, or the daemon drops
            while not stop.is_set():
                ready, _, _ = select.select([ours[3][0]], [], [], 0.2)
                if ready:
                    ticks[0] += os.read(ours[3][0], 65536).count(b"$PTNVA")

        reader = threading.Thread(target=drain_output, name="rss-output", daemon=True)
        reader.start()
        time.sleep(2.0)  # the daemon opens its ports
        start = float(int(time.time()) + 1)
        samples: list[dict[str, float]] = []
        next_sample = start
        t = start
        while t < start + args.seconds:
            span = min(BATCH, start + args.seconds - t)
            voyage = simulate(t, span, args.rate, seed=int(t) % 1000)
            feeds = [list(nmea_lines(voyage, j)) for j in range(3)]
            for i in range(len(voyage)):
                due = t + i / args.rate
                if due >= next_sample:
                    samples.append(
                        {
                            "elapsed s": round(due - start, 1),
                            "rss MiB": _proc_status(proc.pid, "VmRSS") / 1024,
                            "cpu s": _proc_cpu(proc.pid),
                            "ticks": ticks[0] / 3,
                        }
                    )
                    print(json.dumps(samples[-1]), flush=True)
                    next_sample += args.every
                delay = due - time.time()
                if delay > 0:
                    time.sleep(delay)
                for j in range(3):
                    os.write(ours[j][0], "".join(line for _, line in feeds[j][3 * i : 3 * i + 3]).encode())
            t += span
        samples.append(
            {
                "elapsed s": round(time.time() - start, 1),
                "rss MiB": _proc_status(proc.pid, "VmRSS") / 1024,
                "cpu s": _proc_cpu(proc.pid),
                "ticks": ticks[0] / 3,
            }
        )
        print(json.dumps(samples[-1]), flush=True)
        peak = _proc_status(proc.pid, "VmHWM") / 1024
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        stop.set()
        reader.join(2)
        full = [s for s in samples if s["elapsed s"] >= args.window + 60]
        summary = {
            "window s": args.window,
            "peak MiB": peak,
            "rss after the window filled, min MiB": min((s["rss MiB"] for s in full), default=float("nan")),
            "rss after the window filled, max MiB": max((s["rss MiB"] for s in full), default=float("nan")),
        }
        print(json.dumps(summary))
        if args.json:
            args.json.write_text(json.dumps({"samples": samples, "summary": summary}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
