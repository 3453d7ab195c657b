"""The NMEA 2000 driver: golden frames, fast packets, NA values, the Source on python-can's
virtual bus and on an slcan adapter emulated on a pty, recorded logs (the canboat candump
sample among them)."""

from __future__ import annotations

import itertools
import math
import signal
import struct
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import pytest
from can.interfaces.slcan import slcanBus
from can.interfaces.virtual import VirtualBus
from conftest import run_trinav, wait_for, write_config
from expected import check_tnv_ticks, parse_tnv, shows_tick
from slcan_emulator import SlcanEmulator  # tests/ is on sys.path (pytest's "prepend" import mode)

from trinav.config import InsConfig
from trinav.core.records import Reading
from trinav.drivers import nmea2000 as n2k
from trinav.drivers.base import RejectCounter
from trinav.errors import ConfigError, DriverError

CANDUMP_SAMPLE = Path(__file__).resolve().parent / "data" / "real" / "candumpSample3.txt"  # canboat's

T0 = 1_700_000_000.25  # a frame timestamp (2023-11-14 22:13:20.25 UTC)
INS_SOURCES = (0x10, 0x11, 0x12)


# --- frames, from the PGN definitions (little-endian fields, IEC 61162-3 / canboat) -------------
def can_id(pgn: int, source: int, priority: int = 2) -> int:
    """29-bit identifier: priority (3 bits), PGN (18 bits, PDU2: PF >= 240), source (8 bits)."""
    assert (pgn >> 8) & 0xFF >= 240, "the PGNs here are all PDU2 (broadcast)"
    return priority << 26 | pgn << 8 | source


def position_rapid(lat: float, lon: float) -> bytes:
    """129025: latitude, longitude int32, 1e-7 degree."""
    return struct.pack("<ii", round(lat * 1e7), round(lon * 1e7))


def vessel_heading(heading_deg: float | None, reference: int = 0, sid: int = 0xFF) -> bytes:
    """127250: SID, heading uint16 1e-4 rad, deviation and variation int16 1e-4 rad (here
    not available, 0x7FFF), reference 2 bits (0 true, 1 magnetic) + 6 reserved bits of 1."""
    raw = 0xFFFF if heading_deg is None else round(math.radians(heading_deg) * 1e4)
    return struct.pack("<BHhhB", sid, raw, 0x7FFF, 0x7FFF, 0xFC | reference)


def gnss_position(
    days: int,
    seconds: float,
    lat: float,
    lon: float,
    sid: int = 1,
    method: int = 2,
    time_raw: int | None = None,
) -> bytes:
    """129029 (43 bytes, fast packet): SID, date uint16 days since 1970, time uint32 1e-4 s,
    lat/lon int64 1e-16 degree, altitude int64 1e-6 m, GNSS type 4 bits + method 4 bits,
    integrity 2 bits + 6 reserved, satellites, HDOP, PDOP int16 0.01, geoidal separation
    int32 0.01 m, reference stations (0)."""
    raw_time = round(seconds * 1e4) if time_raw is None else time_raw
    return (
        struct.pack("<BHIqqq", sid, days, raw_time, round(lat * 1e16), round(lon * 1e16), 12_345_678)
        + bytes([method << 4 | 3, 0xFC, 12])
        + struct.pack("<hhiB", 80, 150, 1_500, 0)
    )


def fast_packet(sequence: int, payload: bytes) -> list[bytes]:
    """Fast-packet frames: byte 0 = sequence (3 bits) << 5 | frame counter (5 bits); frame 0
    carries the length then 6 bytes, the others 7 bytes; the last is padded with 0xFF."""
    frames = [bytes([sequence << 5, len(payload)]) + payload[:6]]
    for counter, start in enumerate(range(6, len(payload), 7), start=1):
        frames.append(bytes([sequence << 5 | counter]) + payload[start : start + 7].ljust(7, b"\xff"))
    return frames


def frame(pgn: int, source: int, data: bytes, timestamp: float = T0) -> can.Message:
    return can.Message(
        arbitration_id=can_id(pgn, source), data=data, is_extended_id=True, timestamp=timestamp
    )


def ins_entry(
    source: int, interface: str = "virtual", channel: str = "bus0", bitrate: int = 250000
) -> InsConfig:
    options = {"interface": interface, "channel": channel, "bitrate": bitrate, "source": source}
    return InsConfig(name=f"INS-{source:02X}", driver="nmea2000", options=options)


@pytest.fixture
def rejects() -> RejectCounter:
    return RejectCounter()


@pytest.fixture
def decoder(rejects: RejectCounter) -> n2k.FrameDecoder:
    """INS 0, 1, 2 at source addresses 0x10, 0x11, 0x12."""
    return n2k.FrameDecoder({source: i for i, source in enumerate(INS_SOURCES)}, rejects)


def decode_all(decoder: n2k.FrameDecoder, frames: list[can.Message]) -> list[Reading]:
    return [r for f in frames if (r := decoder.decode(f, received=f.timestamp)) is not None]


# --- golden frames -------------------------------------------------------------------------------
def test_position_rapid_golden_bytes_by_hand(decoder: n2k.FrameDecoder) -> None:
    # 60.1234567° N = 601234567 = 0x23D61C87, 24.9876543° E = 249876543 = 0x0EE4D03F
    data = bytes.fromhex("871CD623 3FD0E40E")
    (reading,) = decode_all(decoder, [frame(129025, 0x11, data)])
    assert (reading.ins, reading.time, reading.received, reading.heading) == (1, T0, T0, None)
    assert reading.lat == pytest.approx(60.1234567, abs=1e-12)
    assert reading.lon == pytest.approx(24.9876543, abs=1e-12)


