"""The state store: the samples of the window (and of the kurtosis horizon) and the a priori
RMSE, in SQLite (WAL), so that after a restart or a power cut the estimates carry on.

What is stored is the sampler's output, not the estimator's sums: each tick's ``Sample``
(tick time, every INS's interpolated lat/lon/heading).  On start the stored samples are fed
back through ``Estimator.update`` in tick order, which rebuilds the windows *and* the
kurtosis history exactly (the estimator is pure), and survives a change of the estimator's
settings between runs (new k, new window: the samples are recomputed under the new ones).

Durability (WAL, ``synchronous=NORMAL``): one transaction per tick.  A killed process
(SIGKILL, OOM, crash) loses nothing that was committed: the WAL is in the OS's page cache.
A power cut may lose the ticks committed since the WAL was last synced to disk (SQLite
syncs it at each checkpoint, every ~1000 pages, i.e. some hundred ticks), never the
database's consistency.  ``FULL`` would sync every tick; the last minutes of a 24 h window
are not worth an fsync per tick on an SD card.

The alerts' states (raised, acknowledged, rectified-unacknowledged) are stored with each tick
and at each acknowledgement, and restored with the window: an alert raised and acknowledged
before a restart is not raised again after it, and one awaiting an acknowledgement still
awaits it.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sqlite3
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trinav.core.records import InsFix, Sample
from trinav.errors import StateError

if TYPE_CHECKING:
    from trinav.config import Config
    from trinav.core.pipeline import Pipeline

log = logging.getLogger("trinav.service.state")

SCHEMA_VERSION = 1  # PRAGMA user_version; bump with a migration in _migrate
DEFAULT_DIR = "/var/lib/trinav"
DB_NAME = "trinav.sqlite"
STATUS_NAME = "trinav.status.json"
BUSY_TIMEOUT = 0.25  # s SQLite waits for another process's lock before the tick gives up

_SCHEMA = """
-- meta: 'ins' (the INS names, JSON), 'alerts' (every alert's state, Alerts.snapshot() as JSON)
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
-- one row per tick: fixes is a JSON list, one [lat, lon, heading] (nulls allowed) per INS in
-- the order of meta 'ins' (the INS names), and floats round-trip exactly through JSON
CREATE TABLE IF NOT EXISTS sample (tick REAL PRIMARY KEY, fixes TEXT NOT NULL) WITHOUT ROWID;
-- keyed by INS name: reordering [[ins]] in the config keeps each INS's a priori RMSE
CREATE TABLE IF NOT EXISTS apriori (ins TEXT PRIMARY KEY, lat REAL, lon REAL, hdg REAL);
"""


class UnusableState(StateError):
    """The file is not an SQLite database (or a corrupt one): moved aside, not fatal."""


def default_state_dir(environ: dict[str, str] | None = None) -> Path:
    """``$STATE_DIRECTORY`` (systemd's StateDirectory=; the first if several), else /var/lib/trinav."""
    env = os.environ if environ is None else environ
    state_dir = env.get("STATE_DIRECTORY", "").split(":")[0]
    return Path(state_dir) if state_dir else Path(DEFAULT_DIR)


def state_path(config: Config, environ: dict[str, str] | None = None) -> Path | None:
    """Where the state database is: ``[state] path``, the default, or None ("" disables)."""
    configured = config.state.path
    if configured == "":
        return None
    if configured is None:
        return default_state_dir(environ) / DB_NAME
    return Path(configured)


def status_path(config: Config, environ: dict[str, str] | None = None) -> Path:
    """The daemon's status file: beside the database, or in the default state directory."""
    db = state_path(config, environ)
    if db is None:
        return default_state_dir(environ) / STATUS_NAME
    return db.with_name(STATUS_NAME) if db.name == DB_NAME else db.with_suffix(".status.json")


def writable_dir(directory: Path) -> bool:
    return directory.is_dir() and os.access(directory, os.W_OK | os.X_OK)


def _fix_row(fix: InsFix) -> list[float | None]:
    return [fix.lat, fix.lon, fix.heading]


def _finite_or_none(value: Any) -> float | None:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


class StateStore:
    """One SQLite database, owned by the daemon's loop thread (sqlite3 objects are per thread)."""

    def __init__(self, path: Path, names: Sequence[str], keep: float) -> None:
        """Open (or create) the database; StateError if it cannot be used."""
        self.path = path
        self.names = list(names)
        self.keep = keep  # s of samples kept: window + kurtosis_horizon (see keep_seconds)
        self.ticks_written = 0
        self.write_seconds = 0.0  # total time spent in save(), for the status and the docs
        try:
            _create_private(path)
            self._db = sqlite3.connect(
                str(path), isolation_level=None, check_same_thread=False, timeout=BUSY_TIMEOUT
            )
        except (OSError, sqlite3.Error) as err:
            raise StateError(f"{path}: cannot open the state database: {err}") from err
        try:
            self._setup()
        except sqlite3.OperationalError as err:  # locked, read-only, I/O: the file may be fine
            self._db.close()
            raise StateError(f"{path}: cannot use the state database: {err}") from err
        except sqlite3.DatabaseError as err:  # "file is not a database", "disk image is malformed"
            self._db.close()
            raise UnusableState(f"{path}: not a usable state database: {err}") from err
        except StateError:
            self._db.close()
            raise

    @classmethod
    def read_only(cls, path: Path, names: Sequence[str], keep: float) -> StateStore:
        """For ``trinav status``: no schema set-up, no journal-mode switch, no writes."""
        store = cls.__new__(cls)
        store.path, store.names, store.keep = path, list(names), keep
        store.ticks_written, store.write_seconds = 0, 0.0
        store._db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, check_same_thread=False)
        return store

    def _setup(self) -> None:
        db = self._db
        version = db.execute("PRAGMA user_version").fetchone()[0]
        if version > SCHEMA_VERSION:
            raise StateError(
                f"{self.path}: state database has schema version {version}, written by a newer trinav"
                f" (this one reads version {SCHEMA_VERSION}); upgrade trinav, or move the file away"
                " to start with an empty state"
            )
        # junk anywhere in the file (not only a bad header) shows here, not at the first query
        # of the running daemon; the cost is one read of the file at start
        check = [row[0] for row in db.execute("PRAGMA quick_check(5)")]
        if check != ["ok"]:
            raise sqlite3.DatabaseError("; ".join(map(str, check)))
        mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            log.warning("%s: journal mode is %s, not WAL", self.path, mode)
        db.execute("PRAGMA synchronous=NORMAL")
        db.execute("BEGIN IMMEDIATE")
        for statement in filter(None, (s.strip() for s in _SCHEMA.split(";"))):
            db.execute(statement)  # one by one: executescript would commit the transaction
        if version < SCHEMA_VERSION:
            db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        db.execute("COMMIT")
        for suffix in ("-wal", "-shm"):  # SQLite gives them the database's mode; older ones may be wider
            _make_private(Path(str(self.path) + suffix))

    # --- restore --------------------------------------------------------------------------
    def stored_names(self) -> list[str] | None:
        row = self._db.execute("SELECT value FROM meta WHERE key = 'ins'").fetchone()
        return list(json.loads(row[0])) if row else None

    def samples(self, since: float, until: float) -> list[Sample]:
        """The stored samples with tick in (since, until], in the current INS order."""
        stored = self.stored_names() or self.names
        where = {name: i for i, name in enumerate(stored)}
        out = []
        for tick, fixes_json in self._db.execute(
            "SELECT tick, fixes FROM sample WHERE tick > ? AND tick <= ? ORDER BY tick", (since, until)
        ):
            try:
                rows = json.loads(fixes_json)
            except ValueError:
                log.warning("%s: unreadable sample at %s skipped", self.path, tick)
                continue
            fixes = []
            for name in self.names:  # INS added since: missing; removed: dropped
                i = where.get(name)
                row = rows[i] if i is not None and i < len(rows) and isinstance(rows[i], list) else None
                if row is None or len(row) != 3:
                    fixes.append(InsFix(None, None, None))
                else:
                    fixes.append(InsFix(*(_finite_or_none(v) for v in row)))
            out.append(Sample(float(tick), tuple(fixes)))
        return out

    def apriori(self) -> dict[str, tuple[float | None, float | None, float | None]]:
        return {
            name: (_finite_or_none(a), _finite_or_none(b), _finite_or_none(c))
            for name, a, b, c in self._db.execute("SELECT ins, lat, lon, hdg FROM apriori")
        }

    def alerts(self) -> dict[str, Any] | None:
        """The alerts' states stored with the last tick or acknowledgement (None: none stored,
        or unreadable)."""
        row = self._db.execute("SELECT value FROM meta WHERE key = 'alerts'").fetchone()
        if row is None:
            return None
        try:
            saved = json.loads(row[0])
        except ValueError:
            log.warning("%s: unreadable alert states ignored", self.path)
            return None
        return saved if isinstance(saved, dict) else None

    def save_alerts(self, alerts: dict[str, Any]) -> None:
        """Store the alerts' states alone (an acknowledgement between ticks)."""
        self._db.execute(
            "INSERT OR REPLACE INTO meta (key, value) VALUES ('alerts', ?)", (json.dumps(alerts),)
        )

    def last_tick(self) -> float | None:
        row = self._db.execute("SELECT max(tick) FROM sample").fetchone()
        return None if row is None or row[0] is None else float(row[0])

    def count(self) -> int:
        return int(self._db.execute("SELECT count(*) FROM sample").fetchone()[0])

    def restore(self, pipeline: Pipeline, now: float) -> int:
        """Feed the stored samples of (now − keep, now] back through the estimator (and the
        integrity marks), and take the stored a priori RMSE (the larger of it and the
        config's).  Returns the number of samples fed.

        Samples after ``now`` (a clock that was wrong before the restart) are not fed: they
        would hold the tick schedule in the future; they are pruned by the next ticks' time.

        The alerts' states come back too when the INS are the same (names and order: an
        alert's identifier is the INS's place)."""
        samples = self.samples(now - self.keep, now)
        for sample in samples:
            # the estimator and the integrity marks are pure: replaying rebuilds both (an INS
            # isolated as faulty before the restart is still invalid after it)
            pipeline.assess(sample)
        stored = self.apriori()
        for j, name in enumerate(self.names):
            prior = stored.get(name)
            if prior is None:
                continue
            current = pipeline.apriori[j]
            for c in range(3):
                stored_c, current_c = prior[c], current[c]
                if stored_c is not None and (current_c is None or stored_c > current_c):
                    current[c] = stored_c
        saved_alerts = self.alerts()
        if saved_alerts is not None and self.stored_names() == self.names:
            try:
                pipeline.alerts.restore(saved_alerts)
            except (KeyError, TypeError, ValueError) as err:
                log.warning("%s: alert states not restored (%s)", self.path, err)
        if self.stored_names() != self.names:
            self._rewrite(samples)
        return len(samples)

    def _rewrite(self, samples: Sequence[Sample]) -> None:
        """The INS changed (names, order): store what was kept in the new order."""
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            db.execute("DELETE FROM sample")
            db.executemany(
                "INSERT INTO sample (tick, fixes) VALUES (?, ?)",
                [(s.tick, json.dumps([_fix_row(f) for f in s.fixes])) for s in samples],
            )
            db.execute(
                "INSERT OR REPLACE INTO meta (key, value) VALUES ('ins', ?)", (json.dumps(self.names),)
            )
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    # --- one tick -------------------------------------------------------------------------
    def save(self, sample: Sample, apriori: Sequence[Sequence[float | None]]) -> None:
        """Persist one tick in one transaction, and prune what no window needs any more."""
        self.save_many([sample], apriori)

    def save_many(
        self,
        samples: Sequence[Sample],
        apriori: Sequence[Sequence[float | None]],
        alerts: dict[str, Any] | None = None,
    ) -> None:
        """Persist ticks (the one just made, or those a failing database missed) in one
        transaction, with the a priori RMSE and the alerts' states (when given), and prune
        what no window needs any more."""
        if not samples:
            return
        started = time.perf_counter()
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            db.executemany(
                "INSERT OR REPLACE INTO sample (tick, fixes) VALUES (?, ?)",
                [(s.tick, json.dumps([_fix_row(f) for f in s.fixes])) for s in samples],
            )
            db.executemany(
                "INSERT OR REPLACE INTO apriori (ins, lat, lon, hdg) VALUES (?, ?, ?, ?)",
                [(name, *prior) for name, prior in zip(self.names, apriori, strict=True)],
            )
            if self.ticks_written == 0:
                db.execute(
                    "INSERT OR REPLACE INTO meta (key, value) VALUES ('ins', ?)", (json.dumps(self.names),)
                )
            if alerts is not None:
                self.save_alerts(alerts)
            db.execute("DELETE FROM sample WHERE tick <= ?", (samples[-1].tick - self.keep,))
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        self.ticks_written += len(samples)
        self.write_seconds += time.perf_counter() - started

    def integrity(self) -> str:
        return str(self._db.execute("PRAGMA integrity_check").fetchone()[0])

    def close(self) -> None:
        """Safe to call twice."""
        db, self._db = self._db, None  # type: ignore[assignment]  # None marks it closed
        if db is not None:
            try:
                db.close()
            except sqlite3.Error as err:
                log.debug("%s: close failed: %s", self.path, err)


def keep_seconds(config: Config) -> float:
    """How far back samples are kept: the kurtosis bound E_h at t is the largest E over
    (t − horizon, t], and each of those E is computed over its own window, so replaying the
    samples of (t − horizon − window, t] rebuilds E_h as well as the window.  (Keeping only
    max(window, horizon) would make the first E_h after a restart smaller than it was.)"""
    return config.sampling.window + config.estimator.kurtosis_horizon


def _create_private(path: Path) -> None:
    """Create the database file 0600 whatever the umask (SQLite gives its -wal and -shm the
    database's mode), or narrow an existing one: it holds the ship's track."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        if os.fstat(fd).st_mode & 0o077:
            os.fchmod(fd, 0o600)
    finally:
        os.close(fd)


def _make_private(path: Path) -> None:
    try:
        if path.stat().st_mode & 0o077:
            path.chmod(0o600)
    except FileNotFoundError:
        pass
    except OSError as err:
        log.warning("%s: cannot make it private (%s)", path, err)


def move_aside(path: Path) -> Path:
    """Rename an unusable database (and its -wal and -shm) for inspection; the new name."""
    aside = path.with_name(f"{path.name}.unusable-{time.strftime('%Y%m%dT%H%M%S')}")
    for suffix in ("", "-wal", "-shm"):
        src = Path(str(path) + suffix)
        if src.exists():
            src.rename(Path(str(aside) + suffix))
    return aside


def open_state(config: Config, environ: dict[str, str] | None = None) -> StateStore | None:
    """The state store, once: None when disabled or its directory cannot be written (one
    warning); a corrupt file is moved aside and an empty store made.

    Raises StateError when the database cannot be used now (locked, a directory at the path,
    a newer schema): ``StateKeeper`` retries those."""
    path = state_path(config, environ)
    if path is None:
        log.info('state persistence disabled ([state] path = "")')
        return None
    if not writable_dir(path.parent):
        log.warning(
            "%s is not a writable directory: running without persistence (the window starts empty"
            " at each start) and without a status file for `trinav status`; set [state] path",
            path.parent,
        )
        return None
    return _open_or_replace(path, [entry.name for entry in config.ins], keep_seconds(config))


def _open_or_replace(path: Path, names: Sequence[str], keep: float) -> StateStore:
    try:
        return StateStore(path, names, keep)
    except UnusableState as err:
        # not a database, or junk in it (a broken disk, a file not ours): keep it for
        # inspection and start afresh rather than leave the ship without indices
        aside = move_aside(path)
        log.error("%s; moved to %s, starting with an empty state", err, aside)
        return StateStore(path, names, keep)


RETRY_BASE = 1.0  # s: a state database that cannot be used is tried again after
RETRY_MAX = 300.0  # min(RETRY_BASE · 1.8^tries, RETRY_MAX)
BACKLOG_MAX = 10_000  # ticks kept in memory while the database cannot be written


class StateKeeper:
    """The daemon's persistence: the one owner of its state store.

    Whatever the database does at run time, the service goes on: a corrupt file is moved
    aside and an empty one made; a database that cannot be used now (locked by another
    process, a directory at its path, a directory that cannot be written or is missing, a
    newer schema, a full or failing disk) is closed and tried again with backoff while the
    daemon runs without persistence.  The ticks of that time wait in memory (at most
    BACKLOG_MAX) and are written with the next tick that can be.  First failure at WARNING
    (ERROR for a newer schema), the retries at DEBUG."""

    def __init__(self, config: Config, environ: dict[str, str] | None = None) -> None:
        self.path = state_path(config, environ)
        self.names = [entry.name for entry in config.ins]
        self.keep = keep_seconds(config)
        self.store: StateStore | None = None
        self.problem: str | None = None  # why there is no store now (None: there is one, or disabled)
        self.failures = 0  # ticks that could not be written when they were made
        self.backlog: deque[Sample] = deque(maxlen=BACKLOG_MAX)
        self._tries = 0
        self._retry_at: float | None = None
        if self.path is None:
            log.info('state persistence disabled ([state] path = "")')

    @property
    def enabled(self) -> bool:
        return self.path is not None

    def open(self) -> bool:
        """Try to open the store now; True if it is open."""
        if self.path is None or self.store is not None:
            return self.store is not None
        try:
            if not writable_dir(self.path.parent):
                raise StateError(f"{self.path.parent} is not a writable directory")
            self.store = _open_or_replace(self.path, self.names, self.keep)
        except (StateError, OSError, sqlite3.Error) as err:
            self._failed(str(err))
            return False
        if self._tries:
            log.warning("state: %s usable again after %d tries; persisting", self.path, self._tries)
        self.problem, self._tries, self._retry_at = None, 0, None
        return True

    def due(self, monotonic: float) -> bool:
        """Whether a retry is due (the loop calls ``open`` then)."""
        return self.store is None and self._retry_at is not None and monotonic >= self._retry_at

    @property
    def retry_at(self) -> float | None:
        """The monotonic time the next retry is due (None: none waits): the loop wakes for it."""
        return self._retry_at if self.store is None else None

    def _failed(self, problem: str) -> None:
        delay = min(RETRY_BASE * 1.8**self._tries, RETRY_MAX)
        level = logging.DEBUG
        if self._tries == 0:
            level = logging.ERROR if "newer trinav" in problem else logging.WARNING
        log.log(level, "state: %s; running without persistence, trying again in %.0f s", problem, delay)
        self.problem = problem
        self._tries += 1
        self._retry_at = time.monotonic() + delay

    def save(
        self,
        sample: Sample,
        apriori: Sequence[Sequence[float | None]],
        alerts: dict[str, Any] | None = None,
    ) -> None:
        """Persist a tick (with what waited) and the alerts' states, or keep the tick for
        later; never raises."""
        if self.path is None:
            return
        self.backlog.append(sample)
        if self.store is None:
            self.failures += 1
            return
        try:
            self.store.save_many(list(self.backlog), apriori, alerts)
        except sqlite3.OperationalError as err:  # locked, read-only, full, I/O: the file may be fine
            self.failures += 1
            self.close()
            self._failed(f"{self.path}: cannot persist the tick ({err})")
            return
        except sqlite3.DatabaseError as err:  # corrupt while running
            self.failures += 1
            self.close()
            aside = move_aside(self.path)
            log.error(
                "state: %s became unusable (%s); moved to %s, starting an empty one", self.path, err, aside
            )
            if self.open():
                self.save(self.backlog.pop(), apriori, alerts)
            return
        self.backlog.clear()

    def save_alerts(self, alerts: dict[str, Any]) -> None:
        """Persist the alerts' states now (an acknowledgement between ticks); never raises.
        Without a usable store they go with the next tick that can be written."""
        if self.store is None:
            return
        try:
            self.store.save_alerts(alerts)
        except sqlite3.Error as err:  # the next tick's save meets the same problem and handles it
            log.debug("state: alert states not persisted now (%s)", err)

    def close(self) -> None:
        """Safe to call twice."""
        if self.store is not None:
            store, self.store = self.store, None
            store.close()
