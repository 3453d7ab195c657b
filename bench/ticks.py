#!/usr/bin/env python3
"""What a 1 s tick of ``trinav analyze`` costs, component by component, against its budget.

The budget is what the 1.0× throughput target (``gpsdecode -m`` on the day) leaves a tick.
Over the first 3 h of the benchmark day (10,800 ticks at 1 s, 24 h window) ``analyze`` runs
in-process once while every component's inputs and answers are recorded; then each component
is replayed alone into a fresh instance (built by a fresh ``Pipeline`` from the same
configuration, as ``analyze`` builds its own), CPU time, best of ``--runs``, and every replay
is checked to give what the recorded run gave before its figure is printed.  See
bench/README.md ("Per tick").

    .venv/bin/python bench/ticks.py            # alone
    .venv/bin/python bench/bench.py --only ticks
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import json
import operator
import os
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import numpy.typing as npt

import bench
from trinav.config import Config, load
from trinav.core import estimator as estimator_module
from trinav.core.emitter import PROPRIETARY_KINDS, Apriori, Emitter, Sentence
from trinav.core.estimator import Estimator
from trinav.core.integrity import Integrity
from trinav.core.pipeline import Pipeline, merged_blocks
from trinav.core.records import InsIndices, ReadingBlock, Sample
from trinav.core.sampler import Sampler
from trinav.core.sentences import Plan, SentenceSpec
from trinav.drivers.base import RejectCounter, read_log_blocks
from trinav.service.outputs import make_outputs
from trinav.tools import analyze as analyze_module
from trinav.tools.analyze import analyze

HEAD_BYTES = 1_814_400  # the first 3 h of each INS's log: 10,800 epochs of RMC + GGA + HDT
DAY_TICKS = 86_400  # the benchmark day at 1 s ticks: what the 1.0× target is a throughput of
RECORDED_SAMPLER = ("start", "add_block", "resolve", "due", "reset_schedule")


@dataclass(slots=True)
class Recording:
    """One ``analyze`` run's inputs to each component and their answers, in call order."""

    sampler: list[tuple[str, tuple[Any, ...], dict[str, Any], Any]] = field(default_factory=list)
    estimator: list[tuple[Sample, frozenset[int], list[InsIndices]]] = field(default_factory=list)
    dof: list[tuple[npt.NDArray[np.float64], float]] = field(default_factory=list)
    # the marks, and each INS's largest q of the tick's tests (on healthy INS every mark is
    # valid: the exceedance is what shows the tests computed the same)
    integrity: list[tuple[Sequence[object], list[InsIndices], tuple[list[str], tuple[float, ...]]]] = field(
        default_factory=list
    )
    assessed: list[tuple[Sample, list[InsIndices], list[str]]] = field(default_factory=list)
    render: list[tuple[list[InsIndices], list[Apriori], list[str] | None, frozenset[str], list[Sentence]]] = (
        field(default_factory=list)
    )
    rows: list[tuple[Plan, str, tuple[object, ...], str]] = field(default_factory=list)
    output: bytes = b""
    ticks: int = 0


def head(tmp: Path) -> list[str]:
    """The first 3 h of the day's three logs (``head -c 1814400`` of each)."""
    paths = []
    for j, log in enumerate(bench.logs()[:3], start=1):
        path = tmp / f"head{j}.nmea"
        with log.open("rb") as fh:
            path.write_bytes(fh.read(HEAD_BYTES))
        paths.append(str(path))
    return paths


def clear_caches() -> None:
    """Every lru cache of trinav's modules emptied, as a fresh process starts them: each
    timed run then fills them as ``analyze`` over the head does."""
    for name, module in list(sys.modules.items()):
        if name == "trinav" or name.startswith("trinav."):
            for value in vars(module).values():
                if callable(getattr(value, "cache_clear", None)) and hasattr(value, "cache_info"):
                    value.cache_clear()