def test_vessel_heading_golden_bytes_by_hand(decoder: n2k.FrameDecoder) -> None:
    # SID 1, heading 1.2345 rad = 12345 = 0x3039, deviation and variation n/a (0x7FFF),
    # reference true (0) under six reserved 1 bits: 0xFC
    data = bytes.fromhex("01 3930 FF7F FF7F FC")
    (reading,) = decode_all(decoder, [frame(127250, 0x12, data)])
    assert reading.ins == 2 and reading.lat is None and reading.lon is None
    assert reading.heading == pytest.approx(math.degrees(1.2345), abs=1e-9)  # 70.7316…°
    assert reading.time == T0


def test_hand_layouts_match_the_canboat_encoder() -> None:
    """The packers above are written from the PGN definitions; canboat's database agrees."""
    from nmea2000 import backend  # type: ignore[import-untyped]  # ships no py.typed marker

    db = backend.DATABASE
    assert db.encode("positionRapidUpdate", {"latitude": 60.1234567, "longitude": 24.9876543}) == (
        position_rapid(60.1234567, 24.9876543)
    )
    assert db.encode("vesselHeading", {"sid": 1, "heading": 1.2345, "reference": 0}) == bytes.fromhex(
        "013930FF7FFF7FFC"
    )
    ours = gnss_position(19675, 45296.1234, 60.5, -24.25)
    theirs = db.encode(
        "gnssPositionData",
        {
            "sid": 1,
            "date": 19675,
            "time": 45296.1234,
            "latitude": 60.5,
            "longitude": -24.25,
            "altitude": 12.345678,
            "gnssType": 3,
            "method": 2,
            "integrity": 0,
            "numberOfSvs": 12,
            "hdop": 0.8,
            "pdop": 1.5,
            "geoidalSeparation": 15.0,
            "referenceStations": 0,
        },
    )
    assert theirs == ours


def test_gnss_position_fast_packet_golden(decoder: n2k.FrameDecoder) -> None:
    # 2023-11-14 (19675 days) 12:34:56.1234 UTC; 1e-16° resolution survives
    payload = gnss_position(19675, 45296.1234, 60.123456789012345, -24.987654321098765)
    frames = [frame(129029, 0x10, data, T0 + 0.001 * i) for i, data in enumerate(fast_packet(3, payload))]
    assert len(frames) == 7
    (reading,) = decode_all(decoder, frames)
    assert reading.ins == 0 and reading.heading is None
    assert reading.lat == pytest.approx(60.123456789012345, abs=1e-14)
    assert reading.lon == pytest.approx(-24.987654321098765, abs=1e-14)
    assert reading.time == pytest.approx(19675 * 86400 + 45296.1234, abs=1e-6)  # its own, sub-second
    assert reading.received == frames[-1].timestamp


def test_gnss_position_without_time_takes_the_frame_time(decoder: n2k.FrameDecoder) -> None:
    payload = gnss_position(0xFFFF, 0, 60.5, 25.5, time_raw=0xFFFFFFFF)
    frames = [frame(129029, 0x10, data, T0 + 0.001 * i) for i, data in enumerate(fast_packet(0, payload))]
    (reading,) = decode_all(decoder, frames)
    assert reading.time == frames[-1].timestamp and reading.lat == pytest.approx(60.5)


def test_gnss_position_without_fix_is_no_reading(decoder: n2k.FrameDecoder, rejects: RejectCounter) -> None:
    payload = gnss_position(19675, 100.0, 60.5, 25.5, method=0)
    assert decode_all(decoder, [frame(129029, 0x10, d) for d in fast_packet(0, payload)]) == []
    assert rejects.counts["no_fix"] == 1


# --- fast-packet reassembly ---------------------------------------------------------------------
def test_fast_packets_interleaved_by_sequence_and_source(decoder: n2k.FrameDecoder) -> None:
    a = fast_packet(1, gnss_position(19675, 10.0, 10.0, 20.0))
    b = fast_packet(2, gnss_position(19675, 11.0, 11.0, 21.0))
    c = fast_packet(1, gnss_position(19675, 12.0, 12.0, 22.0))  # same sequence as a, other INS
    frames = [
        frame(129029, source, data)
        for triple in zip(a, b, c, strict=True)
        for source, data in zip((0x10, 0x10, 0x11), triple, strict=True)
    ]
    readings = decode_all(decoder, frames)
    assert sorted((r.ins, r.lat) for r in readings) == [(0, 10.0), (0, 11.0), (1, 12.0)]


def test_fast_packet_with_a_missing_frame_is_dropped_alone(decoder: n2k.FrameDecoder) -> None:
    a = fast_packet(1, gnss_position(19675, 10.0, 10.0, 20.0))
    b = fast_packet(2, gnss_position(19675, 11.0, 11.0, 21.0))
    c = fast_packet(3, gnss_position(19675, 12.0, 12.0, 22.0))
    sent = a[:3] + a[4:] + b[1:] + c  # a lost its frame 3, b its first frame
    readings = decode_all(decoder, [frame(129029, 0x10, data) for data in sent])
    assert [r.lat for r in readings] == [12.0]


# --- not available, error and out-of-range values -----------------------------------------------
NOT_AVAILABLE_CASES = {
    "lat n/a": (129025, struct.pack("<ii", 0x7FFFFFFF, 250000000)),
    "lat error": (129025, struct.pack("<ii", 0x7FFFFFFE, 250000000)),
    "lon n/a": (129025, struct.pack("<ii", 600000000, 0x7FFFFFFF)),
    "lon error": (129025, struct.pack("<ii", 600000000, 0x7FFFFFFE)),
    "heading n/a": (127250, struct.pack("<BHhhB", 1, 0xFFFF, 0, 0, 0xFC)),
    "heading error": (127250, struct.pack("<BHhhB", 1, 0xFFFE, 0, 0, 0xFC)),
    "reference n/a": (127250, struct.pack("<BHhhB", 1, 12345, 0, 0, 0xFF)),
    "reference error": (127250, struct.pack("<BHhhB", 1, 12345, 0, 0, 0xFE)),
}


