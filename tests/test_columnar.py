"""The columnar paths: the NMEA 0183 parser's chunk-at-once conversion against its own
per-line rules and against pynmea2 (real logs and simulator output), block boundaries
anywhere, and the block-capable sampler and analyze loop against the per-reading ones."""

from __future__ import annotations

import calendar
import random
from pathlib import Path

import numpy as np
import pytest
from conftest import real_log
from expected import cks, gga, hdt, rmc

from trinav.core.records import Reading, ReadingBlock
from trinav.drivers.base import RejectCounter
from trinav.drivers.nmea0183 import NmeaParser

DAY = float(calendar.timegm((2024, 3, 1, 0, 0, 0)))
FIELDS = ("ins", "time", "lat", "lon", "heading", "received", "sog", "cog")


def simulated_log(
    tmp_path: Path, hours: float = 0.5, sentences: tuple[str, ...] = ("RMC", "GGA", "HDT")
) -> Path:
    from trinav.tools.simulator import nmea_lines, simulate

    voyage = simulate(DAY + 23.5 * 3600, hours * 3600, 1.0, seed=3)  # across midnight
    path = tmp_path / "ins.nmea"
    path.write_text("".join(line for _, line in nmea_lines(voyage, 0, sentences, skew=0.3)), newline="")
    return path


def columnar(data: bytes, cuts: list[int] = [], default=lambda: DAY) -> tuple[ReadingBlock, dict[str, int]]:  # noqa: B006
    rejects = RejectCounter()
    p = NmeaParser(0, rejects, default_date=default)
    blocks = []
    last = 0
    for cut in [*sorted(set(c for c in cuts if 0 < c < len(data))), len(data)]:
        blocks.append(p.feed_block(data[last:cut], 0.0))
        last = cut
    blocks.append(p.flush_block(0.0))
    return ReadingBlock.concat(blocks), rejects.snapshot()


def per_line(data: bytes, default=lambda: DAY) -> tuple[ReadingBlock, dict[str, int]]:
    """The parser's per-line rules alone, line by line (the reference of the columnar path)."""
    rejects = RejectCounter()
    p = NmeaParser(0, rejects, default_date=default)
    out: list[Reading] = []
    for line in data.split(b"\n"):
        out.extend(p._per_line([line], 0.0))
    out.extend(p.release_held())  # the end of the data, as flush_block has it
    return ReadingBlock.of(out), rejects.snapshot()


def same(a: ReadingBlock, b: ReadingBlock) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True) for f in FIELDS
    )


def test_simulator_output_columnar_equals_per_line(tmp_path: Path) -> None:
    data = simulated_log(tmp_path).read_bytes()
    ours, ours_rej = columnar(data)
    ref, ref_rej = per_line(data)
    assert len(ours) == 3 * 1800 and same(ours, ref) and ours_rej == ref_rej
    # bit-identical floats, not merely close
    assert ours.readings() == ref.readings()


@pytest.mark.parametrize("name", ["gpsd-rst39.log", "gpsd-saab-r4.log"])
def test_real_logs_columnar_equals_per_line(name: str) -> None:
    data = real_log(name).read_bytes()
    ours, ours_rej = columnar(data)
    ref, ref_rej = per_line(data)
    assert len(ours) > 0 and same(ours, ref) and ours_rej == ref_rej


def test_block_boundaries_anywhere_give_the_same_result(tmp_path: Path) -> None:
    data = simulated_log(tmp_path, hours=0.1).read_bytes()
    whole = columnar(data)
    rng = random.Random(7)
    for _ in range(20):
        cuts = rng.sample(range(1, len(data)), rng.randint(1, 60))
        got = columnar(data, cuts)
        assert same(got[0], whole[0]) and got[1] == whole[1]
    one_byte = columnar(data[:3000], list(range(1, 3000)))
    assert same(one_byte[0], columnar(data[:3000])[0])


