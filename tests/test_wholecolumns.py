"""The columnar parse's whole-column conversion (the lines of a chunk that share one kind,
length and layout, converted as a byte matrix) against the field-by-field conversion of the
same chunk, the per-line rules and pynmea2: simulator output, the real logs, lines of one
layout with a bad checksum or a wrong byte in the middle, mixed layouts, chunk boundaries
anywhere.  Equal means bit for bit: every column's bytes, and the same reject counts."""

from __future__ import annotations

import calendar
import random
from collections.abc import Iterator
from functools import reduce
from operator import xor
from pathlib import Path

import numpy as np
import pytest
from conftest import real_log

from trinav.core.records import Reading, ReadingBlock
from trinav.drivers import nmea0183
from trinav.drivers.base import RejectCounter
from trinav.drivers.nmea0183 import NmeaParser

DAY = float(calendar.timegm((2024, 3, 1, 0, 0, 0)))
FIELDS = ("ins", "time", "lat", "lon", "heading", "received", "sog", "cog")
Parsed = tuple[ReadingBlock, dict[str, int]]


def simulated(hours: float = 0.5, sentences: tuple[str, ...] = ("RMC", "GGA", "HDT")) -> list[bytes]:
    """One INS at 1 Hz across midnight: fixed-width fields, so one layout a kind."""
    from trinav.tools.simulator import nmea_lines, simulate

    voyage = simulate(DAY + 23.75 * 3600, hours * 3600, 1.0, seed=5)
    return [text.rstrip("\r\n").encode() for _, text in nmea_lines(voyage, 0, sentences)]


def framed(body: bytes) -> bytes:
    return b"$" + body + b"*" + f"{reduce(xor, body, 0):02X}".encode()


def body_of(line: bytes) -> bytes:
    return line[1 : line.rfind(b"*")]


def joined(lines: list[bytes]) -> bytes:
    return b"".join(line + b"\r\n" for line in lines)


def columnar(data: bytes, cuts: list[int] | None = None) -> tuple[ReadingBlock, dict[str, int], int]:
    """The parser as a log reader runs it, fed in pieces cut at ``cuts``: (readings, rejects,
    lines converted as whole columns)."""
    converted = 0
    whole_columns = nmea0183._whole_columns

    def counted(*args: object) -> tuple[np.ndarray, object, np.ndarray]:
        nonlocal converted
        taken, lines, same = whole_columns(*args)  # type: ignore[arg-type]
        converted += taken.size if lines is not None else 0
        return taken, lines, same

    rejects = RejectCounter()
    p = NmeaParser(0, rejects, default_date=lambda: DAY)
    blocks = []
    last = 0
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(nmea0183, "_whole_columns", counted)
        for cut in [*sorted(c for c in set(cuts or []) if 0 < c < len(data)), len(data)]:
            blocks.append(p.feed_block(data[last:cut], 0.0))
            last = cut
        blocks.append(p.flush_block(0.0))
    return ReadingBlock.concat(blocks), rejects.snapshot(), converted


