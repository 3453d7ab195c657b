"""The per-line parser's hand-specialised path for GGA, RMC and HDT (``NmeaParser._common``)
against its declared patterns (``_general``) and against pynmea2: real logs, simulator
output at 20 Hz, and corrupted variants of both (bad checksums, truncated lines, garbage
bytes, empty and odd fields, overlong lines)."""

from __future__ import annotations

import calendar
import random
import re
from collections import Counter
from collections.abc import Iterator
from functools import reduce
from operator import xor

import pytest
from conftest import real_log
from expected import cks

from trinav.core.records import Reading
from trinav.drivers import nmea0183
from trinav.drivers.base import RejectCounter
from trinav.drivers.nmea0183 import NmeaParser

DAY = float(calendar.timegm((2024, 3, 1, 0, 0, 0)))
ODD_FIELDS = [
    "", "0", "1", "00", "1e5", "NaN", "inf", "-1", "+1", "12.", ".5", "1_0", " 1", "1 ", "0123456",
    "12345", "1234567", "123456.", "123456.12345", "235960.00", "240000", "5960.5", "9000.0",
    "18000.0", "00000", "A", "V", "N", "S", "E", "W", "T", "x", "AN", "NN", "359.999", "360",
    "1234", "010324", "310224", "000000", "320124", "991399", "*", "$", "!", "\\",
]  # fmt: skip


def body_of(line: bytes) -> str:
    return line.decode("ascii", "replace")[1 : line.rfind(b"*")]


def framed(body: str) -> bytes:
    return f"${body}*{cks(body)}".encode()


def corrupted(lines: list[bytes], seed: int) -> Iterator[bytes]:
    """Each line, then variants of it: a wrong checksum, cut short, garbage bytes (checksum
    kept or recomputed), a field emptied or replaced by an odd one, a field made overlong."""
    rng = random.Random(seed)
    for line in lines:
        yield line
        if not line.startswith(b"$") or line.rfind(b"*") < 0 or not line.isascii():
            continue
        body = body_of(line)
        fields = body.split(",")
        yield line[:-1] + (b"0" if line[-1:] != b"0" else b"1")  # bad checksum
        yield line[: rng.randrange(1, len(line))]  # truncated
        at = rng.randrange(1, len(line))
        junk = bytes(rng.choice(b"$!*,\r\\\x00\xff0123456789.ANSEWTV") for _ in range(rng.randint(1, 3)))
        junked = line[:at] + junk + line[at:]
        yield junked  # garbage bytes, checksum as it was
        star = junked.rfind(b"*")
        if star > 1:  # and with the checksum of the bytes as they are now
            yield b"$" + junked[1:star] + b"*" + f"{reduce(xor, junked[1:star], 0):02X}".encode()
        k = rng.randrange(1, len(fields))
        yield framed(",".join([*fields[:k], "", *fields[k + 1 :]]))  # an empty field
        k = rng.randrange(1, len(fields))
        yield framed(",".join([*fields[:k], rng.choice(ODD_FIELDS), *fields[k + 1 :]]))  # an odd field
        k = rng.randrange(1, len(fields))
        yield framed(",".join([*fields[:k], fields[k] + "0" * 30, *fields[k + 1 :]]))  # overlong
        yield framed(body + ",,,,")  # more fields than the kind carries
        yield line + b"\r"  # CR CR


def simulated(seconds: float = 30.0, rate: float = 20.0) -> list[tuple[bytes, float]]:
    """Simulator lines of one INS at 20 Hz (RMC, GGA, HDT) with live reception times."""
    from trinav.tools.simulator import nmea_lines, simulate

    voyage = simulate(DAY + 86400 - 10.0, seconds, rate, seed=4)  # across midnight
    return [(text.rstrip("\r\n").encode(), 1000.0 + (t - DAY)) for t, text in nmea_lines(voyage, 0)]


def real_lines() -> list[tuple[bytes, float]]:
    lines = []
    for name in ("gpsd-rst39.log", "gpsd-saab-r4.log"):
        for k, raw in enumerate(real_log(name).read_bytes().split(b"\n")):
            lines.append((raw.rstrip(b"\r"), 5000.0 + 0.1 * k))
    return lines


def corpus(seed: int) -> list[tuple[bytes, float]]:
    """Clean and corrupted lines with reception times (a variant is received with its line)."""
    out = []
    for line, received in simulated() + real_lines():
        out.extend((variant, received) for variant in corrupted([line], seed + len(out)))
    return out


def parser() -> NmeaParser:
    return NmeaParser(
        0, RejectCounter(), default_date=lambda: DAY, wall_from_received=lambda received: DAY + received
    )