def test_simulator_output_agrees_with_pynmea2(tmp_path: Path) -> None:
    pynmea2 = pytest.importorskip("pynmea2")
    data = simulated_log(tmp_path, hours=0.2).read_bytes()
    ours, rejects = columnar(data)
    assert rejects == {}
    expected = []
    for line in data.decode("ascii").splitlines():
        msg = pynmea2.parse(line, check=True)
        if type(msg).__name__ == "HDT":
            expected.append((None, None, float(msg.heading), None))
        elif type(msg).__name__ == "RMC":
            expected.append((msg.latitude, msg.longitude, None, (msg.spd_over_grnd, msg.true_course)))
        else:
            expected.append((msg.latitude, msg.longitude, None, (None, None)))
    assert len(expected) == len(ours)
    motions = 0
    for (lat, lon, heading, motion), r in zip(expected, ours.readings(), strict=True):
        if heading is None:
            assert r.lat == pytest.approx(lat, abs=1e-12) and r.lon == pytest.approx(lon, abs=1e-12)
            assert (r.sog, r.cog) == motion  # RMC's SOG and COG, as pynmea2 reads them
            motions += motion[0] is not None
        else:
            assert r.heading == pytest.approx(heading, abs=1e-12)
    assert motions == len(ours) // 3


def test_mixed_lines_keep_their_order_and_state() -> None:
    """Columnar runs and per-line lines (garbage, comments, bad checksums, GLL) interleaved:
    the same readings and rejects as line by line."""
    t = DAY + 3600.0
    parts = [
        rmc(t, 59.9, 10.7),
        gga(t, 59.9, 10.7),
        hdt(10.0),
        "garbage\r\n",
        "$INGGA,bad*00\r\n",
        "# comment\r\n",
        "\r\n",
        gga(t + 1, 59.9, 10.7),
        hdt(11.0),
        gga(t + 0.5, 59.9, 10.7),  # backwards: the run goes per line
        hdt(12.0),
        gga(t + 2, 59.9, 10.7),
        rmc(t + 3, 59.9, 10.7, status="V"),
        hdt(400.0),
        hdt(13.0),
        rmc(t + 4, 59.9, 10.7).replace("*", "0*"),  # bad checksum
        "$INGLL,5954.000,N,01042.000,E," + gga(t + 5, 59.9, 10.7).split(",")[1] + ",A,A*00\r\n",
        gga(t + 6, 59.9, 10.7),
        hdt(14.0),
    ]
    data = "".join(parts).encode()
    ours, ours_rej = columnar(data)
    ref, ref_rej = per_line(data)
    assert same(ours, ref) and ours_rej == ref_rej
    assert ours_rej["time_backwards"] == 1


def test_rmc_sog_cog_fields_in_both_paths() -> None:
    """RMC's SOG/COG of every shape, in a columnar chunk and line by line: the same readings;
    a field of another shape is no value and the position stays."""
    t = DAY + 3600.0
    cases = {  # (SOG, COG) fields → (sog, cog)
        ("12.0", "45.0"): (12.0, 45.0),
        ("0", "359.99"): (0.0, 359.99),
        ("", ""): (None, None),
        ("1234.5", "360.0"): (1234.5, None),  # 360 is not a course
        ("12345", "1.123456789"): (None, None),  # five integer digits, nine decimals
        ("1.", ".5"): (None, None),
        ("-1.0", "1e2"): (None, None),
        ("0.05", "0.12345678"): (0.05, 0.12345678),
    }
    lines = []
    for k in range(2 * 128):  # enough lines for the columnar path
        (sog, cog) = list(cases)[k % len(cases)]
        fields = rmc(t + k, 59.9, 10.7)[1:-5].split(",")
        fields[7], fields[8] = sog, cog
        body = ",".join(fields)
        lines.append(f"${body}*{cks(body)}\r\n")
    data = "".join(lines).encode()
    ours, ours_rej = columnar(data)
    ref, ref_rej = per_line(data)
    assert same(ours, ref) and ours_rej == ref_rej == {}
    assert len(ours) == len(lines)
    want = [cases[key] for key in (list(cases)[k % len(cases)] for k in range(len(lines)))]
    assert [(r.sog, r.cog) for r in ours.readings()] == want


