"""The sentence renderers pinned by golden lines; render ∘ parse is the identity; ≤ 82 chars."""

from __future__ import annotations

import pytest
from expected import cks

from trinav.core.sentences import (
    ALF,
    ALR,
    GGA,
    GST,
    HDT,
    MAX_SENTENCE,
    RMC,
    THS,
    TNVA,
    TNVL,
    TNVP,
    SentenceError,
    render_coordinate,
)

T = 1765620000.25  # 2025-12-13 10:00:00.25 UTC

PROPRIETARY = [
    (
        TNVA,
        {
            "time": T,
            "ins": 2,
            "n": 24,
            "m_lat": 12.345,
            "m_lon": -0.001,
            "m_hdg": 0.0123,
            "E_lat": -1.234,
            "E_lon": 0.5,
            "E_hdg": 3.0,
            "r": -0.4567,
            "status": "D",
        },
        "$PTNVA,100000.25,2,24,12.35,0.00,0.012,-1.23,0.50,3.00,-0.457,D*01\r\n",
    ),
    (
        TNVL,
        {"time": T, "ins": 2, "P": "0.95", "L_lat": 30.1, "L_lon": 40.2, "L_hdg": 0.05, "status": "A"},
        "$PTNVL,100000.25,2,0.95,30.10,40.20,0.050,A*1A\r\n",
    ),
    (TNVP, {"time": T, "ins": 3, "status": "V"}, "$PTNVP,100000.25,3,,,,V*01\r\n"),
]

STANDARD = [
    (
        GGA,
        {"time": T, "lat": -33.8568, "lon": 151.2153, "quality": 6},
        "$INGGA,100000.25,3351.408000,S,15112.918000,E,6,,,,M,,M,,*70\r\n",
    ),
    (
        RMC,
        {"time": T, "status": "A", "lat": 59.9, "lon": -0.0000001, "date": T, "mode": "E"},
        "$INRMC,100000.25,A,5954.000000,N,00000.000006,W,,,131225,,,E*53\r\n",
    ),
    (HDT, {"heading": 359.9996}, "$INHDT,0.000,T*25\r\n"),  # rounds up to 360: wraps to 0
    (THS, {"heading": 45.5, "mode": "A"}, "$INTHS,45.500,A*13\r\n"),
    (
        GST,
        {"time": T, "major": 12.345, "minor": 3.21, "orientation": 33.33, "lat_sd": 10.0, "lon_sd": 7.5},
        "$INGST,100000.25,,12.35,3.21,33.3,10.00,7.50,*74\r\n",
    ),
    (
        ALR,
        {
            "time": T,
            "id": 12,
            "condition": "A",
            "acknowledged": "V",
            "text": "INS 2 invalid: excluded from fused position",
        },
        "$INALR,100000.25,012,A,V,INS 2 invalid: excluded from fused position*39\r\n",
    ),
    (
        ALF,
        {
            "sequence": 3,
            "time": T,
            "category": "B",
            "priority": "W",
            "state": "V",
            "manufacturer": "TNV",
            "id": 3101,
            "instance": 2,
            "revision": 1,
            "text": "INS 2 invalid",
        },
        "$INALF,1,1,3,100000.25,B,W,V,TNV,3101,2,1,0,INS 2 invalid*53\r\n",
    ),
]


def _checksum_ok(line: str) -> bool:
    body, given = line.rstrip("\r\n")[1:].rsplit("*", 1)
    return cks(body) == given


@pytest.mark.parametrize(("spec", "values", "golden"), PROPRIETARY, ids=lambda x: getattr(x, "suffix", None))
def test_proprietary_golden_and_round_trip(spec, values, golden: str) -> None:
    line = spec.render("TNV", values)
    assert line == golden
    assert _checksum_ok(line) and len(line) <= MAX_SENTENCE
    assert spec.render("TNV", spec.parse(line, "TNV")) == line