def run_analyze(config: Config, paths: Sequence[str]) -> int:
    """``analyze`` in-process over ``paths`` into the configuration's outputs: the ticks."""
    outputs = make_outputs(config.outputs)
    try:
        ticks, _ = analyze(config, paths, outputs)
    finally:
        for out in outputs:
            out.shutdown()
    return ticks


def record(config: Config, paths: Sequence[str], output: Path) -> Recording:
    """``analyze`` once with each component's methods wrapped to keep their inputs and
    answers (copies of what the caller may change later)."""
    rec = Recording()
    depth = [0]  # the sampler's outermost calls only: one that calls another is one call

    def sampler_method(name: str) -> Callable[..., Any]:
        method = getattr(Sampler, name)

        def recorded(self: Sampler, *args: Any, **kwargs: Any) -> Any:
            depth[0] += 1
            try:
                answer = method(self, *args, **kwargs)
            finally:
                depth[0] -= 1
            if not depth[0]:
                rec.sampler.append((name, args, kwargs, answer))
            return answer

        return recorded

    update = Estimator.update

    def estimator_update(self: Estimator, sample: Sample, excluded: Collection[int] = ()) -> list[InsIndices]:
        answer = update(self, sample, excluded)
        rec.estimator.append((sample, frozenset(excluded), list(answer)))
        return answer

    autocorrelation_dof = estimator_module.autocorrelation_dof

    def dof(values: Sequence[float] | npt.NDArray[np.float64]) -> float:
        nu = autocorrelation_dof(values)
        rec.dof.append((np.array(values, dtype=np.float64), nu))  # a copy: a view of a window
        return nu

    integrity_update = Integrity.update

    def integrity(self: Integrity, fixes: Sequence[object], indices: Sequence[InsIndices]) -> list[str]:
        marks = integrity_update(self, fixes, indices)
        rec.integrity.append((fixes, list(indices), (list(marks), tuple(self.exceedance))))
        return marks

    assess = Pipeline.assess

    def assessed(self: Pipeline, sample: Sample) -> tuple[list[InsIndices], list[str]]:
        indices, marks = assess(self, sample)
        rec.assessed.append((sample, list(indices), list(marks)))
        return indices, marks

    render = Emitter.render

    def emitter_render(
        self: Emitter,
        indices: Sequence[InsIndices],
        apriori: Sequence[Apriori],
        marks: Sequence[str] | None = None,
        kinds: Collection[str] = PROPRIETARY_KINDS,
    ) -> list[Sentence]:
        sentences = render(self, indices, apriori, marks, kinds)
        copied_marks = list(marks) if marks is not None else None
        rec.render.append((list(indices), list(apriori), copied_marks, frozenset(kinds), list(sentences)))
        return sentences

    render_row = SentenceSpec.render_row

    def spec_render_row(self: SentenceSpec, address: str, row: Sequence[object]) -> str:
        text = render_row(self, address, row)
        rec.rows.append((self.plan, address, tuple(row), text))
        return text

    with contextlib.ExitStack() as patches:
        for name in RECORDED_SAMPLER:
            patches.enter_context(mock.patch.object(Sampler, name, sampler_method(name)))
        patches.enter_context(mock.patch.object(Estimator, "update", estimator_update))
        patches.enter_context(mock.patch.object(estimator_module, "autocorrelation_dof", dof))
        patches.enter_context(mock.patch.object(Integrity, "update", integrity))
        patches.enter_context(mock.patch.object(Pipeline, "assess", assessed))
        patches.enter_context(mock.patch.object(Emitter, "render", emitter_render))
        patches.enter_context(mock.patch.object(SentenceSpec, "render_row", spec_render_row))
        clear_caches()
        rec.ticks = run_analyze(config, paths)
    rec.output = output.read_bytes()
    return rec


Replay = Callable[[bool], list[Any]]  # a run: every answer (True), else only the last


