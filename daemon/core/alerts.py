"""Alerts: raised, repeated, acknowledged and cleared as ALR (IEC 61162-1) or ALF (IEC 62923
BAM) sentences, acknowledged by ACK (IEC 61162-1) or ACN (IEC 62923-2).

Pure state machine: conditions, acknowledgements and the data time in, sentences out.  An
alert's state is one of

==========================  ============  =====  ==========================================
state                       ALR cond/ack  ALF    sent
==========================  ============  =====  ==========================================
active-unacknowledged       A / V         V      when raised, then every ``repeat_interval``
active-acknowledged         A / A         A      when acknowledged, then every interval
rectified-unacknowledged    V / V         U      when cleared unacknowledged, then every
                                                 interval until acknowledged
normal                      V / A         N      once, when cleared after its acknowledgement
                                                 or acknowledged after it cleared
==========================  ============  =====  ==========================================

With ALF, the alert list (ALC: every alert not normal, with its revision) goes with the
repetitions every ``repeat_interval``, empty too.

Without an acknowledgement input (``[alerts] ack_input`` unset) nothing can acknowledge, so
an alert that clears goes straight to normal and is sent once as ALR V / V (never
acknowledged), ALF N.  The time field is the time of the last change of the condition; the
ALF revision counter counts every change of state, acknowledgements included.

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

from collections import Counter
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from trinav.config import AlertsConfig
from trinav.core.sentences import ACK, ACN, ALF, ALR, ARC, SentenceError, render_alc, unframe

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


def every_kind(limit: float = 100.0) -> list[AlertKind]:
    """Every alert trinav can raise (nine INS at most)."""
    kinds = [FEWER_THAN_THREE, FEWER_THAN_TWO]
    for j in range(1, 10):
        kinds += [ins_invalid(j), limit_exceeded(j, limit), clamped(j)]
    return kinds


PRIORITY_BY_ALR = {k.alr_id: k.priority for k in every_kind()}  # ALR carries no priority

ACTIVE_UNACKNOWLEDGED = "active-unacknowledged"
ACTIVE_ACKNOWLEDGED = "active-acknowledged"
RECTIFIED_UNACKNOWLEDGED = "rectified-unacknowledged"
NORMAL = "normal"
ALF_STATE = {ACTIVE_UNACKNOWLEDGED: "V", ACTIVE_ACKNOWLEDGED: "A", RECTIFIED_UNACKNOWLEDGED: "U", NORMAL: "N"}


@dataclass(slots=True)
class _State:
    active: bool = False
    acknowledged: bool = False
    awaiting: bool = False  # cleared unacknowledged: rectified-unacknowledged until an ACK
    changed: float = 0.0  # data time of the last change of the condition
    sent: float = 0.0  # data time of the last sentence
    revision: int = 0

    @property
    def name(self) -> str:
        if self.active:
            return ACTIVE_ACKNOWLEDGED if self.acknowledged else ACTIVE_UNACKNOWLEDGED
        return RECTIFIED_UNACKNOWLEDGED if self.awaiting else NORMAL

    @property
    def repeated(self) -> bool:
        return self.active or self.awaiting


class Alerts:
    """Every alert's state; ``update`` at accuracy ticks, ``repeat`` at any time,
    ``acknowledge`` for each ACK/ACN line that arrives."""

    def __init__(self, config: AlertsConfig, talker: str, manufacturer: str) -> None:
        self.cfg = config
        self.talker = talker
        self.manufacturer = manufacturer
        self.states: dict[AlertKind, _State] = {}
        self.rejects: Counter[str] = Counter()  # acknowledgement lines refused, by reason
        self._sequence = 0
        self._alc_sequence = 0
        self._alc_sent = -float("inf")
        self._acknowledgeable = config.ack_input is not None
        # the conditions the states were last set to: every alert named there has its state
        # (or was never raised, when off) until a restore; the same again changes nothing
        self._applied: dict[AlertKind, bool] | None = None

    def active(self) -> list[AlertKind]:
        return [k for k, s in self.states.items() if s.active]

    def state(self, kind: AlertKind) -> str:
        """The alert's state name (``normal`` for one never raised)."""
        state = self.states.get(kind)
        return NORMAL if state is None else state.name

    def update(self, t: float, conditions: dict[AlertKind, bool]) -> list[tuple[str, str]]:
        """Set the conditions known at ``t``; returns (kind, line) of what changed and of the
        repetitions due.  An alert not named keeps its state."""
        if conditions == self._applied:
            return self.repeat(t)
        out: list[tuple[str, str]] = []
        for kind, on in conditions.items():
            state = self.states.get(kind)
            if state is None:
                state = self._adopt(kind)
                if state is None:
                    if not on:
                        continue  # never raised: nothing to clear
                    state = self.states[kind] = _State()
            if state.active == on:
                continue
            if on:
                state.acknowledged = state.awaiting = False
            else:
                state.awaiting = self._acknowledgeable and not state.acknowledged
            state.active = on
            state.changed = t
            out.append(self._change(kind, state, t))
        self._applied = dict(conditions)
        out.extend(self.repeat(t))  # what was just sent has sent == t: not due again
        return out

    def repeat(self, t: float) -> list[tuple[str, str]]:
        """The repetitions of active and rectified-unacknowledged alerts due at ``t``."""
        out = []
        for kind, state in self.states.items():
            if state.repeated and t - state.sent >= self.cfg.repeat_interval - 1e-9:
                out.append(self._send(kind, state, t))
        if self.cfg.format == "ALF" and t - self._alc_sent >= self.cfg.repeat_interval - 1e-9:
            out.extend(("ALF", line) for line in self.alert_list(t))
        return out

    def alert_list(self, t: float) -> list[str]:
        """ALC: every alert not normal, with its revision (sent with the ALF repetitions)."""
        self._alc_sent = t
        entries: list[Mapping[str, object]] = [
            {
                "manufacturer": self.manufacturer,
                "id": k.alf_id,
                "instance": k.instance,
                "revision": s.revision,
            }
            for k, s in self.states.items()
            if s.name != NORMAL
        ]
        lines = render_alc(self.talker, self._alc_sequence, entries)
        self._alc_sequence = (self._alc_sequence + 1) % 100
        return lines

    def acknowledge(self, line: str, t: float) -> list[tuple[str, str]]:
        """One line from the acknowledgement input at data time ``t``: an ACK (by ALR
        identifier) or an ACN (by manufacturer, ALF identifier and instance; command A
        acknowledges, Q asks for the alert again, any other command is refused with an ARC).
        Returns what is sent at once: the alert in its new state, or the ARC.  A line that is
        not one of these is counted in ``rejects``."""
        try:
            formatter = unframe(line)[2:5]
            if formatter == "ACK":
                _, ack = ACK.parse(line)
                kind = next((k for k in self.states if k.alr_id == ack["id"]), None)
                command = "A"
            elif formatter == "ACN":
                _, acn = ACN.parse(line)
                kind = next(
                    (
                        k
                        for k in self.states
                        if (k.alf_id, k.instance) == (acn["id"], acn["instance"])
                        and acn["manufacturer"] in (self.manufacturer, None)
                    ),
                    None,
                )
                command = str(acn["command"])
            else:
                self.rejects["not ACK or ACN"] += 1
                return []
        except SentenceError:
            self.rejects["bad sentence"] += 1
            return []
        if kind is None:
            self.rejects["unknown alert"] += 1
            return []
        state = self.states[kind]
        if command == "Q":
            return [self._send(kind, state, t)]
        if command != "A":
            self.rejects[f"unsupported ACN command {command}"] += 1
            refused = {
                "time": t,
                "manufacturer": self.manufacturer,
                "id": kind.alf_id,
                "instance": kind.instance,
                "command": command,
            }
            return [(self.cfg.format, ARC.render(self.talker, refused))]
        if state.active and not state.acknowledged:
            state.acknowledged = True
        elif state.awaiting:
            state.awaiting = False
            state.acknowledged = True
        else:
            return []  # nothing awaits an acknowledgement: the ACK changes nothing
        return [self._change(kind, state, t)]

    # --- persistence: a plain dict the state store keeps across a restart ----------------
    def snapshot(self) -> dict[str, Any]:
        """Every alert raised so far and its state, as plain JSON values."""
        return {
            "sequence": self._sequence,
            "alerts": [
                {
                    "kind": asdict(kind),
                    "state": state.name,
                    "active": state.active,
                    "acknowledged": state.acknowledged,
                    "awaiting": state.awaiting,
                    "changed": state.changed,
                    "revision": state.revision,
                }
                for kind, state in self.states.items()
            ],
        }

    def restore(self, saved: dict[str, Any]) -> None:
        """The states of ``snapshot()`` (of an earlier run) back; each is repeated at the next
        ``repeat``.  An alert whose text changed with the configuration (a new alert_limit_m)
        is matched by its ALR identifier when it is next evaluated."""
        self._sequence = int(saved.get("sequence", 0)) % 10
        self._applied = None
        for entry in saved.get("alerts", []):
            kind = AlertKind(**entry["kind"])
            self.states[kind] = _State(
                active=bool(entry["active"]),
                acknowledged=bool(entry["acknowledged"]),
                awaiting=bool(entry["awaiting"]) and self._acknowledgeable,
                changed=float(entry["changed"]),
                sent=-float("inf"),
                revision=int(entry["revision"]),
            )

    def _adopt(self, kind: AlertKind) -> _State | None:
        """A restored state of the same ALR identifier under an older text, moved to ``kind``."""
        old = next((k for k in self.states if k.alr_id == kind.alr_id and k != kind), None)
        if old is None:
            return None
        state = self.states.pop(old)
        self.states[kind] = state
        return state

    def _change(self, kind: AlertKind, state: _State, t: float) -> tuple[str, str]:
        state.revision = state.revision % 99 + 1
        return self._send(kind, state, t)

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
                    "state": ALF_STATE[state.name],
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
                "acknowledged": "A" if state.acknowledged else "V",
                "text": kind.text,
            },
        )
        return "ALR", line
