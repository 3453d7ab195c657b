"""The pipeline: readings → sampler → estimator → emitter → sentences.

``run`` (daemon/service.py) and ``analyze`` (below) are this same object wired to a
different clock and different sources.
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field, replace

from trinav import alerts as alert_kinds
from trinav.alerts import AlertKind, Alerts
from trinav.clock import DataClock
from trinav.config import SENTENCE_KINDS, Config
from trinav.drivers.base import RejectCounter, read_logs
from trinav.emitter import ALERT_KINDS, FUSED_KINDS, PROPRIETARY_KINDS, Emitter, Sentence
from trinav.estimator import Estimator
from trinav.fusion import fuse
from trinav.integrity import Integrity
from trinav.outputs import Output
from trinav.records import INVALID, FusedFix, InsIndices, Reading, Sample
from trinav.sampler import Sampler

log = logging.getLogger("trinav.pipeline")

EPOCH_STEP_BACK = 5.0  # s: a fusion epoch this far ahead of the clock means the clock stepped back


@dataclass(slots=True)
class TickResult:
    """An accuracy tick: the sample, every INS's indices and integrity mark, the sentences."""

    tick: float
    sample: Sample
    indices: list[InsIndices]
    sentences: list[Sentence] = field(default_factory=list)
    marks: list[str] = field(default_factory=list)


@dataclass(slots=True)
class EpochResult:
    """A fusion epoch (``position_rate``, between and at ticks): the fused fix and its
    sentences, with the alert repetitions due.  Not a tick: it carries no sample for the
    estimator or the state store."""

    tick: float
    fused: FusedFix | None
    sentences: list[Sentence] = field(default_factory=list)


Result = TickResult | EpochResult


