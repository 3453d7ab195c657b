"""State problems at run time never stop the service (`trinav run`, black box).

A corrupt database is moved aside and the daemon starts empty; a locked one, a directory
at its path, a directory that appears only later, a newer schema: the daemon runs without
persistence and tries again with backoff, and the ticks of that time are written once it
can.  The files are private (0600) whatever the umask."""

from __future__ import annotations

import os
import sqlite3
import stat
import time
from pathlib import Path

import pytest
from conftest import PtyPair, stop_process
from test_service import service_config, wait_for

from trinav.core.records import InsFix, Sample
from trinav.service.state import StateStore

T0 = 1_600_000_000.0  # years before any run of the tests: old ticks tell from new ones


def stored_ticks(path: Path) -> list[float]:
    """The ticks in the database, read as `trinav status` does (read-only); [] if unreadable."""
    if not path.is_file():
        return []
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.1)
        try:
            return [r[0] for r in db.execute("SELECT tick FROM sample ORDER BY tick")]
        finally:
            db.close()
    except sqlite3.Error:
        return []


def stop_and_read(proc) -> tuple[int, str]:  # type: ignore[no-untyped-def]
    code = stop_process(proc)
    return code, proc.stderr.read()


def config_for(tmp_path: Path, pairs: list[PtyPair], state: Path) -> str:
    # no data on the lines: every tick is V, and every tick is still a sample to persist
    return service_config(tmp_path, [p.path for p in pairs], None, interval=0.2, state=str(state))


def make_database(path: Path, n: int = 400) -> None:
    store = StateStore(path, ["INS-1", "INS-2", "INS-3"], 1e9)
    for i in range(n):
        store.save(Sample(T0 + i, (InsFix(59.9, 10.7, 1.0 + i / n),) * 3), [[1.0, 2.0, 0.1]] * 3)
    store.close()


@pytest.mark.timeout(60)
def test_junk_in_pages_after_a_valid_header_is_moved_aside(
    tmp_path: Path, three_ins: list[PtyPair], daemon
) -> None:
    state = tmp_path / "state.sqlite"
    make_database(state)
    db = sqlite3.connect(state)
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # everything in the main file
    page = db.execute("PRAGMA page_size").fetchone()[0]
    db.close()
    data = bytearray(state.read_bytes())
    assert len(data) >= 4 * page
    data[page:] = (b"\xa5junk\x00\xff" * len(data))[: len(data) - page]  # the header page intact
    state.write_bytes(bytes(data))

    proc = daemon(config_for(tmp_path, three_ins, state))
    proc.wait_ready()
    wait_for(lambda: stored_ticks(state), 20, "ticks in a new database")
    code, stderr = stop_and_read(proc)
    assert code == 0, stderr
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("state.sqlite.unusable-")]
    assert [p.name for p in aside if not p.name.endswith(("-wal", "-shm"))], stderr
    assert "moved to" in stderr and "Traceback" not in stderr
    assert min(stored_ticks(state)) > T0 + 1e8  # the new database holds this run's ticks only


@pytest.mark.timeout(60)
def test_locked_database_is_retried_and_the_ticks_meanwhile_kept(
    tmp_path: Path, three_ins: list[PtyPair], daemon
) -> None:
    state = tmp_path / "state.sqlite"
    make_database(state, n=3)
    holder = sqlite3.connect(state, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # another process holds the write lock
    try:
        proc = daemon(config_for(tmp_path, three_ins, state))
        proc.wait_ready()
        status_file = tmp_path / "state.status.json"
        wait_for(lambda: status_file.exists() and '"phase":"running"' in status_file.read_text(), 20, "ticks")
        assert '"problem":' in status_file.read_text() and "locked" in status_file.read_text()
        released = time.time()
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    ticks = wait_for(lambda: [t for t in stored_ticks(state) if t > T0 + 1e8], 30, "ticks persisted")
    assert min(ticks) < released  # the ticks made while it was locked were kept and written
    code, stderr = stop_and_read(proc)
    assert code == 0, stderr
    assert "running without persistence" in stderr and "usable again" in stderr, stderr
    assert stderr.count("database is locked") == 1, stderr  # the retries at DEBUG


@pytest.mark.timeout(60)
def test_directory_at_the_state_path_is_retried(tmp_path: Path, three_ins: list[PtyPair], daemon) -> None:
    state = tmp_path / "state.sqlite"
    state.mkdir()
    proc = daemon(config_for(tmp_path, three_ins, state))
    proc.wait_ready()
    wait_for(lambda: (tmp_path / "state.status.json").exists(), 20, "the status file")
    state.rmdir()
    wait_for(lambda: stored_ticks(state), 30, "ticks persisted once the directory is gone")
    code, stderr = stop_and_read(proc)
    assert code == 0, stderr


@pytest.mark.timeout(60)
def test_state_directory_that_appears_later(tmp_path: Path, three_ins: list[PtyPair], daemon) -> None:
    later = tmp_path / "later"  # e.g. a volume mounted after the service started
    state = later / "state.sqlite"
    proc = daemon(config_for(tmp_path, three_ins, state))
    proc.wait_ready()
    later.mkdir()
    wait_for(lambda: stored_ticks(state), 30, "ticks persisted once the directory exists")
    code, stderr = stop_and_read(proc)
    assert code == 0, stderr


@pytest.mark.timeout(60)
def test_newer_schema_runs_without_persistence_and_is_left_alone(
    tmp_path: Path, three_ins: list[PtyPair], daemon
) -> None:
    state = tmp_path / "state.sqlite"
    db = sqlite3.connect(state)
    db.execute("PRAGMA user_version = 7")
    db.close()
    before = state.read_bytes()
    proc = daemon(config_for(tmp_path, three_ins, state))
    proc.wait_ready()
    status_file = tmp_path / "state.status.json"
    wait_for(lambda: status_file.exists() and '"phase":"running"' in status_file.read_text(), 20, "ticks")
    code, stderr = stop_and_read(proc)
    assert code == 0, stderr
    errors = [line for line in stderr.splitlines() if "schema version 7" in line]
    assert len(errors) == 1 and "newer trinav" in errors[0], stderr
    assert state.read_bytes() == before  # not touched


@pytest.mark.timeout(60)
def test_database_and_side_files_are_private_whatever_the_umask(
    tmp_path: Path, three_ins: list[PtyPair], daemon
) -> None:
    fresh, old = tmp_path / "fresh", tmp_path / "old"
    fresh.mkdir()
    old.mkdir()
    # a database of an earlier run, world-readable with its side files
    db = sqlite3.connect(old / "state.sqlite")
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("CREATE TABLE t (x)")
    db.close()
    for name in ("state.sqlite", "state.sqlite-wal", "state.sqlite-shm"):
        (old / name).touch()
        (old / name).chmod(0o644)
    previous = os.umask(0o022)
    try:
        procs = [daemon(config_for(d, three_ins, d / "state.sqlite")) for d in (fresh, old)]
    finally:
        os.umask(previous)
    for proc, d in zip(procs, (fresh, old), strict=True):
        proc.wait_ready()
        wait_for(lambda d=d: stored_ticks(d / "state.sqlite"), 20, "ticks persisted")
        files = {p.name: stat.S_IMODE(p.stat().st_mode) for p in d.iterdir() if p.name.startswith("state.")}
        assert {"state.sqlite", "state.sqlite-wal", "state.sqlite-shm", "state.status.json"} <= set(files)
        assert all(mode == 0o600 for mode in files.values()), {k: oct(v) for k, v in files.items()}
    for proc in procs:
        assert stop_process(proc) == 0
