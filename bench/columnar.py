"""A prototype, for the benchmark only: how fast a columnar parse of a 1 MiB chunk can be in
Python (one regex pass per chunk in C, numpy conversions per column, numpy checksums),
against drivers/nmea0183.py's per-line path.  Not used by trinav: it measures the floor of
the change proposed in bench/README.md ("Where the time goes").

Handles the benchmark's sentences (GGA, RMC, HDT of any talker) with the driver's rules
that matter for the cost: checksum verified, GGA quality 0 / RMC status V dropped, date from
RMC, HDT timed by its epoch's last timed sentence.
"""

from __future__ import annotations

import calendar
import re
import time
from pathlib import Path

import numpy as np

CHUNK = 1 << 20
# one alternation, fields captured by position; anything else in the chunk is skipped
_LINE = re.compile(
    rb"\$(?:..(?:"
    rb"GGA,(\d{6}(?:\.\d+)?),(\d{4}\.\d+),([NS]),(\d{5}\.\d+),([EW]),([0-9])[^*\r\n]*"
    rb"|RMC,(\d{6}(?:\.\d+)?),([AV]),(\d{4}\.\d+),([NS]),(\d{5}\.\d+),([EW]),[^,]*,[^,]*,(\d{6})[^*\r\n]*"
    rb"|HDT,(\d{1,3}(?:\.\d+)?),T"
    rb"))\*([0-9A-F]{2})\r?$",
    re.M,
)


def _deg(text: np.ndarray, deg_digits: int) -> np.ndarray:
    v = text.astype(np.float64)  # ddmm.mmmmmm as one number
    d = np.floor(v / 100.0)
    return d + (v - 100.0 * d) / 60.0


def _tod(text: np.ndarray) -> np.ndarray:
    v = text.astype(np.float64)  # hhmmss.ss
    h = np.floor(v / 10000.0)
    m = np.floor((v - 10000.0 * h) / 100.0)
    return h * 3600.0 + m * 60.0 + (v - 10000.0 * h - 100.0 * m)


