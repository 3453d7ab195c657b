"""``trinav status``: what the running daemon says, or else what its state database holds.

The daemon rewrites a small JSON file (``trinav.status.json``, beside the state database)
atomically at every tick: write a temporary file, then ``os.replace``.  A file rather than
a socket: nothing listens, so nothing new is exposed and the loop never waits for a
client; it works under the unit's sandbox (the state directory is the one writable place);
it stays readable when the daemon hangs or is gone (its age and pid tell which), and other
tools read it with ``jq``.  The cost is one small write per tick, without fsync (a status
lost in a power cut is stale anyway).

Without a status file (the daemon never ran here with a writable state directory, or
``[state] path`` moved), the state database answers: the samples stored, the last tick,
the a priori RMSE, and with ``--config`` the indices recomputed at the last stored tick.

The daemon writes the file first when it starts (``"phase": "starting"`` and the time of
its first tick), then at every tick, and last when it stops (``"stopped"``).  It lists every
alert that is not normal with its state (active-unacknowledged, active-acknowledged,
rectified-unacknowledged); without a daemon the state database's copy of them is shown.  ``trinav
demo`` writes its own (``demo_status_path``), which ``trinav status`` reads when there is no
daemon's status file to read.

Exit status: 0 the daemon is running (or starting) and its status is fresh; 1 it is not
running or its status is stale (what is printed is the last known state); 2 nothing to read.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import sqlite3
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trinav.core.alerts import NORMAL, Alerts
from trinav.core.records import CHANNELS
from trinav.service.state import DB_NAME, STATUS_NAME, default_state_dir, keep_seconds

if TYPE_CHECKING:
    from collections.abc import Callable

    from trinav.core.records import ChannelIndices, InsIndices

FORMAT = 1
_warned: set[str] = set()


def json_number(value: Any) -> float | None:
    """JSON has no NaN: non-finite numbers are null."""
    if value is None or isinstance(value, bool):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def channel_values(ix: InsIndices, attr: str) -> dict[str, float | None]:
    chans: tuple[ChannelIndices, ...] = (ix.lat, ix.lon, ix.hdg)
    return {c: json_number(getattr(ch, attr)) for c, ch in zip(CHANNELS, chans, strict=True)}


# --- the daemon's side (the daemon builds its snapshot: trinav.service.Daemon.snapshot) ---------
def alert_rows(alerts: Alerts) -> list[dict[str, Any]]:
    """Every alert that is not normal, with its state (as in ALR/ALF)."""
    return [
        {
            "id": kind.alr_id,
            "alf_id": kind.alf_id,
            "instance": kind.instance,
            "priority": kind.priority,
            "text": kind.text,
            "state": alerts.state(kind),
            "since": json_number(state.changed),  # data time of the condition's last change
        }
        for kind, state in sorted(alerts.states.items(), key=lambda ks: ks[0].alr_id)
        if alerts.state(kind) != NORMAL
    ]


def write_status(path: Path | None, snapshot: Callable[[], dict[str, Any]]) -> bool:
    """Rewrite the status file at ``path`` atomically with what ``snapshot`` gives; False (and
    one warning) if it cannot be built or written."""
    if path is None:
        return False
    try:
        data = json.dumps(snapshot(), separators=(",", ":"))
    except Exception:  # a bug here must not stop the navigation data: said once, loudly
        if "snapshot" not in _warned:
            _warned.add("snapshot")
            logging.getLogger("trinav.service.status").exception(
                "cannot build the status; the status file is not updated"
            )
        return False
    try:
        fd, tmp = tempfile.mkstemp(prefix=".status-", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(data)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    except OSError as err:
        if str(path) not in _warned:
            _warned.add(str(path))
            logging.getLogger("trinav.service.status").warning(
                "cannot write the status file %s (%s): `trinav status` will read the state database",
                path,
                err,
            )
        return False
    return True


# --- the command -----------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", "-c", help="the daemon's config (finds its state; recomputes indices)")
    parser.add_argument(
        "--state", help=f"the state database (default $STATE_DIRECTORY or /var/lib/trinav/{DB_NAME})"
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output")


def _pid_alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process (the service's dynamic user)
    return True


def read_status_file(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == FORMAT else None


def from_database(db_path: Path, config_path: str | None) -> dict[str, Any] | None:
    """The status as the state database alone can tell it (the daemon not running)."""
    if not db_path.exists():
        return None
    try:
        db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    except sqlite3.Error:
        return None
    try:
        names_row = db.execute("SELECT value FROM meta WHERE key = 'ins'").fetchone()
        names = json.loads(names_row[0]) if names_row else []
        count, last_tick = db.execute("SELECT count(*), max(tick) FROM sample").fetchone()
        apriori = {row[0]: row[1:] for row in db.execute("SELECT ins, lat, lon, hdg FROM apriori")}
        alerts_row = db.execute("SELECT value FROM meta WHERE key = 'alerts'").fetchone()
        alerts = _stored_alerts(json.loads(alerts_row[0])) if alerts_row else []
    except (sqlite3.Error, ValueError, KeyError, TypeError) as err:
        return {"error": f"{db_path}: {err}"}
    finally:
        db.close()
    indices: list[InsIndices] | None = None
    if config_path:
        indices, names = _recompute(db_path, config_path) or (None, names)
    ins = []
    for j, name in enumerate(names):
        ix = indices[j] if indices is not None else None
        prior = apriori.get(name, (None, None, None))
        ins.append(
            {
                "index": j + 1,
                "name": name,
                "port": None,
                "connected": None,
                "last_reading_age_s": None,
                "valid": ix.valid if ix is not None else None,
                "n": ix.n if ix is not None else None,
                "rmse": channel_values(ix, "rmse") if ix is not None else None,
                "kurtosis": channel_values(ix, "kurtosis") if ix is not None else None,
                "limiting_error": channel_values(ix, "limiting_error") if ix is not None else None,
                "correlation": json_number(ix.correlation) if ix is not None else None,
                "apriori": dict(zip(CHANNELS, (json_number(v) for v in prior), strict=True)),
                "rejects": {},
            }
        )
    return {
        "format": FORMAT,
        "source": "database",
        "config": config_path,
        "last_tick": last_tick,
        "state": {"path": str(db_path), "samples": count},
        "ins": ins,
        "rejects": None,  # counted by the running daemon only
        "outputs": [],
        "alerts": alerts,  # as stored with the last tick or acknowledgement
    }


def _stored_alerts(saved: dict[str, Any]) -> list[dict[str, Any]]:
    """``alert_rows`` from the state database's copy of ``Alerts.snapshot()``."""
    rows = []
    for entry in saved.get("alerts", []):
        kind = entry["kind"]
        if entry["state"] == NORMAL:
            continue
        rows.append(
            {
                "id": kind["alr_id"],
                "alf_id": kind["alf_id"],
                "instance": kind["instance"],
                "priority": kind["priority"],
                "text": kind["text"],
                "state": entry["state"],
                "since": json_number(entry["changed"]),
            }
        )
    return sorted(rows, key=lambda row: int(row["id"]))


