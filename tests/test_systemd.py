"""The unit file: systemd accepts it, it is hardened, and serial, CAN and UDP still get through."""

from __future__ import annotations

import fnmatch
import os
import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "trinav.service"
EXEC_START = "/opt/trinav/bin/trinav run --config /etc/trinav/trinav.toml"
MAX_EXPOSURE = 2.0

needs_analyze = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed (package systemd)"
)


def _service_section(text: str) -> dict[str, list[str]]:
    """[Service] as key → values in order (DeviceAllow= and friends repeat)."""
    section, entries = "", dict[str, list[str]]()
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line
        elif section == "[Service]":
            key, _, value = line.partition("=")
            entries.setdefault(key.strip(), []).append(value.strip())
    return entries


SERVICE = _service_section(UNIT.read_text())


def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SYSTEMD_PAGER": "", "SYSTEMD_COLORS": "0", "LC_ALL": "C.UTF-8"}
    return subprocess.run(
        ["systemd-analyze", *args], capture_output=True, text=True, timeout=60, env=env, check=False
    )


@needs_analyze
@pytest.mark.timeout(90)
def test_exposure_is_at_most_2() -> None:
    result = _analyze("security", "--offline=true", "--no-pager", str(UNIT))
    match = re.search(r"Overall exposure level for trinav\.service: (\d+\.\d+)", result.stdout)
    assert match is not None, result.stdout + result.stderr
    assert float(match[1]) <= MAX_EXPOSURE, result.stdout


@needs_analyze
@pytest.mark.timeout(90)
def test_verify_complains_only_that_trinav_is_not_installed() -> None:
    result = _analyze("verify", str(UNIT))
    complaints = [line for line in (result.stdout + result.stderr).splitlines() if line.strip()]
    if os.access("/opt/trinav/bin/trinav", os.X_OK):  # installed on this machine
        assert complaints == []
    else:
        missing = (
            "trinav.service: Command /opt/trinav/bin/trinav is not executable: No such file or directory"
        )
        assert complaints == [missing]


@needs_analyze
@pytest.mark.timeout(90)
def test_verify_is_clean_once_the_binary_exists(tmp_path: Path) -> None:
    """The shipped unit with only ExecStart's binary moved to one that exists."""
    binary = tmp_path / "bin" / "trinav"
    binary.parent.mkdir()
    binary.write_text("#!/bin/sh\nexit 0\n")
    binary.chmod(binary.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    text = UNIT.read_text()
    assert text.count("/opt/trinav/bin/trinav") == 1
    unit = tmp_path / "trinav.service"
    unit.write_text(text.replace("/opt/trinav/bin/trinav", str(binary)))
    result = _analyze("verify", str(unit))
    assert (result.returncode, result.stdout + result.stderr) == (0, "")


def test_runs_as_asked() -> None:
    assert SERVICE["Type"] == ["notify"]
    assert SERVICE["ExecStart"] == [EXEC_START]
    assert SERVICE["ExecReload"] == ["/bin/kill -HUP $MAINPID"]
    assert SERVICE["NotifyAccess"] == ["main"]
    assert SERVICE["WatchdogSec"] == ["30"]
    assert SERVICE["Restart"] == ["on-failure"]
    assert SERVICE["RestartSec"] == ["2"]
    assert "2" in " ".join(SERVICE["RestartPreventExitStatus"]).split()  # bad config: no restart loop
    assert SERVICE["StateDirectory"] == ["trinav"]
    assert SERVICE["ConfigurationDirectory"] == ["trinav"]
    assert SERVICE["DynamicUser"] == ["yes"]
    assert SERVICE["SupplementaryGroups"] == ["dialout"]


def test_sockets_for_notify_udp_and_can_are_allowed() -> None:
    (families,) = SERVICE["RestrictAddressFamilies"]
    assert not families.startswith("~")  # an allow list, not a deny list
    assert {"AF_UNIX", "AF_INET", "AF_INET6", "AF_CAN"} <= set(families.split())
    assert SERVICE.get("PrivateNetwork", ["no"]) == ["no"]  # can0 and the LAN are in the host namespace


def _allowed_char_classes(access: str) -> list[str]:
    patterns = []
    for entry in SERVICE.get("DeviceAllow", []):
        spec, _, mode = entry.partition(" ")
        if spec.startswith("char-") and set(access) <= set(mode or "rwm"):
            patterns.append(spec.removeprefix("char-"))
    return patterns


def test_device_policy_admits_serial_ports() -> None:
    assert SERVICE["DevicePolicy"] == ["closed"]
    assert SERVICE.get("PrivateDevices", ["no"]) == ["no"]  # a private /dev has no ttys
    patterns = _allowed_char_classes("rw")
    # /proc/devices names: 8250 UARTs, USB serial adapters, CDC-ACM (USB GPS), Raspberry Pi UART
    for name in ("ttyS", "ttyUSB", "ttyACM", "ttyAMA"):
        assert any(fnmatch.fnmatchcase(name, pattern) for pattern in patterns), name


def _char_classes() -> dict[int, list[str]]:
    """Major number → names in /proc/devices' character section."""
    classes: dict[int, list[str]] = {}
    for line in Path("/proc/devices").read_text().split("\n\n")[0].splitlines()[1:]:
        major, _, name = line.strip().partition(" ")
        classes.setdefault(int(major), []).append(name)
    return classes


@pytest.mark.skipif(not Path("/proc/devices").exists(), reason="no /proc/devices (not Linux)")
def test_serial_ports_on_this_machine_are_admitted() -> None:
    """Each serial node present here belongs to a class that DeviceAllow= admits."""
    ports = [p for p in Path("/dev").glob("tty*") if re.fullmatch(r"tty(S|USB|ACM|AMA)\d+", p.name)]
    if not ports:
        pytest.skip("no serial port on this machine")
    classes, patterns = _char_classes(), _allowed_char_classes("rw")
    for port in ports:
        names = classes.get(os.major(port.stat().st_rdev), [])
        assert any(fnmatch.fnmatchcase(n, p) for n in names for p in patterns), (port, names)
