"""The pipeline: readings → sampler → estimator → emitter → sentences.

``run`` (daemon/service.py) and ``analyze`` (below) are this same object wired to a
different clock and different sources.
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from trinav.clock import DataClock
from trinav.config import Config
from trinav.drivers.base import RejectCounter, read_logs
from trinav.emitter import Emitter, Sentence
from trinav.estimator import Estimator
from trinav.outputs import Output
from trinav.records import InsIndices, Reading, Sample
from trinav.sampler import Sampler

log = logging.getLogger("trinav.pipeline")


@dataclass(slots=True)
class TickResult:
    tick: float
    sample: Sample
    indices: list[InsIndices]
    sentences: list[Sentence] = field(default_factory=list)


class Pipeline:
    def __init__(self, config: Config) -> None:
        self.config = config
        n = len(config.ins)
        self.sampler = Sampler(n, config.sampling)
        self.estimator = Estimator(n, config.estimator, config.sampling)
        self.emitter = Emitter(config.emitter.manufacturer, config.estimator.probability, config.sampling.min_samples)
        self.last: TickResult | None = None
        self.last_reading: list[Reading | None] = [None] * n
        # a priori RMSE per INS (lat m, lon m, hdg deg): from the config, then the larger of it
        # and every valid estimate (the seed's conclusion); the state store persists it
        self.apriori: list[list[float | None]] = [list(entry.apriori) for entry in config.ins]

    def add(self, reading: Reading) -> None:
        self.sampler.add(reading)
        self.last_reading[reading.ins] = reading

    def advance(self, now: float) -> list[TickResult]:
        """Every tick the clock ``now`` resolves: its indices and sentences."""
        next_tick = self.sampler.next_tick
        if next_tick is not None and now < next_tick:
            return []  # the common case, kept cheap for analyze's per-reading calls
        results = []
        for sample in self.sampler.due(now):
            indices = self.estimator.update(sample)
            self.update_apriori(indices)
            sentences = self.emitter.render(indices, [tuple(a) for a in self.apriori])  # type: ignore[misc]
            results.append(TickResult(sample.tick, sample, indices, sentences))
        if results:
            self.last = results[-1]
        return results


    def update_apriori(self, indices: list[InsIndices]) -> None:
        min_n = self.config.sampling.min_samples
        for ix in indices:
            if not ix.valid:
                continue
            prior = self.apriori[ix.ins]
            for c, channel in enumerate((ix.lat, ix.lon, ix.hdg)):
                if channel.rmse is None or channel.n < min_n:
                    continue
                if prior[c] is None or channel.rmse > prior[c]:  # type: ignore[operator]
                    prior[c] = channel.rmse


def merged(streams: Sequence[Iterable[Reading]]) -> Iterable[Reading]:
    """One time-ordered stream of the readings of several logs."""
    if len(streams) == 1:
        return streams[0]
    return heapq.merge(*streams, key=lambda r: r.time)


def analyze(
    config: Config, paths: Sequence[str], outputs: Sequence[Output], default_date: str | None = None
) -> tuple[int, RejectCounter]:
    """The pipeline over recorded logs, clocked by the data's own time, as fast as it goes.

    Returns the number of ticks and the counts of rejected lines."""
    rejects = RejectCounter()
    pipeline = Pipeline(config)
    clock = DataClock()
    ticks = 0
    first = True
    for reading in merged(read_logs(config.ins, paths, rejects, default_date)):
        clock.observe(reading)
        pipeline.add(reading)
        if first:
            pipeline.sampler.start(reading.time)
            first = False
        for result in pipeline.advance(clock.now()):
            ticks += 1
            for out in outputs:
                out.write(result.sentences)
    if clock.latest is not None:  # the end of the data resolves the ticks still waiting
        for result in pipeline.advance(clock.latest + config.sampling.max_age):
            ticks += 1
            for out in outputs:
                out.write(result.sentences)
    return ticks, rejects