@pytest.mark.parametrize(("pgn", "data"), NOT_AVAILABLE_CASES.values(), ids=NOT_AVAILABLE_CASES.keys())
def test_not_available_and_error_values_are_no_reading(
    decoder: n2k.FrameDecoder, rejects: RejectCounter, pgn: int, data: bytes
) -> None:
    assert decode_all(decoder, [frame(pgn, 0x10, data)]) == []
    assert rejects.snapshot() == {"not_available": 1}


@pytest.mark.parametrize("raw", [0x7FFFFFFFFFFFFFFF, 0x7FFFFFFFFFFFFFFE], ids=["n/a", "error"])
def test_64_bit_not_available_latitude_is_no_reading(
    decoder: n2k.FrameDecoder, rejects: RejectCounter, raw: int
) -> None:
    payload = bytearray(gnss_position(19675, 10.0, 10.0, 20.0))
    payload[7:15] = struct.pack("<q", raw)  # latitude
    assert decode_all(decoder, [frame(129029, 0x10, d) for d in fast_packet(0, bytes(payload))]) == []
    assert rejects.snapshot() == {"not_available": 1}


def test_magnetic_heading_is_counted_not_read(decoder: n2k.FrameDecoder, rejects: RejectCounter) -> None:
    assert decode_all(decoder, [frame(127250, 0x10, vessel_heading(90.0, reference=1))]) == []
    assert rejects.snapshot() == {"magnetic_heading": 1}


def test_heading_of_2pi_wraps_to_zero_and_beyond_is_out_of_range(
    decoder: n2k.FrameDecoder, rejects: RejectCounter
) -> None:
    wrap = struct.pack("<BHhhB", 1, 62832, 0x7FFF, 0x7FFF, 0xFC)  # 6.2832 rad = 360.0004°
    beyond = struct.pack("<BHhhB", 1, 63000, 0x7FFF, 0x7FFF, 0xFC)
    (reading,) = decode_all(decoder, [frame(127250, 0x10, wrap), frame(127250, 0x10, beyond)])
    assert reading.heading is not None and 0.0 <= reading.heading < 0.001
    assert rejects.snapshot() == {"out_of_range": 1}


def test_position_out_of_range_is_no_reading(decoder: n2k.FrameDecoder, rejects: RejectCounter) -> None:
    assert decode_all(decoder, [frame(129025, 0x10, position_rapid(91.0, 10.0))]) == []
    assert rejects.snapshot() == {"out_of_range": 1}


def test_other_devices_pgns_and_frames_are_ignored(decoder: n2k.FrameDecoder, rejects: RejectCounter) -> None:
    frames = [
        frame(129025, 0x20, position_rapid(10.0, 10.0)),  # another device
        frame(130306, 0x10, bytes(8)),  # wind data from an INS address
        frame(130312, 0x10, bytes(8)),  # temperature from an INS address
        can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False, timestamp=T0),
        can.Message(is_error_frame=True, timestamp=T0),
        frame(129025, 0x10, position_rapid(10.0, 11.0)),
    ]
    readings = decode_all(decoder, frames)
    assert [(r.ins, r.lat, r.lon) for r in readings] == [(0, 10.0, 11.0)]  # exact in 1e-7 degree
    assert rejects.snapshot() == {"other_source": 1, "other_pgn": 2, "not_nmea2000": 1, "bus_error": 1}


def cog_sog_rapid(cog_rad: int, sog_cm_s: int, reference: int = 0, sid: int = 0xFF) -> bytes:
    """129026: SID, COG reference 2 bits + 6 reserved bits of 1, COG uint16 1e-4 rad, SOG
    uint16 0.01 m/s, 16 reserved bits of 1 (raw values: 0xFFFF is not available)."""
    return struct.pack("<BBHHH", sid, 0xFC | reference, cog_rad, sog_cm_s, 0xFFFF)


def test_cog_sog_rapid_golden_bytes_by_hand(decoder: n2k.FrameDecoder, rejects: RejectCounter) -> None:
    # COG 1.0000 rad = 10000 = 0x2710 true (reference 0 under 0xFC), SOG 10.00 m/s = 0x03E8
    data = bytes.fromhex("FFFC1027E803FFFF")
    assert data == cog_sog_rapid(10000, 1000)
    (reading,) = decode_all(decoder, [frame(129026, 0x11, data)])
    assert (reading.ins, reading.time, reading.lat, reading.heading) == (1, T0, None, None)
    assert reading.cog == pytest.approx(57.29577951308232, abs=1e-9)  # 1 rad in degrees
    assert reading.sog == pytest.approx(10.0 * 3600.0 / 1852.0, abs=1e-12)  # 19.4384 kn
    # a speed without a course is a speed; magnetic or nothing at all is no reading
    (still,) = decode_all(decoder, [frame(129026, 0x10, cog_sog_rapid(0xFFFF, 0))])
    assert (still.sog, still.cog) == (0.0, None)
    assert decode_all(decoder, [frame(129026, 0x10, cog_sog_rapid(10000, 1000, reference=1))]) == []
    assert decode_all(decoder, [frame(129026, 0x10, cog_sog_rapid(0xFFFF, 0xFFFF))]) == []
    assert rejects.snapshot() == {"magnetic_course": 1, "not_available": 1}
    from nmea2000 import backend  # type: ignore[import-untyped]  # ships no py.typed marker

    theirs = backend.DATABASE.encode(
        "cogSogRapidUpdate", {"sid": 1, "cogReference": 0, "cog": 1.2345, "sog": 6.17}
    )
    assert theirs == cog_sog_rapid(12345, 617, sid=1)  # canboat's layout agrees with the packer


# --- open_sources --------------------------------------------------------------------------------
def test_open_sources_makes_one_source_per_bus() -> None:
    entries = [
        (0, ins_entry(0x10, channel="a")),
        (1, ins_entry(0x11, channel="b")),
        (2, ins_entry(0x12, channel="a")),
    ]
    sources = n2k.open_sources(entries)
    assert [(s.ins, s.channel) for s in sources if isinstance(s, n2k.Nmea2000Source)] == [
        ((0, 2), "a"),
        ((1,), "b"),
    ]


