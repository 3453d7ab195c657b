"""Bad input on the lines: property-based tests (hypothesis) over the one line reader and
parser, the corpus of bad lines (tests/corpus/bad_lines.txt, one entry per bug found), and
the parser against pynmea2 on real recorded logs."""

from __future__ import annotations

import calendar
import codecs
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import real_log
from expected import cks, gga, hdt, rmc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trinav.drivers.base import RejectCounter
from trinav.drivers.nmea0183 import MAX_PENDING, NmeaParser

DAY = float(calendar.timegm((2026, 12, 13, 0, 0, 0)))
T = DAY + 12 * 3600 + 35 * 60 + 19.5
CORPUS = Path(__file__).with_name("corpus") / "bad_lines.txt"


def parser(rejects: RejectCounter | None = None) -> NmeaParser:
    return NmeaParser(0, rejects if rejects is not None else RejectCounter(), default_date=lambda: DAY)


def feed_chunks(data: bytes, cuts: list[int]) -> tuple[list[tuple], dict[str, int]]:
    """Feed ``data`` cut at ``cuts``; the readings (without reception time) and the rejects."""
    rejects = RejectCounter()
    p = parser(rejects)
    out = []
    last = 0
    for cut in [*sorted(set(c for c in cuts if 0 < c < len(data))), len(data)]:
        out.extend(p.feed(data[last:cut], 1.0))
        last = cut
    return [(r.ins, r.time, r.lat, r.lon, r.heading) for r in out], rejects.snapshot()


def check_reading(r: tuple) -> None:
    _, t, lat, lon, heading = r
    assert math.isfinite(t)
    if lat is not None:
        assert math.isfinite(lat) and -90 <= lat <= 90
        assert math.isfinite(lon) and -180 <= lon <= 180
    if heading is not None:
        assert math.isfinite(heading) and 0 <= heading < 360


GOOD = (rmc(T, 59.91, 10.75) + gga(T, 59.91, 10.75) + hdt(123.456)).encode("ascii")


# --- the corpus ------------------------------------------------------------------------------
def corpus() -> list[tuple[str, bytes, str]]:
    entries = []
    for raw in CORPUS.read_text(encoding="ascii").splitlines():
        if not raw.strip() or raw.startswith("#"):
            continue
        reason, line, why = raw.split("\t")
        entries.append((reason, codecs.decode(line, "unicode_escape").encode("latin-1"), why))
    return entries


@pytest.mark.parametrize(("reason", "line", "why"), corpus(), ids=lambda v: v if isinstance(v, str) else None)
def test_corpus_line_rejected_for_its_reason(reason: str, line: bytes, why: str) -> None:
    readings, rejects = feed_chunks(line + b"\r\n", [])
    assert readings == [], why
    assert rejects == {reason: 1}, why
    # the same line between good ones: both good epochs are still read, the bad one counted
    later = (rmc(T + 1, 59.91, 10.75) + gga(T + 1, 59.91, 10.75)).encode()
    readings, rejects = feed_chunks(GOOD + line + b"\r\n" + later, [])
    assert len(readings) == 5, why
    assert rejects.get(reason) == 1, why


def test_corpus_is_not_empty_and_covers_every_reason() -> None:
    reasons = {r for r, _, _ in corpus()}
    assert reasons >= {
        "bad_checksum",
        "no_checksum",
        "too_long",
        "not_ascii",
        "malformed",
        "out_of_range",
        "invalid_fix",
        "unsupported",
        "bad_tag_block",
    }


# --- properties ------------------------------------------------------------------------------
cuts = st.lists(st.integers(min_value=0, max_value=4000), max_size=30)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(parts=st.lists(st.one_of(st.binary(max_size=300), st.just(GOOD)), max_size=10), cut=cuts)
def test_any_bytes_any_chunking_never_raise(parts: list[bytes], cut: list[int]) -> None:
    readings, _ = feed_chunks(b"".join(parts), cut)
    for r in readings:
        check_reading(r)
    if GOOD in parts:  # its GGA and HDT each have a line of their own, whatever came before
        assert any(r[4] == 123.456 for r in readings) and any(r[2] is not None for r in readings), readings


line_noise = st.binary(max_size=300).map(lambda b: b.replace(b"\n", b""))