def cpu(replay: Replay, keep: bool) -> tuple[float, list[Any]]:
    """CPU seconds of one run of ``replay`` (``time.process_time``), from empty caches."""
    clear_caches()
    t = time.process_time()
    answers = replay(keep)
    return time.process_time() - t, answers


def each(
    fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], state: Callable[[], Any] | None = None
) -> Replay:
    """``fn(*call)`` of every call in order, and with it ``state()`` after it if given.  The
    timed runs keep only the last answer, as ``analyze`` keeps none (a list of 10,800 answers
    costs the collector 5–10 % more), and read the state only at their end."""

    def once(keep: bool) -> list[Any]:
        if keep:
            if state is None:
                return [fn(*args) for args in calls]
            return [(fn(*args), state()) for args in calls]
        answer = None
        for args in calls:
            answer = fn(*args)
        return [answer if state is None else (answer, state())]

    return once


# --- the replays: each one component alone, into a fresh instance ----------------------------
def replay_reading(config: Config, paths: Sequence[str]) -> Replay:
    """The logs read as column blocks and merged in time order, as ``analyze`` reads them:
    the blocks that are not empty (the ones the sampler is given)."""

    def once(keep: bool) -> list[Any]:
        blocks = merged_blocks(read_log_blocks(config.ins, paths, RejectCounter(), None))
        if keep:
            return [block for block in blocks if len(block)]
        last = None
        for block in blocks:
            if len(block):
                last = block
        return [last]

    return once


def same_block(a: ReadingBlock, b: ReadingBlock) -> bool:
    """Every column equal, NaN (no value) where the other has NaN."""
    return all(
        np.array_equal(getattr(a, column.name), getattr(b, column.name), equal_nan=True)
        for column in dataclasses.fields(ReadingBlock)
    )


def replay_sampler(rec: Recording, fresh: Pipeline) -> Replay:
    """The pipeline's sampler's recorded calls (``start``, ``resolve`` a block, ``due`` at the end)."""
    sampler = fresh.sampler
    calls = [(getattr(sampler, name), args, kwargs) for name, args, kwargs, _ in rec.sampler]
    return each(lambda method, args, kwargs: method(*args, **kwargs), calls)


def sampler_samples(rec: Recording, answers: Sequence[Any]) -> list[Sample]:
    """The samples of the sampler's answers (``resolve``: samples and rows; ``due``: samples)."""
    samples: list[Sample] = []
    for (name, *_), answer in zip(rec.sampler, answers, strict=True):
        if name == "resolve":
            samples += answer[0]
        elif name == "due":
            samples += answer
    return samples


def same_sampler_answer(a: Any, b: Any) -> bool:
    if isinstance(a, tuple):  # resolve's: the samples and the row after which each resolved
        return bool(a[0] == b[0] and np.array_equal(a[1], b[1]))
    return bool(a == b)


def replay_estimator(rec: Recording, fresh: Pipeline) -> Replay:
    return each(fresh.estimator.update, [(sample, excluded) for sample, excluded, _ in rec.estimator])


def replay_dof(rec: Recording) -> Replay:
    """The ν refreshes alone: ``autocorrelation_dof`` of the windows' values it was given."""
    return each(estimator_module.autocorrelation_dof, [(values,) for values, _ in rec.dof])


def replay_integrity(rec: Recording, fresh: Pipeline) -> Replay:
    """The marks and the exceedance of each INS after each tick."""
    integrity = fresh.integrity
    return each(
        integrity.update,
        [(fixes, indices) for fixes, indices, _ in rec.integrity],
        lambda: tuple(integrity.exceedance),
    )


def replay_render(rec: Recording, fresh: Pipeline) -> Replay:
    return each(fresh.emitter.render, [call[:4] for call in rec.render])


