"""Outputs write whole sentences or none, CRLF-terminated on every output.

A serial consumer that stops reading (an ECDIS that hangs, a line flow-controlled off) fills
the kernel's buffer: the daemon must then drop whole sentences, counted per output and
shown by `trinav status`, never send the head of a line whose tail is lost."""

# ruff: noqa: F401, F811 - `service` is a fixture imported from test_service and used as an argument

from __future__ import annotations

import json
import os
import socket
import subprocess
from pathlib import Path

import pytest
from conftest import PtyPair, Reader, trinav_cmd, write_config
from expected import cks
from test_service import Feeder, service, service_config, wait_for

from trinav.config import parse
from trinav.core.emitter import Sentence
from trinav.service.outputs import make_outputs
from trinav.tools.simulator import simulate, write_logs

T = 1765620000.0


def bad_lines(data: bytes) -> list[bytes]:
    """The lines of ``data`` that are not one whole sentence: $…*hh with the right checksum,
    ended by CRLF (a bare LF, a missing end or a glued fragment are all bad)."""
    bad = []
    for raw in data.split(b"\n"):
        if raw == b"":
            continue
        ok = raw.endswith(b"\r") and raw.startswith(b"$") and raw.count(b"$") == 1 and b"*" in raw
        if ok:
            body, given = raw[1:-1].decode("ascii", "replace").rsplit("*", 1)
            ok = cks(body) == given
        if not ok:
            bad.append(raw)
    if data and not data.endswith(b"\r\n"):
        bad.append(b"<no line end at the end>")
    return bad


def test_bad_lines_finds_each_fault() -> None:
    """The check itself: a whole sentence passes, each kind of damage is caught."""
    good = b"$PTNVA,1*" + cks("PTNVA,1").encode() + b"\r\n"
    assert bad_lines(good * 3) == []
    assert len(bad_lines(good + good[:-2] + b"\n" + good)) == 1  # LF only
    assert len(bad_lines(good[:6] + good)) == 1  # a head glued to the next sentence
    assert bad_lines(good + good[:6]) == [good[:6], b"<no line end at the end>"]  # a head with no end
    assert len(bad_lines(good.replace(b"1*", b"2*"))) == 1  # checksum


@pytest.mark.timeout(120)
def test_stalled_serial_consumer_gets_whole_sentences_only(
    tmp_path: Path, three_ins: list[PtyPair], service
) -> None:
    stalled = PtyPair()  # nobody reads its master until the test says so: the kernel's buffer fills
    try:
        body = Path(
            service_config(tmp_path, [p.path for p in three_ins], None, interval=0.1, window=5.0)
        ).read_text()
        config = write_config(
            tmp_path / "stalled.toml",
            body + f'[[output]]\ndriver = "serial"\nport = "{stalled.path}"\nbaudrate = 115200\nqueue = 16\n',
        )
        status_file = tmp_path / "state.status.json"

        def serial_output() -> dict:
            try:
                data = json.loads(status_file.read_text())
            except (OSError, ValueError):
                return {}
            return next(o for o in data["outputs"] if "serial" in o["name"])

        svc = service(config)
        with Feeder(list(three_ins), step=0.05):
            wait_for(lambda: serial_output().get("dropped", 0) >= 50, 60, "dropped sentences counted")
            reader = Reader(stalled.master)  # the consumer comes back
            wait_for(
                lambda: serial_output().get("sent", 0) > 0 and len(reader.text()) > 20_000,
                30,
                "more sentences",
            )
            stuck = serial_output()
            human = subprocess.run(
                trinav_cmd("status", "--config", config), capture_output=True, text=True, timeout=30
            )
        assert svc.stop() == 0
        final = serial_output()  # the status file's last word, written when the daemon stopped
        assert json.loads(status_file.read_text())["phase"] == "stopped"
        # every sentence counted as sent arrived whole; nothing counted both sent and dropped
        wait_for(lambda: b"".join(reader.chunks).count(b"\n") >= final["sent"], 10, "every sent sentence")
        data = b"".join(reader.chunks)
        assert data.count(b"\n") == final["sent"], (data.count(b"\n"), final)
        assert data.count(b"$PTNVA") > 100
        assert bad_lines(data) == [], bad_lines(data)[:3]
        by_reason = stuck["dropped_by_reason"]
        assert sum(by_reason.values()) == stuck["dropped"] >= 50, stuck
        assert set(by_reason) <= {"queue_full", "line_busy"}, by_reason
        line = next(x for x in human.stdout.splitlines() if x.startswith("output ") and "serial" in x)
        assert "dropped (" in line and ("queue_full" in line or "line_busy" in line), line
    finally:
        stalled.close()


