"""Alerts: raised, repeated every repeat_interval while active, cleared once; ALR and ALF."""

from __future__ import annotations

from trinav import alerts as kinds
from trinav.alerts import Alerts
from trinav.config import AlertsConfig
from trinav.sentences import ALF, ALR, MAX_SENTENCE

T0 = 1765620000.0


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
    ((kind, line),) = a.update(T0, {lim: True})
    assert kind == "ALF"
    _, v = ALF.parse(line)
    assert v["priority"] == "W" and v["state"] == "V" and v["category"] == "B"
    assert v["manufacturer"] == "TNV" and v["id"] == 3104 and v["instance"] == 3 and v["revision"] == 1
    assert v["text"] == "INS 3 L>100 m" and len(v["text"]) <= 16
    ((_, line),) = a.update(T0 + 5, {lim: False})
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
