"""The conditions of a tick that are those of the last one change no state: only the
repetitions due are sent; a changed mapping, or a restore in between, is evaluated again."""

from __future__ import annotations

from trinav.config import AlertsConfig
from trinav.core import alerts as kinds
from trinav.core.alerts import Alerts
from trinav.core.sentences import ALR

T0 = 1765620000.0


def _alr(results: list[tuple[str, str]]) -> list[dict[str, object]]:
    return [ALR.parse(line)[1] for _, line in results]


def test_the_same_conditions_again_send_only_the_repetitions_due() -> None:
    a = Alerts(AlertsConfig(100.0, 30.0, "ALR"), "IN", "TNV")
    fewer, invalid1 = kinds.FEWER_THAN_TWO, kinds.ins_invalid(1)
    conditions = {invalid1: False, fewer: True}
    assert [v["id"] for v in _alr(a.update(T0, conditions))] == [21]
    assert a.update(T0 + 1, conditions) == []
    assert a.update(T0 + 2, dict(conditions)) == []  # an equal mapping, not the same object
    (again,) = _alr(a.update(T0 + 30, conditions))  # the repetition due, with the time of the change
    assert (again["id"], again["condition"], again["time"]) == (21, "A", "100000.00")
    # the caller's mapping changed in place since: evaluated again, not taken as the last one
    conditions[invalid1] = True
    assert [(v["id"], v["condition"]) for v in _alr(a.update(T0 + 31, conditions))] == [(11, "A")]
    conditions[fewer] = False
    assert [(v["id"], v["condition"]) for v in _alr(a.update(T0 + 32, conditions))] == [(21, "V")]


def test_a_restore_between_equal_conditions_is_evaluated() -> None:
    """A restored active alert meets the conditions of before the restore: it clears."""
    fewer = kinds.FEWER_THAN_TWO
    earlier = Alerts(AlertsConfig(100.0, 30.0, "ALR"), "IN", "TNV")
    earlier.update(T0, {fewer: True})
    a = Alerts(AlertsConfig(100.0, 30.0, "ALR"), "IN", "TNV")
    conditions = {fewer: False}
    assert a.update(T0, conditions) == []  # never raised: nothing to clear
    a.restore(earlier.snapshot())
    cleared = _alr(a.update(T0 + 1, conditions))
    assert [(v["id"], v["condition"]) for v in cleared] == [(21, "V")] and a.state(fewer) == "normal"