@pytest.mark.timeout(120)
def test_every_output_writes_crlf(tmp_path: Path, pty_pair: PtyPair) -> None:
    """analyze into stdout, a file, a serial port and UDP: every line ends CRLF on each."""
    voyage = simulate(T, 60.0, 1.0, seed=4)
    logs = [str(p) for p in write_logs(voyage, tmp_path / "logs")]
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    receiver.settimeout(0.5)
    reader = Reader(pty_pair.master)
    out_file = tmp_path / "out.nmea"
    kinds = 'sentences = ["TNVA", "TNVL", "TNVP", "GGA", "HDT"]\n'
    config = write_config(
        tmp_path / "crlf.toml",
        "[sampling]\ninterval = 5\nwindow = 600\nmax_age = 1.5\nmin_samples = 5\n"
        + "".join('[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n' for _ in range(3))
        + f'[[output]]\ndriver = "stdout"\n{kinds}'
        + f'[[output]]\ndriver = "file"\npath = "{out_file}"\n{kinds}'
        + f'[[output]]\ndriver = "serial"\nport = "{pty_pair.path}"\nbaudrate = 115200\n{kinds}'
        + f'[[output]]\ndriver = "udp"\nhost = "127.0.0.1"\nport = {receiver.getsockname()[1]}\n{kinds}',
    )
    try:
        result = subprocess.run(
            trinav_cmd("analyze", "--config", config, *logs), capture_output=True, timeout=60
        )
        assert result.returncode == 0, result.stderr
        datagrams = []
        try:
            while True:
                datagrams.append(receiver.recv(2048))
        except TimeoutError:
            pass
    finally:
        receiver.close()
    stdout = result.stdout
    wait_for(lambda: len(b"".join(reader.chunks)) >= len(stdout), 10, "the serial port's bytes")
    outputs = {
        "stdout": stdout,
        "file": out_file.read_bytes(),
        "serial": b"".join(reader.chunks),
        "udp": b"".join(datagrams),
    }
    assert stdout.count(b"$PTNVA") >= 30 and stdout.count(b"GGA,") >= 50
    for name, data in outputs.items():
        assert data == stdout, name  # the same bytes on every output
        assert bad_lines(data) == [], (name, bad_lines(data)[:3])
    assert all(d.endswith(b"\r\n") and d.count(b"\n") == 1 for d in datagrams)  # one sentence a datagram


@pytest.mark.timeout(60)
def test_a_writer_sleeps_until_a_sentence_comes_and_ends_on_shutdown(tmp_path: Path) -> None:
    """A file or serial output has nothing to do between sentences: its writer thread sleeps
    until one is queued (no wake-up of its own), writes it, and ends when shut down."""
    path = tmp_path / "out.nmea"
    config = parse(
        {
            "ins": [{"name": f"INS-{j}", "driver": "nmea0183", "port": "/dev/null"} for j in (1, 2)],
            "output": [{"driver": "file", "path": str(path)}],
        },
        str(tmp_path / "trinav.toml"),
    )
    (out,) = make_outputs(config.outputs)
    assert out.idle_period is None
    out.start()
    try:
        body = "PTNVA,120000.00,1,A,0.5,0.5,0.1"  # a sentence of a kind the output takes
        text = f"${body}*{cks(body)}\r\n"
        for k in range(3):
            out.send([Sentence("TNVA", text)])
            written = text.encode() * (k + 1)
            wait_for(lambda w=written: path.exists() and path.read_bytes() == w, 10, "the sentence")
    finally:
        out.shutdown(timeout=10)
    assert out._thread is not None and not out._thread.is_alive()
    assert out.counts["sent"] == 3
