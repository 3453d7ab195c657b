"""The one configuration loader: TOML in, typed frozen dataclasses out, or a ConfigError
naming the file, the key and what is wrong.

The schema is data: each section lists its keys with type, default and a check.  Adding a
key means adding one line to a table here (and to config/trinav.toml and docs/configuration.md).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trinav.errors import ConfigError

_REQUIRED = object()

Check = Callable[[Any], str | None]  # returns what is wrong, or None


def positive(v: Any) -> str | None:
    return None if v > 0 else "must be > 0"


def non_negative(v: Any) -> str | None:
    return None if v >= 0 else "must be >= 0"


def probability(v: Any) -> str | None:
    return None if 0.5 <= v < 1 else "must be in [0.5, 1)"


def one_of(*choices: str) -> Check:
    def check(v: Any) -> str | None:
        return None if v in choices else f"must be one of {', '.join(map(repr, choices))}"

    return check


def byte_range(lo: int, hi: int) -> Check:
    def check(v: Any) -> str | None:
        return None if lo <= v <= hi else f"must be in {lo}..{hi}"

    return check


def local_address(v: Any) -> str | None:
    """An IPv4 address of this host to send from, or "" (the route's own source address)."""
    import ipaddress

    if v == "":
        return None
    try:
        ipaddress.IPv4Address(v)
    except ValueError:
        return 'must be an IPv4 address of this host, or "" for the route\'s source address'
    return None


def talker(v: Any) -> str | None:
    return (
        None
        if len(v) == 2 and v.isascii() and v.isalpha() and v.isupper()
        else "must be two upper-case letters"
    )


def manufacturer(v: Any) -> str | None:
    ok = len(v) == 3 and v.isascii() and v.isalnum() and v.isupper()
    return None if ok else "must be three upper-case letters or digits"


@dataclass(frozen=True, slots=True)
class Key:
    type: type | tuple[type, ...]
    default: Any = _REQUIRED
    check: Check | None = None


NUMBER = (int, float)

SAMPLING: dict[str, Key] = {
    "interval": Key(NUMBER, 3600.0, positive),
    "window": Key(NUMBER, 86400.0, positive),
    "max_age": Key(NUMBER, 2.0, positive),
    "min_samples": Key(int, 10, byte_range(2, 10**9)),
}

ESTIMATOR: dict[str, Key] = {
    "k_lat": Key(NUMBER, 1.32, positive),
    "k_lon": Key(NUMBER, 1.49, positive),
    "k_hdg": Key(NUMBER, 1.49, positive),
    # two INS valid: k₂ = k·√(4/3) unless given
    "k2_lat": Key(NUMBER, None, positive),
    "k2_lon": Key(NUMBER, None, positive),
    "k2_hdg": Key(NUMBER, None, positive),
    "dof_correction": Key(NUMBER, 1.45, non_negative),
    "probability": Key(NUMBER, 0.95, probability),
    "kurtosis_horizon": Key(NUMBER, 259200.0, positive),
    # s; unset: the effective number of samples comes from the deviations' autocorrelation
    "correlation_interval": Key(NUMBER, None, positive),
    # "paper": m_y = k·m_u (the paper's k); "grubbs": the three-cornered hat (docs/method.md)
    "method": Key(str, "paper", one_of("paper", "grubbs")),
}

EMITTER: dict[str, Key] = {
    "manufacturer": Key(str, "TNV", manufacturer),
}

STATE: dict[str, Key] = {
    # default: $STATE_DIRECTORY/trinav.sqlite, else /var/lib/trinav/trinav.sqlite; "" disables
    "path": Key(str, None),
}

FUSION: dict[str, Key] = {
    "position_rate": Key(NUMBER, 1.0, positive),  # Hz of the fused GGA/RMC/VTG/HDT/THS/GST
    "talker": Key(str, "IN", talker),
    # s over which a fusion weight moves to its new value at the least (0: no time limit; the
    # slew of fusion.py still keeps the fused step within the INS's own); exclusions are at once
    "blend_time": Key(NUMBER, 600.0, non_negative),
}

INTEGRITY: dict[str, Key] = {
    # probability per tick that healthy INS get a doubtful mark (daemon/core/integrity.py)
    "false_alarm": Key(NUMBER, 1e-3, lambda v: None if 0 < v < 0.5 else "must be in (0, 0.5)"),
    # σ from the pairwise spreads above this × apriori_* → doubtful (standing offsets)
    "apriori_factor": Key(NUMBER, 3.0, lambda v: None if v > 1 else "must be > 1"),
    "fail_after": Key(int, 3, byte_range(1, 10**6)),  # doubtful ticks in a row → invalid
    "recover_after": Key(int, 10, byte_range(1, 10**6)),  # consistent ticks before re-admission
}


def ack_url(v: Any) -> str | None:
    """udp://HOST:PORT, or anything else as a serial port (a path or a pyserial URL)."""
    if not v.startswith("udp://"):
        return None if v else "must be udp://HOST:PORT or a serial port"
    from urllib.parse import urlsplit

    parts = urlsplit(v)
    try:
        port = parts.port
    except ValueError:
        port = None
    return None if parts.hostname and port else "must be udp://HOST:PORT (e.g. udp://127.0.0.1:10120)"


ALERTS: dict[str, Key] = {
    "alert_limit_m": Key(NUMBER, 100.0, positive),  # limiting error (lat or lon) above this: alert
    "repeat_interval": Key(NUMBER, 30.0, positive),  # s between repetitions of an active alert
    "format": Key(str, "ALR", one_of("ALR", "ALF")),
    # where ACK/ACN arrive: "udp://HOST:PORT" (listened on) or a serial port / pyserial URL
    "ack_input": Key(str, None, ack_url),
    "ack_baudrate": Key(int, 4800, positive),
}

INS_COMMON: dict[str, Key] = {
    "name": Key(str, None),
    "driver": Key(str, _REQUIRED, one_of("nmea0183", "nmea2000")),
    # a priori RMSE: metres, metres, degrees; none until estimated
    "apriori_lat": Key(NUMBER, None, positive),
    "apriori_lon": Key(NUMBER, None, positive),
    "apriori_hdg": Key(NUMBER, None, positive),
}

INS_BY_DRIVER: dict[str, dict[str, Key]] = {
    "nmea0183": {
        "port": Key(str),
        "baudrate": Key(int, 4800, positive),
        "tag_source": Key(str, None),  # TAG-block s: naming this INS in a combined log
    },
    "nmea2000": {
        "interface": Key(str),
        "channel": Key(str),
        "bitrate": Key(int, 250000, positive),
        "source": Key(int, _REQUIRED, byte_range(0, 253)),
    },
}

SENTENCE_KINDS = ("GGA", "RMC", "VTG", "HDT", "THS", "GST", "TNVA", "TNVL", "TNVP", "ALR", "ALF")
DEFAULT_SENTENCES = ("TNVA", "TNVL", "TNVP")


def sentence_list(v: Any) -> str | None:
    bad = [x for x in v if not isinstance(x, str) or x not in SENTENCE_KINDS]
    if bad or not v:
        return f"must be a non-empty list of {', '.join(SENTENCE_KINDS)}"
    return None


OUTPUT_COMMON: dict[str, Key] = {
    "driver": Key(str, _REQUIRED, one_of("serial", "file", "stdout", "udp", "signalk")),
    "queue": Key(int, 256, positive),  # sentences held for a slow consumer before dropping
    "sentences": Key(list, list(DEFAULT_SENTENCES), sentence_list),
}

OUTPUT_BY_DRIVER: dict[str, dict[str, Key]] = {
    "serial": {"port": Key(str), "baudrate": Key(int, 4800, positive)},
    "file": {"path": Key(str)},
    "stdout": {},
    "udp": {
        "host": Key(str),  # unicast address or multicast group (e.g. NAVD 239.192.0.4)
        "port": Key(int, 60004, byte_range(1, 65535)),
        "format": Key(str, "plain", one_of("plain", "iec61162-450")),
        "source": Key(str, "IN0001"),  # the TAG block's s: (IEC 61162-450 SFI)
        "ttl": Key(int, 1, byte_range(1, 255)),
        # the local address the socket is bound to; "": the source address of the route to host
        # (127.0.0.1 for a loopback host), never the wildcard 0.0.0.0
        "bind": Key(str, "", local_address),
    },
    # Signal K deltas (JSON), one a datagram, to a Signal K server's UDP data connection
    "signalk": {
        "host": Key(str, "127.0.0.1"),
        "port": Key(int, _REQUIRED, byte_range(1, 65535)),
    },
}


@dataclass(frozen=True, slots=True)
class SamplingConfig:
    interval: float
    window: float
    max_age: float
    min_samples: int


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    k_lat: float
    k_lon: float
    k_hdg: float
    k2_lat: float | None
    k2_lon: float | None
    k2_hdg: float | None
    dof_correction: float
    probability: float
    kurtosis_horizon: float
    correlation_interval: float | None
    method: str = "paper"

    def k(self, channel: str, valid_ins: int) -> float:
        """The coefficient m_y/m_u for a channel with 3 (or 2) INS valid at the tick."""
        k3 = float(getattr(self, f"k_{channel}"))
        if valid_ins >= 3:
            return k3
        k2 = getattr(self, f"k2_{channel}")
        return float(k2) if k2 is not None else k3 * math.sqrt(4.0 / 3.0)


@dataclass(frozen=True, slots=True)
class EmitterConfig:
    manufacturer: str


@dataclass(frozen=True, slots=True)
class StateConfig:
    path: str | None


@dataclass(frozen=True, slots=True)
class FusionConfig:
    position_rate: float
    talker: str
    blend_time: float = 600.0


@dataclass(frozen=True, slots=True)
class IntegrityConfig:
    false_alarm: float
    fail_after: int
    recover_after: int
    apriori_factor: float = 3.0


@dataclass(frozen=True, slots=True)
class AlertsConfig:
    alert_limit_m: float
    repeat_interval: float
    format: str
    ack_input: str | None = None
    ack_baudrate: int = 4800


class _DriverOptions:
    """The driver-specific keys of an entry as attributes: entry.port, entry.source…"""

    __slots__ = ()

    def __getattr__(self, key: str) -> Any:
        try:
            return object.__getattribute__(self, "options")[key]
        except KeyError as err:
            raise AttributeError(key) from err


@dataclass(frozen=True, slots=True)
class InsConfig(_DriverOptions):
    name: str
    driver: str
    apriori: tuple[float | None, float | None, float | None] = (None, None, None)
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class OutputConfig(_DriverOptions):
    driver: str
    queue: int
    sentences: tuple[str, ...] = DEFAULT_SENTENCES
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Config:
    path: str
    sampling: SamplingConfig
    estimator: EstimatorConfig
    emitter: EmitterConfig
    ins: tuple[InsConfig, ...]
    outputs: tuple[OutputConfig, ...]
    state: StateConfig = StateConfig(None)
    fusion: FusionConfig = FusionConfig(1.0, "IN")
    integrity: IntegrityConfig = IntegrityConfig(1e-3, 3, 10, 3.0)
    alerts: AlertsConfig = AlertsConfig(100.0, 30.0, "ALR")


# --- the loader -------------------------------------------------------------------------------
class _Reader:
    def __init__(self, path: str) -> None:
        self.path = path

    def fail(self, where: str, what: str) -> ConfigError:
        return ConfigError(f"{self.path}: {where}: {what}")

    def section(self, where: str, raw: Any, schema: dict[str, Key]) -> dict[str, Any]:
        if not isinstance(raw, dict):
            raise self.fail(where, "must be a table")
        unknown = sorted(set(raw) - set(schema))
        if unknown:
            raise self.fail(f"{where}.{unknown[0]}", f"unknown key (known: {', '.join(sorted(schema))})")
        out: dict[str, Any] = {}
        for key, spec in schema.items():
            name = f"{where}.{key}" if where else key
            if key not in raw:
                if spec.default is _REQUIRED:
                    raise self.fail(name, "missing (required)")
                out[key] = spec.default
                continue
            value = raw[key]
            types = spec.type if isinstance(spec.type, tuple) else (spec.type,)
            if isinstance(value, bool) or not isinstance(value, types):
                expected = " or ".join(t.__name__ for t in types)
                raise self.fail(name, f"must be {expected}, not {type(value).__name__} {value!r}")
            if float in types and isinstance(value, int):
                value = float(value)
            if spec.check is not None and (problem := spec.check(value)):
                raise self.fail(name, f"{problem} (is {value!r})")
            out[key] = value
        return out

    def by_driver(
        self, where: str, raw: Any, common: dict[str, Key], per_driver: dict[str, dict[str, Key]]
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        if not isinstance(raw, dict):
            raise self.fail(where, "must be a table")
        base = self.section(where, {k: v for k, v in raw.items() if k in common}, common)
        extra = {k: v for k, v in raw.items() if k not in common}
        specific = per_driver[base["driver"]]
        unknown = sorted(set(extra) - set(specific))
        if unknown:  # name every key this entry may have, the common ones too
            known = ", ".join(sorted({**common, **specific}))
            raise self.fail(f"{where}.{unknown[0]}", f"unknown key (known: {known})")
        options = self.section(where, extra, specific)
        return base, options


def load(path: str | Path) -> Config:
    """Read and validate a configuration file; every fault is a ConfigError."""
    path = str(path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: no such file") from err
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    return parse(raw, path)


def parse(raw: dict[str, Any], path: str = "<config>") -> Config:
    r = _Reader(path)
    top = {
        "sampling": dict,
        "estimator": dict,
        "emitter": dict,
        "state": dict,
        "fusion": dict,
        "integrity": dict,
        "alerts": dict,
        "ins": list,
        "output": list,
    }
    unknown = sorted(set(raw) - set(top))
    if unknown:
        raise r.fail(unknown[0], f"unknown section (known: {', '.join(sorted(top))})")
    for key, kind in top.items():
        if key in raw and not isinstance(raw[key], kind):
            shape = f"[{key}]" if kind is dict else f"[[{key}]]"
            raise r.fail(key, f"must be written as {shape}")
    sampling = SamplingConfig(**r.section("sampling", raw.get("sampling", {}), SAMPLING))
    estimator = EstimatorConfig(**r.section("estimator", raw.get("estimator", {}), ESTIMATOR))
    emitter = EmitterConfig(**r.section("emitter", raw.get("emitter", {}), EMITTER))
    state = StateConfig(**r.section("state", raw.get("state", {}), STATE))
    fusion = FusionConfig(**r.section("fusion", raw.get("fusion", {}), FUSION))
    integrity = IntegrityConfig(**r.section("integrity", raw.get("integrity", {}), INTEGRITY))
    alerts = AlertsConfig(**r.section("alerts", raw.get("alerts", {}), ALERTS))
    if sampling.window < sampling.interval:
        raise r.fail("sampling.window", f"must be >= sampling.interval ({sampling.interval:g})")

    ins_raw = raw.get("ins", [])
    if len(ins_raw) < 2:
        raise r.fail("ins", f"at least two [[ins]] are needed, found {len(ins_raw)}")
    if len(ins_raw) > 9:
        raise r.fail("ins", f"at most nine [[ins]] fit the sentences' INS index, found {len(ins_raw)}")
    ins: list[InsConfig] = []
    for i, entry in enumerate(ins_raw, start=1):
        base, options = r.by_driver(f"ins[{i}]", entry, INS_COMMON, INS_BY_DRIVER)
        ins.append(
            InsConfig(
                name=base["name"] or f"INS-{i}",
                driver=base["driver"],
                apriori=(base["apriori_lat"], base["apriori_lon"], base["apriori_hdg"]),
                options=options,
            )
        )
    names = [e.name for e in ins]
    if len(set(names)) != len(names):
        raise r.fail("ins.name", f"names must differ: {names}")
    n2k = [(e.interface, e.channel, e.source) for e in ins if e.driver == "nmea2000"]
    if len(set(n2k)) != len(n2k):
        raise r.fail("ins.source", "two [[ins]] on the same CAN bus have the same source address")

    outputs: list[OutputConfig] = []
    for i, entry in enumerate(raw.get("output", []), start=1):
        base, options = r.by_driver(f"output[{i}]", entry, OUTPUT_COMMON, OUTPUT_BY_DRIVER)
        outputs.append(
            OutputConfig(
                driver=base["driver"],
                queue=base["queue"],
                sentences=tuple(base["sentences"]),
                options=options,
            )
        )
    return Config(
        path=path,
        sampling=sampling,
        estimator=estimator,
        emitter=emitter,
        ins=tuple(ins),
        outputs=tuple(outputs),
        state=state,
        fusion=fusion,
        integrity=integrity,
        alerts=alerts,
    )