def replay_glue(config: Config, rec: Recording, output: Path) -> Replay:
    """A tick's work after ``assess`` (a priori, rendering, alert conditions and alerts, the
    outputs' write) as ``analyze`` does it, ``assess`` giving the recorded answers: the
    output file it wrote (a ``file`` output appends: each run starts it afresh)."""
    samples = [sample for sample, _, _ in rec.assessed]
    output.unlink(missing_ok=True)

    class Assessed(Pipeline):
        """``assess`` answers from the recording, in order: the estimator and integrity left out."""

        def __init__(self) -> None:
            super().__init__(config, kinds={k for out in config.outputs for k in out.sentences})
            self.answers = iter([(indices, marks) for _, indices, marks in rec.assessed])

        def assess(self, sample: Sample) -> tuple[list[InsIndices], list[str]]:
            return next(self.answers)

        def run(self) -> None:
            outputs = make_outputs(config.outputs)
            tick = self._tick  # the per-tick step feed and advance take after the sampler
            for sample in samples:
                result = tick(sample)
                if result.sentences:
                    for out in outputs:
                        out.write(result.sentences)
            for out in outputs:
                out.shutdown()

    def once(keep: bool) -> list[Any]:
        Assessed().run()
        return [output]

    return once


def replay_analyze(config: Config, paths: Sequence[str], output: Path) -> Replay:
    """``analyze`` over the head: the output file it wrote (started afresh, as the glue's)."""
    output.unlink(missing_ok=True)

    def once(keep: bool) -> list[Any]:
        run_analyze(config, paths)
        return [output]

    return once


def replay_pipeline(config: Config, paths: Sequence[str], rec: Recording, output: Path) -> Replay:
    """``analyze`` itself, its logs' merged blocks replaced by the recorded ones: the whole
    tick but the reading (the output file it wrote)."""
    output.unlink(missing_ok=True)
    blocks = [args[0] for name, args, _, _ in rec.sampler if name == "resolve"]

    def once(keep: bool) -> list[Any]:
        with (
            mock.patch.object(analyze_module, "read_log_blocks", lambda *args: []),
            mock.patch.object(analyze_module, "merged_blocks", lambda streams: iter(blocks)),
        ):
            run_analyze(config, paths)
        return [output]

    return once


def same_file(path: Any, recorded: Any) -> bool:
    """The file at ``path`` holds the recorded bytes; if not, its first line that differs
    is told on stderr."""
    written = path.read_bytes()
    if written == recorded:
        return True
    lines, expected = written.splitlines(), recorded.splitlines()
    first = next(
        (i for i, (a, b) in enumerate(zip(lines, expected, strict=False)) if a != b),
        min(len(lines), len(expected)),
    )
    print(
        f"{path.name}: {len(lines)} lines against {len(expected)} recorded; line {first + 1}: "
        f"{lines[first : first + 1]!r} against {expected[first : first + 1]!r}",
        file=sys.stderr,
    )
    return False


@dataclass(frozen=True, slots=True)
class FloorRow:
    """One sentence's body by one '%' of its template, the arguments already rendered."""

    template: str
    args: tuple[object, ...]
    body: str  # what the emitter wrote between '$' and '*'


def floor_rows(rec: Recording) -> list[FloorRow]:
    """Each rendered sentence's template (its kind's, for its pattern of absent fields, as
    the renderer makes it) and arguments, the time already as its hhmmss text."""
    rows = []
    for plan, address, row, text in rec.rows:
        template = plan.template(tuple(value is None for value in row))
        args: list[object] = [address, *(value for value in row if value is not None)]
        for i, render in template.renders:
            args[i] = render(args[i])
        rows.append(FloorRow(template.text, tuple(args), text[1 : text.rindex("*")]))
    return rows


def replay_floor(rows: Sequence[FloorRow]) -> Replay:
    """Every sentence's body by its one '%' (a loop of its own: a call a sentence would
    add a tenth to the floor)."""
    calls = [(row.template, row.args) for row in rows]

    def once(keep: bool) -> list[Any]:
        if keep:
            return [template % args for template, args in calls]
        body = ""
        for template, args in calls:
            body = template % args
        return [body]

    return once


