"""What consumers nobody here wrote make of trinav's sentences, offline: `trinav analyze` over
three logs the test writes, its file output read by Debian's gpsd (`gpsdecode -j`), by Signal
K's NMEA 0183 parser from npm (the one inside signalk-server) and by pynmea2.  Each consumer's
values are compared with what trinav's own sentence specs read back from the same lines.

The Signal K parser is looked up in ``$TRINAV_NODE_MODULES`` or ``.ci/node/node_modules``
(installed there by .ci/run); without node or the package the test is skipped with a reason.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pynmea2
import pytest
from conftest import REPO, run_trinav
from test_sogcog import write_motion_logs

from trinav.core.sentences import ALF, ALR, GGA, GST, HDT, RMC, SPECS, THS, VTG, parse_alc, unframe

NODE_MODULES = Path(os.environ.get("TRINAV_NODE_MODULES", REPO / ".ci" / "node" / "node_modules"))
SIGNALK_PARSE = REPO / "tests" / "node" / "signalk_parse.js"
SECONDS = 300  # one epoch a second; ticks every 10 s, the window full after 50 s
FUSED = ["GGA", "RMC", "VTG", "HDT", "THS", "GST"]
STANDARD = {"GGA": GGA, "RMC": RMC, "VTG": VTG, "HDT": HDT, "THS": THS, "GST": GST, "ALR": ALR, "ALF": ALF}
KNOT = 1852.0 / 3600.0  # m/s


def run_analyze(tmp: Path, alert_format: str) -> list[str]:
    """The emitted lines of a 300 s run with every sentence kind (alerts through alert_limit_m
    = 5 m, which the noisiest INS's limiting error exceeds; SOG and COG in two INS's RMC and
    the third's VTG)."""
    paths = write_motion_logs(tmp, SECONDS, seed=5)[0]
    out = tmp / "fused.nmea"
    ins = "".join(f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3))
    kinds = [*FUSED, "TNVA", "TNVL", "TNVP", alert_format]
    cfg = tmp / "trinav.toml"
    cfg.write_text(
        "[sampling]\ninterval = 10\nwindow = 120\nmax_age = 0.5\nmin_samples = 5\n"
        f'[state]\npath = ""\n[alerts]\nalert_limit_m = 5\nformat = "{alert_format}"\n'
        + ins
        + f'[[output]]\ndriver = "file"\npath = "{out}"\nsentences = {json.dumps(kinds)}\n'
    )
    done = run_trinav("analyze", "--config", str(cfg), *paths)
    assert done.returncode == 0, done.stderr
    return out.read_bytes().decode("ascii").splitlines(keepends=True)