def test_midnight_without_a_date_and_no_date_yet() -> None:
    day_end = DAY + 86400.0
    data = (gga(day_end - 0.5, 59.9, 10.7) + hdt(1.0) + gga(day_end + 0.5, 59.9, 10.7) + hdt(2.0)).encode()
    for default in (lambda: DAY, lambda: None):
        ours, ours_rej = columnar(data, default=default)
        ref, ref_rej = per_line(data, default=default)
        assert same(ours, ref) and ours_rej == ref_rej
    assert list(columnar(data)[0].time) == [day_end - 0.5, day_end - 0.5, day_end + 0.5, day_end + 0.5]


# --- the block-capable sampler and analyze loop --------------------------------------------------
def random_readings(rng: random.Random, n: int, n_ins: int = 3) -> list[Reading]:
    """Readings with repeats of a time, steps back, gaps, position and heading mixed."""
    out = []
    t = [1000.0] * n_ins
    for _ in range(n):
        j = rng.randrange(n_ins)
        t[j] += rng.choice([0.0, 0.0, 0.25, 0.5, 1.0, 1.0, -0.5, 3.0, 70.0 if rng.random() < 0.02 else 1.0])
        kind = rng.random()
        if kind < 0.4:
            sog = rng.choice([None, rng.uniform(0, 30)])
            out.append(Reading(j, t[j], 59.0 + rng.random(), rng.uniform(-180, 180), None, 0.0, sog, None))
        elif kind < 0.8:
            out.append(Reading(j, t[j], None, None, rng.uniform(0, 360)))
        else:  # a VTG: speed and course, either may be absent
            sog, cog = rng.choice([(None, 1.0), (2.0, None), (rng.uniform(0, 30), rng.uniform(0, 360))])
            out.append(Reading(j, t[j], None, None, None, 0.0, sog, cog))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_sampler_blocks_of_any_size_equal_reading_by_reading(seed: int) -> None:
    from trinav.config import SamplingConfig
    from trinav.core.sampler import Sampler

    rng = random.Random(seed)
    readings = random_readings(rng, 600)
    sampling = SamplingConfig(interval=rng.choice([1.0, 2.0, 10.0]), window=60.0, max_age=0.75, min_samples=2)

    def run(sizes: list[int], one_by_one: bool) -> list:
        """The samples at each block boundary."""
        s = Sampler(3, sampling)
        s.start(readings[0].time)
        out, i, k = [], 0, 0
        while i < len(readings):
            size = sizes[k % len(sizes)]
            part = readings[i : i + size]
            i, k = i + size, k + 1
            if one_by_one:
                for r in part:
                    s.add_block(ReadingBlock.of([r]))
            else:
                s.add_block(ReadingBlock.of(part))
            out.append(s.due(max(r.time for r in part)))
        out.append(s.due(max(r.time for r in readings) + 1.0))
        return out

    for sizes in ([1], [7], [1, 50, 3], [200]):
        got = run(sizes, one_by_one=False)
        assert got == run(sizes, one_by_one=True)
        assert sum(len(x) for x in got) > 10


def per_reading_analyze(config, paths: list[str]) -> list[str]:
    """analyze reading by reading (the reference of the block path): the offline runner fed
    blocks of one reading, the logs merged one reading at a time."""
    from trinav.core.pipeline import OfflineRun, Pipeline, merged
    from trinav.drivers.base import read_logs

    run = OfflineRun(Pipeline(config), config.sampling.max_age)
    out: list[str] = []
    for reading in merged(read_logs(config.ins, paths, RejectCounter(), None)):
        out.extend(s.text for r in run.feed(ReadingBlock.of([reading])) for s in r.sentences)
    out.extend(s.text for r in run.finish() for s in r.sentences)
    return out


