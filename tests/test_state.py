"""The state store: the window survives a restart and a SIGKILL, exactly; the database
stays intact; a newer schema is refused (and the daemon runs on without it: see
test_state_runtime)."""

# ruff: noqa: F401, F811 - `service` is a fixture imported from test_service and used as an argument

from __future__ import annotations

import dataclasses
import json
import logging
import math
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PtyPair, Reader, run_trinav
from test_service import Feeder, service, service_config, tnva, wait_for

from trinav.config import parse
from trinav.core.pipeline import Pipeline
from trinav.core.records import InsFix, Sample
from trinav.errors import StateError
from trinav.service.state import SCHEMA_VERSION, StateStore, open_state

T0 = 1_797_000_000.0  # a UTC multiple of every interval used here


def make_config(
    state: Path | str, names=("A", "B", "C"), interval=1.0, window=20.0, horizon=40.0, apriori=None
):
    ins = []
    for j, name in enumerate(names):
        entry = {"name": name, "driver": "nmea0183", "port": f"/dev/null{j}"}
        if apriori and name in apriori:
            entry.update(apriori[name])
        ins.append(entry)
    return parse(
        {
            "sampling": {"interval": interval, "window": window, "max_age": 0.5, "min_samples": 5},
            "estimator": {"kurtosis_horizon": horizon},
            "state": {"path": str(state)},
            "ins": ins,
        }
    )


def samples(n: int, seed: int = 3, n_ins: int = 3, start: float = T0, interval: float = 1.0) -> list[Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        fixes = []
        for j in range(n_ins):
            if rng.random() < 0.05:
                fixes.append(InsFix(None, None, None))  # an INS missing at some ticks
                continue
            fixes.append(
                InsFix(
                    59.9 + rng.normal(0, 3e-5 * (j + 1)),
                    10.7 + rng.normal(0, 5e-5 * (j + 1)),
                    float((359.9 + rng.normal(0, 0.05 * (j + 1))) % 360.0),
                )
            )
        out.append(Sample(start + i * interval, tuple(fixes)))
    return out


def run_ticks(pipeline: Pipeline, store: StateStore | None, items: list[Sample]):
    """What the daemon does per tick: estimator, a priori, persist."""
    last = None
    for s in items:
        last = pipeline.estimator.update(s)
        pipeline.update_apriori(last)
        if store is not None:
            store.save(s, pipeline.apriori)
    return last


def same(a: object, b: object, rel: float = 1e-9) -> bool:
    """Equal dataclasses, floats to ``rel`` (running sums and fresh sums round differently)."""
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=rel, abs_tol=1e-12)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y, rel) for x, y in zip(a, b, strict=True))
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        return type(a) is type(b) and all(
            same(getattr(a, f.name), getattr(b, f.name), rel)
            for f in dataclasses.fields(a)  # type: ignore[arg-type]
        )
    return a == b


def test_restore_continues_exactly(tmp_path: Path) -> None:
    config = make_config(tmp_path / "s.sqlite")
    data = samples(60)
    uninterrupted = Pipeline(config)
    expected = run_ticks(uninterrupted, None, data)

    first = Pipeline(config)
    store = open_state(config)
    assert store is not None
    run_ticks(first, store, data[:45])
    store.close()

    second = Pipeline(config)
    store = open_state(config)
    assert store is not None
    fed = store.restore(second, data[44].tick)
    assert fed == 45  # window (20 s) + kurtosis horizon (40 s) of samples: all 45
    got = run_ticks(second, store, data[45:])
    assert same(got, expected)  # every index of every INS (to rounding of the running sums)
    assert second.apriori == uninterrupted.apriori
    assert store.integrity() == "ok"
    store.close()


def test_old_samples_pruned(tmp_path: Path) -> None:
    config = make_config(tmp_path / "s.sqlite", window=10.0, horizon=15.0)
    store = open_state(config)
    assert store is not None
    run_ticks(Pipeline(config), store, samples(100))
    assert store.count() == 25  # (t − window − horizon, t]
    assert store.last_tick() == T0 + 99
    store.close()