def by_fields(data: bytes) -> Parsed:
    """The columnar parse without the whole-column conversion."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(nmea0183, "LAYOUT_LINES", 1 << 40)
        block, rejects, converted = columnar(data)
    assert converted == 0
    return block, rejects


def per_line(data: bytes) -> Parsed:
    """The per-line rules, one line at a time."""
    rejects = RejectCounter()
    p = NmeaParser(0, rejects, default_date=lambda: DAY)
    out: list[Reading] = []
    for line in data.split(b"\n"):
        out.extend(p._per_line([line], 0.0))
    out.extend(p.release_held())
    return ReadingBlock.of(out), rejects.snapshot()


def identical(a: ReadingBlock, b: ReadingBlock) -> bool:
    return len(a) == len(b) and all(getattr(a, f).tobytes() == getattr(b, f).tobytes() for f in FIELDS)


def check_all_paths(data: bytes, cuts: list[int] | None = None) -> int:
    """The three parses agree bit for bit; returns the lines converted as whole columns."""
    ours, ours_rejects, converted = columnar(data, cuts)
    for ref, ref_rejects in (by_fields(data), per_line(data)):
        assert identical(ours, ref)
        assert ours_rejects == ref_rejects
    return converted


def test_simulator_output_is_converted_as_whole_columns_bit_for_bit() -> None:
    lines = simulated()
    converted = check_all_paths(joined(lines))
    assert converted == len(lines)  # each kind one layout: every line through the matrix


@pytest.mark.parametrize("name", ["gpsd-rst39.log", "gpsd-saab-r4.log"])
def test_real_logs_with_layouts_of_any_size(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Too short for a layout of ``LAYOUT_LINES`` lines: with layouts of two lines and
    columnar chunks of any size, their lines are converted as whole columns too."""
    data = real_log(name).read_bytes()
    monkeypatch.setattr(nmea0183, "LAYOUT_LINES", 2)
    monkeypatch.setattr(nmea0183, "COLUMNAR_LINES", 1)
    assert check_all_paths(data) > 0


WRONG_BYTES = b"0123456789.,*$!ANSEWTVMx -\\\xff\x00"
# same-width replacements of a field: each is a reject or a different value in every path
FIELD_VARIANTS = {
    b"RMC": {
        1: [b"250001.00", b"006101.00", b"000061.50", b"0000a1.00", b"000001.0."],
        2: [b"V", b"X", b" "],
        3: [b"5860.012106", b"9100.000000", b"5800.0121.6", b"58000012106"],
        4: [b"S", b"Q"],
        5: [b"18100.000000", b"00960.000000", b"009.9.808360"],
        6: [b"W", b"N"],
        7: [b"99.9", b"1.25", b"1e-5", b"12.."],
        8: [b"359.9", b"360.0", b"999.9", b"-1.00"],
        9: [b"320124", b"010399", b"01032a"],
        12: [b"N", b"V", b"x"],
    },
    b"GGA": {
        1: [b"235959.99", b"2359.9999"],
        2: [b"0000.000000", b"9000.000000", b"-800.012106"],
        4: [b"17959.999999", b"18000.000001"],
        6: [b"0", b"6", b"x"],
    },
    b"HDT": {1: [b"359.999", b"360.000", b"000.000", b"36.0000", b"3600.00"], 2: [b"M", b"t"]},
}


def same_length_variants(line: bytes, rng: random.Random) -> Iterator[bytes]:
    """Variants of a line of its own length (so of its layout's group): a bad checksum, one
    byte of the body replaced (checksum recomputed, or as it was), a field of its width
    replaced by another value, in or out of its shape or range."""
    body = body_of(line)
    yield line[:-1] + (b"0" if line[-1:] != b"0" else b"1")
    for _ in range(3):
        at = rng.randrange(6, len(body))
        changed = body[:at] + bytes([rng.choice(WRONG_BYTES)]) + body[at + 1 :]
        yield framed(changed)
        yield b"$" + changed + line[line.rfind(b"*") :]
    fields = body.split(b",")
    variants = FIELD_VARIANTS.get(fields[0][2:5], {})
    for k, texts in variants.items():
        if k < len(fields):
            text = rng.choice([t for t in texts if len(t) == len(fields[k])] or [fields[k]])
            yield framed(b",".join([*fields[:k], text, *fields[k + 1 :]]))


def corrupted_log(lines: list[bytes], seed: int, share: float) -> list[bytes]:
    """``lines`` with some replaced by variants of their own length, the first line among them."""
    rng = random.Random(seed)
    out: list[bytes] = []
    for i, line in enumerate(lines):
        if i < 3 or rng.random() < share:
            out.append(rng.choice(list(same_length_variants(line, rng))))
        else:
            out.append(line)
    return out


