"""``trinav analyze``: the pipeline over recorded logs, clocked by the data's own time.

The logs are read as column blocks (trinav.drivers), merged in time order and fed through
the one offline runner (trinav.core.pipeline.OfflineRun) that ``report``, the demo and the
tests use; each result's sentences go to the outputs."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from trinav.config import Config
from trinav.core.pipeline import OfflineRun, Pipeline, Result, TickResult, merged_blocks
from trinav.drivers.base import RejectCounter, read_log_blocks
from trinav.service.outputs import Output


def analyze(
    config: Config,
    paths: Sequence[str],
    outputs: Sequence[Output],
    default_date: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[int, RejectCounter]:
    """The pipeline over recorded logs, clocked by the data's own time, as fast as it goes
    (``OfflineRun``).  ``progress`` is told the lines consumed
    so far (readings and rejects) after every block.  Returns the number of ticks and the
    counts of rejected lines."""
    rejects = RejectCounter()
    pipeline = Pipeline(config, kinds={k for out in outputs for k in out.kinds})
    run = OfflineRun(pipeline, config.sampling.max_age)
    ticks = 0

    def emit(results: list[Result]) -> None:
        nonlocal ticks
        for result in results:
            ticks += isinstance(result, TickResult)
            if result.sentences:
                for out in outputs:
                    out.write(result.sentences)

    consumed = 0
    for block in merged_blocks(read_log_blocks(config.ins, paths, rejects, default_date)):
        if progress is not None:
            consumed += len(block)
            progress(consumed + sum(rejects.counts.values()))
        emit(run.feed(block))
    emit(run.finish())
    return ticks, rejects