@pytest.mark.parametrize(("spec", "values", "golden"), STANDARD, ids=lambda x: getattr(x, "formatter", None))
def test_standard_golden_and_round_trip(spec, values, golden: str) -> None:
    line = spec.render("IN", values)
    assert line == golden
    assert _checksum_ok(line) and len(line) <= MAX_SENTENCE
    talker, parsed = spec.parse(line)
    assert talker == "IN"
    assert spec.render(talker, parsed) == line


def test_parsed_values_are_numbers_or_none() -> None:
    _, gga = GGA.parse(STANDARD[0][2])
    assert gga["lat"] == pytest.approx(-33.8568, abs=1e-9) and gga["lon"] == pytest.approx(151.2153, abs=1e-9)
    assert gga["quality"] == 6 and gga["hdop"] is None and gga["altitude_unit"] == "M"
    _, gst = GST.parse(STANDARD[4][2])
    assert (
        gst["rms"] is None and gst["alt_sd"] is None and gst["major"] == 12.35 and gst["orientation"] == 33.3
    )
    a = TNVA.parse(PROPRIETARY[0][2], "TNV")
    assert a["m_lat"] == 12.35 and a["r"] == -0.457 and a["status"] == "D"


@pytest.mark.parametrize(
    "bad",
    [
        "$INGGA,100000.25,3351.408000,S,15112.918000,E,6,,,,M,,M,,*71\r\n",  # checksum
        "$INGGA,100000.25,33x1.408000,S,15112.918000,E,6,,,,M,,M,,",  # no checksum
        "$INHDT,0.000,T,extra*" + cks("INHDT,0.000,T,extra") + "\r\n",  # field count
        "$INHDT,nan,T*" + cks("INHDT,nan,T") + "\r\n",  # not finite
        "$INHDT,abc,T*" + cks("INHDT,abc,T") + "\r\n",  # not a number
        "$INGGA,100000.25,3361.408000,S,15112.918000,E,6,,,,M,,M,,*"
        + cks("INGGA,100000.25,3361.408000,S,15112.918000,E,6,,,,M,,M,,"),
    ],
)
def test_bad_fields_never_become_numbers(bad: str) -> None:
    spec = GGA if "GGA" in bad else HDT
    with pytest.raises(SentenceError):
        spec.parse(bad)


def test_coordinates_carry_into_the_degree() -> None:
    assert render_coordinate(59.99999999999, 2) == "6000.000000,N"
    assert render_coordinate(-0.0, 3) == "00000.000000,E"
    assert render_coordinate(None, 2) == ","


def test_overlong_sentence_is_refused() -> None:
    with pytest.raises(SentenceError):
        ALR.render("IN", {"time": T, "id": 1, "condition": "A", "acknowledged": "V", "text": "x" * 60})


def test_fused_epoch_order_and_gga_fields() -> None:
    """GGA, RMC, HDT, THS, then GST: the order gpsd 3.22 reports without corrupting ATT; GGA
    with satellites 00 and HDOP 99.9, four empty fields, so that Signal K's parser takes it."""
    from trinav.core.emitter import FUSED_KINDS, Emitter
    from trinav.core.records import FusedFix

    fix = FusedFix(T, -33.8568, 151.2153, 45.5, (0, 1, 2), (0, 1, 2), (100.0, 56.25, 0.0))
    out = Emitter("TNV", 0.95, 5).render_fused(fix, FUSED_KINDS)
    assert [s.kind for s in out] == ["GGA", "RMC", "HDT", "THS", "GST"]
    assert out[0].text == "$INGGA,100000.25,3351.408000,S,15112.918000,E,6,00,99.9,,M,,M,,*67\r\n"
    fields = out[0].text[1:-5].split(",")[1:]
    assert len(fields) == 14 and sum(1 for f in fields if not f) == 4
    assert out[4].text == "$INGST,100000.25,,10.00,7.50,0.0,10.00,7.50,*41\r\n"
    assert all(s.time == T for s in out)
    no_heading = FusedFix(T, 1.0, 2.0, None, (0, 1), (), (1.0, 1.0, 0.0))
    assert [s.kind for s in Emitter("TNV", 0.95, 5).render_fused(no_heading)] == ["GGA", "RMC", "GST"]