def _recompute(db_path: Path, config_path: str) -> tuple[list[InsIndices], list[str]] | None:
    """The indices at the last stored tick, from the stored samples under the config."""
    from trinav.config import load
    from trinav.core.estimator import Estimator
    from trinav.service.state import StateStore

    config = load(config_path)
    names = [e.name for e in config.ins]
    keep = keep_seconds(config)
    try:
        store = StateStore.read_only(db_path, names, keep)
        try:
            samples = store.samples(-math.inf, math.inf)
        finally:
            store.close()
    except sqlite3.Error:
        return None
    estimator = Estimator(len(names), config.estimator, config.sampling)
    last: list[InsIndices] = []
    for sample in samples[-_needed(config) :] if samples else []:
        last = estimator.update(sample)
    return (last, names) if last else None


def _needed(config: Any) -> int:
    keep = keep_seconds(config)
    return int(keep / config.sampling.interval) + 2


def gather(args: argparse.Namespace) -> tuple[dict[str, Any] | None, bool, str]:
    """(status, running, where it came from)."""
    if args.state:
        db = Path(args.state)
        status_file = db.with_name(STATUS_NAME) if db.name == DB_NAME else db.with_suffix(".status.json")
    elif args.config:
        from trinav.config import load
        from trinav.service.state import state_path, status_path

        config = load(args.config)
        status_file = status_path(config)
        db = state_path(config) or default_state_dir() / DB_NAME
    else:
        db = default_state_dir() / DB_NAME
        status_file = db.with_name(STATUS_NAME)
    data = read_status_file(status_file)
    if data is None and not (args.state or args.config):
        demo = read_status_file(demo_status_path())
        if demo is not None and _pid_alive(demo.get("pid")):
            data, status_file = demo, demo_status_path()
    if data is not None:
        written = float(data.get("written") or 0.0)
        age = time.time() - written
        # every tick rewrites it; before the first, nothing does until that tick
        wait = (
            max(0.0, float(data.get("first_tick") or 0.0) - written)
            if data.get("phase") == "starting"
            else 0.0
        )
        fresh = age < max(3.0 * float(data.get("interval") or 1.0), 10.0) + wait
        running = _pid_alive(data.get("pid")) and fresh and data.get("phase") != "stopped"
        data["age_s"] = age
        data["running"] = running
        data["source"] = "daemon"
        return data, running, str(status_file)
    data = from_database(db, args.config)
    if data is not None:
        data["running"] = False
    return data, False, str(db)