@pytest.fixture(scope="module")
def emitted(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    return run_analyze(tmp_path_factory.mktemp("alr"), "ALR")


@pytest.fixture(scope="module")
def emitted_alf(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    return run_analyze(tmp_path_factory.mktemp("alf"), "ALF")


def kind_of(line: str) -> str:
    body = unframe(line)
    return body[1:5] if body.startswith("P") else body[2:5]


def ours(line: str) -> dict[str, Any]:
    kind = kind_of(line)
    if kind in SPECS:
        return SPECS[kind].parse(line, "TNV")
    if kind == "ALC":
        return parse_alc(line)[1]
    return STANDARD[kind].parse(line)[1]


def day_seconds(hhmmss: str) -> float:
    return int(hhmmss[:2]) * 3600 + int(hhmmss[2:4]) * 60 + float(hhmmss[4:])


def test_the_run_has_every_kind(emitted: list[str], emitted_alf: list[str]) -> None:
    counts = Counter(kind_of(line) for line in emitted)
    assert counts["GGA"] == counts["RMC"] == counts["VTG"] == counts["HDT"] == counts["THS"] >= SECONDS - 2
    assert counts["GST"] >= 200 and counts["TNVA"] >= 20 and counts["ALR"] >= 1
    alf_kinds = Counter(kind_of(line) for line in emitted_alf)
    assert alf_kinds["ALF"] >= 1 and alf_kinds["ALC"] >= 10  # the alert list every repeat_interval
    assert any(ours(line)["entries"] for line in emitted_alf if kind_of(line) == "ALC")
    assert all(line.endswith("\r\n") for line in emitted + emitted_alf)


# --- gpsd ------------------------------------------------------------------------------------
@pytest.mark.skipif(
    shutil.which("gpsdecode") is None, reason="needs gpsdecode (apt-get install gpsd-clients)"
)
@pytest.mark.timeout(60)
def test_gpsdecode_reports_valid_json_att_equal_to_hdt_tpv_equal_to_gga(emitted: list[str]) -> None:
    done = subprocess.run(
        ["gpsdecode", "-j"], input="".join(emitted), capture_output=True, text=True, timeout=30, check=True
    )
    records = [json.loads(line) for line in done.stdout.splitlines()]  # every line valid JSON
    by_class = Counter(r["class"] for r in records)
    hdt = [ours(line)["heading"] for line in emitted if kind_of(line) == "HDT"]
    att = [r for r in records if r["class"] == "ATT"]
    assert len(att) == len(hdt)  # one ATT per HDT/THS pair, in order, nothing but the heading
    for report, heading in zip(att, hdt, strict=True):
        assert set(report) == {"class", "device", "heading"}
        assert report["heading"] == pytest.approx(float(heading), abs=5e-4)

    gga = {day_seconds(v["time"]): v for v in (ours(line) for line in emitted if kind_of(line) == "GGA")}
    rmc = {day_seconds(v["time"]): v for v in (ours(line) for line in emitted if kind_of(line) == "RMC")}
    tpv = [r for r in records if r["class"] == "TPV" and "time" in r]
    matched = 0
    for report in tpv:
        stamp = report["time"]
        fix = gga[day_seconds(stamp[11:13] + stamp[14:16] + stamp[17:-1])]
        assert report["lat"] == pytest.approx(fix["lat"], abs=1e-9)
        assert report["lon"] == pytest.approx(fix["lon"], abs=1e-9)
        assert report["status"] == 5 and report["mode"] == 2  # dead reckoning, 2D
        assert report["eph"] == pytest.approx(1898.1)  # gpsd's HDOP 99.9 x 19 m, not our accuracy
        motion = rmc[day_seconds(fix["time"])]
        assert report["speed"] == pytest.approx(motion["sog"] * KNOT, abs=1e-3)  # gpsd's 3 decimals
        assert report["track"] == pytest.approx(motion["cog"], abs=1e-4)
        matched += 1
    assert matched >= len(gga) - 2

    gst = {day_seconds(v["time"]): v for v in (ours(line) for line in emitted if kind_of(line) == "GST")}
    for report in (r for r in records if r["class"] == "GST"):
        stamp = report["time"]
        g = gst[day_seconds(stamp[11:13] + stamp[14:16] + stamp[17:-1])]
        assert (report["major"], report["minor"], report["orient"]) == pytest.approx(
            (g["major"], g["minor"], g["orientation"]), abs=1e-6
        )
        assert (report["lat"], report["lon"]) == pytest.approx((g["lat_sd"], g["lon_sd"]), abs=1e-6)
    assert by_class["GST"] == len(gst)
    print(f"gpsdecode -j: {len(records)} records, all valid JSON: {dict(by_class)}; {matched} TPV = GGA")


def reordered(lines: list[str], order: list[str]) -> list[str]:
    """Each epoch's fused sentences in ``order`` (the other lines where they were)."""
    out: list[str] = []
    epoch: list[str] = []

    def flush() -> None:
        out.extend(sorted(epoch, key=lambda line: order.index(kind_of(line))))
        epoch.clear()

    for line in lines:
        kind = kind_of(line)
        if kind not in order or kind == "GGA":
            flush()
        (epoch if kind in order else out).append(line)
    flush()
    return out


@pytest.mark.skipif(
    shutil.which("gpsdecode") is None, reason="needs gpsdecode (apt-get install gpsd-clients)"
)
@pytest.mark.timeout(60)
def test_gpsdecode_breaks_on_the_other_orders(emitted: list[str]) -> None:
    """Why the order is what it is (docs/sentences.md): GST before HDT corrupts gpsd 3.22's
    ATT, RMC before GGA leaves its TPV without a fix."""

    def decode(lines: list[str]) -> list[str]:
        return subprocess.run(
            ["gpsdecode", "-j"], input="".join(lines), capture_output=True, text=True, timeout=30, check=True
        ).stdout.splitlines()

    gst_first = decode(reordered(emitted, ["GGA", "RMC", "VTG", "GST", "HDT", "THS"]))
    broken = [line for line in gst_first if '"class":"ATT"' in line and not is_json(line)]
    assert broken and '""heading"' in broken[0]
    rmc_first = [
        json.loads(line) for line in decode(reordered(emitted, ["RMC", "GGA", "VTG", "HDT", "THS", "GST"]))
    ]
    modes = Counter(r["mode"] for r in rmc_first if r["class"] == "TPV")
    assert set(modes) == {1} and sum(modes.values()) >= SECONDS - 2  # never a fix
    assert reordered(emitted, FUSED) == emitted
    print(f"GST before HDT: {len(broken)} broken ATT; RMC before GGA: TPV modes {dict(modes)}")


def is_json(line: str) -> bool:
    try:
        json.loads(line)
    except json.JSONDecodeError:
        return False
    return True


# --- Signal K's parser ---------------------------------------------------------------------------
def signalk_deltas(lines: list[str]) -> list[dict[str, Any] | None]:
    if shutil.which("node") is None:
        pytest.skip("needs node (apt-get install nodejs npm)")
    if not (NODE_MODULES / "@signalk" / "nmea0183-signalk").is_dir():
        pytest.skip(f"needs @signalk/nmea0183-signalk in {NODE_MODULES} (.ci/run installs it)")
    done = subprocess.run(
        ["node", str(SIGNALK_PARSE), str(NODE_MODULES)],
        input="".join(line.rstrip("\r\n") + "\n" for line in lines),
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    answers = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(answers) == len(lines)
    assert not [a for a in answers if "error" in a]
    return [a["delta"] for a in answers]


def values_of(delta: dict[str, Any]) -> dict[str, Any]:
    (update,) = delta["updates"]
    assert update["source"]["type"] == "NMEA0183" and update["source"]["talker"] == "IN"
    return {v["path"]: v["value"] for v in update["values"]}


@pytest.mark.timeout(90)
def test_signalk_parser_gives_every_fused_gga_rmc_vtg_hdt(emitted: list[str]) -> None:
    deltas = signalk_deltas(emitted)
    taken: Counter[str] = Counter()
    for line, delta in zip(emitted, deltas, strict=True):
        kind, mine = kind_of(line), ours(line)
        if kind not in ("GGA", "RMC", "VTG", "HDT"):
            assert delta is None, line  # THS, GST, PTNV*, ALR: no hook in the parser
            continue
        assert delta is not None, line
        got = values_of(delta)
        if kind == "HDT":
            # the parser's degree is 0.0174532925 rad (rounded): 2e-9 rad at 360°
            heading = pytest.approx(math.radians(mine["heading"]), abs=1e-8)
            assert got == {"navigation.headingTrue": heading}
        elif kind == "VTG":  # its magnetic course is our empty field
            assert got.pop("navigation.courseOverGroundMagnetic") is None
            assert set(got) == {"navigation.speedOverGround", "navigation.courseOverGroundTrue"}
        else:
            position = got["navigation.position"]
            assert position["latitude"] == pytest.approx(mine["lat"], abs=1e-12)
            assert position["longitude"] == pytest.approx(mine["lon"], abs=1e-12)
            stamp = delta["updates"][0]["timestamp"]
            assert day_seconds(stamp[11:13] + stamp[14:16] + stamp[17:23]) == day_seconds(mine["time"])
        if kind == "GGA":
            assert got["navigation.gnss.methodQuality"] == "Estimated (DR) mode"
            assert got["navigation.gnss.satellites"] == 0
            assert got["navigation.gnss.horizontalDilution"] == 99.9
            empty = ("antennaAltitude", "geoidalSeparation", "differentialAge", "differentialReference")
            assert [got[f"navigation.gnss.{name}"] for name in empty] == [0, 0, 0, 0]  # its 0 for empty
        if kind in ("RMC", "VTG"):  # the parser's knot is 0.514444 m/s (rounded), its degree as above
            speed = got["navigation.speedOverGround"]
            if kind == "RMC":
                assert speed == pytest.approx(mine["sog"] * KNOT, rel=1e-6)
            else:  # from VTG's km/h, not its knots: both one decimal, they agree to the rounding
                assert speed == pytest.approx(mine["sog_kmh"] / 3.6, rel=1e-12)
                assert speed == pytest.approx(mine["sog"] * KNOT, abs=0.05 * KNOT + 0.05 / 3.6)
            assert got["navigation.courseOverGroundTrue"] == pytest.approx(
                math.radians(mine["cog"]), abs=1e-8
            )
        if kind == "RMC":
            assert got["navigation.datetime"].startswith("2026-12-13T")
        taken[kind] += 1
    assert taken["GGA"] == taken["RMC"] == taken["VTG"] == taken["HDT"] >= SECONDS - 2
    print(f"Signal K parser: {dict(taken)} deltas with our values; other lines none")


# --- pynmea2 -----------------------------------------------------------------------------------
# pynmea2 1.19 has no THS, ALR, ALF or ALC: they are declared to it here, as data, from
# IEC 61162-1 (ALC: its head; the entries follow in groups of four)
IEC_FIELDS = {
    "ALC": (
        ("Sentences", "sentences"),
        ("Sentence", "sentence"),
        ("Sequence", "sequence"),
        ("Entries", "count"),
    ),
    "THS": (("Heading", "heading"), ("Mode", "mode")),
    "ALR": (
        ("Time", "time"),
        ("Identifier", "id"),
        ("Condition", "condition"),
        ("Acknowledged", "acknowledged"),
        ("Text", "text"),
    ),
    "ALF": tuple(
        (name, name)
        for name in (
            "sentences",
            "sentence",
            "sequence",
            "time",
            "category",
            "priority",
            "state",
            "manufacturer",
            "id",
            "instance",
            "revision",
            "escalation",
            "text",
        )
    ),
}


@pytest.fixture
def pynmea2_iec() -> Iterator[None]:
    types = pynmea2.TalkerSentence.sentence_types
    added = [name for name in IEC_FIELDS if name not in types]
    for name in added:
        type(name, (pynmea2.TalkerSentence,), {"fields": IEC_FIELDS[name]})
    yield
    for name in added:
        del types[name]


def same(text: str, value: object) -> bool:
    """pynmea2's field text against our parsed value (numbers compared as numbers)."""
    if value is None:
        return text == ""
    if isinstance(value, (int, float)):
        return text != "" and math.isclose(float(text), value, abs_tol=1e-12)
    return text == value


@pytest.mark.usefixtures("pynmea2_iec")
def test_pynmea2_parses_every_sentence_to_our_values(emitted: list[str], emitted_alf: list[str]) -> None:
    parsed: Counter[str] = Counter()
    for line in emitted + emitted_alf:
        kind, mine = kind_of(line), ours(line)
        msg = pynmea2.parse(line.rstrip("\r\n"), check=True)
        if kind in SPECS:
            assert isinstance(msg, pynmea2.ProprietarySentence) and msg.manufacturer == "TNV"
            fields = unframe(line).split(",")[1:]
            assert msg.data == [kind[-1], *fields]
            assert all(same(text, mine[name]) for text, name in zip(fields, mine, strict=True))
        elif kind == "GGA":
            assert (msg.latitude, msg.longitude) == pytest.approx((mine["lat"], mine["lon"]), abs=1e-12)
            assert msg.gps_qual == 6 and msg.num_sats == "00" and msg.horizontal_dil == "99.9"
            assert msg.timestamp.strftime("%H%M%S.%f")[:9] == mine["time"]
        elif kind == "RMC":
            assert (msg.latitude, msg.longitude) == pytest.approx((mine["lat"], mine["lon"]), abs=1e-12)
            assert msg.datestamp.strftime("%d%m%y") == mine["date"] and msg.mode_indicator == "E"
            assert (msg.spd_over_grnd, msg.true_course) == (mine["sog"], mine["cog"])
        elif kind == "VTG":
            assert (msg.true_track, float(msg.spd_over_grnd_kts)) == (mine["cog"], mine["sog"])
            assert (msg.spd_over_grnd_kmph, msg.faa_mode) == (mine["sog_kmh"], "E")
            assert (msg.true_track_sym, msg.spd_over_grnd_kts_sym, msg.spd_over_grnd_kmph_sym) == (
                "T",
                "N",
                "K",
            )
        elif kind == "HDT":
            assert float(msg.heading) == pytest.approx(mine["heading"], abs=1e-12) and msg.hdg_true == "T"
        elif kind == "GST":
            got = (msg.std_dev_major, msg.std_dev_minor, msg.orientation, msg.std_dev_latitude)
            assert got == (mine["major"], mine["minor"], mine["orientation"], mine["lat_sd"])
            assert (
                msg.std_dev_longitude == mine["lon_sd"] and msg.rms is None and msg.std_dev_altitude is None
            )
        elif kind == "ALC":
            assert [int(msg.sentences), int(msg.sentence), int(msg.sequence)] == [
                mine["sentences"],
                mine["sentence"],
                mine["sequence"],
            ]
            entries = msg.data[4:]
            assert int(msg.count) == len(mine["entries"]) == len(entries) // 4
            for i, entry in enumerate(mine["entries"]):
                assert entries[4 * i : 4 * i + 4] == [
                    str(entry[k]) for k in ("manufacturer", "id", "instance", "revision")
                ]
        else:  # THS, ALR, ALF through the declarations above
            fields = [f[1] for f in IEC_FIELDS[kind]]
            assert all(same(getattr(msg, name), mine[name]) for name in fields), line
        parsed[kind] += 1
    assert sum(parsed.values()) == len(emitted) + len(emitted_alf)
    print(f"pynmea2: {dict(parsed)} parsed, values equal")


def test_signalk_timestamps_are_utc_of_the_sentence(emitted: list[str]) -> None:
    """RMC's date makes Signal K's timestamp whole; GGA's time alone takes today's date."""
    rmc = next(line for line in emitted if kind_of(line) == "RMC")
    (delta,) = signalk_deltas([rmc])
    assert delta is not None
    stamp = delta["updates"][0]["timestamp"]
    mine = ours(rmc)
    assert stamp[:10] == time.strftime("%Y-%m-%d", time.strptime(mine["date"], "%d%m%y"))
