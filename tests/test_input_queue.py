"""The queue between the input threads and the loop is bounded: a loop that falls behind
(here: not running at all) drops the newest readings, counted per INS, and memory stays
bounded; the loop then takes what waited."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from conftest import PtyPair
from expected import gga
from test_service import wait_for

from trinav.config import parse
from trinav.service.daemon import Daemon
from trinav.service.notify import Notifier


@pytest.mark.timeout(60)
def test_a_stalled_loop_drops_readings_counted_per_ins(tmp_path: Path, three_ins: list[PtyPair]) -> None:
    config = parse(
        {
            "sampling": {"interval": 1.0, "window": 10.0, "max_age": 0.5},
            "state": {"path": str(tmp_path / "state.sqlite")},
            "ins": [
                {"name": f"INS-{j + 1}", "driver": "nmea0183", "port": p.path, "baudrate": 115200}
                for j, p in enumerate(three_ins)
            ],
        },
        str(tmp_path / "trinav.toml"),
    )
    daemon = Daemon(config, notifier=Notifier(None), input_queue=40)
    daemon.start()  # the input threads read; the loop is not running yet
    try:
        wait_for(lambda: all(src.connected for src in daemon.sources), 10, "the ports open")
        # a burst of GGA 10 ms apart (plausible times, as from a serial server that stalled):
        # one reading each, no untimed sentence whose time would follow the monotonic clock
        t0, step, epochs = float(int(time.time())), 0.01, 150
        three_ins[1].write("".join(gga(t0 + k * step, 59.9, 10.7) for k in range(epochs)))
        # 40 wait, every other one is dropped
        wait_for(lambda: sum(daemon.input_drops.values()) == epochs - 40, 20, "the readings dropped")
        assert daemon.readings.qsize() == 40
        assert set(daemon.input_drops) == {1}  # all of INS-2, the only one that spoke
        dropped = daemon.input_drops[1]
        data = daemon.snapshot()
        assert data["input"] == {"queue": 40, "waiting": 40, "dropped": {"INS-2": dropped}}
        assert f"{dropped} readings dropped" in daemon.status_line()

        loop = threading.Thread(target=daemon.run_forever, name="loop", daemon=True)
        loop.start()
        wait_for(lambda: daemon.readings.qsize() == 0, 10, "the loop takes what waited")
        later = t0 + epochs * step + 0.5
        three_ins[1].write(gga(later, 59.9, 10.7))
        wait_for(
            lambda: (r := daemon.pipeline.last_reading[1]) is not None and abs(r.time - later) < 1e-6,
            10,
            "a new reading through the loop",
        )
        assert daemon.input_drops[1] == dropped  # nothing more dropped once the loop runs
    finally:
        daemon.stop.set()
        daemon.shutdown()