@pytest.mark.parametrize(("interval", "max_age"), [(1.0, 0.5), (7.0, 2.0), (600.0, 0.5)])
def test_analyze_blocks_give_the_sentences_of_the_per_reading_loop(
    tmp_path: Path, interval: float, max_age: float
) -> None:
    from trinav.config import load
    from trinav.tools.analyze import analyze
    from trinav.tools.simulator import nmea_lines, simulate

    voyage = simulate(DAY, 2400.0, 1.0, seed=5)
    paths = []
    for j, skew in enumerate((0.0, 0.3, 0.7)):
        lines = [  # INS-1 is silent for 100 s, all three for 200 s (the sampler's catch-up)
            line
            for t, line in nmea_lines(voyage, j, skew=skew)
            if (not 900 <= t - DAY < 1000 or j) and not 1500 <= t - DAY < 1700
        ]
        path = tmp_path / f"ins{j}.nmea"
        path.write_text("".join(lines), newline="")
        paths.append(str(path))
    cfg = tmp_path / "c.toml"
    text = f'[sampling]\ninterval = {interval}\nwindow = 600\nmax_age = {max_age}\n[state]\npath = ""\n'
    for j in range(3):
        text += f'[[ins]]\nname = "INS-{j + 1}"\ndriver = "nmea0183"\nport = "/dev/null"\n'
    cfg.write_text(text)
    config = load(str(cfg))

    class Collect:
        def __init__(self) -> None:
            self.lines: list[str] = []
            self.kinds = SENTENCE_KINDS

        def write(self, sentences) -> None:  # type: ignore[no-untyped-def]
            self.lines.extend(s.text for s in sentences)

    from trinav.config import SENTENCE_KINDS

    out = Collect()
    analyze(config, paths, [out])  # type: ignore[list-item]
    expected = per_reading_analyze(config, paths)
    assert len(expected) > 10 and out.lines == expected


def test_a_sentence_cut_short_by_a_new_one_in_both_paths() -> None:
    """A '$' or '!' inside a sentence starts the next one (gpsd's lexer): the cut sentence is
    counted, the new one read, the same in the columnar and the per-line paths."""
    t = DAY + 3600.0
    parts = []
    for k in range(40):
        whole = gga(t + k, 59.9, 10.7)
        cut = rmc(t + k, 59.9, 10.7)[: 10 + k]  # cut anywhere, even inside its checksum
        parts += [cut + whole, hdt(float(k))]
    parts += [
        "garbage$" + gga(t + 40, 59.9, 10.7)[1:],  # text that began no sentence, then one
        gga(t + 41, 59.9, 10.7).replace("\r\n", "\r") + gga(t + 42, 59.9, 10.7),  # CR alone ends one
        "!AIVDM,1,1,,A,13u?etPv2;0n:dDPwUM1U1Cb069D,0*24" + hdt(1.0),  # an AIS line cut by an HDT
        "\\s:INS-1*"
        + cks("s:INS-1")
        + "\\"
        + gga(t + 43, 59.9, 10.7),  # a TAG block's '\\' before '$' is no restart
        "$INGGA,1$INGGA,2$" + gga(t + 44, 59.9, 10.7)[1:],
    ]
    data = "".join(parts).encode()
    ours, ours_rej = columnar(data)
    ref, ref_rej = per_line(data)
    assert same(ours, ref) and ours_rej == ref_rej, (ours_rej, ref_rej)
    assert ours_rej["truncated"] == 40 + 1 + 2 and ours_rej["malformed"] == 1, ours_rej
    assert np.count_nonzero(~np.isnan(ours.lat)) == 40 + 5  # every whole GGA read


def test_numbers_at_the_very_end_of_a_chunk() -> None:
    """A chunk whose last line is a short heading after long ones: its field's bytes run past
    the chunk's end in the columnar conversion (``_decimal``'s rows of ``_WIDTH`` bytes).  The
    readings are the per-line rules' and pynmea2's, whatever the last line's shape, including a
    last line without its line end (``flush_block``)."""
    pynmea2 = pytest.importorskip("pynmea2")
    t = DAY + 7200.0
    for last_body, ending in (
        ("INHDT,5,T", "\r\n"),
        ("INHDT,7.5,T", ""),
        ("INHDT,123.123456789012,T", "\n"),
        ("INHDT,,T", ""),
    ):
        lines = [hdt(359.123) if k % 3 == 2 else rmc(t + k, 59.912345678, 10.712345678) for k in range(200)]
        lines.append(f"${last_body}*{cks(last_body)}{ending}")
        data = "".join(lines).encode()
        ours, ours_rej = columnar(data)
        ref, ref_rej = per_line(data)
        assert same(ours, ref) and ours_rej == ref_rej
        msg = pynmea2.parse(lines[-1].strip(), check=True)
        if msg.heading is None:
            assert ours_rej == {"invalid_fix": 1}
        else:
            assert ours.heading[-1] == float(msg.heading)
