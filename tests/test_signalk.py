"""A real signalk-server (from npm) fed by trinav's NMEA 0183 UDP output: its REST API must
report the fused position and heading trinav sent, and what GGA says about the fix.

The server runs on 127.0.0.1 with its own temporary config directory: its HTTP port is a
listening socket the test binds to 127.0.0.1:0 and hands over as systemd socket activation
does (LISTEN_FDS=1, fd 3), so there is no port to guess; its NMEA 0183 input is a UDP data
connection (``"type": "udp"``, the one signalk-server takes without a plugin) that trinav's
``udp`` output sends to on 127.0.0.1.  Update checks are off (no network).

Looked up in ``$TRINAV_NODE_MODULES`` or ``.ci/node/node_modules`` (.ci/run installs it);
skipped with a reason without node or the package.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import shutil
import socket
import subprocess
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, run_trinav, stop_process, wait_for
from test_analyze import make_track, write_logs

from trinav.core.sentences import GGA, HDT, RMC, VTG, unframe

NODE_MODULES = Path(os.environ.get("TRINAV_NODE_MODULES", REPO / ".ci" / "node" / "node_modules"))
SERVER = NODE_MODULES / ".bin" / "signalk-server"
KNOT = 1852.0 / 3600.0  # m/s

pytestmark = [
    pytest.mark.skipif(shutil.which("node") is None, reason="needs node (apt-get install nodejs npm)"),
    pytest.mark.skipif(
        not SERVER.exists(), reason=f"needs signalk-server in {NODE_MODULES} (.ci/run installs it)"
    ),
]


def udp_bound(port: int) -> bool:
    """Some socket is bound to this UDP port (the server's NMEA 0183 input is listening)."""
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with open(table) as fh:
            for row in fh.readlines()[1:]:
                local = row.split()[1]
                if int(local.rsplit(":", 1)[1], 16) == port:
                    return True
    return False


class SignalK:
    """signalk-server on a test-owned listening socket; ``get(path)`` reads its REST API."""

    def __init__(self, config_dir: Path, nmea_port: int, delta_port: int) -> None:
        def udp_connection(name: str, data_type: str, port: int) -> dict[str, Any]:
            options = {"logging": False, "type": data_type, "subOptions": {"type": "udp", "port": port}}
            return {
                "id": name,
                "enabled": True,
                "pipeElements": [{"type": "providers/simple", "options": options}],
            }

        settings = {
            "interfaces": {
                name: False
                for name in (
                    "appstore",
                    "plugins",
                    "webapps",
                    "tcp",
                    "nmea-tcp",
                    "mdns",
                    "logfiles",
                    "playground",
                )
            },
            "mdns": False,
            "ssl": False,
            # the data connections: NMEA 0183 sentences and Signal K deltas, both over UDP
            "pipedProviders": [
                udp_connection("trinav", "NMEA0183", nmea_port),
                udp_connection("trinavsk", "SignalK", delta_port),
            ],
        }
        (config_dir / "settings.json").write_text(json.dumps(settings))
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(16)
        self.port = int(self.listener.getsockname()[1])
        high = fcntl.fcntl(self.listener.fileno(), fcntl.F_DUPFD, 10)  # bash moves it to fd 3
        env = {**os.environ, "LISTEN_FDS": "1", "SIGNALK_DISABLE_SERVER_UPDATES": "1"}
        self.output: list[str] = []
        self.running = threading.Event()
        try:
            self.proc = subprocess.Popen(
                [
                    "bash",
                    "-c",
                    f'exec 3<&{high} {high}<&-; exec "$@"',
                    "bash",
                    str(SERVER),
                    "-c",
                    str(config_dir),
                ],
                pass_fds=(high,),
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        finally:
            os.close(high)
        self._reader = threading.Thread(target=self._read, name="signalk-output", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            if line.startswith("signalk-server running at"):
                self.running.set()

    def get(self, path: str) -> Any:
        url = f"http://127.0.0.1:{self.port}/signalk/v1/api/vessels/self/{path}"
        with urllib.request.urlopen(url, timeout=5) as answer:
            return json.load(answer)

    def close(self) -> None:
        stop_process(self.proc, timeout=10)  # type: ignore[arg-type]
        self.listener.close()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture
def signalk(tmp_path: Path) -> Iterator[tuple[SignalK, int, int]]:
    """(the server, its NMEA 0183 UDP port, its Signal K delta UDP port)."""
    nmea_port, delta_port = free_udp_port(), free_udp_port()
    config_dir = tmp_path / "signalk"
    config_dir.mkdir()
    server = SignalK(config_dir, nmea_port, delta_port)
    try:
        assert server.running.wait(60), "".join(server.output)
        wait_for(lambda: udp_bound(nmea_port) and udp_bound(delta_port), 20, "signalk-server's UDP inputs")
        yield server, nmea_port, delta_port
    finally:
        server.close()


@pytest.mark.timeout(120)
def test_signalk_server_shows_the_fused_position_and_heading(
    tmp_path: Path, signalk: tuple[SignalK, int, int]
) -> None:
    server, udp_port, _ = signalk
    t, lat, lon, hdg = make_track(20, seed=11)
    paths = write_logs(tmp_path, t, lat, lon, hdg)
    sent = tmp_path / "sent.nmea"
    kinds = json.dumps(["GGA", "RMC", "HDT", "THS", "GST"])
    ins = "".join(f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3))
    cfg = tmp_path / "trinav.toml"
    cfg.write_text(
        '[sampling]\ninterval = 10\nwindow = 60\nmax_age = 0.5\nmin_samples = 5\n[state]\npath = ""\n'
        + ins
        + f'[[output]]\ndriver = "udp"\nhost = "127.0.0.1"\nport = {udp_port}\nsentences = {kinds}\n'
        + f'[[output]]\ndriver = "file"\npath = "{sent}"\nsentences = {kinds}\n'
    )
    done = run_trinav("analyze", "--config", str(cfg), *paths)
    assert done.returncode == 0, done.stderr

    lines = sent.read_bytes().decode("ascii").splitlines(keepends=True)
    last: dict[str, dict[str, Any]] = {}
    for line in lines:
        kind = unframe(line)[2:5]
        spec = {"GGA": GGA, "RMC": RMC, "HDT": HDT}.get(kind)
        if spec is not None:
            last[kind] = spec.parse(line)[1]
    assert len(lines) >= 19 * 4 and set(last) == {"GGA", "RMC", "HDT"}
    want_heading = math.radians(last["HDT"]["heading"])

    def arrived() -> dict[str, Any] | None:
        nav = server.get("navigation")
        heading = nav.get("headingTrue", {}).get("value")
        position = nav.get("position", {}).get("value")
        if heading is None or position is None or abs(heading - want_heading) > 1e-8:
            return None
        if abs(position["latitude"] - last["GGA"]["lat"]) > 1e-12:
            return None
        return dict(nav)

    nav = wait_for(arrived, 20, "the last fused position and heading in signalk-server")
    position = nav["position"]
    assert position["value"]["longitude"] == pytest.approx(last["GGA"]["lon"], abs=1e-12)
    assert position["value"]["latitude"] == pytest.approx(last["RMC"]["lat"], abs=1e-12)
    assert position["$source"] == "trinav.IN"
    assert nav["headingTrue"]["$source"] == "trinav.IN" and nav["headingTrue"]["sentence"] == "HDT"
    gnss = nav["gnss"]
    assert gnss["methodQuality"]["value"] == "Estimated (DR) mode"  # GGA reached it (quality 6)
    assert gnss["satellites"]["value"] == 0 and gnss["horizontalDilution"]["value"] == 99.9
    assert nav["datetime"]["value"].startswith("2026-12-13T10:00:19")  # the last RMC
    # the logs' RMC say 12.0 kn, 45.0°: so does the fused RMC, and the server in m/s and rad
    assert (last["RMC"]["sog"], last["RMC"]["cog"]) == (12.0, 45.0)
    assert nav["speedOverGround"]["value"] == pytest.approx(12.0 * KNOT, rel=1e-6)
    assert nav["courseOverGroundTrue"]["value"] == pytest.approx(math.radians(45.0), abs=1e-8)


@pytest.mark.timeout(120)
def test_signalk_output_deltas_reach_the_server(tmp_path: Path, three_ins, daemon, signalk) -> None:  # type: ignore[no-untyped-def]
    """`trinav run` with `driver = "signalk"`: the server's REST API shows the position,
    heading, fused accuracy, every INS's indices with units in meta, and the alerts as
    notifications, equal to the sentences trinav wrote beside them."""
    import signal

    from conftest import ins_block, write_config
    from test_run import feed

    from trinav.core.sentences import ALR, GST, SPECS

    server, _, delta_port = signalk
    sent = tmp_path / "sent.nmea"
    kinds = json.dumps(["GGA", "RMC", "VTG", "HDT", "GST", "TNVA", "TNVL", "TNVP", "ALR"])
    cfg = write_config(
        tmp_path / "trinav.toml",
        "[sampling]\ninterval = 0.5\nwindow = 10\nmax_age = 0.3\nmin_samples = 5\n"
        '[state]\npath = ""\n[alerts]\nalert_limit_m = 0.01\nrepeat_interval = 2\n'
        + ins_block([p.path for p in three_ins])
        + f'[[output]]\ndriver = "signalk"\nhost = "127.0.0.1"\nport = {delta_port}\nsentences = {kinds}\n'
        + f'[[output]]\ndriver = "file"\npath = "{sent}"\nsentences = {kinds}\n',
    )
    proc = daemon(cfg)
    proc.wait_ready()
    feed(three_ins, 8.0, seed=31)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0, proc.stderr.read()

    last: dict[str, dict[str, Any]] = {}
    for line in sent.read_bytes().decode("ascii").splitlines():
        body = unframe(line)
        if body.startswith("P"):
            kind = body[1:5]
            values = SPECS[kind].parse(line, "TNV")
            last[f"{kind}{values['ins']}"] = values
        else:
            kind = body[2:5]
            spec = {"GGA": GGA, "RMC": RMC, "VTG": VTG, "HDT": HDT, "GST": GST, "ALR": ALR}[kind]
            values = spec.parse(line)[1]
            last[f"ALR{values['id']}" if kind == "ALR" else kind] = values
    assert {"GGA", "RMC", "VTG", "HDT", "GST", "TNVA1", "TNVL3", "TNVP2", "ALR31"} <= set(last), sorted(last)

    def mismatches() -> list[str]:
        """What the server does not show yet as the last sentences say (it takes the
        datagrams in order, but the last of each kind is not the last datagram)."""
        nav = server.get("navigation")
        trinav = nav.get("trinav", {})
        wrong = []

        def check(what: str, got: Any, want: Any) -> None:
            if got != want:
                wrong.append(f"{what}: {got!r} != {want!r}")

        check("heading", nav.get("headingTrue", {}).get("value"), math.radians(last["HDT"]["heading"]))
        check("sog", nav.get("speedOverGround", {}).get("value"), last["VTG"]["sog"] * KNOT)
        check("cog", nav.get("courseOverGroundTrue", {}).get("value"), math.radians(last["VTG"]["cog"]))
        check(
            "position",
            nav.get("position", {}).get("value"),
            {"latitude": last["GGA"]["lat"], "longitude": last["GGA"]["lon"]},
        )
        fused = trinav.get("fused", {})
        check("major", fused.get("semiMajorAxis", {}).get("value"), last["GST"]["major"])
        check(
            "orientation", fused.get("orientation", {}).get("value"), math.radians(last["GST"]["orientation"])
        )
        for j in (1, 2, 3):
            ins = trinav.get("ins", {}).get(str(j), {})
            a, lim, prior = last[f"TNVA{j}"], last[f"TNVL{j}"], last[f"TNVP{j}"]
            check(f"{j} samples", ins.get("samples", {}).get("value"), a["n"])
            check(f"{j} status", ins.get("status", {}).get("value"), lim["status"])
            check(f"{j} r", ins.get("correlation", {}).get("value"), a["r"])
            check(f"{j} m_lat", ins.get("latitude", {}).get("rmse", {}).get("value"), a["m_lat"])
            hdg = a["m_hdg"] if a["m_hdg"] is None else math.radians(a["m_hdg"])
            check(f"{j} m_hdg", ins.get("heading", {}).get("rmse", {}).get("value"), hdg)
            check(f"{j} L_lon", ins.get("longitude", {}).get("limitingError", {}).get("value"), lim["L_lon"])
            check(f"{j} prior", ins.get("latitude", {}).get("aprioriRmse", {}).get("value"), prior["m_lat"])
        alert = server.get("notifications").get("trinav", {}).get("031", {}).get("value", {})
        check("031", alert.get("state"), "warn" if last["ALR31"]["condition"] == "A" else "normal")
        return wrong

    end = time.monotonic() + 20
    while (wrong := mismatches()) and time.monotonic() < end:
        time.sleep(0.05)
    assert not wrong, wrong
    nav = server.get("navigation")
    assert nav["position"]["$source"] == "trinav.IN" and nav["speedOverGround"]["$source"] == "trinav.IN"
    assert (last["VTG"]["sog"], last["VTG"]["cog"]) == (12.0, 45.0)  # what feed's RMC say
    assert nav["trinav"]["fused"]["latitudeStandardDeviation"]["meta"]["units"] == "m"
    for j in (1, 2, 3):
        ins = nav["trinav"]["ins"][str(j)]
        assert ins["latitude"]["rmse"]["meta"]["units"] == "m"
        assert ins["heading"]["limitingError"]["meta"]["units"] == "rad"
        assert ins["samples"]["$source"] == f"trinav.INS{j}"
    alert = server.get("notifications")["trinav"]["031"]["value"]
    assert alert["message"] == last["ALR31"]["text"]  # W, a warning: "warn" while active
