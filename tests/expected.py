"""What the tests compute on their own: NMEA lines they write, and the issue's formulas over
what they wrote, in plain numpy/scipy, independent of trinav's estimator."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import stats

K3 = {"lat": 1.32, "lon": 1.49, "hdg": 1.49}


def cks(body: str) -> str:
    x = 0
    for ch in body.encode("ascii"):
        x ^= ch
    return f"{x:02X}"


def line(body: str) -> str:
    return f"${body}*{cks(body)}\r\n"


def _tod(t: float) -> str:
    g = time.gmtime(math.floor(t))
    return f"{g.tm_hour:02d}{g.tm_min:02d}{g.tm_sec + (t - math.floor(t)):05.2f}"


def shows_tick(text: str, t: float) -> bool:
    """The output has a $PTNVA of the tick at UNIX time ``t``: the daemon has emitted it."""
    return f"$PTNVA,{_tod(t)}," in text


def _latlon(lat: float, lon: float) -> tuple[str, str]:
    la, lo = abs(lat), abs(lon)
    lat_s = f"{int(la):02d}{(la - int(la)) * 60:09.6f},{'N' if lat >= 0 else 'S'}"
    lon_s = f"{int(lo):03d}{(lo - int(lo)) * 60:09.6f},{'E' if lon >= 0 else 'W'}"
    return lat_s, lon_s


def written(lat: float, lon: float) -> tuple[float, float]:
    """The position as the receiver reads it back from the 6-decimal minutes we write."""
    lat_s, lon_s = _latlon(lat, lon)
    a, ns = lat_s.split(",")
    b, ew = lon_s.split(",")
    la = int(a[:2]) + float(a[2:]) / 60
    lo = int(b[:3]) + float(b[3:]) / 60
    return (-la if ns == "S" else la), (-lo if ew == "W" else lo)


def gga(t: float, lat: float, lon: float, talker: str = "IN", quality: int = 1) -> str:
    la, lo = _latlon(lat, lon)
    return line(f"{talker}GGA,{_tod(t)},{la},{lo},{quality},08,1.0,10.0,M,,,,")


def rmc(t: float, lat: float, lon: float, talker: str = "IN", status: str = "A") -> str:
    la, lo = _latlon(lat, lon)
    date = time.strftime("%d%m%y", time.gmtime(math.floor(t)))
    return line(f"{talker}RMC,{_tod(t)},{status},{la},{lo},12.0,45.0,{date},,,A")


def hdt(heading: float, talker: str = "IN") -> str:
    return line(f"{talker}HDT,{heading:.3f},T")


def wrap180(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def radii(lat_deg: float) -> tuple[float, float]:
    a, e2 = 6378137.0, 6.69437999014e-3
    s2 = math.sin(math.radians(lat_deg)) ** 2
    return a * (1 - e2) / (1 - e2 * s2) ** 1.5, a / math.sqrt(1 - e2 * s2)


def k_pearson(p: float, e: float) -> float:
    q = (1 + p) / 2
    e = max(e, -1.98)
    if abs(e) < 1e-6:
        return float(stats.norm.ppf(q))
    if e < 0:
        a = (-6 / e - 3) / 2
        return float((stats.beta.ppf(q, a, a) - 0.5) / math.sqrt(1 / (4 * (2 * a + 1))))
    nu = 4 + 6 / e
    return float(stats.t.ppf(q, nu) / math.sqrt(nu / (nu - 2)))


def k_hm(p: float, n: int, interval: float, corr: float | None, window: np.ndarray | None = None) -> float:
    """L's widening T = t_ν((1 + p)/2) / z((1 + p)/2), ν from correlation_interval, or (unset)
    from the window's autocorrelation about zero: ν = n / D, D = 1 + 2 Σ_k r_k²/(1 − k/n),
    r_k = Σ x_i x_{i+k} / Σ x² over every lag (the tests' windows are at most 127 samples,
    so the estimator recomputes ν at every tick)."""
    if corr is not None:
        nu = max(1.0, min(n, n * interval / corr))
    elif window is None or n < 3 or float(np.sum(window**2)) <= 0.0:
        nu = float(max(n, 1))
    else:
        c0 = float(np.sum(window**2))
        r = [float(np.sum(window[:-k] * window[k:])) / c0 for k in range(1, n)]
        d = 1.0 + 2.0 * sum(rk * rk / (1 - k / n) for k, rk in enumerate(r, start=1))
        nu = n / max(d, 1.0)
    q = (1 + p) / 2
    return float(stats.t.ppf(q, max(nu, 1.0)) / stats.norm.ppf(q))


@dataclass
class Expected:
    n: int
    m: dict[str, float]
    e: dict[str, float]
    r: float
    lim: dict[str, float]


def expected_indices(
    lat: np.ndarray,
    lon: np.ndarray,
    hdg: np.ndarray,
    *,
    interval: float,
    window_ticks: int,
    p: float = 0.95,
    corr_interval: float | None = None,
    horizon_ticks: int = 10**9,
    min_samples: int = 10,
) -> list[list[Expected | None]]:
    """Indices at every tick i (rows) for every INS j (columns), from the values at the
    ticks (arrays of shape (n_ins, n_ticks)), all three INS valid at every tick."""
    n_ins, n_ticks = lat.shape
    lat_mean = lat.mean(axis=0)
    lon_ref = lon[0]
    dlon = wrap180(lon - lon_ref)
    north = np.empty_like(lat)
    east = np.empty_like(lat)
    for i in range(n_ticks):
        m_r, n_r = radii(lat_mean[i])
        north[:, i] = np.radians(lat[:, i] - lat_mean[i]) * m_r
        east[:, i] = np.radians(dlon[:, i] - dlon[:, i].mean()) * n_r * math.cos(math.radians(lat_mean[i]))
    hd = wrap180(hdg - hdg[0])
    dh = wrap180(hd - hd.mean(axis=0))
    x = {"lat": K3["lat"] * north, "lon": K3["lon"] * east, "hdg": K3["hdg"] * dh}
    out: list[list[Expected | None]] = []
    e_hist: dict[tuple[int, str], list[tuple[int, float]]] = {}
    for i in range(n_ticks):
        row: list[Expected | None] = []
        lo = max(0, i - window_ticks + 1)
        for j in range(n_ins):
            n = i - lo + 1
            m, e, lim = {}, {}, {}
            for c in ("lat", "lon", "hdg"):
                w = x[c][j, lo : i + 1]
                s2 = float(np.sum(w**2))
                m[c] = math.sqrt(s2 / (n - 1.45)) if n > 1.45 else float("nan")
                e[c] = n * float(np.sum(w**4)) / s2**2 - 3 if s2 > 0 else float("nan")
                hist = e_hist.setdefault((j, c), [])
                if n >= min_samples:
                    hist.append((i, e[c]))
                recent = [v for (k, v) in hist if k > i - horizon_ticks]
                lim[c] = (
                    k_pearson(p, max(recent)) * k_hm(p, n, interval, corr_interval, w) * m[c]
                    if recent
                    else float("nan")
                )
            wn, we = x["lat"][j, lo : i + 1], x["lon"][j, lo : i + 1]
            r = float(np.sum(wn * we) / math.sqrt(np.sum(wn**2) * np.sum(we**2)))
            row.append(Expected(n, m, e, r, lim))
        out.append(row)
    return out


def parse_tnv(text: str) -> list[dict[str, str]]:
    """The $PTNVA/$PTNVL lines of an output, checksums verified, as dicts of fields."""
    names = {
        "PTNVA": ["time", "ins", "n", "m_lat", "m_lon", "m_hdg", "E_lat", "E_lon", "E_hdg", "r", "status"],
        "PTNVL": ["time", "ins", "P", "L_lat", "L_lon", "L_hdg", "status"],
    }
    out = []
    for raw in text.splitlines():
        raw = raw.strip()
        if not raw.startswith("$PTNV") or "*" not in raw:
            continue
        body, given = raw[1:].rsplit("*", 1)
        assert cks(body) == given.upper(), raw
        fields = body.split(",")
        if fields[0] in names:
            out.append({"kind": fields[0], **dict(zip(names[fields[0]], fields[1:], strict=True))})
    return out


def close(text: str, value: float, decimals: int) -> bool:
    """The printed field equals the value to its printed precision."""
    return abs(float(text) - value) <= 0.5 * 10**-decimals + 1e-9


def check_tnv_ticks(
    text: str,
    values: dict[float, list[tuple[float, float, float]]],
    *,
    interval: float,
    window_ticks: int,
    min_samples: int,
) -> int:
    """Every PTNVA/PTNVL of a tick the test fed (``values``: tick time → (lat, lon, hdg) per
    INS as written) against the formulas over what was written; returns the A rows checked."""
    rows = [r for r in parse_tnv(text) if r["kind"] == "PTNVA"]
    limits = [r for r in parse_tnv(text) if r["kind"] == "PTNVL"]
    day = math.floor(min(values) / 86400) * 86400

    def tick_time(hhmmss: str) -> float:
        return day + int(hhmmss[:2]) * 3600 + int(hhmmss[2:4]) * 60 + float(hhmmss[4:])

    # a tick the daemon sampled shows in any INS's PTNVA (n > 0): one line lost on a loaded
    # machine (a write timeout to the pty) must not drop the tick from the window count
    sampled = {tick_time(r["time"]) for r in rows if int(r["n"]) > 0}
    ticks = sorted(sampled & set(values))
    assert ticks, text[-500:]
    sent = np.array([[values[t][j] for t in ticks] for j in range(3)])  # (ins, tick, channel)
    expected = expected_indices(
        sent[:, :, 0], sent[:, :, 1], sent[:, :, 2], interval=interval, window_ticks=window_ticks,
        min_samples=min_samples,
    )  # fmt: skip
    checked = 0
    # PTNVL paired with its PTNVA by (time, INS), not by position in the output
    limit_of = {(r["time"], r["ins"]): r for r in limits}
    for a in rows:
        lim = limit_of.get((a["time"], a["ins"]))
        t = tick_time(a["time"])
        if t not in ticks:
            continue
        e = expected[ticks.index(t)][int(a["ins"]) - 1]
        assert e is not None and int(a["n"]) == e.n, (a, e)
        if e.n < min_samples:
            assert a["status"] == "V", a
            continue
        # A, or D: the integrity layer marks healthy INS doubtful at its false_alarm rate; the
        # numbers are the formulas' either way (three INS at every tick here, so never P)
        assert a["status"] in ("A", "D"), a
        assert close(a["m_lat"], e.m["lat"], 2) and close(a["m_lon"], e.m["lon"], 2), (a, e)
        assert close(a["m_hdg"], e.m["hdg"], 3) and close(a["r"], e.r, 3), (a, e)
        assert close(a["E_lat"], e.e["lat"], 2) and close(a["E_hdg"], e.e["hdg"], 2), (a, e)
        if lim is not None:
            assert lim["status"] == a["status"], lim
            assert close(lim["L_lat"], e.lim["lat"], 2) and close(lim["L_hdg"], e.lim["hdg"], 3), (lim, e)
        checked += 1
    return checked
