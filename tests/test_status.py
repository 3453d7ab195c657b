"""`trinav status`: from the running daemon's status file, else from its state database."""

# ruff: noqa: F401, F811 - `service` is a fixture imported from test_service and used as an argument

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path

import pytest
from conftest import PtyPair, Reader, run_trinav, stop_process, trinav_cmd
from test_service import Feeder, all_valid, service, service_config, tnva, wait_for


@pytest.mark.timeout(120)
def test_status_of_the_running_daemon_then_of_its_database(
    tmp_path: Path,
    three_ins: list[PtyPair],
    pty_pair: PtyPair,
    service,
) -> None:
    reader = Reader(pty_pair.master)
    config = service_config(tmp_path, [p.path for p in three_ins], pty_pair.path)
    svc = service(config)
    with Feeder(list(three_ins)):
        wait_for(lambda: all_valid(tnva(reader)), 30, "all valid")
        for _ in range(4):
            three_ins[2].write(b"$INHDT,45.0,T*00\r\n\x00\x00garbage\r\n")
        wait_for(lambda: (tmp_path / "state.status.json").exists(), 10, "the status file")

        def status_json() -> dict:
            result = run_trinav("status", "--config", config, "--json", timeout=30)
            assert result.returncode == 0, result.stderr
            return json.loads(result.stdout)

        data = wait_for(
            lambda: (d := status_json())["rejects"].get("bad_checksum") == 4 and d, 15, "rejects shown"
        )
        assert data["running"] is True and data["source"] == "daemon"
        assert [r["name"] for r in data["ins"]] == ["INS-1", "INS-2", "INS-3"]
        for row in data["ins"]:
            assert row["valid"] is True and row["connected"] is True
            assert row["n"] >= 5 and 0 <= row["last_reading_age_s"] < 2.0
            assert row["rmse"]["lat"] > 0 and row["limiting_error"]["lat"] > row["rmse"]["lat"]
            assert row["apriori"]["lat"] >= row["rmse"]["lat"] * 0.999
        assert data["ins"][2]["rejects"] == {"bad_checksum": 4, "malformed": 4}
        assert data["state"]["ticks_written"] > 0 and data["state"]["mean_write_ms"] is not None

        human = run_trinav("status", "--config", config, timeout=30)
        assert human.returncode == 0
        assert "trinav running" in human.stdout and "INS-3" in human.stdout
        assert "bad_checksum 4" in human.stdout and "malformed 4" in human.stdout
    assert svc.stop() == 0

    stale = run_trinav("status", "--config", config, "--json", timeout=30)
    assert stale.returncode == 1  # the daemon is gone: its last known state
    assert json.loads(stale.stdout)["running"] is False

    (tmp_path / "state.status.json").unlink()
    from_db = run_trinav("status", "--config", config, "--json", timeout=30)
    assert from_db.returncode == 1, from_db.stderr
    data = json.loads(from_db.stdout)
    assert data["source"] == "database" and data["state"]["samples"] >= 5
    for row in data["ins"]:
        assert row["n"] >= 5 and row["rmse"]["lat"] > 0  # recomputed from the stored samples
        assert row["apriori"]["lat"] > 0
    human = run_trinav("status", "--state", str(tmp_path / "state.sqlite"), timeout=30)
    assert human.returncode == 1 and "from the state database" in human.stdout
    assert "counted by the running daemon only" in human.stdout


def test_nothing_to_read(tmp_path: Path) -> None:
    result = run_trinav("status", "--state", str(tmp_path / "none.sqlite"), timeout=30)
    assert result.returncode == 2
    assert "no status file and no state database" in result.stderr


def first_tick_after(t: float, interval: float) -> float:
    return (math.floor(t / interval) + 1) * interval


@pytest.mark.timeout(60)
def test_status_of_a_starting_daemon(tmp_path: Path, three_ins: list[PtyPair], daemon) -> None:
    """Hourly ticks: from READY=1 to the first tick the daemon is "started", not "not running"."""
    config = service_config(tmp_path, [p.path for p in three_ins], None, interval=3600.0, window=7200.0)
    before = time.time()
    proc = daemon(config)
    proc.wait_ready()
    after = time.time()
    result = run_trinav("status", "--config", config, "--json", timeout=30)
    assert result.returncode == 0, (result.stdout, result.stderr)
    data = json.loads(result.stdout)
    assert data["phase"] == "starting" and data["running"] is True and data["last_tick"] is None
    max_age = 0.3  # service_config's
    assert data["first_tick"] in {first_tick_after(t + max_age, 3600.0) for t in (before, after)}
    human = run_trinav("status", "--config", config, timeout=30)
    assert human.returncode == 0, human.stdout
    clock = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(data["first_tick"]))
    assert "trinav started, no tick yet" in human.stdout
    assert f"started, first tick at {clock}.00Z" in human.stdout, human.stdout
    assert stop_process(proc) == 0
    stopped = run_trinav("status", "--config", config, "--json", timeout=30)
    assert stopped.returncode == 1 and json.loads(stopped.stdout)["phase"] == "stopped"


@pytest.mark.timeout(60)
def test_status_of_the_demo(tmp_path: Path) -> None:
    env = {
        **os.environ,
        "XDG_RUNTIME_DIR": str(tmp_path),  # where the demo writes its status file
        "STATE_DIRECTORY": str(tmp_path / "no-daemon-here"),  # no installed daemon's status
    }
    demo = subprocess.Popen(
        trinav_cmd("demo", "--duration", "50"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        status_file = tmp_path / "trinav-demo.status.json"
        wait_for(status_file.exists, 30, "the demo's status file")
        result = run_trinav("status", "--json", timeout=30, env=env)
        assert result.returncode == 0, (result.stdout, result.stderr)
        data = json.loads(result.stdout)
        assert data["running"] is True and data["pid"] == demo.pid and data["config"] == "<demo>"
        assert [row["name"] for row in data["ins"]] == ["SIM-1", "SIM-2", "SIM-3"]
        human = run_trinav("status", timeout=30, env=env)
        assert human.returncode == 0 and "trinav-demo.status.json" in human.stdout, human.stdout
    finally:
        assert stop_process(demo) == 0
    gone = run_trinav("status", timeout=30, env=env)
    assert gone.returncode == 2  # the demo is over: nothing of a daemon to show


@pytest.mark.timeout(30)
def test_status_into_a_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    """`trinav status --json | head -1`: the reader goes away before the JSON is written."""
    from trinav.core.records import InsFix, Sample
    from trinav.service.state import StateStore

    db = tmp_path / "state.sqlite"
    store = StateStore(db, ["A", "B", "C"], 1e9)
    for i in range(3):
        store.save(Sample(1.6e9 + i, (InsFix(59.9, 10.7, 1.0),) * 3), [[1.0, 2.0, 0.1]] * 3)
    store.close()
    read_end, write_end = os.pipe()
    os.close(read_end)  # closed before the first byte: a write must fail with EPIPE
    try:
        result = subprocess.run(
            trinav_cmd("status", "--state", str(db), "--json"),
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=30,
        )
    finally:
        os.close(write_end)
    assert result.stderr == "", result.stderr
    assert result.returncode == 1  # what the status says (not running), not a crash