@settings(max_examples=300, deadline=None)
@given(
    before=st.binary(max_size=900),
    glue=st.sampled_from([b"", b"\n", b"\r\n", b"\r"]),
    after=st.binary(max_size=2000),
    cut=cuts,
)
def test_good_sentences_between_garbage_are_read(
    before: bytes, glue: bytes, after: bytes, cut: list[int]
) -> None:
    """Glued to garbage (no line end: its '$' starts it, as in gpsd) or on a line of its own."""
    readings, _ = feed_chunks(before + glue + GOOD + after, cut)
    lat_lon = [r for r in readings if r[2] is not None and abs(r[1] - T) < 1e-6]
    headings = [r for r in readings if r[4] is not None and abs(r[4] - 123.456) < 1e-9]
    line = before.rsplit(b"\n", 1)[-1] if glue in (b"", b"\r") else b""
    if line[:1] in (b"#", b"\\"):
        assert len(lat_lon) >= 1  # glued to a comment or a TAG block: the RMC goes with that line
    else:
        assert len(lat_lon) >= 2, (readings, line)
    assert len(headings) >= 1, readings


@settings(max_examples=300, deadline=None)
@given(
    parts=st.lists(
        st.one_of(st.binary(max_size=200), st.just(GOOD), st.sampled_from([b"\r\n", b"\n", b"\x00"])),
        max_size=12,
    ),
    cut=cuts,
)
def test_chunking_changes_nothing(parts: list[bytes], cut: list[int]) -> None:
    data = b"".join(parts)
    assert feed_chunks(data, cut) == feed_chunks(data, [])


FIELD = st.text(alphabet="0123456789.,-+NSEWAVTMeE naINF*$", max_size=12)
TYPES = st.sampled_from(["GGA", "RMC", "GLL", "GNS", "HDT", "THS", "ZDA", "VTG"])


@st.composite
def sentence_like(draw: st.DrawFn) -> bytes:
    """Lines that pass the checksum: the parser's field patterns, not the framing, are tested."""
    talker = draw(st.sampled_from(["GP", "GN", "IN", "HE", "II"]))
    fields = draw(st.lists(FIELD, max_size=14))
    body = f"{talker}{draw(TYPES)}," + ",".join(fields)
    if draw(st.booleans()):
        return f"${body}*{cks(body)}\r\n".encode("ascii")
    return f"${body}*{cks(body)}".encode("ascii")  # no line end (the last of a stream)


def digits(n: int, high: int) -> st.SearchStrategy[str]:
    return st.integers(0, high).map(lambda v: f"{v:0{n}d}")


# fields of the right shape whose numbers may be out of range (minutes 60-99, hour 29, 999°)
TIME = st.builds(
    lambda h, m, s, f: f"{h}{m}{s}.{f}", digits(2, 29), digits(2, 99), digits(2, 99), digits(2, 99)
)
LAT = st.builds(lambda d, m, f: f"{d}{m}.{f}", digits(2, 99), digits(2, 99), digits(4, 9999))
LON = st.builds(lambda d, m, f: f"{d}{m}.{f}", digits(3, 999), digits(2, 99), digits(4, 9999))
ANGLE = st.builds(lambda a, f: f"{a}.{f}", st.integers(0, 999), digits(1, 9))


@st.composite
def shaped_sentence(draw: st.DrawFn) -> bytes:
    """A GGA, RMC or HDT whose every field matches its pattern: only the range checks can
    reject it, so they run on every example."""
    kind = draw(st.sampled_from(["GGA", "RMC", "HDT"]))
    ns, ew = draw(st.sampled_from("NS")), draw(st.sampled_from("EW"))
    if kind == "GGA":
        body = f"INGGA,{draw(TIME)},{draw(LAT)},{ns},{draw(LON)},{ew},1,08,1.0,10.0,M,,,,"
    elif kind == "RMC":
        body = f"INRMC,{draw(TIME)},A,{draw(LAT)},{ns},{draw(LON)},{ew},1.0,2.0,131226,,,A"
    else:
        body = f"INHDT,{draw(ANGLE)},T"
    return f"${body}*{cks(body)}\r\n".encode("ascii")


