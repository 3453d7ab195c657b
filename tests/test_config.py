"""A bad configuration gets one clear message naming the file and the key, and exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import run_trinav

GOOD = """
[sampling]
interval = 3600
[[ins]]
driver = "nmea0183"
port = "/dev/ttyUSB0"
[[ins]]
driver = "nmea0183"
port = "socket://10.0.0.5:4001"
[[ins]]
driver = "nmea0183"
port = "/dev/ttyUSB2"
[[output]]
driver = "serial"
port = "/dev/ttyUSB3"
baudrate = 38400
"""


def test_good_config(tmp_path: Path) -> None:
    p = tmp_path / "good.toml"
    p.write_text(GOOD)
    res = run_trinav("check-config", str(p))
    assert res.returncode == 0, res.stderr
    assert "3 INS" in res.stdout


def test_example_config_is_valid() -> None:
    example = Path(__file__).resolve().parents[1] / "config" / "trinav.toml"
    res = run_trinav("check-config", str(example))
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize(
    ("change", "key", "what"),
    [
        (("interval = 3600", "interval = 3600\nintervall = 5"), "sampling.intervall", "unknown key"),
        (("interval = 3600", 'interval = "hourly"'), "sampling.interval", "must be int or float"),
        (("interval = 3600", "interval = -1"), "sampling.interval", "must be > 0"),
        (('port = "/dev/ttyUSB2"\n', ""), "ins[3].port", "missing"),
        (("baudrate = 38400", "baudrate = true"), "output[1].baudrate", "must be int"),
        (('driver = "serial"', 'driver = "carrier-pigeon"'), "output[1].driver", "must be one of"),
        (("[sampling]", "[sampling\n"), "not valid TOML", ""),
    ],
)
def test_bad_config_exit_2_with_one_message(tmp_path: Path, change, key, what) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(GOOD.replace(*change, 1))
    for cmd in (
        ["check-config", str(p)],
        ["run", "--config", str(p)],
        ["analyze", "--config", str(p), "x.log"],
    ):
        res = run_trinav(*cmd)
        assert res.returncode == 2, (cmd, res.stdout, res.stderr)
        assert "Traceback" not in res.stderr
        assert str(p) in res.stderr and key in res.stderr and what in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_fewer_than_two_ins(tmp_path: Path) -> None:
    p = tmp_path / "one.toml"
    p.write_text('[[ins]]\ndriver = "nmea0183"\nport = "/dev/ttyUSB0"\n')
    res = run_trinav("check-config", str(p))
    assert res.returncode == 2 and "at least two [[ins]]" in res.stderr


def test_missing_file(tmp_path: Path) -> None:
    res = run_trinav("check-config", str(tmp_path / "nope.toml"))
    assert res.returncode == 2 and "no such file" in res.stderr


def test_unknown_ins_key_lists_every_key_of_the_entry(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from conftest import run_trinav

    cfg = tmp_path / "t.toml"
    cfg.write_text(
        '[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\n' * 1
        + '[[ins]]\ndriver = "nmea0183"\nport = "/dev/null"\nprot = 3\n'
    )
    res = run_trinav("check-config", str(cfg))
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    for key in ("apriori_lat", "baudrate", "driver", "name", "port", "tag_source"):
        assert key in res.stderr, key
