"""``trinav run``: the pipeline on live sources and the data-anchored clock."""

from __future__ import annotations

import logging
import queue
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType

from trinav.clock import LiveClock
from trinav.config import Config
from trinav.drivers.base import Source, open_sources
from trinav.outputs import Output, make_outputs
from trinav.pipeline import Pipeline, TickResult
from trinav.records import Reading

log = logging.getLogger("trinav.service")

LOOP_PERIOD = 0.05  # s: the longest the loop sleeps before looking at the clock again


class Daemon:
    def __init__(self, config: Config, outputs: list[Output] | None = None) -> None:
        self.config = config
        self.pipeline = Pipeline(config)
        self.clock = LiveClock()
        self.sources: list[Source] = open_sources(config.ins)
        self.outputs = outputs if outputs is not None else make_outputs(config.outputs)
        self.readings: queue.SimpleQueue[Reading] = queue.SimpleQueue()
        self.stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.on_tick: list[Callable[[TickResult], None]] = []
        self.on_loop: list[Callable[[], None]] = []

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        for out in self.outputs:
            out.start()
        for src in self.sources:
            t = threading.Thread(
                target=src.run, args=(self.readings.put, self.stop), name=f"input:{src.name}", daemon=True
            )
            t.start()
            self._threads.append(t)
        self.pipeline.sampler.start(self.clock.now())

    def install_signal_handlers(self) -> None:
        def stop(signum: int, frame: FrameType | None) -> None:
            log.info("signal %d: stopping", signum)
            self.stop.set()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)

    def run_forever(self) -> None:
        """The loop: readings in, ticks out, until ``stop`` is set."""
        readings = self.readings
        pipeline = self.pipeline
        clock = self.clock
        while not self.stop.is_set():
            try:
                reading = readings.get(timeout=LOOP_PERIOD)
            except queue.Empty:
                reading = None
            while reading is not None:
                clock.observe(reading)
                pipeline.add(reading)
                try:
                    reading = readings.get_nowait()
                except queue.Empty:
                    reading = None
            now = clock.now()
            if clock.stepped_back():
                log.warning("the INS clock stepped back; restarting the tick schedule")
                pipeline.sampler.reset_schedule(now)
            for result in pipeline.advance(now):
                for out in self.outputs:
                    out.send(result.sentences)
                for hook in self.on_tick:
                    hook(result)
            for loop_hook in self.on_loop:
                loop_hook()

    def shutdown(self) -> None:
        """Safe to call twice."""
        self.stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        for src in self.sources:
            src.shutdown()
        for out in self.outputs:
            out.shutdown()

    def rejects(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for src in self.sources:
            for reason, count in src.rejects.snapshot().items():
                total[reason] = total.get(reason, 0) + count
        return total


def run(config: Config) -> int:
    daemon = Daemon(config)
    daemon.install_signal_handlers()
    daemon.start()
    log.info(
        "running: %d INS, interval %g s, window %g s, %d outputs",
        len(config.ins),
        config.sampling.interval,
        config.sampling.window,
        len(daemon.outputs),
    )
    try:
        daemon.run_forever()
    finally:
        daemon.shutdown()
    return 0


def wall() -> float:
    return time.time()
