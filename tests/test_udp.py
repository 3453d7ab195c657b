"""The UDP output: IEC 61162-450 datagrams and plain NMEA, round-tripped through a receiver on
loopback.  Everything goes to 127.0.0.1 only: never a multicast group, never another host."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import run_trinav
from expected import cks

from trinav.config import OutputConfig
from trinav.core.emitter import Sentence
from trinav.core.sentences import HDT, unframe
from trinav.service.outputs import UdpOutput, make_outputs
from trinav.tools.simulator import simulate, write_logs

LOOPBACK = "127.0.0.1"
T = 1765620000.0


@pytest.fixture
def receiver() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    sock.settimeout(5.0)
    yield sock
    sock.close()


def udp_config(port: int, fmt: str, sentences=("HDT", "GGA")) -> OutputConfig:
    return OutputConfig(
        driver="udp",
        queue=64,
        sentences=tuple(sentences),
        options={"host": LOOPBACK, "port": port, "format": fmt, "source": "IN0001", "ttl": 1},
    )


def parse_450(datagram: bytes) -> tuple[dict[str, str], str]:
    """(TAG parameters, sentence) of an IEC 61162-450 datagram; checks both checksums."""
    assert datagram.startswith(b"UdPbC\x00"), datagram
    text = datagram[6:].decode("ascii")
    assert text.startswith("\\")
    tag, sentence = text[1:].split("\\", 1)
    body, given = tag.rsplit("*", 1)
    assert cks(body) == given, tag
    params = dict(p.split(":", 1) for p in body.split(","))
    unframe(sentence)  # the sentence's own checksum
    return params, sentence


@pytest.mark.timeout(20)
def test_iec61162_450_datagram_round_trips(receiver: socket.socket) -> None:
    port = receiver.getsockname()[1]
    out = UdpOutput("udp", udp_config(port, "iec61162-450"))
    lines = [HDT.render("IN", {"heading": h}) for h in (10.0, 20.0, 30.0)]
    out.write(
        [Sentence("HDT", line, T + i) for i, line in enumerate(lines)] + [Sentence("TNVA", "$PTNVA*00\r\n")]
    )
    got = [parse_450(receiver.recv(2048)) for _ in lines]
    out.shutdown()
    assert [s for _, s in got] == lines  # TNVA was not asked for
    assert [p["s"] for p, _ in got] == ["IN0001"] * 3
    assert [p["c"] for p, _ in got] == [str(int(T + i)) for i in range(3)]
    assert [p["n"] for p, _ in got] == ["1", "2", "3"]
    assert out.counts["sent"] == 3


@pytest.mark.timeout(20)
def test_plain_udp_live_mode(receiver: socket.socket) -> None:
    port = receiver.getsockname()[1]
    out = UdpOutput("udp", udp_config(port, "plain"))
    out.start()
    line = HDT.render("IN", {"heading": 123.4})
    out.send([Sentence("HDT", line)])
    assert receiver.recv(2048) == line.encode("ascii")
    out.shutdown()
    out.shutdown()  # safe twice


def test_line_count_wraps_at_999(receiver: socket.socket) -> None:
    out = UdpOutput("udp", udp_config(receiver.getsockname()[1], "iec61162-450"))
    counts = [out.encode(Sentence("HDT", "$INHDT,1.000,T*00\r\n", T)) for _ in range(1000)]
    assert ",n:999*" in counts[998] and ",n:1*" in counts[999]


@pytest.mark.timeout(120)
def test_analyze_sends_fused_sentences_over_udp(tmp_path: Path, receiver: socket.socket) -> None:
    port = receiver.getsockname()[1]
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    voyage = simulate(T, 30.0, 1.0, seed=2)
    logs = [str(p) for p in write_logs(voyage, tmp_path / "logs")]
    cfg = tmp_path / "trinav.toml"
    cfg.write_text(
        "[sampling]\ninterval = 10\nwindow = 600\nmax_age = 1.5\nmin_samples = 5\n"
        + "".join('[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n' for _ in range(3))
        + f'[[output]]\ndriver = "udp"\nhost = "{LOOPBACK}"\nport = {port}\nformat = "iec61162-450"\n'
        + 'sentences = ["GGA", "HDT"]\n'
    )
    assert make_outputs([udp_config(port, "plain")])[0].name == f"output[1]:udp:{LOOPBACK}:{port}"
    res = run_trinav("analyze", "--config", str(cfg), *logs)
    assert res.returncode == 0, res.stderr
    receiver.settimeout(1.0)
    got = []
    try:
        while True:
            got.append(parse_450(receiver.recv(2048)))
    except TimeoutError:
        pass
    kinds = [s[3:6] for _, s in got]
    assert kinds.count("GGA") >= 25 and kinds.count("HDT") >= 25 and set(kinds) == {"GGA", "HDT"}
    assert [int(p["n"]) for p, _ in got] == list(range(1, len(got) + 1))


# --- the live daemon's socket: its local address, nothing received kept ---------------------
def udp_socket_queue(port: int) -> tuple[str, int] | None:
    """(local address, bytes waiting to be read) of the UDP socket on ``port``, from /proc/net/udp."""
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        address, local_port = fields[1].split(":")
        if int(local_port, 16) == port:
            host = socket.inet_ntoa(bytes.fromhex(address)[::-1])
            return host, int(fields[4].split(":")[1], 16)
    return None


@pytest.mark.timeout(60)
@pytest.mark.parametrize("bind", [None, "127.0.0.2"])
def test_daemon_socket_bound_locally_and_never_accumulates(
    tmp_path: Path, receiver: socket.socket, daemon, bind: str | None
) -> None:
    """`trinav run` with a UDP output: the datagrams come from the configured address (by
    default the route's, loopback here), never from a wildcard-bound socket, and what anyone
    sends to that socket is not kept."""
    import json

    from conftest import PtyPair, write_config
    from test_service import service_config, wait_for

    pairs = [PtyPair() for _ in range(3)]
    try:
        body = Path(service_config(tmp_path, [p.path for p in pairs], None, interval=0.2)).read_text()
        config = write_config(
            tmp_path / "udp.toml",
            body
            + f'[[output]]\ndriver = "udp"\nhost = "{LOOPBACK}"\nport = {receiver.getsockname()[1]}\n'
            + (f'bind = "{bind}"\n' if bind else ""),
        )
        proc = daemon(config)
        proc.wait_ready()
        _, (source, port) = receiver.recvfrom(2048)  # the ticks' PTNVA, V with no data on the lines
        assert source == (bind or LOOPBACK)
        assert udp_socket_queue(port) is not None and udp_socket_queue(port)[0] == source  # not 0.0.0.0
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind((LOOPBACK, 0))
        try:
            for sender in (receiver, stranger):  # the destination itself, and anyone else
                for i in range(500):
                    sender.sendto(b"$XXTXT,01,01,01,junk*00\r\n" + bytes(i % 7), (source, port))
                queued = udp_socket_queue(port)
                assert queued is not None and queued[1] <= 16384, queued  # the smallest buffer: a few at most
        finally:
            stranger.close()
        wait_for(lambda: udp_socket_queue(port)[1] == 0, 10, "the socket's receive queue drained")

        def discarded() -> int:
            try:
                data = json.loads((tmp_path / "state.status.json").read_text())
            except (OSError, ValueError):
                return 0
            return int(next(o for o in data["outputs"] if "udp" in o["name"])["discarded_received"])

        got = wait_for(discarded, 10, "the discarded datagrams counted")
        assert 1 <= int(got) <= 500  # only the destination's get through to the socket at all
    finally:
        for p in pairs:
            p.close()
