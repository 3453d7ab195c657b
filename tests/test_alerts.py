"""Alerts: raised, repeated every repeat_interval while active, cleared once; ALR and ALF."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import wait_for

from trinav.config import AlertsConfig
from trinav.core import alerts as kinds
from trinav.core.alerts import Alerts
from trinav.core.sentences import ALF, ALR, MAX_SENTENCE

T0 = 1765620000.0


def alf(results: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """The ALF lines of what Alerts returned (with ALF, the ALC list goes along)."""
    return [(kind, line) for kind, line in results if line[3:6] == "ALF"]


def test_alr_raise_repeat_clear() -> None:
    a = Alerts(AlertsConfig(100.0, 30.0, "ALR"), "IN", "TNV")
    invalid2 = kinds.ins_invalid(2)
    assert a.update(T0, {invalid2: False}) == []  # never raised: nothing to clear
    raised = a.update(T0 + 1, {invalid2: True})
    assert [k for k, _ in raised] == ["ALR"]
    _, v = ALR.parse(raised[0][1])
    assert v == {
        "time": "100001.00",
        "id": 12,
        "condition": "A",
        "acknowledged": "V",
        "text": "INS 2 invalid: excluded from fused position",
    }
    assert a.update(T0 + 2, {invalid2: True}) == []  # unchanged, not yet due
    assert a.repeat(T0 + 30.5) == []
    again = a.repeat(T0 + 31)
    assert len(again) == 1 and ALR.parse(again[0][1])[1]["time"] == "100001.00"  # time of the change
    assert a.repeat(T0 + 40) == []
    cleared = a.update(T0 + 45, {invalid2: False})
    _, v = ALR.parse(cleared[0][1])
    assert v["condition"] == "V" and v["time"] == "100045.00"
    assert a.repeat(T0 + 200) == []  # a cleared alert is not repeated
    assert a.active() == []


def test_alf_fields_and_revision() -> None:
    a = Alerts(AlertsConfig(100.0, 30.0, "ALF"), "IN", "TNV")
    lim = kinds.limit_exceeded(3, 100.0)
    ((kind, line),) = alf(a.update(T0, {lim: True}))
    assert kind == "ALF"
    _, v = ALF.parse(line)
    assert v["priority"] == "W" and v["state"] == "V" and v["category"] == "B"
    assert v["manufacturer"] == "TNV" and v["id"] == 3104 and v["instance"] == 3 and v["revision"] == 1
    assert v["text"] == "INS 3 L>100 m" and len(v["text"]) <= 16
    ((_, line),) = alf(a.update(T0 + 5, {lim: False}))
    _, v = ALF.parse(line)
    assert v["state"] == "N" and v["revision"] == 2


def test_every_alert_fits_both_formats() -> None:
    every = [kinds.FEWER_THAN_THREE, kinds.FEWER_THAN_TWO]
    for j in range(1, 10):
        every += [kinds.ins_invalid(j), kinds.limit_exceeded(j, 100.0), kinds.clamped(j)]
    assert len({k.alr_id for k in every}) == len(every)  # stable, distinct identifiers
    assert len({(k.alf_id, k.instance) for k in every}) == len(every)
    for fmt in ("ALR", "ALF"):
        a = Alerts(AlertsConfig(100.0, 30.0, fmt), "IN", "TNV")
        for _, line in a.update(T0, dict.fromkeys(every, True)):
            assert len(line) <= MAX_SENTENCE
    assert kinds.FEWER_THAN_TWO.priority == "A" and kinds.FEWER_THAN_TWO.alr_id == 21


def acknowledgeable(fmt: str) -> Alerts:
    return Alerts(AlertsConfig(100.0, 30.0, fmt, ack_input="udp://127.0.0.1:10120"), "IN", "TNV")


def test_ack_through_the_four_states_in_alr() -> None:
    a = acknowledgeable("ALR")
    invalid2, fewer = kinds.ins_invalid(2), kinds.FEWER_THAN_TWO
    a.update(T0, {invalid2: True, fewer: True})
    assert a.state(invalid2) == "active-unacknowledged"
    ((kind, line),) = a.acknowledge(line_of("INACK,012"), T0 + 2)
    assert kind == "ALR" and ALR.parse(line)[1] | {"text": ""} == {
        "time": "100000.00",
        "id": 12,
        "condition": "A",
        "acknowledged": "A",
        "text": "",
    }
    assert a.state(invalid2) == "active-acknowledged"
    assert a.acknowledge(line_of("INACK,012"), T0 + 3) == []  # already acknowledged: nothing
    assert len(a.repeat(T0 + 32)) == 2  # both still active: both repeated
    ((_, line),) = a.update(T0 + 40, {invalid2: False})
    assert (ALR.parse(line)[1]["condition"], ALR.parse(line)[1]["acknowledged"]) == ("V", "A")
    assert a.state(invalid2) == "normal"
    # cleared before anyone acknowledged: rectified-unacknowledged, repeated until the ACK
    ((_, line),) = a.update(T0 + 45, {fewer: False})
    assert ALR.parse(line)[1]["condition"] == "V" and ALR.parse(line)[1]["acknowledged"] == "V"
    assert a.state(fewer) == "rectified-unacknowledged"
    ((_, again),) = a.repeat(T0 + 75)
    assert ALR.parse(again)[1]["id"] == 21
    ((_, line),) = a.acknowledge(line_of("ECACK,021"), T0 + 80)
    assert (ALR.parse(line)[1]["condition"], ALR.parse(line)[1]["acknowledged"]) == ("V", "A")
    assert a.state(fewer) == "normal" and a.repeat(T0 + 500) == []


def test_acn_acknowledges_alf_and_bad_lines_are_counted() -> None:
    a = acknowledgeable("ALF")
    lim = kinds.limit_exceeded(3, 100.0)
    a.update(T0, {lim: True})
    ((_, line),) = a.acknowledge(line_of("ECACN,100005.00,TNV,3104,3,A,C"), T0 + 5)
    v = ALF.parse(line)[1]
    assert v["state"] == "A" and v["revision"] == 2 and v["id"] == 3104 and v["instance"] == 3
    ((_, line),) = a.acknowledge(line_of("ECACN,100006.00,TNV,3104,3,Q,C"), T0 + 6)
    assert ALF.parse(line)[1]["state"] == "A" and ALF.parse(line)[1]["revision"] == 2  # repeated only
    a.update(T0 + 7, {lim: False})
    assert a.state(lim) == "normal"
    a.update(T0 + 8, {lim: True})
    ((_, line),) = alf(a.update(T0 + 9, {lim: False}))
    assert ALF.parse(line)[1]["state"] == "U"
    assert a.acknowledge(line_of("ECACN,100010.00,XYZ,3104,3,A,C"), T0 + 10) == []  # not our alert
    ((kind, refused),) = a.acknowledge(line_of("ECACN,100010.00,TNV,3104,3,S,C"), T0 + 10)
    assert (kind, refused) == ("ALF", line_of("INARC,100010.00,TNV,3104,3,S"))  # silence: refused
    assert a.acknowledge(line_of("ECACK,099"), T0 + 10) == []
    assert a.acknowledge("$ECACK,012*00\r\n", T0 + 10) == []
    assert a.acknowledge(line_of("ECHDT,1.0,T"), T0 + 10) == []
    assert a.rejects == {
        "unknown alert": 2,
        "unsupported ACN command S": 1,
        "bad sentence": 1,
        "not ACK or ACN": 1,
    }
    ((_, line),) = a.acknowledge(line_of("ECACN,100011.00,,3104,3,A,C"), T0 + 11)
    assert ALF.parse(line)[1]["state"] == "N"


def test_without_an_ack_input_alerts_clear_to_normal_unacknowledged() -> None:
    a = Alerts(AlertsConfig(100.0, 30.0, "ALR"), "IN", "TNV")
    fewer = kinds.FEWER_THAN_TWO
    a.update(T0, {fewer: True})
    ((_, line),) = a.update(T0 + 5, {fewer: False})
    assert (ALR.parse(line)[1]["condition"], ALR.parse(line)[1]["acknowledged"]) == ("V", "V")
    assert a.state(fewer) == "normal" and a.repeat(T0 + 100) == []


def test_snapshot_and_restore_keep_the_states_across_a_restart() -> None:
    import json

    a = acknowledgeable("ALF")
    lim, fewer = kinds.limit_exceeded(1, 100.0), kinds.FEWER_THAN_TWO
    a.update(T0, {lim: True, fewer: True})
    a.acknowledge(line_of("ECACN,100001.00,TNV,3104,1,A,C"), T0 + 1)
    saved = json.loads(json.dumps(a.snapshot()))  # plain JSON values
    assert {e["state"] for e in saved["alerts"]} == {"active-acknowledged", "active-unacknowledged"}
    b = acknowledgeable("ALF")
    b.restore(saved)
    assert b.state(lim) == "active-acknowledged" and b.state(fewer) == "active-unacknowledged"
    repeated = {ALF.parse(line)[1]["id"]: ALF.parse(line)[1] for _, line in alf(b.repeat(T0 + 2))}
    assert repeated[3104]["state"] == "A" and repeated[3104]["revision"] == 2
    assert repeated[3104]["time"] == "100000.00" and repeated[3103]["state"] == "V"
    # a new alert_limit_m renames the alert: its state follows the ALR identifier
    renamed = kinds.limit_exceeded(1, 50.0)
    ((_, line),) = alf(b.update(T0 + 3, {renamed: False}))
    assert ALF.parse(line)[1]["state"] == "N" and b.state(renamed) == "normal"


def line_of(body: str) -> str:
    from trinav.core.sentences import frame

    return frame(body)


def udp_bound(port: int) -> bool:
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with open(table) as fh:
            if any(int(row.split()[1].rsplit(":", 1)[1], 16) == port for row in fh.readlines()[1:]):
                return True
    return False


@pytest.mark.timeout(90)
def test_daemon_takes_an_ack_from_its_udp_input(tmp_path, three_ins, daemon) -> None:  # type: ignore[no-untyped-def]
    """`trinav run` with [alerts] ack_input on UDP loopback: the ECDIS's ACK turns the ALR
    from A,V into A,A at once, and its repetitions stay A,A.  INS 3 never delivers, so ALR
    020 (fewer than three INS valid) is active from the first tick to the last."""
    import signal
    import socket
    import threading

    from conftest import ins_block, write_config
    from test_run import feed

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        ack_port = int(probe.getsockname()[1])
    out = tmp_path / "alerts.nmea"
    cfg = write_config(
        tmp_path / "trinav.toml",
        '[sampling]\ninterval = 0.5\nwindow = 10\nmax_age = 0.3\nmin_samples = 5\n[state]\npath = ""\n'
        f'[alerts]\nrepeat_interval = 1\nack_input = "udp://127.0.0.1:{ack_port}"\n'
        + ins_block([p.path for p in three_ins])
        + f'[[output]]\ndriver = "file"\npath = "{out}"\nsentences = ["ALR"]\n',
    )
    proc = daemon(cfg)
    proc.wait_ready()
    wait_for(lambda: udp_bound(ack_port), 10, "the daemon's acknowledgement input")
    feeder = threading.Thread(target=feed, args=(three_ins, 12.0, 21, 2), name="feed", daemon=True)
    feeder.start()

    def alr_020() -> list[dict]:
        text = out.read_text(encoding="ascii") if out.exists() else ""
        return [v for v in (ALR.parse(x)[1] for x in text.splitlines() if "ALR" in x) if v["id"] == 20]

    raised = wait_for(alr_020, 30, "ALR 020 raised")
    assert (raised[0]["condition"], raised[0]["acknowledged"]) == ("A", "V")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ecdis:
        ecdis.sendto(line_of("ECACK,020").encode("ascii"), ("127.0.0.1", ack_port))

    def acknowledged() -> list[dict]:
        seen = alr_020()
        first = next((i for i, v in enumerate(seen) if v["acknowledged"] == "A"), None)
        return seen[first:] if first is not None and len(seen) - first >= 3 else []

    after = wait_for(acknowledged, 30, "ALR 020 acknowledged and repeated")
    assert all((v["condition"], v["acknowledged"]) == ("A", "A") for v in after)
    assert after[0]["time"] == raised[0]["time"]  # the time of the condition's change, unchanged
    feeder.join()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0, proc.stderr.read()


def test_signalk_notification_of_alr_and_alf_is_one_path() -> None:
    from trinav.core.emitter import Sentence
    from trinav.service.signalk import delta_values

    for fmt, state in (("ALR", "alarm"), ("ALF", "alarm")):
        a = acknowledgeable(fmt)
        ((kind, line),) = [r for r in a.update(T0, {kinds.FEWER_THAN_TWO: True}) if "ALC" not in r[1]]
        source, values = delta_values(Sentence(kind, line, T0))  # type: ignore[misc]
        assert source == "trinav.IN"
        assert values["notifications.trinav.021"]["state"] == state
        assert values["notifications.trinav.021"]["method"] == ["visual", "sound"]
        ((kind, line),) = [r for r in a.update(T0 + 1, {kinds.FEWER_THAN_TWO: False}) if "ALC" not in r[1]]
        _, values = delta_values(Sentence(kind, line, T0 + 1))  # type: ignore[misc]
        assert values["notifications.trinav.021"]["state"] == "normal"
    results = acknowledgeable("ALF").update(T0, {kinds.clamped(2): True})
    assert [delta_values(Sentence(k, x, T0)) for k, x in results if "ALC" in x] == [None]  # no path
    ((kind, line),) = alf(results)
    _, values = delta_values(Sentence(kind, line, T0))  # type: ignore[misc]
    assert values == {
        "notifications.trinav.042": {"state": "alert", "method": ["visual"], "message": "INS 2 RMSE clamp"}
    }


@pytest.mark.timeout(30)
def test_ack_input_reads_udp_with_or_without_61162_450_framing_and_a_serial_port(pty_pair) -> None:  # type: ignore[no-untyped-def]
    import queue
    import socket
    import threading

    from trinav.service.acknowledge import AckInput

    def lines_from(source: AckInput, send) -> list[str]:  # type: ignore[no-untyped-def]
        got: queue.SimpleQueue[str] = queue.SimpleQueue()
        stop = threading.Event()
        t = threading.Thread(target=source.run_lines, args=(got.put, stop), name="ack-test", daemon=True)
        t.start()
        try:
            # open first: pyserial flushes what a port received before it was opened
            wait_for(lambda: source.connected, 10, "the acknowledgement input open")
            send()
            return [got.get(timeout=10) for _ in range(3)]
        finally:
            stop.set()
            t.join(5)
            source.shutdown()

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = int(probe.getsockname()[1])
    ack, acn = line_of("ECACK,020"), line_of("ECACN,100011.00,TNV,3104,3,A,C")
    udp = AckInput(f"udp://127.0.0.1:{port}", 4800)

    def send_udp() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ecdis:
            ecdis.sendto(ack.encode(), ("127.0.0.1", port))
            ecdis.sendto(b"UdPbC\0\\s:EC0001,n:1*00\\" + acn.encode() + b"garbage\r\n", ("127.0.0.1", port))

    assert lines_from(udp, send_udp) == [ack.strip(), acn.strip(), "garbage"]

    serial_input = AckInput(pty_pair.path, 4800)

    def send_serial() -> None:
        pty_pair.write(ack + acn[:15])  # a line cut between two writes is joined
        pty_pair.write(acn[15:] + "noise\r\n$ECACK,0")  # the unfinished tail waits for its LF

    assert lines_from(serial_input, send_serial) == [ack.strip(), acn.strip(), "noise"]


def test_alc_lists_every_alert_not_normal_every_repeat_interval() -> None:
    from trinav.core.sentences import parse_alc

    a = acknowledgeable("ALF")
    lim, fewer = kinds.limit_exceeded(2, 100.0), kinds.FEWER_THAN_TWO

    def alc(results: list[tuple[str, str]]) -> list[dict]:
        return [parse_alc(line)[1] for kind, line in results if line[3:6] == "ALC" and kind == "ALF"]

    (empty,) = alc(a.repeat(T0))  # nothing raised yet: the list is sent, empty
    assert empty == {"sentences": 1, "sentence": 1, "sequence": 0, "entries": []}
    assert alc(a.update(T0 + 1, {lim: True, fewer: True})) == []  # not due before repeat_interval
    (listed,) = alc(a.repeat(T0 + 30))
    assert listed["sequence"] == 1 and listed["entries"] == [
        {"manufacturer": "TNV", "id": 3104, "instance": 2, "revision": 1},
        {"manufacturer": "TNV", "id": 3103, "instance": 1, "revision": 1},
    ]
    a.update(T0 + 31, {fewer: False})  # rectified-unacknowledged: still listed, revision 2
    a.acknowledge(line_of("ECACN,100032.00,TNV,3104,2,A,C"), T0 + 32)  # acknowledged: listed
    (listed,) = alc(a.repeat(T0 + 60))
    assert [(e["id"], e["revision"]) for e in listed["entries"]] == [(3104, 2), (3103, 2)]
    a.acknowledge(line_of("ECACN,100061.00,TNV,3103,1,A,C"), T0 + 61)  # now normal: not listed
    (listed,) = alc(a.repeat(T0 + 90))
    assert [e["id"] for e in listed["entries"]] == [3104]
    assert alc(Alerts(AlertsConfig(100.0, 30.0, "ALR"), "IN", "TNV").repeat(T0)) == []  # ALR: no ALC


@pytest.mark.timeout(150)
def test_an_acknowledged_alert_stays_acknowledged_across_a_restart(tmp_path, three_ins, daemon) -> None:  # type: ignore[no-untyped-def]
    """The alerts' states are persisted with the window: ALR 020 (INS 3 never delivers) raised
    and acknowledged before a restart comes back after it acknowledged (A,A) with the time of
    its raise, never raised again as A,V; `trinav status` lists it as active-acknowledged,
    from the running daemon and from the state database alone."""
    import json
    import signal
    import socket
    import subprocess
    import threading

    from conftest import ins_block, trinav_cmd, write_config
    from test_run import feed

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        ack_port = int(probe.getsockname()[1])
    state = tmp_path / "state" / "trinav.sqlite"
    state.parent.mkdir()

    def config(out: Path) -> str:
        return write_config(
            tmp_path / "trinav.toml",
            "[sampling]\ninterval = 0.5\nwindow = 10\nmax_age = 0.3\nmin_samples = 5\n"
            f'[state]\npath = "{state}"\n'
            f'[alerts]\nrepeat_interval = 1\nack_input = "udp://127.0.0.1:{ack_port}"\n'
            + ins_block([p.path for p in three_ins])
            + f'[[output]]\ndriver = "file"\npath = "{out}"\nsentences = ["ALR"]\n',
        )

    def alr_020(out: Path) -> list[dict]:
        text = out.read_text(encoding="ascii") if out.exists() else ""
        return [v for v in (ALR.parse(x)[1] for x in text.splitlines() if "ALR" in x) if v["id"] == 20]

    def status() -> dict:
        done = subprocess.run(
            trinav_cmd("status", "--json", "--state", str(state)), capture_output=True, text=True, timeout=30
        )
        assert done.returncode in (0, 1), done.stderr
        return json.loads(done.stdout)

    def run_once(out: Path, seed: int):  # type: ignore[no-untyped-def]
        proc = daemon(config(out))
        proc.wait_ready()
        wait_for(lambda: udp_bound(ack_port), 10, "the daemon's acknowledgement input")
        feeder = threading.Thread(target=feed, args=(three_ins, 8.0, seed, 2), name="feed", daemon=True)
        feeder.start()
        return proc, feeder

    before = tmp_path / "before.nmea"
    proc, feeder = run_once(before, 21)
    raised = wait_for(lambda: alr_020(before), 30, "ALR 020 raised")
    assert (raised[0]["condition"], raised[0]["acknowledged"]) == ("A", "V")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ecdis:
        ecdis.sendto(line_of("ECACK,020").encode("ascii"), ("127.0.0.1", ack_port))
    wait_for(lambda: any(v["acknowledged"] == "A" for v in alr_020(before)), 30, "ALR 020 acknowledged")
    running = [a for a in status()["alerts"] if a["id"] == 20]
    assert [a["state"] for a in running] == ["active-acknowledged"]
    feeder.join()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0, proc.stderr.read()
    (tmp_path / "state" / "trinav.status.json").unlink()  # what the database alone says
    stored = [a for a in status()["alerts"] if a["id"] == 20]
    assert [a["state"] for a in stored] == ["active-acknowledged"]

    after = tmp_path / "after.nmea"
    proc, feeder = run_once(after, 22)
    again = wait_for(
        lambda: alr_020(after)[:2] if len(alr_020(after)) >= 2 else None, 30, "ALR 020 after restart"
    )
    assert all((v["condition"], v["acknowledged"]) == ("A", "A") for v in again)  # never raised anew
    assert again[0]["time"] == raised[0]["time"]  # still the time the condition began
    feeder.join()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0, proc.stderr.read()