class Pipeline:
    def __init__(self, config: Config, kinds: Collection[str] | None = None) -> None:
        self.config = config
        n = len(config.ins)
        self.sampler = Sampler(n, config.sampling)
        self.estimator = Estimator(n, config.estimator, config.sampling)
        self.emitter = Emitter(
            config.emitter.manufacturer,
            config.estimator.probability,
            config.sampling.min_samples,
            config.fusion.talker,
        )
        self.integrity = Integrity(n, config.integrity)
        self.alerts = Alerts(config.alerts, config.fusion.talker, config.emitter.manufacturer)
        self.last: TickResult | None = None
        self.last_reading: list[Reading | None] = [None] * n
        self.indices: list[InsIndices | None] = [None] * n  # the current estimates (fusion weights)
        self.fused: FusedFix | None = None
        # a priori RMSE per INS (lat m, lon m, hdg deg): from the config, then the larger of it
        # and every valid estimate (the seed's conclusion); the state store persists it
        self.apriori: list[list[float | None]] = [list(entry.apriori) for entry in config.ins]
        self._started = False  # some INS delivered at a tick: from then on alerts are meaningful
        self._alert_ins_invalid = [alert_kinds.ins_invalid(j) for j in range(1, n + 1)]
        self._alert_limit = [
            alert_kinds.limit_exceeded(j, config.alerts.alert_limit_m) for j in range(1, n + 1)
        ]
        self._alert_clamped = [alert_kinds.clamped(j) for j in range(1, n + 1)]
        self.epochs: Sampler | None = None
        self.kinds: frozenset[str] = frozenset()
        if kinds is None:
            wanted = {k for out in config.outputs for k in out.sentences}
            kinds = wanted or SENTENCE_KINDS  # no output configured: render everything
        self.select(kinds)

    def select(self, kinds: Collection[str]) -> None:
        """Render only the sentence kinds some output takes; fuse only if someone wants it."""
        self.kinds = frozenset(kinds)
        if self.kinds & (FUSED_KINDS | ALERT_KINDS):
            if self.epochs is None:
                rate = self.config.fusion.position_rate
                self.epochs = Sampler(
                    len(self.config.ins), replace(self.config.sampling, interval=1.0 / rate)
                )
        else:
            self.epochs = None

    def add(self, reading: Reading) -> None:
        self.sampler.add(reading)
        if self.epochs is not None:
            self.epochs.add(reading)
        self.last_reading[reading.ins] = reading

    def advance(self, now: float) -> list[Result]:
        """Every tick and fusion epoch the clock ``now`` resolves, in time order (a tick before
        an epoch of the same time): indices, marks, fused fixes and their sentences."""
        next_tick = self.sampler.next_tick
        epochs = self.epochs
        if epochs is None:
            if next_tick is not None and now < next_tick:
                return []  # the common case, kept cheap for analyze's per-reading calls
            return list(self._ticks(now))
        next_epoch = epochs.next_tick
        if next_tick is not None and now < next_tick and next_epoch is not None and now < next_epoch:
            if next_epoch - now <= EPOCH_STEP_BACK + epochs.interval:
                return []
            epochs.reset_schedule(now)  # the live clock stepped back (the service resets the ticks)
            return []
        ticks = self.sampler.due(now) if next_tick is None or now >= next_tick else []
        samples = epochs.due(now) if next_epoch is None or now >= next_epoch else []
        results: list[Result] = []
        i = k = 0
        while i < len(ticks) or k < len(samples):
            if k >= len(samples) or (i < len(ticks) and ticks[i].tick <= samples[k].tick):
                results.append(self._tick(ticks[i]))
                i += 1
            else:
                results.append(self._epoch(samples[k]))
                k += 1
        return results

    def _ticks(self, now: float) -> Iterable[TickResult]:
        for sample in self.sampler.due(now):
            yield self._tick(sample)

    def _tick(self, sample: Sample) -> TickResult:
        indices = self.estimator.update(sample)
        self.update_apriori(indices)
        marks = self.integrity.update(sample.fixes, indices)
        self.indices = list(indices)
        kinds = self.kinds
        sentences: list[Sentence] = []
        if kinds & PROPRIETARY_KINDS:
            sentences = self.emitter.render(indices, [tuple(a) for a in self.apriori], marks, kinds)  # type: ignore[misc]
        conditions = self._conditions(sample, indices, marks)
        for kind, text in self.alerts.update(sample.tick, conditions):
            if kind in kinds:
                sentences.append(Sentence(kind, text, sample.tick))
        result = TickResult(sample.tick, sample, indices, sentences, marks)
        self.last = result
        return result

    def _epoch(self, sample: Sample) -> EpochResult:
        fix = fuse(
            sample.tick, sample.fixes, self.integrity.marks, self.indices, self.config.sampling.min_samples
        )
        self.fused = fix
        kinds = self.kinds
        sentences = self.emitter.render_fused(fix, kinds) if fix is not None and kinds & FUSED_KINDS else []
        for kind, text in self.alerts.repeat(sample.tick):
            if kind in kinds:
                sentences.append(Sentence(kind, text, sample.tick))
        return EpochResult(sample.tick, fix, sentences)

    def _conditions(
        self, sample: Sample, indices: list[InsIndices], marks: list[str]
    ) -> dict[AlertKind, bool]:
        delivering = [f.lat is not None and f.lon is not None for f in sample.fixes]
        if not self._started:
            self._started = any(delivering)
            if not self._started:
                return {}
        valid = sum(1 for d, m in zip(delivering, marks, strict=True) if d and m != INVALID)
        limit = self.config.alerts.alert_limit_m
        conditions: dict[AlertKind, bool] = {}
        for j, ix in enumerate(indices):
            conditions[self._alert_ins_invalid[j]] = marks[j] == INVALID
            shown = ix.valid and marks[j] != INVALID
            lim = max(ix.lat.limiting_error or 0.0, ix.lon.limiting_error or 0.0)
            conditions[self._alert_limit[j]] = shown and lim > limit
            conditions[self._alert_clamped[j]] = shown and (
                ix.lat.clamped or ix.lon.clamped or ix.hdg.clamped
            )
        if len(indices) >= 3:
            conditions[alert_kinds.FEWER_THAN_THREE] = valid < 3
        conditions[alert_kinds.FEWER_THAN_TWO] = valid < 2
        return conditions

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
    pipeline = Pipeline(config, kinds={k for out in outputs for k in out.kinds})
    clock = DataClock()
    ticks = 0
    first = True
    for reading in merged(read_logs(config.ins, paths, rejects, default_date)):
        clock.observe(reading)
        pipeline.add(reading)
        if first:
            pipeline.sampler.start(reading.time)
            if pipeline.epochs is not None:
                pipeline.epochs.start(reading.time)
            first = False
        for result in pipeline.advance(clock.now()):
            ticks += isinstance(result, TickResult)
            if result.sentences:
                for out in outputs:
                    out.write(result.sentences)
    if clock.latest is not None:  # the end of the data resolves the ticks still waiting
        for result in pipeline.advance(clock.latest + config.sampling.max_age):
            ticks += isinstance(result, TickResult)
            if result.sentences:
                for out in outputs:
                    out.write(result.sentences)
    return ticks, rejects