# --- the field tests are the declared patterns ------------------------------------------------
@pytest.mark.parametrize(
    ("test", "kind"),
    [
        (nmea0183._is_time, "time"),
        (lambda text: nmea0183._is_degrees(text, 4), "lat"),
        (lambda text: nmea0183._is_degrees(text, 5), "lon"),
        (nmea0183._is_angle, "angle"),
    ],
)
def test_field_tests_accept_what_the_declared_patterns_accept(test, kind: str) -> None:
    pattern = re.compile(nmea0183._KIND[kind])
    rng = random.Random(kind)
    texts = set(ODD_FIELDS)
    for _ in range(40_000):
        texts.add("".join(rng.choice("0123456789.") for _ in range(rng.randint(0, 13))))
        texts.add("".join(rng.choice("0123456789.-+e N") for _ in range(rng.randint(0, 8))))
    accepted = 0
    for text in texts:
        assert test(text) == bool(pattern.fullmatch(text)), (kind, text)
        accepted += test(text)
    assert accepted > 100  # the random texts reach both answers


# --- the two paths: same readings, same rejects, same state -----------------------------------
@pytest.mark.parametrize("seed", range(3))
def test_common_path_equals_the_declared_patterns(seed: int) -> None:
    fast, ref = parser(), parser()
    general_lines = []
    general = fast._general

    def counted(raw: bytes, received: float) -> list[Reading]:
        general_lines.append(raw)
        return general(raw, received)

    fast._general = counted  # type: ignore[method-assign]
    lines = corpus(seed)
    for line, received in lines:
        assert fast._per_line([line], received) == ref._general(line, received), line
        assert fast.rejects.snapshot() == ref.rejects.snapshot(), line
    assert fast.release_held() == ref.release_held()
    rejects = fast.rejects.snapshot()
    # every reason the variants are meant to reach is reached, and most lines took the fast path
    for reason in ("bad_checksum", "malformed", "too_long", "no_checksum", "invalid_fix", "not_ascii"):
        assert rejects.get(reason, 0) > 0, (reason, rejects)
    clean = {line for line, _ in simulated()}
    assert not clean & set(general_lines)  # every clean GGA, RMC, HDT by the common path
    assert len(general_lines) < len(lines) * 0.75


def test_common_path_keeps_the_time_rule_across_midnight() -> None:
    fast, ref = parser(), parser()
    got, want = [], []
    for line, received in simulated(seconds=20.0):
        got += fast._per_line([line], received)
        want += ref._general(line, received)
    assert got == want and len(got) == 3 * 20 * 20
    assert got[0].time < DAY + 86400 <= got[-1].time  # the day rolled over on the RMC's date


# --- against pynmea2 ----------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(2))
def test_what_the_common_path_reads_pynmea2_reads_the_same(seed: int) -> None:
    pynmea2 = pytest.importorskip("pynmea2")
    p = parser()
    compared = {"GGA": 0, "RMC": 0, "HDT": 0, "bad_checksum": 0, "motion": 0}
    for line, received in corpus(seed):
        before = Counter(p.rejects.counts)
        ours = p._per_line([line], received)
        if b"$" in line[1:] or b"!" in line[1:]:
            continue  # a sentence begun inside a line: we read it apart (as gpsd), pynmea2 does not
        if line.count(b"*") > 1:
            continue  # a '*' in a field: pynmea2 refuses the line, both our paths take the last '*'
        try:
            msg = pynmea2.parse(line.decode("ascii"), check=True)
        except pynmea2.ChecksumError:  # a wrong checksum, or none
            added = p.rejects.counts - before
            assert ours == [] and set(added) <= {"bad_checksum", "no_checksum"}, line
            compared["bad_checksum"] += added["bad_checksum"]
            continue
        except (pynmea2.ParseError, UnicodeDecodeError, ValueError, AttributeError):
            assert ours == [], line  # what pynmea2 cannot parse, we do not read either
            continue
        kind = type(msg).__name__
        if not ours or kind not in ("GGA", "RMC", "HDT"):
            continue
        (r,) = ours
        if kind == "HDT":
            assert r.heading == float(msg.heading) and r.lat is None, line
        else:
            try:
                lat, lon = msg.latitude, msg.longitude
            except ValueError:  # pynmea2 wants minutes with a decimal point (DDMM.m); we read DDMM too
                continue
            assert r.lat == pytest.approx(lat, abs=1e-12), line
            assert r.lon == pytest.approx(lon, abs=1e-12), line
            ts = msg.timestamp
            tod = ts.hour * 3600 + ts.minute * 60 + ts.second + ts.microsecond / 1e6
            assert (r.time - DAY) % 86400 == pytest.approx(tod, abs=1e-6), line
        if kind == "RMC":
            # a SOG or COG we read is pynmea2's; one it reads we may refuse (COG >= 360, 1e5)
            assert r.sog is None or r.sog == msg.spd_over_grnd, line
            assert r.cog is None or r.cog == msg.true_course, line
            compared["motion"] += r.sog is not None and r.cog is not None
            if msg.datestamp is not None:  # the reading is on its RMC's date
                assert calendar.timegm(msg.datestamp.timetuple()) == r.time - (r.time - DAY) % 86400, line
        compared[kind] += 1
    assert min(compared.values()) > 50, compared
