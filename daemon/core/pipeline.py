"""The pipeline: readings → sampler → estimator → emitter → sentences.

``run`` (daemon/service/daemon.py) and ``analyze`` (below) are this same object wired to a
different clock and different sources.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Generic, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from trinav.config import SENTENCE_KINDS, Config
from trinav.core import alerts as alert_kinds
from trinav.core.alerts import AlertKind, Alerts
from trinav.core.clock import DataClock
from trinav.core.emitter import ALERT_KINDS, FUSED_KINDS, PROPRIETARY_KINDS, Emitter, Sentence
from trinav.core.estimator import Estimator
from trinav.core.fusion import Fusion
from trinav.core.integrity import Integrity
from trinav.core.records import INVALID, FusedFix, InsIndices, Reading, ReadingBlock, Sample
from trinav.core.sampler import Sampler

log = logging.getLogger("trinav.core.pipeline")

KeyT = TypeVar("KeyT", float, tuple[int, float])  # what orders ticks and epochs

# blocks, and readings in them, added before their last readings are looked at unasked
UNSEEN_BLOCKS = 64
UNSEEN_ROWS = 4096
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
        configured = [entry.apriori for entry in config.ins]  # a priori RMSE from the config
        self.estimator = Estimator(n, config.estimator, config.sampling, configured)
        self.emitter = Emitter(
            config.emitter.manufacturer,
            config.estimator.probability,
            config.sampling.min_samples,
            config.fusion.talker,
        )
        self.integrity = Integrity(
            n,
            config.integrity,
            config.sampling.window,
            config.sampling.min_samples,
            configured,
        )
        self.fusion = Fusion(
            n, config.fusion.blend_time, config.sampling.min_samples, config.estimator.probability
        )
        self.alerts = Alerts(config.alerts, config.fusion.talker, config.emitter.manufacturer)
        self.last: TickResult | None = None
        # each INS's last reading, made a Reading only when asked for (the status, once a tick):
        # the blocks added since then wait as they came, at most UNSEEN_BLOCKS or UNSEEN_ROWS
        self._last_reading: list[Reading | None] = [None] * n
        self._unseen: list[ReadingBlock] = []
        self._unseen_rows = 0
        self.indices: list[InsIndices | None] = [None] * n  # the current estimates (fusion weights)
        self.fused: FusedFix | None = None
        # a priori RMSE per INS (lat m, lon m, hdg deg): from the config, then the larger of it
        # and every valid estimate (the seed's conclusion); the state store persists it
        self.apriori: list[list[float | None]] = [list(prior) for prior in configured]
        self._started = False  # some INS delivered at a tick: from then on alerts are meaningful
        self._alert_ins_invalid = [alert_kinds.ins_invalid(j) for j in range(1, n + 1)]
        self._alert_limit = [
            alert_kinds.limit_exceeded(j, config.alerts.alert_limit_m) for j in range(1, n + 1)
        ]
        self._alert_clamped = [alert_kinds.clamped(j) for j in range(1, n + 1)]
        # the alerts _conditions sets at every tick, in its order, and its last answer:
        # the same flags again give the same mapping, not a new one to build and compare
        ordered: list[AlertKind] = []
        for j in range(n):
            ordered += (self._alert_ins_invalid[j], self._alert_limit[j], self._alert_clamped[j])
        if n >= 3:
            ordered.append(alert_kinds.FEWER_THAN_THREE)
        self._alert_kinds = (*ordered, alert_kinds.FEWER_THAN_TWO)
        self._alert_flags: tuple[bool, ...] = ()
        self._alert_conditions: dict[AlertKind, bool] = {}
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

    def begin(self, t: float) -> None:
        """Recorded data: the first reading's time ``t`` starts the schedules; a tick
        exactly on it is sampled (the daemon's first tick is after its start instead)."""
        self.sampler.start(t, at_first_reading=True)
        if self.epochs is not None:
            self.epochs.start(t)

    def add_block(self, block: ReadingBlock) -> None:
        """Live: what arrived; ``advance`` resolves the ticks and epochs it completes."""
        self.sampler.add_block(block)
        if self.epochs is not None:
            self.epochs.add_block(block)
        self._note_last_readings(block)

    def _note_last_readings(self, block: ReadingBlock) -> None:
        if len(block):
            self._unseen.append(block)
            self._unseen_rows += len(block)
            if len(self._unseen) >= UNSEEN_BLOCKS or self._unseen_rows >= UNSEEN_ROWS:
                self._fold_last_readings()

    @property
    def last_reading(self) -> list[Reading | None]:
        """Each INS's last reading added, None before its first."""
        if self._unseen:
            self._fold_last_readings()
        return self._last_reading

    def _fold_last_readings(self) -> None:
        """The blocks added since the last look, newest first, until every INS is found."""
        # the loop's thread only: it adds the blocks, and its status snapshot asks
        missing = set(range(len(self._last_reading)))
        for block in reversed(self._unseen):
            for j, row in block.last_rows().items():
                if j in missing:
                    missing.discard(j)
                    self._last_reading[j] = block.reading(row)
            if not missing:
                break
        self._unseen, self._unseen_rows = [], 0

    def next_due(self) -> float | None:
        """The earliest clock at which ``advance`` can give a result (None: not scheduled)."""
        due = self.sampler.next_tick
        epochs = self.epochs
        if epochs is not None and (due is None or (epochs.next_tick is not None and epochs.next_tick < due)):
            due = epochs.next_tick
        return due

    def feed(self, block: ReadingBlock, now: npt.NDArray[np.float64]) -> list[Result]:
        """Recorded data: the block's readings one after the other, ``advance(now[row])``
        after each row (``now`` never decreasing, so the epochs' step-back reset does not
        arise).  Both samplers resolve the block at once (``Sampler.resolve``); the results
        come in the order of the rows that resolve them, a tick before an epoch of the same
        time, as ``advance`` after each row gives them."""
        ticks, tick_rows = self.sampler.resolve(block, now)
        epochs = self.epochs
        if epochs is None:
            results: list[Result] = [self._tick(sample) for sample in ticks]
        else:
            samples, epoch_rows = epochs.resolve(block, now)
            results = self._in_order(
                ticks,
                list(zip(tick_rows.tolist(), [t.tick for t in ticks], strict=True)),
                samples,
                list(zip(epoch_rows.tolist(), [e.tick for e in samples], strict=True)),
            )
        self._note_last_readings(block)
        return results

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
        return self._in_order(ticks, [t.tick for t in ticks], samples, [e.tick for e in samples])

    def _in_order(
        self,
        ticks: Sequence[Sample],
        tick_keys: Sequence[KeyT],
        epochs: Sequence[Sample],
        epoch_keys: Sequence[KeyT],
    ) -> list[Result]:
        """The ticks and the fusion epochs run in the order of their keys (time, or the row
        that resolved them and time), a tick before an epoch of the same key."""
        results: list[Result] = []
        i = k = 0
        while i < len(ticks) or k < len(epochs):
            if k >= len(epochs) or (i < len(ticks) and tick_keys[i] <= epoch_keys[k]):
                results.append(self._tick(ticks[i]))
                i += 1
            else:
                results.append(self._epoch(epochs[k]))
                k += 1
        return results

    def _ticks(self, now: float) -> Iterable[TickResult]:
        for sample in self.sampler.due(now):
            yield self._tick(sample)

    def assess(self, sample: Sample) -> tuple[list[InsIndices], list[str]]:
        """One tick through the estimator and the integrity marks: the INS that failed the
        integrity test (invalid through doubtful marks, not merely silent) at the previous
        tick are left out of the mean the windows learn from."""
        integrity = self.integrity
        excluded = {j for j, mark in enumerate(integrity.marks) if mark == INVALID and integrity.failed[j]}
        indices = self.estimator.update(sample, excluded)
        marks = self.integrity.update(sample.fixes, indices)
        self.indices = list(indices)
        return indices, marks

    def _tick(self, sample: Sample) -> TickResult:
        indices, marks = self.assess(sample)
        self.update_apriori(indices)
        kinds = self.kinds
        sentences: list[Sentence] = []
        if kinds & PROPRIETARY_KINDS:
            sentences = self.emitter.render(indices, [tuple(a) for a in self.apriori], marks, kinds)  # type: ignore[misc]  # three floats or None per INS, as render takes
        conditions = self._conditions(sample, indices, marks)
        for kind, text in self.alerts.update(sample.tick, conditions):
            if kind in kinds:
                sentences.append(Sentence(kind, text, sample.tick))
        result = TickResult(sample.tick, sample, indices, sentences, marks)
        self.last = result
        return result

    def _epoch(self, sample: Sample) -> EpochResult:
        integrity = self.integrity
        # the last tick's fault test undecided: an INS failed it and is not the suspect
        doubtful = any(not integrity.suspect[j] for j in integrity.undecided)
        fix = self.fusion.update(sample.tick, sample.fixes, integrity.marks, self.indices, doubtful)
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
        """Each alert's condition at this tick (none before some INS delivered)."""
        if not self._started:
            self._started = any(f.lat is not None and f.lon is not None for f in sample.fixes)
            if not self._started:
                return {}
        limit = self.config.alerts.alert_limit_m
        flags: list[bool] = []
        valid = 0
        for fix, ix, mark in zip(sample.fixes, indices, marks, strict=True):
            invalid = mark == INVALID
            valid += fix.lat is not None and fix.lon is not None and not invalid
            shown = ix.valid and not invalid
            lat, lon = ix.lat, ix.lon
            flags += (
                invalid,
                shown and max(lat.limiting_error or 0.0, lon.limiting_error or 0.0) > limit,
                shown and (lat.clamped or lon.clamped or ix.hdg.clamped),
            )
        if len(indices) >= 3:
            flags.append(valid < 3)
        flags.append(valid < 2)
        if tuple(flags) != self._alert_flags:
            self._alert_flags = tuple(flags)
            self._alert_conditions = dict(zip(self._alert_kinds, flags, strict=True))
        return self._alert_conditions

    def update_apriori(self, indices: list[InsIndices]) -> None:
        min_n = self.config.sampling.min_samples
        for ix in indices:
            if not ix.valid:
                continue
            prior = self.apriori[ix.ins]
            for c, channel in enumerate((ix.lat, ix.lon, ix.hdg)):
                rmse, known = channel.rmse, prior[c]
                if rmse is not None and channel.n >= min_n and (known is None or rmse > known):
                    prior[c] = rmse


def merged(streams: Sequence[Iterable[Reading]]) -> Iterable[Reading]:
    """One time-ordered stream of the readings of several logs."""
    if len(streams) == 1:
        return streams[0]
    return heapq.merge(*streams, key=lambda r: r.time)


MERGE_BATCH = 4096  # readings a block when the per-reading merge has to take over


def merged_blocks(streams: Sequence[Iterable[ReadingBlock]]) -> Iterator[ReadingBlock]:
    """``merged`` over column blocks: the readings in the order ``merged`` gives them.

    Time-ordered streams are merged a block at a time (what no stream can still precede is
    sorted out, ties in stream order as heapq.merge breaks them); a stream found out of
    order hands the rest to ``merged`` itself, reading by reading."""
    if len(streams) == 1:
        yield from streams[0]
        return
    sources = [iter(s) for s in streams]
    pending = [ReadingBlock.empty() for _ in streams]
    live = [True] * len(streams)

    def pull(j: int) -> bool:
        """Append stream j's next block; False at its end or when it is out of order."""
        for block in sources[j]:
            if not len(block):
                continue
            t = block.time
            ordered = bool(np.all(t[1:] >= t[:-1])) and (not len(pending[j]) or t[0] >= pending[j].time[-1])
            pending[j] = ReadingBlock.concat([pending[j], block])
            return ordered
        live[j] = False
        return True

    for j in range(len(streams)):
        if not pull(j):
            yield from _merge_rest(sources, pending)
            return
    while True:
        for j in range(len(streams)):
            while live[j] and not len(pending[j]):
                if not pull(j):
                    yield from _merge_rest(sources, pending)
                    return
        heads = [p.time[-1] for j, p in enumerate(pending) if live[j] and len(p)]
        if not any(len(p) for p in pending):
            return
        limit = min(heads) if heads else math.inf
        parts = []
        for j, p in enumerate(pending):
            cut = int(np.searchsorted(p.time, limit, side="left")) if heads else len(p)
            if cut:
                parts.append(p.take(slice(0, cut)))
                pending[j] = p.take(slice(cut, None))
        if parts:
            block = ReadingBlock.concat(parts)
            yield block.take(np.argsort(block.time, kind="stable"))  # ties: stream order
        for j, p in enumerate(pending):  # the streams that hold the limit back read on
            if live[j] and len(p) and p.time[-1] == limit and not pull(j):
                yield from _merge_rest(sources, pending)
                return


def _merge_rest(sources: list[Iterator[ReadingBlock]], pending: list[ReadingBlock]) -> Iterator[ReadingBlock]:
    def readings(j: int) -> Iterator[Reading]:
        yield from pending[j].readings()
        for block in sources[j]:
            yield from block.readings()

    batch: list[Reading] = []
    for reading in merged([readings(j) for j in range(len(sources))]):
        batch.append(reading)
        if len(batch) >= MERGE_BATCH:
            yield ReadingBlock.of(batch)
            batch = []
    if batch:
        yield ReadingBlock.of(batch)


R = TypeVar("R")


class Schedule(Protocol[R]):
    """What ``OfflineRun`` drives: a pipeline (its results) or a bare sampler (its samples)."""

    def begin(self, t: float) -> None: ...
    def feed(self, block: ReadingBlock, now: npt.NDArray[np.float64]) -> list[R]: ...
    def advance(self, now: float) -> list[R]: ...


class OfflineRun(Generic[R]):
    """Recorded readings through a schedule on the data's own clock, as ``analyze`` runs them.

    Reading by reading: the clock observes it, the schedule adds it (the first one starts
    the schedules, ``begin``) and advances to the clock; the end of the data resolves the
    ticks still waiting (``finish``: the clock moved on by ``max_age``).  ``feed`` hands the
    schedule a block with the clock after each of its rows, and the schedule resolves the
    block at once with the same results.  ``start`` starts the schedules at a given time
    instead of the first reading's (a reference track scheduled with the INS it is compared
    with)."""

    def __init__(self, schedule: Schedule[R], max_age: float, start: float | None = None) -> None:
        self.schedule = schedule
        self.max_age = max_age
        self.clock = DataClock()
        self._start = start

    def feed(self, block: ReadingBlock) -> list[R]:
        if not len(block):
            return []
        clock = self.clock
        now = clock.running(block.time)
        if clock.latest is None:  # the first reading starts the schedules
            self.schedule.begin(float(block.time[0]) if self._start is None else self._start)
        results = self.schedule.feed(block, now)
        clock.observe_until(float(now[-1]))
        return results

    def finish(self) -> list[R]:
        """The end of the data resolves the ticks still waiting."""
        if self.clock.latest is None:
            return []
        return self.schedule.advance(self.clock.latest + self.max_age)