def test_open_sources_refuses_what_cannot_run() -> None:
    with pytest.raises(ConfigError, match="different bitrates"):
        n2k.open_sources([(0, ins_entry(0x10)), (1, ins_entry(0x11, bitrate=500000))])
    with pytest.raises(ConfigError, match="no interface 'vcan'"):
        n2k.open_sources([(0, ins_entry(0x10, interface="vcan"))])
    with pytest.raises(ConfigError, match="source address 16"):
        n2k.open_sources([(0, ins_entry(0x10)), (1, ins_entry(0x10))])


# --- the Source on python-can's virtual bus ------------------------------------------------------
class Collector:
    """A reading sink a test can wait on."""

    def __init__(self) -> None:
        self.readings: list[Reading] = []
        self._changed = threading.Condition()

    def __call__(self, reading: Reading) -> None:
        with self._changed:
            self.readings.append(reading)
            self._changed.notify_all()

    def wait_for(self, predicate: Callable[[list[Reading]], bool], timeout: float = 10.0) -> bool:
        with self._changed:
            return self._changed.wait_for(lambda: predicate(self.readings), timeout)


@pytest.fixture
def virtual_channel() -> str:
    return f"trinav-test-{uuid.uuid4().hex}"


@pytest.fixture
def sender(virtual_channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=virtual_channel, ignore_config=True)
    yield bus
    bus.shutdown()


@pytest.fixture
def three_ins(virtual_channel: str) -> list[tuple[int, InsConfig]]:
    return [(i, ins_entry(source, channel=virtual_channel)) for i, source in enumerate(INS_SOURCES)]


class Running:
    """A Source's run() on a thread, stopped and joined at the end."""

    def __init__(self, source: n2k.Nmea2000Source) -> None:
        self.source = source
        self.sink = Collector()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=source.run, args=(self.sink, self.stop), name=source.name)

    def __enter__(self) -> Running:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        assert not self.thread.is_alive()
        self.source.shutdown()


def one_bus(entries: list[tuple[int, InsConfig]]) -> n2k.Nmea2000Source:
    (source,) = n2k.open_sources(entries)
    assert isinstance(source, n2k.Nmea2000Source)
    return source


def pull_the_plug(source: n2k.Nmea2000Source) -> None:
    """The bus object dies under the driver, as when a USB adapter is pulled out."""
    assert source._bus is not None
    source._bus.shutdown()


def wait_until(condition: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)  # polling a flag another thread sets; no event to wait on
    return True


@pytest.mark.timeout(30)
def test_virtual_bus_source_reads_three_ins(
    three_ins: list[tuple[int, InsConfig]], sender: can.BusABC
) -> None:
    source = one_bus(three_ins)
    with Running(source) as running:
        assert wait_until(lambda: source.connected)
        for i, address in enumerate(INS_SOURCES):
            sender.send(frame(129025, address, position_rapid(60.0 + i, 25.0)))
            sender.send(frame(127250, address, vessel_heading(10.0 * (i + 1))))
        sender.send(frame(127250, 0x10, vessel_heading(99.0, reference=1)))
        sender.send(frame(129025, 0x33, position_rapid(1.0, 1.0)))
        assert running.sink.wait_for(lambda rs: len(rs) == 6)
    by_ins = {(r.ins, "pos" if r.lat is not None else "hdg"): r for r in running.sink.readings}
    for i in range(3):
        assert by_ins[i, "pos"].lat == pytest.approx(60.0 + i) and by_ins[i, "pos"].heading is None
        assert by_ins[i, "hdg"].heading == pytest.approx(10.0 * (i + 1), abs=0.01)
        assert abs(by_ins[i, "pos"].time - time.time()) < 5  # the frame's UNIX timestamp
        assert abs(by_ins[i, "pos"].received - time.monotonic()) < 5
    assert source.rejects.counts["magnetic_heading"] == 1
    assert source.rejects.counts["other_source"] == 1


