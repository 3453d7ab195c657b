"""`trinav status`: from the running daemon's status file, else from its state database."""

# ruff: noqa: F401, F811 - `service` is a fixture imported from test_service and used as an argument

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import PtyPair, Reader, run_trinav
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