def _fmt(value: Any, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _clock(t: Any) -> str:
    if t is None:
        return "none"
    cs = round(float(t) * 100)
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(cs // 100)) + f".{cs % 100:02d}Z"


def render(data: dict[str, Any], where: str) -> str:
    lines = []
    if data.get("error"):
        return f"trinav status: {data['error']}"
    if data.get("source") == "daemon":
        starting = data.get("phase") == "starting"
        if data.get("running"):
            running = "started, no tick yet" if starting else "running"
        else:
            running = "NOT RUNNING (last known state)"
        lines.append(
            f"trinav {running}, pid {data.get('pid')}; status written {data['age_s']:.1f} s ago ({where})"
        )
        if starting and data.get("running"):
            lines.append(f"started, first tick at {_clock(data.get('first_tick'))}")
    else:
        lines.append(f"trinav is not running here; from the state database {where}")
    lines.append(f"config {data.get('config') or '-'}; last tick {_clock(data.get('last_tick'))}")
    state = data.get("state") or {}
    if data.get("source") == "daemon":
        restored, written = state.get("restored_samples", 0), state.get("ticks_written", 0)
        lines.append(
            f"state {state.get('path') or 'not persisted'}: {restored} samples restored at"
            f" start, {written} ticks written"
            + (f" ({state['mean_write_ms']:.2f} ms each)" if state.get("mean_write_ms") is not None else "")
            + (f", {state['failures']} FAILED" if state.get("failures") else "")
        )
        if state.get("problem"):
            lines.append(f"state not persisted now: {state['problem']} (tried again with backoff)")
    else:
        lines.append(f"{state.get('samples', 0)} samples stored")
    p = data.get("probability")
    head = (
        f"{'#':>1} {'name':<10} {'link':<5} {'age s':>6} {'st':<2} {'n':>5}"
        f"  {'m_lat':>7} {'m_lon':>7} {'m_hdg':>6}"
        f"  {'E_lat':>6} {'E_lon':>6} {'E_hdg':>6}"
        f"  {'L_lat':>7} {'L_lon':>7} {'L_hdg':>6}  {'r':>6}"
        f"  {'apriori lat/lon/hdg':<22}"
    )
    lines.append("")
    lines.append(head + (f"   (L at P = {p:g})" if p else ""))
    for row in data.get("ins", []):
        m, e, lim = row.get("rmse") or {}, row.get("kurtosis") or {}, row.get("limiting_error") or {}
        a = row.get("apriori") or {}
        link = {True: "up", False: "DOWN", None: "-"}[row.get("connected")]
        status = row.get("status") or {True: "A", False: "V", None: "-"}[row.get("valid")]
        age = row.get("last_reading_age_s")
        if age is not None and data.get("source") == "daemon":
            age += data.get("age_s", 0.0)
        lines.append(
            f"{row['index']:>1} {row['name']:<10} {link:<5} {_fmt(age, 1):>6} {status:<2}"
            f" {row.get('n') or 0:>5}"
            f"  {_fmt(m.get('lat'), 2):>7} {_fmt(m.get('lon'), 2):>7} {_fmt(m.get('hdg'), 3):>6}"
            f"  {_fmt(e.get('lat'), 2):>6} {_fmt(e.get('lon'), 2):>6} {_fmt(e.get('hdg'), 2):>6}"
            f"  {_fmt(lim.get('lat'), 2):>7} {_fmt(lim.get('lon'), 2):>7} {_fmt(lim.get('hdg'), 3):>6}"
            f"  {_fmt(row.get('correlation'), 3):>6}"
            f"  {_fmt(a.get('lat'), 2)}/{_fmt(a.get('lon'), 2)}/{_fmt(a.get('hdg'), 3)}"
        )
    rejects = data.get("rejects")
    lines.append("")
    if rejects is None:
        lines.append("rejected lines: counted by the running daemon only")
    else:
        shown = {k: v for k, v in rejects.items() if v}
        text = ", ".join(f"{k} {v}" for k, v in sorted(shown.items(), key=lambda kv: -kv[1])) or "none"
        lines.append(f"rejected lines: {text}")
        for row in data.get("ins", []):
            r = {k: v for k, v in (row.get("rejects") or {}).items() if v}
            if r:
                lines.append(f"  {row['name']}: " + ", ".join(f"{k} {v}" for k, v in sorted(r.items())))
    for out in data.get("outputs", []):
        reasons = {k: v for k, v in (out.get("dropped_by_reason") or {}).items() if v}
        why = f" ({', '.join(f'{k} {v}' for k, v in sorted(reasons.items()))})" if reasons else ""
        lines.append(f"output {out['name']}: {out['sent']} sent, {out['dropped']} dropped{why}")
    dropped_readings = (data.get("input") or {}).get("dropped") or {}
    if dropped_readings:
        text = ", ".join(f"{k} {v}" for k, v in dropped_readings.items())
        lines.append(f"readings dropped, the loop behind the inputs: {text}")
    if data.get("skipped_ticks"):
        lines.append(f"ticks skipped after clock jumps: {data['skipped_ticks']}")
    if "alerts" in data:
        alerts = data["alerts"] or []
        lines.append(f"alerts: {len(alerts) or 'none'}" + (" not normal" if alerts else ""))
        for a in alerts:
            lines.append(
                f"  {a['id']:03d} {a['priority']} {a['state']:<24}"
                f" since {_clock(a.get('since'))}  {a['text']}"
            )
    return "\n".join(lines)


def demo_status_path() -> Path:
    """Where ``trinav demo`` writes its status file: the user's runtime directory, never a
    real installation's state directory."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime):
        return Path(runtime) / "trinav-demo.status.json"
    return Path(tempfile.gettempdir()) / f"trinav-demo-{os.getuid()}.status.json"


def main(args: argparse.Namespace) -> int:
    data, running, where = gather(args)
    if data is None:
        print(f"trinav status: no status file and no state database at {where}", file=sys.stderr)
        return 2
    if args.json:
        data.setdefault("where", where)
        text = json.dumps(data, indent=2, sort_keys=True)
    else:
        text = render(data, where)
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        # the reader had what it wanted (`| head -1`): no traceback, and none at exit either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0 if running else 1