def test_bus_is_opened_with_explicit_arguments_only(
    three_ins: list[tuple[int, InsConfig]], monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_config_lookup(*args: object, **kwargs: object) -> None:
        raise AssertionError("python-can's config lookup was consulted")

    monkeypatch.setattr(can.util, "load_config", no_config_lookup)
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can9")
    source = one_bus(three_ins)
    source._open()
    try:
        bus = source._bus
        assert isinstance(bus, VirtualBus)
        assert bus.channel_info == f"Virtual bus channel {three_ins[0][1].channel}"
    finally:
        source._close()


def test_lost_bus_raises_driver_error_and_close_is_safe_twice(three_ins: list[tuple[int, InsConfig]]) -> None:
    source = one_bus(three_ins)
    source._open()
    pull_the_plug(source)  # the adapter is gone under the driver
    with pytest.raises(DriverError) as caught:
        source._read()
    assert isinstance(caught.value.__cause__, can.CanError)
    source._close()
    source._close()
    source.shutdown()
    source.shutdown()


@pytest.mark.timeout(30)
def test_source_reopens_after_the_bus_is_lost(
    three_ins: list[tuple[int, InsConfig]], sender: can.BusABC
) -> None:
    source = one_bus(three_ins)
    with Running(source) as running:
        assert wait_until(lambda: source.connected)
        sender.send(frame(129025, 0x10, position_rapid(60.0, 25.0)))
        assert running.sink.wait_for(lambda rs: len(rs) == 1)
        lost_bus = source._bus
        pull_the_plug(source)
        assert wait_until(lambda: source.rejects.counts["device_lost"] == 1)
        # a new bus, opened (the flag alone may still be the old bus's)
        assert wait_until(lambda: source._bus not in (None, lost_bus) and source.connected)
        sender.send(frame(129025, 0x10, position_rapid(61.0, 25.0)))
        assert running.sink.wait_for(lambda rs: len(rs) == 2)
    assert running.sink.readings[1].lat == pytest.approx(61.0)


# --- an slcan adapter on a pty -------------------------------------------------------------------
@pytest.fixture
def slcan_adapter(tmp_path: Path) -> Iterator[SlcanEmulator]:
    adapter = SlcanEmulator(tmp_path / "ttyCAN0")
    yield adapter
    adapter.close()


@pytest.mark.timeout(30)
def test_slcan_emulator_speaks_to_python_can(slcan_adapter: SlcanEmulator) -> None:
    bus = can.Bus(
        interface="slcan",
        channel=str(slcan_adapter.path),
        bitrate=250000,
        sleep_after_open=0,
        ignore_config=True,
    )
    try:
        assert slcan_adapter.opened.wait(5)
        assert slcan_adapter.bitrate == 250000
        assert isinstance(bus, slcanBus)
        assert bus.get_version(2) == (10, 13)
        for i in range(20):
            assert slcan_adapter.send(can_id(129025, 0x10), bytes(range(i, i + 8)))
        received = [bus.recv(2) for _ in range(20)]
        assert [(m.arbitration_id, bytes(m.data)) for m in received if m is not None] == [
            (0x09F80110, bytes(range(i, i + 8))) for i in range(20)
        ]
        assert all(m is not None and m.is_extended_id for m in received)
        bus.send(can.Message(arbitration_id=0x0CEAFF01, data=b"\x00\xee\x00", is_extended_id=True))
        assert wait_until(lambda: slcan_adapter.transmitted == [(0x0CEAFF01, b"\x00\xee\x00")])
    finally:
        bus.shutdown()
    assert slcan_adapter.closed.wait(5)
    assert slcan_adapter.commands[:4] == ["C", "S5", "", "O"]


@pytest.mark.timeout(60)
def test_slcan_source_survives_unplug_and_replug(slcan_adapter: SlcanEmulator) -> None:
    entries = [
        (i, ins_entry(s, interface="slcan", channel=str(slcan_adapter.path)))
        for i, s in enumerate(INS_SOURCES)
    ]
    source = one_bus(entries)
    with Running(source) as running:
        assert slcan_adapter.opened.wait(15)  # python-can's slcan waits 2 s after opening the port
        for i, address in enumerate(INS_SOURCES):
            slcan_adapter.send(can_id(129025, address), position_rapid(60.0 + i, 25.0))
        assert running.sink.wait_for(lambda rs: len(rs) == 3)
        assert [r.ins for r in running.sink.readings] == [0, 1, 2]

        slcan_adapter.unplug()
        assert wait_until(lambda: source.rejects.counts["device_lost"] == 1)
        assert wait_until(lambda: not source.connected)
        slcan_adapter.replug()
        assert slcan_adapter.opened.wait(15)
        slcan_adapter.send(can_id(127250, 0x11), vessel_heading(45.0))
        assert running.sink.wait_for(lambda rs: len(rs) == 4)
    assert running.sink.readings[3].ins == 1
    assert running.sink.readings[3].heading == pytest.approx(45.0, abs=0.01)
    assert slcan_adapter.bitrate == 250000


# --- recorded logs -------------------------------------------------------------------------------
def sample_frames() -> list[can.Message]:
    """Three INS at 10 Hz for 2 s: positions, true headings, magnetic headings, others."""
    frames: list[can.Message] = []
    for step in range(20):
        t = T0 + 0.1 * step
        for i, address in enumerate(INS_SOURCES):
            frames.append(frame(129025, address, position_rapid(60.0 + 1e-5 * step, 25.0 + i * 1e-6), t))
            frames.append(frame(127250, address, vessel_heading(100.0 + step, sid=step), t + 0.01))
            frames.append(frame(127250, address, vessel_heading(95.0, reference=1), t + 0.02))
        frames.append(frame(129025, 0x2B, position_rapid(1.0, 1.0), t + 0.03))
    return frames


@pytest.mark.parametrize("suffix", [".log", ".log.gz", ".asc", ".blf", ".trc", ".csv"])
def test_logs_python_can_writes_are_read_back(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"bus{suffix}"
    with can.Logger(str(path)) as logger:
        for message in sample_frames():
            logger(message)
    entries = [(i, ins_entry(s)) for i, s in enumerate(INS_SOURCES)]
    rejects = RejectCounter()
    readings = list(n2k.read_logs(entries, str(path), rejects, None))
    assert len(readings) == 20 * 3 * 2
    assert rejects.counts["magnetic_heading"] == 60 and rejects.counts["other_source"] == 20
    assert [r.time for r in readings] == sorted(r.time for r in readings)
    assert readings[0].time == pytest.approx(T0, abs=1e-3) and readings[0].received == readings[0].time
    first_heading = next(r for r in readings if r.heading is not None)
    assert first_heading.heading == pytest.approx(100.0, abs=0.01)


def test_candump_text_with_comments_and_relative_times(tmp_path: Path) -> None:
    """candump -l text (whatever its suffix) with '#' comments; times from 0 go on default_date."""
    path = tmp_path / "bus.txt"
    path.write_text(
        "# a comment\n#\n\n"
        f"(0.100000) can0 {can_id(129025, 0x10):08X}#{position_rapid(60.5, 25.5).hex().upper()}\n"
        f"# another\n(0.200000) can0 {can_id(127250, 0x11):08X}#{vessel_heading(30.0).hex().upper()}\n"
    )
    entries = [(0, ins_entry(0x10)), (1, ins_entry(0x11))]
    readings = list(n2k.read_logs(entries, str(path), RejectCounter(), "2024-03-01"))
    midnight = 1709251200.0  # 2024-03-01 00:00 UTC
    assert [(r.ins, r.time) for r in readings] == [(0, midnight + 0.1), (1, midnight + 0.2)]


def test_log_readings_come_in_time_order_when_gnss_time_lags(tmp_path: Path) -> None:
    path = tmp_path / "bus.log"
    day, second = divmod(T0, 86400.0)
    with can.Logger(str(path)) as logger:
        # a 129029 whose own time is 0.5 s before the 129025 frames logged around it
        logger(frame(129025, 0x10, position_rapid(60.0, 25.0), T0))
        for data in fast_packet(0, gnss_position(int(day), second + 0.5, 60.1, 25.0)):
            logger(frame(129029, 0x10, data, T0 + 1.0))
        logger(frame(129025, 0x10, position_rapid(60.2, 25.0), T0 + 1.1))
    readings = list(n2k.read_logs([(0, ins_entry(0x10))], str(path), RejectCounter(), None))
    assert [r.lat for r in readings] == [pytest.approx(60.0), pytest.approx(60.1), pytest.approx(60.2)]
    assert readings[1].time == pytest.approx(T0 + 0.5, abs=1e-6)


def test_unreadable_logs_are_config_errors(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("$GPGGA,not,a,can,log\n")
    with pytest.raises(ConfigError, match="not a CAN log"):
        list(n2k.read_logs([(0, ins_entry(0x10))], str(path), RejectCounter(), None))
    with pytest.raises(ConfigError, match="cannot read"):
        list(n2k.read_logs([(0, ins_entry(0x10))], str(tmp_path / "absent.log"), RejectCounter(), None))


# --- real traffic: canboat's candumpSample3 (Raymarine EV-1, GPS at address 43) ------------------
GPS, EV1 = 43, 204  # source addresses in the sample: 129025 from 43, 127250 from 204


def metres_between(a: Reading, b: Reading) -> float:
    assert a.lat is not None and a.lon is not None and b.lat is not None and b.lon is not None
    north = math.radians(b.lat - a.lat) * 6_371_000.0
    east = math.radians(b.lon - a.lon) * 6_371_000.0 * math.cos(math.radians(a.lat))
    return math.hypot(north, east)


def test_candump_sample_positions_are_plausible_and_continuous() -> None:
    rejects = RejectCounter()
    entries = [(0, ins_entry(GPS)), (1, ins_entry(EV1))]
    readings = list(n2k.read_logs(entries, str(CANDUMP_SAMPLE), rejects, None))
    positions = [r for r in readings if r.lat is not None]
    assert len(positions) == 165 and all(r.ins == 0 for r in positions)
    for r in positions:  # moored off La Rochelle
        assert r.lat == pytest.approx(46.0008, abs=0.001) and r.lon == pytest.approx(-1.3214, abs=0.001)
        assert 1502984866 <= r.time <= 1502984884  # 2017-08-17, the frames' own timestamps
    for a, b in itertools.pairwise(positions):
        assert 0 < b.time - a.time < 1.0
        assert metres_between(a, b) < 2.0
    # the EV-1's 175 headings are all magnetic: counted, none read as true
    assert not any(r.heading is not None for r in readings)
    assert rejects.counts["magnetic_heading"] == 175


def test_candump_sample_headings_decode_when_marked_true(tmp_path: Path) -> None:
    """A copy of the sample with the EV-1's reference bits set to true (0xFD → 0xFC)."""
    heading_id = f"{can_id(127250, EV1):08X}"[1:]  # priority differs: match PGN and source
    copy = tmp_path / "sample-true.txt"
    lines = []
    for line in CANDUMP_SAMPLE.read_text().splitlines():
        if heading_id in line and line.endswith("FD"):
            line = line[:-2] + "FC"
        lines.append(line)
    copy.write_text("\n".join(lines) + "\n")
    readings = list(n2k.read_logs([(0, ins_entry(EV1))], str(copy), RejectCounter(), None))
    headings = [r.heading for r in readings if r.heading is not None]
    assert len(headings) == 175
    assert all(132.0 < h < 133.0 for h in headings)  # 2.315 rad
    assert max(abs(b - a) for a, b in itertools.pairwise(headings)) < 0.1


def test_candump_sample_cog_sog_of_a_ship_moored() -> None:
    """The GPS's 66 129026 frames (FF 00 0000 nn00 0000: reference true, COG 0, SOG nn of
    0.00-0.06 m/s, a moored GPS's jitter; counted by hand from the sample)."""
    rejects = RejectCounter()
    readings = list(n2k.read_logs([(0, ins_entry(GPS))], str(CANDUMP_SAMPLE), rejects, None))
    motion = [r for r in readings if r.sog is not None]
    assert len(motion) == 66 and all(r.lat is None and r.heading is None for r in motion)
    assert all(r.cog == 0.0 for r in motion)
    raw = Counter(round(r.sog * 1852.0 / 3600.0 * 100.0, 9) for r in motion if r.sog is not None)
    assert raw == {0: 4, 1: 25, 2: 19, 3: 11, 4: 4, 6: 3}


# --- the whole daemon: three INS on one slcan bus, sentences on stdout --------------------------
TICK = 0.5  # [sampling] interval
FRAME_STEP = 0.1  # s: the INS send at 10 Hz
WINDOW_TICKS = 60  # window = 30 s


def decoded_lat_lon(lat: float, lon: float) -> tuple[float, float]:
    """What 129025 carries back: 1e-7 degree."""
    return round(lat * 1e7) / 1e7, round(lon * 1e7) / 1e7


def decoded_heading(heading: float) -> float:
    """What 127250 carries back: 1e-4 rad."""
    return math.degrees(round(math.radians(heading) * 1e4) / 1e4)


def feed_bus(
    adapter: SlcanEmulator, seconds: float, seed: int
) -> dict[float, list[tuple[float, float, float]]]:
    """Send what three INS and other devices would, at 10 Hz in real time, and return the
    decoded values of each INS at each tick.

    129025 and 127250 carry no time: a reading's time is the frame's timestamp, taken when
    the daemon parses the frame (python-can's slcan), so it can only be later than the
    frame was sent, by however late the sender or the daemon's reader runs.  Each INS
    therefore sends a tick's value in the frames of (tick - 0.5, tick] and changes it just
    after the tick, where lateness cannot carry it across: the readings on both sides of
    the tick are of the tick's value unless frames come more than 0.4 s late (the frame
    sent at the tick itself is stamped after it)."""
    rng = np.random.default_rng(seed)
    first_tick = math.ceil(time.time() / TICK) * TICK + 2 * TICK
    values: dict[float, list[tuple[float, float, float]]] = {}
    steps = round(seconds / FRAME_STEP)
    per_tick = round(TICK / FRAME_STEP)
    for k in range(1 - per_tick, steps + 3):  # from first_tick - 0.4 to the last tick + 0.2
        t = first_tick + k * FRAME_STEP
        tick = first_tick + -(-k // per_tick) * TICK  # the next tick at or after t
        if tick not in values:
            i = round((tick - first_tick) / TICK)
            values[tick] = [
                (
                    *decoded_lat_lon(
                        59.9 + i * 2e-6 + rng.normal(0, 3.0 * (j + 1)) / 111_000,
                        10.7 + i * 2e-6 + rng.normal(0, 2.0 * (j + 1)) / 55_000,
                    ),
                    decoded_heading((359.9 + rng.normal(0, 0.05 * (j + 1))) % 360),  # wraps
                )
                for j in range(3)
            ]
        delay = t - time.time()
        if delay > 0:
            time.sleep(delay)
        for (lat, lon, heading), address in zip(values[tick], INS_SOURCES, strict=True):
            adapter.send(can_id(129025, address), position_rapid(lat, lon))
            adapter.send(can_id(127250, address), vessel_heading(heading, sid=k % 250))
            adapter.send(can_id(127250, address), vessel_heading((heading + 13.0) % 360, reference=1))
            adapter.send(can_id(130306, address), bytes.fromhex("FF2003D20AFAFFFF"))  # wind, from an INS
        adapter.send(can_id(129025, 0x2B), position_rapid(46.0, -1.3))  # a GPS of the bridge
        if k % 10 == 0:  # and its 129029, a fast packet, once a second
            day, second = divmod(t, 86400.0)
            for data in fast_packet(k // 10 % 8, gnss_position(int(day), second, 46.0, -1.3)):
                adapter.send(can_id(129029, 0x2B, priority=3), data)
    return values


def bus_config(
    tmp: Path, channel: str, interface: str = "slcan", output: str = "", bitrate: int | None = None
) -> str:
    """The three INS of INS_SOURCES on one bus, 0.5 s ticks, a 30 s window; ``output`` the
    [[output]] tables (none: analyze --stdout)."""
    rate = f"bitrate = {bitrate}\n" if bitrate is not None else ""
    ins = "".join(
        f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea2000"\ninterface = "{interface}"\n'
        f'channel = "{channel}"\n{rate}source = {address}\n'
        for j, address in enumerate(INS_SOURCES, start=1)
    )
    return write_config(
        tmp / "trinav.toml",
        f"[sampling]\ninterval = {TICK}\nwindow = 30\nmin_samples = 3\nmax_age = 1.0\n" + ins + output,
    )


def check_ticks(text: str, values: dict[float, list[tuple[float, float, float]]], min_samples: int) -> int:
    """Every PTNVA/PTNVL of a tick we fed against the formulas over what we sent."""
    return check_tnv_ticks(text, values, interval=TICK, window_ticks=WINDOW_TICKS, min_samples=min_samples)


@pytest.mark.timeout(90)
def test_run_three_ins_on_one_slcan_bus(tmp_path: Path, slcan_adapter: SlcanEmulator, daemon) -> None:  # type: ignore[no-untyped-def]
    out_path = tmp_path / "out.nmea"
    config = bus_config(
        tmp_path,
        slcan_adapter.path,
        bitrate=250000,
        output=f'[[output]]\ndriver = "file"\npath = "{out_path}"\n',
    )
    proc = daemon(config)
    assert slcan_adapter.opened.wait(20), "the daemon did not open the adapter"
    assert slcan_adapter.bitrate == 250000
    values = feed_bus(slcan_adapter, 12.0, seed=7)
    wait_for(lambda: out_path.exists() and shows_tick(out_path.read_text(), max(values)), 30, "the last tick")
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=15)[1]
    assert proc.returncode == 0, err
    out = out_path.read_text()
    assert slcan_adapter.dropped == 0
    # 12 s at 0.5 s: ~24 ticks x 3 INS; a mis-decoded frame (a magnetic heading taken as
    # true, another device's position) or a tick sampled off its value fails n or the values
    assert check_ticks(out, values, min_samples=3) >= 3 * 20
    assert slcan_adapter.closed.is_set()  # the daemon closed the channel on its way out


def recorded_bus(
    seconds: float, seed: int
) -> tuple[list[can.Message], dict[float, list[tuple[float, float, float]]]]:
    """The frames of feed_bus as a recording starting at T0 (no real time), and the values."""
    rng = np.random.default_rng(seed)
    first_tick = math.ceil(T0 / TICK) * TICK + TICK
    frames: list[can.Message] = []
    values: dict[float, list[tuple[float, float, float]]] = {}
    for k in range(-2, round(seconds / FRAME_STEP) + 3):
        t = first_tick + k * FRAME_STEP
        tick = first_tick + round(k * FRAME_STEP / TICK) * TICK
        if tick not in values:
            values[tick] = [
                (
                    *decoded_lat_lon(
                        -33.9 + rng.normal(0, 3.0 * (j + 1)) / 111_000,
                        179.9999 + rng.normal(0, 2.0 * (j + 1)) / 92_000,  # across the antimeridian
                    ),
                    decoded_heading(rng.normal(180.0, 0.05 * (j + 1))),
                )
                for j in range(3)
            ]
        for (lat, lon, heading), address in zip(values[tick], INS_SOURCES, strict=True):
            lon = lon - 360.0 if lon > 180.0 else lon
            frames.append(frame(129025, address, position_rapid(lat, lon), t))
            frames.append(frame(127250, address, vessel_heading(heading), t + 0.001))
            frames.append(frame(127250, address, vessel_heading(heading + 13.0, reference=1), t + 0.002))
        frames.append(frame(129025, 0x2B, position_rapid(46.0, -1.3), t + 0.003))
    for tick, row in values.items():  # what the INS said, on the same side as the others
        values[tick] = [(lat, lon - 360.0 if lon > 180.0 else lon, hdg) for lat, lon, hdg in row]
    return frames, values


@pytest.mark.timeout(60)
@pytest.mark.parametrize("suffix", [".txt", ".blf"])
def test_analyze_a_recorded_bus(tmp_path: Path, suffix: str) -> None:
    frames, values = recorded_bus(40.0, seed=11)
    log_path = tmp_path / f"bus{suffix}"
    if suffix == ".txt":  # candump -l text as canboat's samples are, '#' header and all
        lines = [f"({m.timestamp:.6f}) can0 {m.arbitration_id:08X}#{m.data.hex().upper()}" for m in frames]
        log_path.write_text("# candump -l of three INS\n#\n" + "\n".join(lines) + "\n")
    else:
        with can.Logger(str(log_path)) as logger:
            for message in frames:
                logger(message)
    config = bus_config(tmp_path, "can0", interface="socketcan")
    done = run_trinav("analyze", "--config", config, "--stdout", str(log_path))
    assert done.returncode == 0, done.stderr
    steps = len(frames) // 10  # 10 frames each 0.1 s: counted, not read
    assert f"magnetic_heading {3 * steps}, other_source {steps}" in done.stderr
    # 40 s at 0.5 s: 80 ticks x 3 INS, the window (60 ticks) full for the last 20
    assert check_ticks(done.stdout, values, min_samples=3) >= 3 * 78


@pytest.mark.timeout(60)
def test_analyze_a_recorded_bus_sends_its_cog_sog(tmp_path: Path) -> None:
    """129026 of each INS (COG 1 rad, SOG 10.00 m/s, after each position) through a candump
    log, `trinav analyze` and the fusion: RMC and VTG say 19.4 kn (10 m/s) and 57.3°."""
    frames, _ = recorded_bus(20.0, seed=3)
    motion = [
        frame(129026, m.arbitration_id & 0xFF, cog_sog_rapid(10000, 1000), m.timestamp + 0.0005)
        for m in frames
        if (m.arbitration_id >> 8) & 0x3FFFF == 129025 and m.arbitration_id & 0xFF in INS_SOURCES
    ]
    both = sorted(frames + motion, key=lambda m: m.timestamp)
    log_path = tmp_path / "bus.txt"
    lines = [f"({m.timestamp:.6f}) can0 {m.arbitration_id:08X}#{m.data.hex().upper()}" for m in both]
    log_path.write_text("\n".join(lines) + "\n")
    config = bus_config(
        tmp_path,
        "can0",
        interface="socketcan",
        output='[[output]]\ndriver = "stdout"\nsentences = ["RMC", "VTG"]\n',
    )
    done = run_trinav("analyze", "--config", config, str(log_path))
    assert done.returncode == 0, done.stderr
    rmc = [x.split(",") for x in done.stdout.splitlines() if x.startswith("$INRMC")]
    vtg = [x.split(",") for x in done.stdout.splitlines() if x.startswith("$INVTG")]
    assert len(rmc) == len(vtg) >= 19
    assert {(f[7], f[8]) for f in rmc} == {("19.4", "57.3")}
    assert {(f[1], f[5], f[7]) for f in vtg} == {("57.3", "19.4", "36.0")}  # 19.438 kn x 1.852


@pytest.mark.timeout(120)
def test_run_survives_the_adapter_unplugged(tmp_path: Path, slcan_adapter: SlcanEmulator, daemon) -> None:  # type: ignore[no-untyped-def]
    """The INS on a vanished adapter go V, the daemon keeps going and reopens it when it is back."""
    out_path = tmp_path / "out.nmea"
    config = bus_config(
        tmp_path,
        slcan_adapter.path,
        output=f'[[output]]\ndriver = "file"\npath = "{out_path}"\nsentences = ["TNVA"]\n',
    )
    proc = daemon(config)
    assert slcan_adapter.opened.wait(20)
    feed_bus(slcan_adapter, 4.0, seed=1)
    slcan_adapter.unplug()
    unplugged = time.time()
    time.sleep(3.0)
    assert proc.poll() is None, proc.stderr.read()
    slcan_adapter.replug()
    assert slcan_adapter.opened.wait(20), "the daemon did not reopen the adapter"
    back = time.time()
    resumed = feed_bus(slcan_adapter, 7.0, seed=2)  # integrity re-admits after 10 consistent ticks
    wait_for(lambda: shows_tick(out_path.read_text(), max(resumed)), 30, "the last tick")
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=15)[1]
    assert proc.returncode == 0, err
    out = out_path.read_text()
    assert "device lost" in err and "reopened" in err

    day = math.floor(unplugged / 86400) * 86400
    status: dict[float, dict[int, str]] = {}
    for row in parse_tnv(out):
        hhmmss = row["time"]
        tick = day + int(hhmmss[:2]) * 3600 + int(hhmmss[2:4]) * 60 + float(hhmmss[4:])
        status.setdefault(tick, {})[int(row["ins"])] = row["status"]
    before = [s for t, s in status.items() if t < unplugged]
    outage = [s for t, s in status.items() if unplugged + 1.0 + TICK <= t <= back]  # max_age, a tick
    after = [status.get(t) for t in sorted(resumed)[-3:]]  # fed, the integrity wait over
    assert any(s == {1: "A", 2: "A", 3: "A"} for s in before)
    assert len(outage) >= 4 and all(s == {1: "V", 2: "V", 3: "V"} for s in outage), outage
    assert after and all(s == {1: "A", 2: "A", 3: "A"} for s in after), after