def test_wal_and_schema_version(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    store = open_state(make_config(path))
    assert store is not None
    store.close()
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    db.close()


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 99")
    db.close()
    with pytest.raises(StateError, match="newer trinav"):
        open_state(make_config(path))
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA user_version").fetchone()[0] == 99  # not touched
    db.close()


def test_not_a_database_is_moved_aside(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "s.sqlite"
    path.write_bytes(b"this is not SQLite\x00" * 100)
    with caplog.at_level(logging.ERROR, "trinav.service.state"):
        store = open_state(make_config(path))
    assert store is not None and store.count() == 0
    store.close()
    assert [p.name for p in tmp_path.iterdir() if ".unusable-" in p.name]
    assert "moved to" in caplog.text


def test_unwritable_directory_runs_without_persistence(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, "trinav.service.state"):
        store = open_state(make_config(tmp_path / "missing" / "s.sqlite"))
    assert store is None
    assert len(caplog.records) == 1 and "without persistence" in caplog.text


def test_disabled_with_empty_path(tmp_path: Path) -> None:
    assert open_state(make_config("")) is None


def test_renamed_and_reordered_ins_keep_their_samples(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    config = make_config(path)
    store = open_state(config)
    assert store is not None
    data = samples(10)
    run_ticks(Pipeline(config), store, data)
    store.close()
    reordered = make_config(path, names=("C", "A", "D"))  # B removed, D added
    store = open_state(reordered)
    assert store is not None
    store.restore(Pipeline(reordered), data[-1].tick)
    restored = store.samples(0, 1e12)
    assert [s.fixes[0] for s in restored] == [s.fixes[2] for s in data]  # C
    assert [s.fixes[1] for s in restored] == [s.fixes[0] for s in data]  # A
    assert all(s.fixes[2] == InsFix(None, None, None) for s in restored)  # D: new
    assert store.stored_names() == ["C", "A", "D"]  # rewritten in the new order
    store.close()


def test_apriori_is_the_larger_of_config_and_stored(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    config = make_config(path)
    store = open_state(config)
    assert store is not None
    p = Pipeline(config)
    run_ticks(p, store, samples(30))
    stored = [list(a) for a in p.apriori]
    assert all(v is not None for v in stored[0])
    store.close()
    big = {"A": {"apriori_lat": 1e6}}
    config2 = make_config(path, apriori=big)
    store = open_state(config2)
    assert store is not None
    p2 = Pipeline(config2)
    store.restore(p2, T0 + 29)
    assert p2.apriori[0] == [1e6, stored[0][1], stored[0][2]]
    assert p2.apriori[1] == stored[1]
    store.close()


def test_future_samples_are_not_restored(tmp_path: Path) -> None:
    """A clock that was wrong before the restart must not hold the schedule in the future."""
    config = make_config(tmp_path / "s.sqlite")
    store = open_state(config)
    assert store is not None
    run_ticks(Pipeline(config), store, samples(10))
    assert store.restore(Pipeline(config), T0 + 4.5) == 5  # T0 … T0 + 4
    store.close()


def test_per_tick_write_cost(tmp_path: Path, record_property) -> None:  # type: ignore[no-untyped-def]
    """Measured, not asserted: the figure goes in docs/service.md (Persistence).  A 24 h window at 1 s
    (86 400 rows) is in the database while it is measured."""
    config = make_config(tmp_path / "s.sqlite", window=43200.0, horizon=43200.0)
    store = open_state(config)
    assert store is not None
    prior = [[1.0, 2.0, 0.1]] * 3
    data = samples(88000, n_ins=3)
    store._db.execute("BEGIN")
    store._db.executemany(
        "INSERT INTO sample (tick, fixes) VALUES (?, ?)",
        [(s.tick, json.dumps([[f.lat, f.lon, f.heading] for f in s.fixes])) for s in data[:86400]],
    )
    store._db.execute("COMMIT")
    costs = []
    for s in data[86400:]:
        t = time.perf_counter()
        store.save(s, prior)
        costs.append(time.perf_counter() - t)
    assert store.count() == 86400
    costs_ms = np.array(costs) * 1e3
    p50, p99 = np.median(costs_ms), np.percentile(costs_ms, 99)
    figures = f"median {p50:.3f} ms, p99 {p99:.3f} ms, max {costs_ms.max():.2f} ms"
    record_property("state_write_ms", figures)
    print(f"\nper-tick state write (3 INS, 86400 rows): {figures}")
    assert store.integrity() == "ok"
    store.close()


WRITER = textwrap.dedent(
    """
    import sys
    from trinav.config import parse
    from trinav.core.records import InsFix, Sample
    from trinav.service.state import open_state
    config = parse({"sampling": {"interval": 1.0, "window": 25.0, "max_age": 0.5},
                    "estimator": {"kurtosis_horizon": 25.0},
                    "state": {"path": sys.argv[1]},
                    "ins": [{"name": n, "driver": "nmea0183", "port": "x"} for n in "ABC"]})
    store = open_state(config)
    start = (store.last_tick() or 1.797e9) + 1.0
    i = 0
    while True:
        t = start + i
        store.save(Sample(t, (InsFix(59.9, 10.7, 1.0),) * 3), [[1.0, 2.0, 0.5]] * 3)
        if i == 0:
            print("writing", flush=True)
        i += 1
    """
)


@pytest.mark.timeout(120)
def test_sigkill_at_any_moment_keeps_the_database_intact(tmp_path: Path) -> None:
    """A writer saving ticks as fast as it can, killed at random moments, ten times."""
    path = tmp_path / "s.sqlite"
    rng = np.random.default_rng(1)
    for _ in range(10):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stdout.readline() == "writing\n"
        time.sleep(float(rng.uniform(0.0, 0.3)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        db = sqlite3.connect(path)
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        ticks = [r[0] for r in db.execute("SELECT tick FROM sample ORDER BY tick")]
        db.close()
        # consecutive ticks, none half-written: each tick is all or nothing, pruned at 50
        assert ticks and np.all(np.diff(ticks) == 1.0) and len(ticks) <= 50


@pytest.mark.timeout(120)
def test_sigkill_restart_carries_the_window_on(
    tmp_path: Path, three_ins: list[PtyPair], pty_pair: PtyPair, service
) -> None:
    reader = Reader(pty_pair.master)
    state = tmp_path / "state.sqlite"
    config = service_config(
        tmp_path, [p.path for p in three_ins], pty_pair.path, window=10.0, state=str(state)
    )
    with Feeder(list(three_ins)):
        first = service(config)
        # the window is full: 10 s at 0.5 s, 20 samples for every INS
        wait_for(
            lambda: all(int(r["n"]) >= 20 for r in tnva(reader)[-3:]) and len(tnva(reader)) >= 3, 40, "n = 20"
        )
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait()
        before = tnva(reader)
        last_n = {int(r["ins"]): int(r["n"]) for r in before[-3:]}
        db = sqlite3.connect(state)
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        stored = db.execute("SELECT count(*) FROM sample").fetchone()[0]
        db.close()
        assert stored >= 20  # the window (and the kurtosis horizon beyond it) is on disk
        mark = len(reader.chunks)
        second = service(config, log="stderr2.log")
        wait_for(lambda: len(tnva(reader, mark)) >= 3, 30, "the first tick after the restart")
        first_rows = tnva(reader, mark)[:3]
        print(
            f"\nbefore SIGKILL n = {last_n}; first tick after restart:"
            f" {[(r['ins'], r['n'], r['status']) for r in first_rows]}"
        )
        for row in first_rows:
            # restored 20 minus what expired during the restart, plus this tick: carries on
            assert row["status"] == "A", (row, second.stderr())
            assert int(row["n"]) >= 5, row
            assert int(row["n"]) >= last_n[int(row["ins"])] - 8, (row, last_n)
        assert "samples restored from" in second.stderr()
        assert second.stop() == 0
    db = sqlite3.connect(state)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    db.close()