@settings(max_examples=1500, deadline=None)
@given(lines=st.lists(sentence_like(), max_size=10), shaped=shaped_sentence())
def test_checksummed_junk_fields_never_become_bad_numbers(lines: list[bytes], shaped: bytes) -> None:
    readings, _ = feed_chunks(b"\r\n".join(lines) + b"\r\n", [])
    rejects = RejectCounter()
    p = parser(rejects)
    shaped_out = [(r.ins, r.time, r.lat, r.lon, r.heading) for r in p.feed(GOOD + shaped, 1.0) + p.flush(1.0)]
    for r in readings + shaped_out:
        check_reading(r)
    # the shaped sentence got past the patterns to the range and time checks, every example
    assert len(shaped_out) > 3 or rejects.counts.keys() & {"out_of_range", "time_backwards"}, (
        shaped,
        rejects.counts,
    )


@pytest.mark.timeout(60)
def test_memory_stays_bounded_without_line_ends() -> None:
    rejects = RejectCounter()
    p = parser(rejects)
    chunk = bytes(range(256)).replace(b"\n", b"") * 16  # 4 KB, no line end
    for _ in range(2500):  # 10 MB
        assert p.feed(chunk, 1.0) == []
        assert len(p._pending) <= MAX_PENDING
    assert rejects.snapshot() == {"too_long": 1}  # one endless line, counted once
    readings = p.feed(b"\n" + GOOD, 1.0)
    assert len(readings) == 3  # the first good epoch after the endless line


def test_partial_line_at_the_end_of_a_stream() -> None:
    p = parser()
    line = gga(T, 59.91, 10.75).rstrip("\r\n").encode()
    assert p.feed(line[:20], 1.0) == [] and p.feed(line[20:], 1.0) == []
    assert len(p.flush(1.0)) == 1


def test_time_backwards_dropped_and_counted() -> None:
    rejects = RejectCounter()
    p = parser(rejects)
    data = (gga(T, 59.91, 10.75) + gga(T - 5, 59.91, 10.75) + gga(T + 1, 59.91, 10.75)).encode()
    readings = p.feed(data, 1.0)
    assert [r.time for r in readings] == [T, T + 1]
    assert rejects.snapshot() == {"time_backwards": 1}


def test_midnight_rollover_without_a_new_date() -> None:
    """GGA carries no date: past 23:59:59 the day goes on by itself; RMC's date agrees."""
    p = parser()
    end = DAY + 86400 - 0.5
    data = (gga(end, 59.9, 10.7) + gga(end + 0.5, 59.9, 10.7) + gga(end + 1.0, 59.9, 10.7)).encode()
    times = [r.time for r in p.feed(data, 1.0)]
    assert times == [end, end + 0.5, end + 1.0]
    times = [r.time for r in p.feed(rmc(end + 1.5, 59.9, 10.7).encode(), 1.0)]
    assert times == [end + 1.5]


def test_year_rollover_by_rmc_date() -> None:
    p = parser()
    new_year = float(calendar.timegm((2027, 1, 1, 0, 0, 0)))
    data = (
        rmc(new_year - 0.25, 59.9, 10.7) + rmc(new_year, 59.9, 10.7) + gga(new_year + 0.25, 59.9, 10.7)
    ).encode()
    assert [r.time for r in p.feed(data, 1.0)] == [new_year - 0.25, new_year, new_year + 0.25]


