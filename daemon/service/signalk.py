"""The Signal K output (``driver = "signalk"``): each sentence as a Signal K delta.

One delta (JSON) a UDP datagram, to a Signal K server's data connection of type *Signal K*,
source *UDP* (signalk-server takes it without a plugin).  The delta says what the sentence
says, read back with trinav's own sentence specs, in Signal K's units (radians, metres):

=========  =======================================================================
sentence   paths (``$source``)
=========  =======================================================================
GGA, RMC   ``navigation.position`` (``trinav.<talker>``)
RMC, VTG   ``navigation.speedOverGround`` m/s, ``navigation.courseOverGroundTrue`` rad
           (when the sentence has them)
HDT, THS   ``navigation.headingTrue``, rad
GST        ``navigation.trinav.fused.{semiMajorAxis,semiMinorAxis}`` m,
           ``.orientation`` rad, ``.{latitude,longitude}StandardDeviation`` m
PTNVA      ``navigation.trinav.ins.<j>.samples``, ``.status`` (A/D/V),
           ``.correlation``, ``.<channel>.rmse`` and ``.<channel>.kurtosis``
           (channel: latitude, longitude in m; heading in rad) (``trinav.INS<j>``)
PTNVL      ``navigation.trinav.ins.<j>.probability``, ``.<channel>.limitingError``
PTNVP      ``navigation.trinav.ins.<j>.<channel>.aprioriRmse``
ALR, ALF   ``notifications.trinav.<ALR identifier>``: state ``alarm``/``warn``/``alert``
           by priority while active, ``normal`` when cleared; the alert's text
=========  =======================================================================

A path's units and description go in ``meta`` with its first value.  Empty fields are null.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Mapping
from typing import Any

from trinav.config import OutputConfig
from trinav.core.alerts import PRIORITY_BY_ALR, every_kind
from trinav.core.emitter import Sentence
from trinav.core.sentences import SPECS, STANDARD_SPECS, SentenceError, unframe
from trinav.service.outputs import UdpOutput

SOURCE = "trinav"
METRES_PER_KNOT = 1852.0 / 3600.0
STATE_BY_PRIORITY = {"E": "emergency", "A": "alarm", "W": "warn", "C": "alert"}
CHANNELS = (("lat", "latitude"), ("lon", "longitude"), ("hdg", "heading"))
FUSED = "navigation.trinav.fused"

# meta of the paths trinav defines: (units, description); heading channels in rad
_META: dict[str, tuple[str | None, str]] = {
    "semiMajorAxis": ("m", "σ of the fused position's error ellipse, semi-major axis"),
    "semiMinorAxis": ("m", "σ of the fused position's error ellipse, semi-minor axis"),
    "orientation": ("rad", "orientation of the semi-major axis from true north"),
    "latitudeStandardDeviation": ("m", "σ of the fused latitude (north)"),
    "longitudeStandardDeviation": ("m", "σ of the fused longitude (east)"),
    "samples": (None, "samples of this INS in the estimator's window"),
    "status": (None, "A valid, D doubtful, V not valid"),
    "correlation": ("ratio", "correlation of latitude and longitude deviations"),
    "probability": ("ratio", "probability of the limiting errors"),
    "rmse": ("m", "RMSE estimate"),
    "kurtosis": (None, "excess kurtosis of the deviations in the window"),
    "limitingError": ("m", "limiting error at the probability"),
    "aprioriRmse": ("m", "a priori RMSE"),
}


def _iso(t: float) -> str:
    ms = round(t * 1000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"


def _rad(value: object) -> float | None:
    return math.radians(float(value)) if isinstance(value, (int, float)) else None


def _num(value: object) -> float | None:
    return float(value) if isinstance(value, (int, float)) else None


def _motion(v: Mapping[str, object]) -> dict[str, Any]:
    """SOG (knots → m/s) and COG (degrees → rad) of an RMC or VTG, those given."""
    out: dict[str, Any] = {}
    sog = _num(v["sog"])
    if sog is not None:
        out["navigation.speedOverGround"] = sog * METRES_PER_KNOT
    if v["cog"] is not None:
        out["navigation.courseOverGroundTrue"] = _rad(v["cog"])
    return out


def delta_values(sentence: Sentence) -> tuple[str, dict[str, Any]] | None:
    """($source, {path: value}) of one emitted sentence, or None when it says nothing for
    Signal K."""
    body = unframe(sentence.text)
    if body.startswith("P"):
        spec = SPECS.get(sentence.kind)
        if spec is None:
            return None
        v = spec.parse(sentence.text, body[1:4])  # P + the manufacturer + the suffix
        base = f"navigation.trinav.ins.{v['ins']}"
        out: dict[str, Any] = {}
        for short, name in CHANNELS:
            convert = _rad if short == "hdg" else _num
            if sentence.kind == "TNVA":
                out[f"{base}.{name}.rmse"] = convert(v[f"m_{short}"])
                out[f"{base}.{name}.kurtosis"] = _num(v[f"E_{short}"])
            elif sentence.kind == "TNVL":
                out[f"{base}.{name}.limitingError"] = convert(v[f"L_{short}"])
            else:
                out[f"{base}.{name}.aprioriRmse"] = convert(v[f"m_{short}"])
        if sentence.kind == "TNVA":
            out[f"{base}.samples"] = v["n"]
            out[f"{base}.correlation"] = _num(v["r"])
            out[f"{base}.status"] = v["status"]
        elif sentence.kind == "TNVL":
            out[f"{base}.probability"] = float(str(v["P"]))
            out[f"{base}.status"] = v["status"]
        return f"{SOURCE}.INS{v['ins']}", out
    spec_std = STANDARD_SPECS.get(sentence.kind)
    if spec_std is None or body[2:5] != sentence.kind:  # ALC and ARC go out as alert kinds
        return None
    talker, v = spec_std.parse(sentence.text)
    source = f"{SOURCE}.{talker}"
    if sentence.kind in ("GGA", "RMC"):
        if v["lat"] is None or v["lon"] is None:
            return None
        position = {"navigation.position": {"latitude": v["lat"], "longitude": v["lon"]}}
        return source, position if sentence.kind == "GGA" else {**position, **_motion(v)}
    if sentence.kind == "VTG":
        motion = _motion(v)
        return (source, motion) if motion else None
    if sentence.kind in ("HDT", "THS"):
        return source, {"navigation.headingTrue": _rad(v["heading"])}
    if sentence.kind == "GST":
        return source, {
            f"{FUSED}.semiMajorAxis": _num(v["major"]),
            f"{FUSED}.semiMinorAxis": _num(v["minor"]),
            f"{FUSED}.orientation": _rad(v["orientation"]),
            f"{FUSED}.latitudeStandardDeviation": _num(v["lat_sd"]),
            f"{FUSED}.longitudeStandardDeviation": _num(v["lon_sd"]),
        }
    if sentence.kind == "ALR":
        ident = v["id"]
        assert isinstance(ident, int)  # ALR.parse gives the identifier as an int
        active = v["condition"] == "A"
        priority = PRIORITY_BY_ALR.get(ident, "W")
        return source, {f"notifications.trinav.{ident:03d}": _notification(active, priority, v["text"])}
    if sentence.kind == "ALF":
        alf_id, instance = v["id"], v["instance"]
        assert isinstance(alf_id, int) and isinstance(instance, int)  # as ALF.parse gives them
        ident = _alr_of(alf_id, instance)
        active = v["state"] in ("V", "A", "S")
        return source, {
            f"notifications.trinav.{ident:03d}": _notification(active, str(v["priority"]), v["text"])
        }
    return None


def _alr_of(alf_id: int, instance: int) -> int:
    """The ALR identifier of an ALF alert (one notification path for both formats)."""
    for kind in every_kind():
        if (kind.alf_id, kind.instance) == (alf_id, instance):
            return kind.alr_id
    return alf_id % 1000


def _notification(active: bool, priority: str, text: object) -> dict[str, Any]:
    return {
        "state": STATE_BY_PRIORITY.get(priority, "warn") if active else "normal",
        "method": ["visual", "sound"] if active and priority in ("A", "E") else ["visual"],
        "message": str(text or ""),
    }


def _meta(path: str) -> dict[str, Any] | None:
    if not path.startswith("navigation.trinav."):
        return None
    leaf = path.rsplit(".", 1)[1]
    units, description = _META.get(leaf, (None, ""))
    if ".heading." in path and units == "m":
        units = "rad"
    value: dict[str, Any] = {"description": description}
    if units is not None:
        value["units"] = units
    return {"path": path, "value": value}


class SignalKOutput(UdpOutput):
    """Signal K deltas, one a UDP datagram, to a Signal K server (unicast, plain)."""

    def __init__(self, name: str, config: OutputConfig) -> None:
        plain = {**config.options, "format": "plain", "source": "", "ttl": 1}
        super().__init__(name, dataclasses.replace(config, options=plain))
        self._described: set[str] = set()

    def delta(self, sentence: Sentence) -> Mapping[str, Any] | None:
        try:
            found = delta_values(sentence)
        except SentenceError:
            return None
        if found is None:
            return None
        source, values = found
        update: dict[str, Any] = {
            "$source": source,
            "values": [{"path": path, "value": value} for path, value in values.items()],
        }
        if sentence.time is not None:
            update["timestamp"] = _iso(sentence.time)
        meta = [m for path in values if path not in self._described and (m := _meta(path))]
        if meta:
            update["meta"] = meta
            self._described.update(m["path"] for m in meta)
        return {"context": "vessels.self", "updates": [update]}

    def encode(self, sentence: Sentence) -> str:
        delta = self.delta(sentence)
        return "" if delta is None else json.dumps(delta, separators=(",", ":"), allow_nan=False)

    def _write(self, text: str) -> bool:
        if not text:  # a sentence with nothing for Signal K: nothing to send, nothing dropped
            return True
        return super()._write(text)