def parse_chunk(chunk: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """(times, lat, lon, heading) columns of one INS's chunk (NaN where not given), lines seen."""
    spans = []
    groups = []
    for m in _LINE.finditer(chunk):
        spans.append((m.start() + 1, m.start(15) - 1))  # between '$' and '*'
        groups.append(m.groups())
    if not groups:
        return np.empty(0), np.empty(0), np.empty(0), np.empty(0), 0
    n = len(groups)
    cols = list(zip(*groups, strict=True))
    # checksums: XOR between '$' and '*' for all lines at once
    arr = np.frombuffer(chunk, dtype=np.uint8)
    starts = np.fromiter((s for s, _ in spans), np.int64, n)
    ends = np.fromiter((e for _, e in spans), np.int64, n)
    idx = np.empty(2 * n, np.int64)
    idx[0::2], idx[1::2] = starts, ends
    arr2 = np.append(arr, np.uint8(0))
    got = np.bitwise_xor.reduceat(arr2, idx)[0::2]
    given = np.array([int(c, 16) for c in cols[14]], dtype=np.uint8)
    ok = got == given
    is_gga = np.array([c is not None for c in cols[0]])
    is_rmc = np.array([c is not None for c in cols[6]])
    is_hdt = ~(is_gga | is_rmc)

    def col(i: int, mask: np.ndarray, fill: bytes = b"0") -> np.ndarray:
        return np.array([c if c is not None else fill for c in cols[i]], dtype="S16")

    tod = np.where(is_gga, _tod(col(0, is_gga)), np.where(is_rmc, _tod(col(6, is_rmc)), np.nan))
    lat = np.where(is_gga, _deg(col(1, is_gga), 2), _deg(col(8, is_rmc), 2))
    lon = np.where(is_gga, _deg(col(3, is_gga), 3), _deg(col(10, is_rmc), 3))
    south = np.array([(a or b) == b"S" for a, b in zip(cols[2], cols[9], strict=True)])
    west = np.array([(a or b) == b"W" for a, b in zip(cols[4], cols[11], strict=True)])
    lat = np.where(south, -lat, lat)
    lon = np.where(west, -lon, lon)
    valid_pos = (is_gga & (col(5, is_gga) != b"0")) | (is_rmc & (col(7, is_rmc, b"V") == b"A"))
    heading = np.where(is_hdt, col(13, is_hdt).astype(np.float64), np.nan)
    # dates: one timegm per distinct RMC date of the chunk
    dates = {
        d: float(calendar.timegm((2000 + int(d[4:6]), int(d[2:4]), int(d[0:2]), 0, 0, 0)))
        for d in set(cols[12])
        if d is not None
    }
    day = np.array([dates[d] if d is not None else np.nan for d in cols[12]])
    day = _ffill(day)
    t = day + _ffill(tod)  # HDT: the epoch's last timed sentence (the log rule)
    keep = ok & (valid_pos | is_hdt)
    lat = np.where(valid_pos, lat, np.nan)
    lon = np.where(valid_pos, lon, np.nan)
    return t[keep], lat[keep], lon[keep], heading[keep], n


def _ffill(a: np.ndarray) -> np.ndarray:
    idx = np.where(np.isnan(a), 0, np.arange(a.size))
    np.maximum.accumulate(idx, out=idx)
    return a[idx]


def parse_file(path: Path) -> tuple[int, int]:
    lines = readings = 0
    with path.open("rb") as fh:
        rest = b""
        while block := fh.read(CHUNK):
            data = rest + block
            cut = data.rfind(b"\n") + 1
            rest, data = data[cut:], data[:cut]
            t, _, _, _, n = parse_chunk(data)
            lines += n
            readings += t.size
    return lines, readings


if __name__ == "__main__":
    import sys

    paths = [Path(p) for p in sys.argv[1:]]
    start = time.perf_counter()
    total = [parse_file(p) for p in paths]
    wall = time.perf_counter() - start
    lines = sum(x[0] for x in total)
    print(
        f"columnar parse: {lines} lines, {sum(x[1] for x in total)} readings in {wall:.2f} s "
        f"= {wall / max(lines, 1) * 1e6:.2f} µs/line"
    )


# --- the all-numpy variant: no Python per line at all ------------------------------------------
_HEX = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    _HEX[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEX[_c] = 10 + _i
_GGA, _RMC, _HDT = (int.from_bytes(k, "big") for k in (b"GGA", b"RMC", b"HDT"))
_WIDTH = 16  # longest numeric field handled


def _numbers(
    arr: np.ndarray, a: np.ndarray, b: np.ndarray, skip: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decimal fields arr[a+skip:b] as float (integer mantissa / 10**k: bit-identical to
    float(text), both operands being exact), their leading ``skip`` digits as an int, and ok."""
    n = a.size
    j = np.arange(_WIDTH)
    idx = a[:, None] + j[None, :]
    inside = idx < b[:, None]
    chars = arr[np.minimum(idx, arr.size - 1)].astype(np.int64)
    digit = (chars >= 48) & (chars <= 57)
    dot = chars == 46
    ok = np.all(~inside | digit | dot, axis=1) & (np.sum(dot & inside, axis=1) <= 1) & (b >= a + max(skip, 1))
    head = np.zeros(n, np.int64)
    for k in range(skip):
        head = head * 10 + (chars[:, k] - 48)
    part = inside & (j[None, :] >= skip) & digit
    after_dot = np.cumsum(dot & inside, axis=1) > 0
    frac_digits = np.sum(part & after_dot, axis=1)
    # mantissa: Horner over the digits of the part, left to right
    mant = np.zeros(n, np.int64)
    for k in range(skip, _WIDTH):
        use = part[:, k]
        mant = np.where(use, mant * 10 + (chars[:, k] - 48), mant)
    value = mant / (10.0**frac_digits)
    return value, head, ok


def parse_chunk_numpy(
    chunk: bytes, carry: dict[str, float] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """``carry`` holds the date and the last timed sentence's time of day across chunks."""
    carry = carry if carry is not None else {}
    arr = np.frombuffer(chunk, dtype=np.uint8)
    nl = np.flatnonzero(arr == 10)
    if nl.size == 0:
        return np.empty(0), np.empty(0), np.empty(0), np.empty(0), 0
    starts = np.concatenate(([0], nl[:-1] + 1))
    eol = nl - (arr[nl - 1] == 13)
    star = eol - 3
    ok = (arr[starts] == 36) & (star > starts + 6) & (arr[np.maximum(star, 0)] == 42)
    s, st = starts[ok], star[ok]
    # checksums, all lines at once
    idx = np.empty(2 * s.size, np.int64)
    idx[0::2], idx[1::2] = s + 1, st
    xor = np.bitwise_xor.reduceat(np.append(arr, np.uint8(0)), idx)[0::2]
    given = (_HEX[arr[st + 1]].astype(np.int64) << 4) | _HEX[arr[st + 2]]
    good = xor == given
    code = (arr[s + 3].astype(np.int64) << 16) | (arr[s + 4].astype(np.int64) << 8) | arr[s + 5]
    # field k of a line: between its k-th and (k+1)-th comma, before the '*'
    commas = np.flatnonzero(arr == 44)
    first = np.searchsorted(commas, s)

    def field(k: int, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i0 = np.minimum(first[rows] + k - 1, commas.size - 1)
        i1 = np.minimum(first[rows] + k, commas.size - 1)
        a = commas[i0] + 1
        b = np.where(i1 > i0, commas[i1], st[rows])
        b = np.minimum(b, st[rows])
        present = commas[i0] < st[rows]
        return a, b, present

    n = s.size
    t = np.full(n, np.nan)
    lat = np.full(n, np.nan)
    lon = np.full(n, np.nan)
    hdg = np.full(n, np.nan)
    day = np.full(n, np.nan)
    valid = np.zeros(n, bool)
    for kind, f_time, f_lat in ((_GGA, 1, 2), (_RMC, 1, 3)):
        rows = np.flatnonzero(good & (code == kind))
        if rows.size == 0:
            continue
        a, b, _ = field(f_time, rows)
        sec, hm, ok_t = _numbers(arr, a, b, skip=4)
        tod = (hm // 100) * 3600 + (hm % 100) * 60 + sec
        a, b, _ = field(f_lat, rows)
        minutes, deg, ok_la = _numbers(arr, a, b, skip=2)
        la = deg + minutes / 60.0
        a, b, _ = field(f_lat + 1, rows)
        la = np.where(arr[a] == 83, -la, la)
        a, b, _ = field(f_lat + 2, rows)
        minutes, deg, ok_lo = _numbers(arr, a, b, skip=3)
        lo = deg + minutes / 60.0
        a, b, _ = field(f_lat + 3, rows)
        lo = np.where(arr[a] == 87, -lo, lo)
        if kind == _GGA:
            a, _, _ = field(6, rows)
            fix = (arr[a] >= 49) & (arr[a] <= 57)
        else:
            a, _, _ = field(2, rows)
            fix = arr[a] == 65
            a, b, _ = field(9, rows)
            _, ddmmyy, ok_d = _numbers(arr, a, b, skip=6)
            uniq, inv = np.unique(ddmmyy, return_inverse=True)
            starts_of = np.array(
                [
                    calendar.timegm((2000 + int(u % 100), int(u // 100 % 100), int(u // 10000), 0, 0, 0))
                    for u in uniq
                ],
                dtype=np.float64,
            )
            day[rows] = np.where(ok_d, starts_of[inv], np.nan)
        t[rows] = tod
        lat[rows], lon[rows] = la, lo
        valid[rows] = fix & ok_t & ok_la & ok_lo
    rows = np.flatnonzero(good & (code == _HDT))
    a, b, _ = field(1, rows)
    h, _, ok_h = _numbers(arr, a, b)
    hdg[rows] = np.where(ok_h & (h < 360.0), h, np.nan)
    # the previous chunk's date and last time of day lead this one
    t = np.concatenate(([carry.get("tod", np.nan)], t))
    day = np.concatenate(([carry.get("day", np.nan)], day))
    timed = np.where(np.isnan(t), 0, np.arange(n + 1))
    np.maximum.accumulate(timed, out=timed)
    day = _ffill(day)
    tod = t[timed]
    carry["tod"], carry["day"] = float(tod[-1]), float(day[-1])
    when = (day + tod)[1:]  # HDT: the time of the epoch's last timed sentence
    keep = good & (valid | ~np.isnan(hdg))
    return (
        when[keep],
        np.where(valid, lat, np.nan)[keep],
        np.where(valid, lon, np.nan)[keep],
        hdg[keep],
        int(nl.size),
    )


def parse_file_numpy(path: Path) -> tuple[int, int]:
    lines = readings = 0
    carry: dict[str, float] = {}
    with path.open("rb") as fh:
        rest = b""
        while block := fh.read(CHUNK):
            data = rest + block
            cut = data.rfind(b"\n") + 1
            rest, data = data[cut:], data[:cut]
            t, _, _, _, n = parse_chunk_numpy(data, carry)
            lines += n
            readings += t.size
    return lines, readings


# --- a columnar offline sampler over those columns ---------------------------------------------
def _wrap180(a: np.ndarray) -> np.ndarray:
    """As trinav.estimator.wrap180, elementwise (fmod, then one correction)."""
    r = np.fmod(a, 360.0)
    r = np.where(r <= -180.0, r + 360.0, r)
    return np.where(r > 180.0, r - 360.0, r)


def _track_columns(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Readings of one kind in time order as _Track keeps them: a later reading of the same
    time replaces the value, an older one is dropped."""
    keep = np.isfinite(v[:, 0]) if v.ndim == 2 else np.isfinite(v)
    t, v = t[keep], v[keep]
    newest = np.maximum.accumulate(t) if t.size else t
    forward = t >= newest  # not older than what came before
    t, v = t[forward], v[forward]
    last_of_time = np.append(t[1:] != t[:-1], True)  # the last of equal times wins
    return t[last_of_time], v[last_of_time]


def sample_at(
    t: np.ndarray, v: np.ndarray, ticks: np.ndarray, max_age: float, angular: tuple[bool, ...]
) -> np.ndarray:
    """_Track.at for every tick at once: (ticks, dims), NaN where missing."""
    v = v.reshape(v.shape[0], -1)
    out = np.full((ticks.size, v.shape[1]), np.nan)
    if t.size == 0:
        return out
    before = np.searchsorted(t, ticks, side="right") - 1
    has = (before >= 0) & (ticks - t[np.maximum(before, 0)] <= max_age)
    b = np.maximum(before, 0)
    a_idx = np.minimum(b + 1, t.size - 1)
    t0, t1 = t[b], t[a_idx]
    interp = has & (t0 != ticks) & (before + 1 < t.size) & (t1 - ticks <= max_age)
    w = np.where(interp, (ticks - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0)
    for k, wraps in enumerate(angular):
        v0, v1 = v[b, k], v[a_idx, k]
        d = _wrap180(v1 - v0) if wraps else v1 - v0
        out[:, k] = np.where(interp, v0 + w * d, v0)
    out[~has] = np.nan
    return out


def analyze_columns(paths: list[Path], interval: float, max_age: float) -> tuple[np.ndarray, np.ndarray]:
    """Every tick's fixes (ticks, n_ins, 3: lat, lon, heading) from the logs, as the sampler
    would give them in analyze (no gaps handled: the prototype's data have none)."""
    columns = []
    for path in paths:
        parts: list[list[np.ndarray]] = [[], [], [], []]
        carry: dict[str, float] = {}
        with path.open("rb") as fh:
            rest = b""
            while block := fh.read(CHUNK):
                data = rest + block
                cut = data.rfind(b"\n") + 1
                rest, data = data[cut:], data[:cut]
                for acc, col in zip(parts, parse_chunk_numpy(data, carry)[:4], strict=True):
                    acc.append(col)
        columns.append([np.concatenate(p) for p in parts])
    first = min(float(c[0][0]) for c in columns)
    latest = max(float(c[0].max()) for c in columns)
    start = (np.floor(first / interval + 1e-9) + 1) * interval
    ticks = np.arange(start, latest + max_age + 1e-9, interval)
    fixes = np.full((ticks.size, len(paths), 3), np.nan)
    for j, (t, lat, lon, hdg) in enumerate(columns):
        pos = ~np.isnan(lat)
        tp, vp = _track_columns(t[pos], np.stack([lat[pos], lon[pos]], axis=1))
        th, vh = _track_columns(t[~pos], hdg[~pos])
        p = sample_at(tp, vp, ticks, max_age, (False, True))
        h = sample_at(th, vh, ticks, max_age, (True,))
        fixes[:, j, 0] = p[:, 0]
        fixes[:, j, 1] = _wrap180(p[:, 1])
        hh = np.fmod(h[:, 0], 360.0)
        fixes[:, j, 2] = np.where(hh < 0, hh + 360.0, hh)
    return ticks, fixes