# --- the run ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Component:
    """A replay, built afresh for each run, with the recorded answers it must give."""

    replay: Callable[[], Replay]
    expected: Sequence[Any]
    same: Callable[[Any, Any], bool] = operator.eq
    keeps: bool = True  # a run that keeps every answer differs from the timed ones

    def check(self, name: str, answers: Sequence[Any]) -> None:
        expected = self.expected[-len(answers) :]
        assert len(answers) == len(expected), f"{name}: {len(answers)} answers, {len(expected)} recorded"
        wrong = sum(not self.same(a, b) for a, b in zip(answers, expected, strict=True))
        assert not wrong, f"{name}: {wrong} of {len(answers)} answers differ from the recorded run's"


ROWS = (
    ("analyze", "analyze in-process, the whole tick (read, parse, merge, all below)"),
    ("reading", "reading: the logs' column blocks, merged (read_log_blocks, merged_blocks)"),
    ("pipeline", "the pipeline: analyze given the recorded blocks, no reading"),
    ("sampler", "sampler (Sampler.start/resolve/due as the pipeline calls them)"),
    ("estimator", "Estimator.update"),
    ("dof", "  of that: the ν refreshes (autocorrelation_dof)"),
    ("estimator without ν", "  of that: the rest (Estimator.update less the ν refreshes)"),
    ("integrity", "Integrity.update"),
    ("render", "rendering: Emitter.render (TNVA, TNVL, TNVP of each INS)"),
    ("glue", "the glue after assess (a priori, rendering, alerts, the write)"),
    ("floor", "the rendering floor: each sentence's text by one '%', no checksum"),
    ("rest", "the pipeline less the sampler, estimator, integrity and glue rows"),
)