# --- against pynmea2 on real logs --------------------------------------------------------------
@pytest.mark.parametrize("name", ["gpsd-rst39.log", "gpsd-saab-r4.log"])
def test_positions_and_headings_agree_with_pynmea2(name: str) -> None:
    pynmea2 = pytest.importorskip("pynmea2")
    path = real_log(name)
    p = NmeaParser(0, RejectCounter(), default_date=lambda: DAY)
    compared = {"position": 0, "heading": 0}
    for raw in path.read_bytes().split(b"\n"):
        line = raw.rstrip(b"\r")
        ours = p.parse_lines([line], 0.0)
        try:
            msg = pynmea2.parse(line.decode("ascii"), check=True)
        except (pynmea2.ParseError, UnicodeDecodeError, ValueError, AttributeError):
            assert ours == [], line  # what pynmea2 cannot parse, we do not read either
            continue
        kind = type(msg).__name__
        theirs_valid = {
            "GGA": lambda m: m.gps_qual not in (None, 0, "0", "") and m.lat != "",
            "RMC": lambda m: m.status == "A" and m.lat != "",
            "GLL": lambda m: m.status == "A" and m.lat != "",
            "HDT": lambda m: m.heading not in (None, ""),
            "VTG": lambda m: m.faa_mode != "N" and (m.true_track is not None or m.spd_over_grnd_kts),
        }.get(kind)
        if theirs_valid is None:
            assert ours == [], (kind, line)  # PASHR, ZDA, AIVDM…: no reading
            continue
        if not theirs_valid(msg):
            assert ours == [], line
            continue
        if kind == "VTG":  # timed as HDT; SOG and COG as pynmea2 reads them
            assert len(ours) == 1, line
            cog = msg.true_track
            assert ours[0].cog == (None if cog is None else pytest.approx(cog, abs=1e-12)), line
            assert ours[0].sog == pytest.approx(float(msg.spd_over_grnd_kts), abs=1e-12), line
            compared["motion"] = compared.get("motion", 0) + 1
            continue
        if kind == "HDT":
            # a log has no reception time: HDT takes the time of the INS's last timed sentence
            assert len(ours) == 1, line
            assert ours[0].heading == pytest.approx(float(msg.heading), abs=1e-12)
            compared["heading"] += 1
            continue
        if not ours:
            # the only reason to drop a valid fix pynmea2 reads: its time goes backwards
            assert p.rejects.snapshot().get("time_backwards"), line
            continue
        r = ours[0]
        assert r.lat == pytest.approx(msg.latitude, abs=1e-9), line
        assert r.lon == pytest.approx(msg.longitude, abs=1e-9), line
        assert (r.time - DAY) % 86400 == pytest.approx(
            msg.timestamp.hour * 3600
            + msg.timestamp.minute * 60
            + msg.timestamp.second
            + msg.timestamp.microsecond / 1e6,
            abs=1e-6,
        )
        compared["position"] += 1
    print(f"\n{name}: agreed with pynmea2 on {compared}")
    assert compared["position"] >= 20 and compared["heading"] >= 4, compared


# --- line noise that passes the checksum ------------------------------------------------------
def two_bit_noise(lines: list[tuple[bytes, float]], share: float, seed: int) -> list[tuple[bytes, float]]:
    """After ``share`` of the lines, a copy (read at the same time) with one bit flipped in two
    characters of its body: the XOR checksum still passes, so only the fields can tell."""
    rng = np.random.default_rng(seed)
    out = []
    for line, received in lines:
        out.append((line, received))
        if rng.random() < share:
            body = bytearray(line)
            star = body.index(b"*")
            a, b = rng.choice(np.arange(1, star), 2, replace=False)
            bit = 1 << int(rng.integers(0, 7))
            body[a] ^= bit
            body[b] ^= bit
            out.append((bytes(body), received))
    return out


@pytest.mark.parametrize("live", [True, False], ids=["live", "log"])
def test_two_bit_line_noise_keeps_the_good_readings(live: bool) -> None:
    """2 % of the lines repeated with two flipped bits: a corrupted time or date ahead of the
    INS's clock costs that sentence (and its epoch-mates), never the good readings after it."""
    rng = np.random.default_rng(5)
    lines = []
    for k in range(2000):  # 33 minutes at 1 Hz; live, each epoch read 1 s after the last
        lat, lon = 59.9 + rng.normal(0, 1e-4), 10.7 + rng.normal(0, 1e-4)
        received = 1000.0 + k if live else 0.0  # a log has no reception times
        for text in (rmc(T + k, lat, lon), gga(T + k, lat, lon), hdt(rng.uniform(0, 360))):
            lines.append((text.encode(), received))

    def readings(data: list[tuple[bytes, float]]) -> tuple[set[tuple], dict[str, int]]:
        rejects = RejectCounter()
        p = parser(rejects)
        out = []
        chunk, at = b"", data[0][1]
        for line, received in data:  # what is read at once: an epoch and its noise (live)
            if received != at or len(chunk) > 4096:
                out += p.feed(chunk, at)
                chunk, at = b"", received
            chunk += line
        out += p.feed(chunk, at)
        out += p.flush(0.0)
        return {(r.time, r.lat, r.lon, r.heading) for r in out}, rejects.snapshot()

    good, _ = readings(lines)
    assert len(good) == 2 * 2000  # a position (RMC and GGA give the same) and a heading an epoch
    kept, rejects = readings(two_bit_noise(lines, 0.02, seed=6))
    share = len(good & kept) / len(good)
    print(f"\n{share:.4f} of the good readings kept; rejects {rejects}")
    assert share >= 0.97, (share, rejects)
    assert rejects.get("time_jump", 0) > 0, rejects  # the noise did put times ahead
