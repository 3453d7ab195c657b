"""What the live loop keeps of the readings it adds: each INS's last reading (the status's
"last reading age"), each track's newest time (``due``'s answer without a step), and the
block the loop builds from a batch of readings."""

from __future__ import annotations

import copy
import math

from trinav.config import SamplingConfig, parse
from trinav.core import pipeline as pipeline_module
from trinav.core.pipeline import Pipeline
from trinav.core.records import Reading, ReadingBlock
from trinav.core.sampler import Sampler


def _pipeline(n: int = 3) -> Pipeline:
    return Pipeline(
        parse(
            {
                "ins": [
                    {"name": f"INS-{j + 1}", "driver": "nmea0183", "port": f"/dev/ttyINS{j}"}
                    for j in range(n)
                ]
            }
        ),
        kinds=(),
    )


def test_the_last_reading_follows_every_block_added_after_a_look() -> None:
    pipeline = _pipeline()
    assert pipeline.last_reading == [None, None, None]
    first = [Reading(0, 10.0, 59.9, 10.7, None, 1.0), Reading(1, 10.0, None, None, 90.0, 1.5)]
    pipeline.add_block(ReadingBlock.of(first))
    assert pipeline.last_reading == [first[0], first[1], None]
    # a look, then more blocks: the answer is theirs, not the one looked at before
    second = [Reading(0, 10.1, 59.8, 10.6, None, 2.0), Reading(0, 10.1, None, None, 91.0, 2.1)]
    pipeline.add_block(ReadingBlock.of(second))
    pipeline.add_block(ReadingBlock.of([Reading(2, 10.2, None, None, 92.0, 3.0, 12.5, 45.0)]))
    assert pipeline.last_reading == [second[1], first[1], Reading(2, 10.2, None, None, 92.0, 3.0, 12.5, 45.0)]


def test_blocks_nobody_looks_at_are_not_kept_without_bound() -> None:
    pipeline = _pipeline(n=2)
    count = 3 * pipeline_module.UNSEEN_BLOCKS
    for k in range(count):
        pipeline.add_block(ReadingBlock.of([Reading(k % 2, 10.0 + k, 59.9, 10.7, None, float(k))]))
        assert len(pipeline._unseen) < pipeline_module.UNSEEN_BLOCKS
    assert pipeline.last_reading == [
        Reading(0, 10.0 + count - 2, 59.9, 10.7, None, float(count - 2)),
        Reading(1, 10.0 + count - 1, 59.9, 10.7, None, float(count - 1)),
    ]


def test_long_blocks_nobody_looks_at_are_not_kept_past_a_bound_of_readings() -> None:
    """A replay's first seconds come in blocks of thousands: few of them are held."""
    pipeline = _pipeline(n=2)
    rows = pipeline_module.UNSEEN_ROWS // 3 + 1
    for k in range(10):
        times = [10.0 + k + i / rows for i in range(rows)]
        pipeline.add_block(
            ReadingBlock.of([Reading(i % 2, t, 59.9, 10.7, None, t) for i, t in enumerate(times)])
        )
        assert pipeline._unseen_rows < pipeline_module.UNSEEN_ROWS
        assert sum(map(len, pipeline._unseen)) == pipeline._unseen_rows
    expected = {i % 2: t for i, t in enumerate(times)}  # the last block's last of each
    assert [r.time if r is not None else None for r in pipeline.last_reading] == [expected[0], expected[1]]


def test_a_long_block_gives_the_same_last_rows_as_a_short_one() -> None:
    readings = [Reading(k % 3, 10.0 + k, 59.9, 10.7, None, float(k)) for k in range(200)]
    long, short = ReadingBlock.of(readings), ReadingBlock.of(readings[-9:])
    assert long.last_rows() == {0: 198, 1: 199, 2: 197}
    assert short.last_rows() == {0: 7, 1: 8, 2: 6}


def test_a_block_of_readings_gives_them_back() -> None:
    readings = [
        Reading(0, 10.0, 59.9, 10.7, None, 1.0),
        Reading(2, 10.05, None, None, 359.5, 1.25, None, None),
        Reading(1, 10.1, 59.8, -0.25, None, 1.5, 12.0, None),
        Reading(1, 10.1, None, None, None, 1.5, None, 45.0),
    ]
    block = ReadingBlock.of(readings)
    assert block.ins.dtype.kind == "i" and block.ins.tolist() == [0, 2, 1, 1]
    assert math.isnan(block.lat[1]) and math.isnan(block.sog[0]) and block.cog[3] == 45.0
    assert all(block.__getattribute__(f).flags["C_CONTIGUOUS"] for f in ("time", "lat", "cog"))
    assert block.readings() == readings
    assert [block.reading(row) for row in range(4)] == readings


def test_due_waits_for_a_position_with_both_coordinates_and_a_heading() -> None:
    """A track's newest time counts only rows that give it: a position needs lat and lon."""
    sampler = Sampler(1, SamplingConfig(interval=1.0, window=60.0, max_age=0.5, min_samples=2))
    sampler.start(9.5)
    sampler.add_block(ReadingBlock.of([Reading(0, 9.9, 59.9, 10.7, 10.0, 1.0)]))
    sampler.add_block(ReadingBlock.of([Reading(0, 10.1, 59.9, math.nan, None, 1.1)]))  # no lon
    assert sampler._newest[:2].tolist() == [9.9, 9.9] and sampler.due(10.15) == []
    sampler.add_block(ReadingBlock.of([Reading(0, 10.1, None, None, 11.0, 1.2)]))
    assert sampler._newest[:2].tolist() == [9.9, 10.1] and sampler.due(10.15) == []
    sampler.add_block(ReadingBlock.of([Reading(0, 10.2, 59.8, 10.6, None, 1.3)]))
    assert sampler._newest[:2].tolist() == [10.2, 10.1]
    (sample,) = sampler.due(10.25)
    assert sample.tick == 10.0


def test_a_pipeline_with_blocks_not_looked_at_can_be_copied() -> None:
    """Monte Carlo forks a pipeline at a fault's onset (copy.deepcopy)."""
    pipeline = _pipeline()
    pipeline.add_block(ReadingBlock.of([Reading(1, 10.0, 59.9, 10.7, None, 1.0)]))
    fork = copy.deepcopy(pipeline)
    pipeline.add_block(ReadingBlock.of([Reading(1, 11.0, 59.9, 10.7, None, 2.0)]))
    assert fork.last_reading[1] == Reading(1, 10.0, 59.9, 10.7, None, 1.0)
    assert pipeline.last_reading[1] == Reading(1, 11.0, 59.9, 10.7, None, 2.0)