def test_fused_sog_cog_in_rmc_and_vtg() -> None:
    """SOG (kn, one decimal) and COG (°, one decimal) fill RMC's fields 7 and 8; VTG after RMC,
    before the heading, with km/h = 1.852 kn and mode E."""
    from trinav.core.emitter import FUSED_KINDS, Emitter
    from trinav.core.records import FusedFix
    from trinav.core.sentences import RMC, VTG

    fix = FusedFix(
        T, -33.8568, 151.2153, 45.5, (0, 1, 2), (0, 1, 2), (100.0, 56.25, 0.0), sog=12.34, cog=359.97
    )
    out = Emitter("TNV", 0.95, 5).render_fused(fix, FUSED_KINDS)
    assert [s.kind for s in out] == ["GGA", "RMC", "VTG", "HDT", "THS", "GST"]
    rmc = "INRMC,100000.25,A,3351.408000,S,15112.918000,E,12.3,0.0,131225,,,E"
    assert out[1].text == f"${rmc}*{cks(rmc)}\r\n"
    vtg = "INVTG,0.0,T,,M,12.3,N,22.9,K,E"
    assert out[2].text == f"${vtg}*{cks(vtg)}\r\n" and out[2].time == T
    assert VTG.render(*VTG.parse(out[2].text)) == out[2].text
    assert VTG.parse(out[2].text)[1]["sog_kmh"] == 22.9  # 12.34 x 1.852 = 22.85
    assert RMC.parse(out[1].text)[1]["sog"] == 12.3
    # a course without a speed or a speed alone: VTG with the other field empty; neither: no VTG
    (vtg_only,) = Emitter("TNV", 0.95, 5).render_fused(
        FusedFix(T, 1.0, 2.0, None, (0, 1), (), sog=0.0), {"VTG"}
    )
    assert vtg_only.text.startswith("$INVTG,,T,,M,0.0,N,0.0,K,E*")
    assert Emitter("TNV", 0.95, 5).render_fused(FusedFix(T, 1.0, 2.0, None, (0, 1), ()), {"VTG"}) == []


def test_alert_command_sentences_golden_and_round_trip() -> None:
    """ACK/ACN as an ECDIS sends them, ARC and ALC as trinav does (checksums by hand above)."""
    from trinav.core.sentences import ACK, ACN, ARC, parse_alc, render_alc

    cases = [
        (ACK, "EC", {"id": 12}, "$ECACK,012*50\r\n"),
        (
            ACN,
            "EC",
            {"time": T, "manufacturer": "TNV", "id": 3101, "instance": 2, "command": "A", "status": "C"},
            "$ECACN,100000.25,TNV,3101,2,A,C*1D\r\n",
        ),
        (
            ARC,
            "IN",
            {"time": T, "manufacturer": "TNV", "id": 3104, "instance": 3, "command": "S"},
            "$INARC,100000.25,TNV,3104,3,S*79\r\n",
        ),
    ]
    for spec, talker, values, golden in cases:
        line = spec.render(talker, values)
        assert line == golden and _checksum_ok(line)
        assert spec.render(*spec.parse(line)) == line
    entry = {"manufacturer": "TNV", "id": 3101, "instance": 2, "revision": 1}
    (line,) = render_alc("IN", 42, [entry])
    assert line == "$INALC,01,01,42,1,TNV,3101,2,1*32\r\n" and _checksum_ok(line)
    assert parse_alc(line) == ("IN", {"sentences": 1, "sentence": 1, "sequence": 42, "entries": [entry]})
    lines = render_alc("IN", 0, [entry] * 7)
    assert [parse_alc(x)[1]["entries"] for x in lines] == [[entry] * 3, [entry] * 3, [entry]]
    assert all(len(x) <= MAX_SENTENCE for x in render_alc("IN", 99, [{**entry, "revision": 99}] * 3))
    with pytest.raises(SentenceError):
        parse_alc("$INALC,01,01,42,2,TNV,3101,2,1*" + cks("INALC,01,01,42,2,TNV,3101,2,1") + "\r\n")