def gpsdecode_seconds(gpsdecode: str) -> tuple[float, float]:
    """One ``gpsdecode -m`` over the whole day's concatenated log: its wall time (as
    bench.py's throughput measures it) and its CPU time (user + system)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = bench.timed([gpsdecode, "-m"], bench.logs()[3])
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime


def run(runs: int, tmp: Path) -> dict[str, float]:
    """µs per tick of each row of ``ROWS``, the budget (µs a tick that the 1.0× target leaves:
    ``gpsdecode -m``'s time on the day over its 86,400 ticks, wall and CPU; NaN without
    gpsdecode) and the ticks.  Raises AssertionError when a replay does not give what was
    recorded."""
    paths = head(tmp)
    outputs = {name: tmp / f"{name}.nmea" for name in ("recorded", "analyze", "pipeline", "glue")}
    configs = {
        name: load(bench.config(tmp / f"{name}.toml", 1, bench.DAY, output=str(path)))
        for name, path in outputs.items()
    }
    recorded = configs["recorded"]
    rec = record(recorded, paths, outputs["recorded"])
    ticks = rec.ticks
    samples = [sample for sample, _, _ in rec.assessed]
    assert len(samples) == ticks == len(rec.estimator) == len(rec.integrity), "one assess a tick"
    assert sampler_samples(rec, [answer for *_, answer in rec.sampler]) == samples, "the sampler's ticks"
    floor = floor_rows(rec)
    mismatched = sum(row.template % row.args != row.body for row in floor)
    assert not mismatched, f"{mismatched} sentences are not one '%' of their template"
    kinds = {k for out in recorded.outputs for k in out.sentences}

    def fresh() -> Pipeline:
        pipeline = Pipeline(recorded, kinds=kinds)
        assert pipeline.epochs is None, "a fused output: the sampler's replay takes one sampler"
        return pipeline

    components = {
        "analyze": Component(
            lambda: replay_analyze(configs["analyze"], paths, outputs["analyze"]),
            [rec.output],
            same_file,
            keeps=False,
        ),
        "reading": Component(
            lambda: replay_reading(recorded, paths),
            [args[0] for name, args, _, _ in rec.sampler if name == "resolve"],
            same_block,
        ),
        "pipeline": Component(
            lambda: replay_pipeline(configs["pipeline"], paths, rec, outputs["pipeline"]),
            [rec.output],
            same_file,
            keeps=False,
        ),
        "sampler": Component(
            lambda: replay_sampler(rec, fresh()), [answer for *_, answer in rec.sampler], same_sampler_answer
        ),
        "estimator": Component(lambda: replay_estimator(rec, fresh()), [out for *_, out in rec.estimator]),
        "dof": Component(lambda: replay_dof(rec), [nu for _, nu in rec.dof]),
        "integrity": Component(lambda: replay_integrity(rec, fresh()), [out for *_, out in rec.integrity]),
        "render": Component(lambda: replay_render(rec, fresh()), [out for *_, out in rec.render]),
        "glue": Component(
            lambda: replay_glue(configs["glue"], rec, outputs["glue"]), [rec.output], same_file, keeps=False
        ),
        "floor": Component(lambda: replay_floor(floor), [row.body for row in floor]),
    }
    # the recording is no part of what a tick carries: the collector leaves it alone
    gc.collect()
    gc.freeze()
    try:
        for name, component in components.items():  # every answer of one run, untimed
            if component.keeps:
                component.check(name, cpu(component.replay(), True)[1])
        best = dict.fromkeys(components, float("inf"))
        day_wall = day_cpu = float("inf")  # gpsdecode -m on the day: the budget's
        gpsdecode = shutil.which("gpsdecode")
        for _ in range(runs):  # the components interleaved: a shared machine's load hits them alike
            for name, component in components.items():
                seconds, answers = cpu(component.replay(), False)
                component.check(name, answers)
                best[name] = min(best[name], seconds)
            if gpsdecode:  # and the budget with them
                wall, seconds = gpsdecode_seconds(gpsdecode)
                day_wall, day_cpu = min(day_wall, wall), min(day_cpu, seconds)
    finally:
        gc.unfreeze()
    res = {name: seconds / ticks * 1e6 for name, seconds in best.items()}
    res["budget"] = day_cpu / DAY_TICKS * 1e6 if gpsdecode else float("nan")
    res["budget wall"] = day_wall / DAY_TICKS * 1e6 if gpsdecode else float("nan")
    res["estimator without ν"] = res["estimator"] - res["dof"]
    res["rest"] = res["pipeline"] - res["sampler"] - res["estimator"] - res["integrity"] - res["glue"]
    res["ticks"] = float(ticks)
    res["runs"] = float(runs)
    res["dof calls"] = float(len(rec.dof))
    res["sentences"] = float(len(floor))
    return res


def print_ticks(res: dict[str, float]) -> None:
    budget = res["budget"]
    print(
        f"\n4. per tick: analyze over the 3 h head at 1 s ticks ({res['ticks']:,.0f} ticks, 24 h window), "
        f"each component replayed alone, CPU, best of {res['runs']:.0f}"
    )
    if budget == budget:  # not NaN
        print(
            f"   budget of the 1.0× target: gpsdecode -m's time on the day / {DAY_TICKS:,} ticks "
            f"= {budget:.1f} µs a tick of CPU ({res['budget wall']:.1f} µs of wall)"
        )
    else:
        print("   budget: gpsdecode not found (apt-get install -y gpsd-clients), no 1.0× budget")
    for name, label in ROWS:
        share = f"{res[name] / budget:7.2f}× budget" if budget == budget else ""
        print(f"   {label:72s} {res[name]:8.1f} µs  {share}")
    print(
        f"   ({res['dof calls']:,.0f} ν refreshes, {res['sentences']:,.0f} sentences rendered; "
        "the last row is a difference of separate runs, not a measurement)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of each component (best is kept)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    info = bench.machine()
    print("machine: " + "; ".join(f"{k} {v}" for k, v in info.items()))
    with tempfile.TemporaryDirectory() as d:
        res = run(args.runs, Path(d))
    print_ticks(res)
    print(f"   load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.json:
        args.json.write_text(json.dumps({"machine": info, "ticks": res}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