@pytest.mark.parametrize(("seed", "share"), [(1, 0.002), (2, 0.02), (3, 0.3)])
def test_corrupted_lines_of_one_layout(seed: int, share: float) -> None:
    """Bad lines among lines of one layout (the first of the chunk among them) leave the
    layout to the per-field conversion, which rejects or reads them as it always did."""
    lines = corrupted_log(simulated(), seed, share)
    data = joined(lines)
    converted = check_all_paths(data)
    assert converted > len(lines) * (1 - share) * 0.5
    rng = random.Random(seed)
    cuts = rng.sample(range(1, len(data)), 4)  # pieces of some 500 lines a kind
    assert check_all_paths(data, cuts) > 0


def retimed(lines: list[bytes], rng: random.Random) -> Iterator[bytes]:
    """The same sentences in several layouts of one length and others: the dot of a number
    moved, fields emptied (no fix, no date, no heading), another talker, more decimals."""
    for line in lines:
        body = body_of(line)
        fields = body.split(b",")
        kind = fields[0][2:5]
        choice = rng.randrange(7)
        if choice == 1 and kind == b"RMC":  # SOG of another width: another length
            fields[7] = rng.choice([b"9.5", b"12.05", b"7", b""])
        elif choice == 2 and kind == b"RMC":  # COG's dot moved: the same length, another layout
            fields[8] = rng.choice([b"25.00", b"0.250", b"2.500"])
        elif choice == 3 and kind == b"GGA":  # no fix: empty position, quality 0
            fields[2:7] = [b"", b"", b"", b"", b"0"]
        elif choice == 3 and kind == b"HDT":
            fields[1] = b""
        elif choice == 4 and kind == b"RMC":  # no date yet
            fields[9] = b""
        elif choice == 5:
            fields[0] = b"GP" + kind
        elif choice == 6 and kind != b"HDT":  # minutes of 10 decimals: 12-digit integers
            at = 2 if kind == b"GGA" else 3
            fields[at] += b"4321"
            fields[at + 2] += b"8765"
        elif choice == 6:
            fields[1] += b"1234567"
        yield framed(b",".join(fields))


@pytest.mark.parametrize("seed", range(3))
def test_mixed_layouts_in_one_chunk(seed: int) -> None:
    lines = list(retimed(simulated(), random.Random(seed)))
    data = joined(lines)
    converted = check_all_paths(data)
    assert 0 < converted < len(lines)
    cuts = random.Random(seed).sample(range(1, len(data)), 3)
    assert check_all_paths(data, cuts) > 0


def test_chunk_boundaries_anywhere(tmp_path: Path) -> None:
    data = joined(simulated(hours=0.25))
    reference, rejects = per_line(data)
    rng = random.Random(11)
    for _ in range(8):  # from pieces of lines of one layout to pieces of a few lines
        got, got_rejects, _ = columnar(data, rng.sample(range(1, len(data)), rng.randint(1, 40)))
        assert identical(got, reference) and got_rejects == rejects
    assert columnar(data, [len(data) // 2])[2] > 0


def test_what_the_whole_columns_read_pynmea2_reads_the_same() -> None:
    pynmea2 = pytest.importorskip("pynmea2")
    lines = list(retimed(simulated(hours=0.2), random.Random(4)))
    ours, rejects, converted = columnar(joined(lines))
    assert converted > len(lines) // 2
    readings = iter(ours.readings())
    read = 0
    for line in lines:
        msg = pynmea2.parse(line.decode("ascii"), check=True)
        kind = type(msg).__name__
        if kind == "HDT":
            if not msg.heading:
                continue  # no heading: invalid_fix
            r = next(readings)
            assert r.heading == float(msg.heading)
        elif kind == "GGA" and msg.gps_qual == 0:
            continue  # no fix: invalid_fix
        else:
            r = next(readings)
            assert (r.lat, r.lon) == pytest.approx((msg.latitude, msg.longitude), abs=1e-12)
            if kind == "RMC":
                assert r.sog == msg.spd_over_grnd
                cog = None if msg.true_course is None else float(msg.true_course)
                assert r.cog == cog
        read += 1
    assert next(readings, None) is None and read == len(ours)
    assert rejects == {"invalid_fix": len(lines) - read}
