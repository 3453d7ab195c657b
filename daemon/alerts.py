"""Alerts: raised, repeated and cleared as ALR (IEC 61162-1) or ALF (IEC 62923 BAM) sentences.

Pure state machine: conditions and the data time in, sentences out.  An alert is sent when it
is raised (condition A / state V: active, not acknowledged) and when it clears (condition V /
state N: normal), and repeated every ``repeat_interval`` seconds while active.  trinav has no
acknowledgement input (no ACK/ACN), so the acknowledge state is always V (not acknowledged).
The time field is the time of the last change of the condition.

Stable identifiers (the ALR identifier is three digits; ALF carries identifier + instance,
with trinav's manufacturer mnemonic since these are proprietary alerts):

=======  ==========  ========  =====================================================
ALR id   ALF id/inst priority  condition
=======  ==========  ========  =====================================================
01j      3101 / j    W         INS j invalid: excluded from the fused position
020      3102 / 1    C         fewer than three INS valid: no cross-check of a fault
021      3103 / 1    A         fewer than two INS valid: no fused position
03j      3104 / j    W         INS j limiting error (lat or lon) above alert_limit_m
04j      3105 / j    C         INS j Grubbs estimate clamped to its floor
=======  ==========  ========  =====================================================
"""

from __future__ import annotations

from dataclasses import dataclass

from trinav.config import AlertsConfig
from trinav.sentences import ALF, ALR

CATEGORY = "B"  # IEC 62923: category B, no direct control function at the alerting station


@dataclass(frozen=True, slots=True)
class AlertKind:
    alr_id: int
    alf_id: int
    instance: int
    priority: str  # A alarm, W warning, C caution
    title: str  # ≤ 16 characters (ALF sentence 1)
    text: str  # ALR description


def ins_invalid(j: int) -> AlertKind:
    return AlertKind(
        10 + j, 3101, j, "W", f"INS {j} invalid", f"INS {j} invalid: excluded from fused position"
    )


FEWER_THAN_THREE = AlertKind(
    20, 3102, 1, "C", "<3 INS valid", "fewer than three INS valid: no fault isolation"
)
FEWER_THAN_TWO = AlertKind(21, 3103, 1, "A", "<2 INS valid", "fewer than two INS valid: no fused position")


def limit_exceeded(j: int, limit: float) -> AlertKind:
    return AlertKind(
        30 + j, 3104, j, "W", f"INS {j} L>{limit:g} m", f"INS {j} limiting error above {limit:g} m"
    )


def clamped(j: int) -> AlertKind:
    return AlertKind(40 + j, 3105, j, "C", f"INS {j} RMSE clamp", f"INS {j} Grubbs RMSE estimate clamped")


@dataclass(slots=True)
class _State:
    active: bool = False
    changed: float = 0.0  # data time of the last change
    sent: float = 0.0  # data time of the last sentence
    revision: int = 0


class Alerts:
    """Every alert's state; ``update`` at accuracy ticks, ``repeat`` at any time."""

    def __init__(self, config: AlertsConfig, talker: str, manufacturer: str) -> None:
        self.cfg = config
        self.talker = talker
        self.manufacturer = manufacturer
        self.states: dict[AlertKind, _State] = {}
        self._sequence = 0

    def active(self) -> list[AlertKind]:
        return [k for k, s in self.states.items() if s.active]

    def update(self, t: float, conditions: dict[AlertKind, bool]) -> list[tuple[str, str]]:
        """Set the conditions known at ``t``; returns (kind, line) of what changed and of the
        repetitions due.  An alert not named keeps its state."""
        out: list[tuple[str, str]] = []
        for kind, on in conditions.items():
            state = self.states.get(kind)
            if state is None:
                if not on:
                    continue  # never raised: nothing to clear
                state = self.states[kind] = _State()
            if state.active == on:
                continue
            state.active = on
            state.changed = t
            state.revision = state.revision % 99 + 1
            out.append(self._send(kind, state, t))
        out.extend(self.repeat(t))  # what was just sent has sent == t: not due again
        return out

    def repeat(self, t: float) -> list[tuple[str, str]]:
        """The repetitions of active alerts due at ``t``."""
        out = []
        for kind, state in self.states.items():
            if state.active and t - state.sent >= self.cfg.repeat_interval - 1e-9:
                out.append(self._send(kind, state, t))
        return out

    def _send(self, kind: AlertKind, state: _State, t: float) -> tuple[str, str]:
        state.sent = t
        if self.cfg.format == "ALF":
            self._sequence = (self._sequence + 1) % 10
            line = ALF.render(
                self.talker,
                {
                    "sequence": self._sequence,
                    "time": state.changed,
                    "category": CATEGORY,
                    "priority": kind.priority,
                    "state": "V" if state.active else "N",
                    "manufacturer": self.manufacturer,
                    "id": kind.alf_id,
                    "instance": kind.instance,
                    "revision": state.revision,
                    "text": kind.title,
                },
            )
            return "ALF", line
        line = ALR.render(
            self.talker,
            {
                "time": state.changed,
                "id": kind.alr_id,
                "condition": "A" if state.active else "V",
                "acknowledged": "V",
                "text": kind.text,
            },
        )
        return "ALR", line
