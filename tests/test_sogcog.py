"""Speed and course over ground, black-box: `trinav analyze` over three logs the test writes
(INS-1 and INS-2 with SOG/COG in RMC, INS-3 with an empty RMC SOG/COG and a VTG), its fused
RMC and VTG against the weighted means the test computes from what it wrote, with the
weights from the $PTNVA m values of the tick before each epoch (blend_time = 0: the
target weights at once)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trinav
from expected import gga, hdt, line, parse_tnv, rmc
from test_analyze import make_track

from trinav.core.sentences import RMC, VTG, unframe

SECONDS = 240
TRUE_SOG = 2.42  # kn, make_track's 1e-5°/s north and east at 59.9° N
TRUE_COG = 26.6
SOG_BIAS = (0.0, 1.5, 0.8)  # kn: the INS disagree, so that the weights show
COG_BIAS = (0.0, 6.0, 4.0)  # degrees


def motion_of(seed: int, seconds: int) -> tuple[np.ndarray, np.ndarray]:
    """(SOG kn, COG °) per INS and epoch as written (two decimals)."""
    rng = np.random.default_rng(seed)
    sog = np.array([TRUE_SOG + b + rng.normal(0, 0.1, seconds) for b in SOG_BIAS])
    cog = np.array([(TRUE_COG + b + rng.normal(0, 1.0, seconds)) % 360.0 for b in COG_BIAS])
    return np.round(sog, 2), np.round(cog, 2)


def rmc_with(t: float, lat: float, lon: float, sog: str, cog: str) -> str:
    """expected.rmc with these SOG and COG fields."""
    fields = unframe(rmc(t, lat, lon)).split(",")
    fields[7], fields[8] = sog, cog
    return line(",".join(fields))


def write_motion_logs(
    tmp: Path, seconds: int = SECONDS, seed: int = 5
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """The three logs, their epoch times and the SOG/COG written."""
    t, lat, lon, hdg = make_track(seconds, seed=seed)
    sog, cog = motion_of(seed, seconds)
    paths = []
    for j in range(3):
        path = tmp / f"ins{j + 1}.nmea"
        with open(path, "w", newline="") as fh:
            for i in range(seconds):
                s, c = f"{sog[j, i]:.2f}", f"{cog[j, i]:.2f}"
                if j < 2:
                    fh.write(rmc_with(t[i], lat[j, i], lon[j, i], s, c))
                else:  # RMC without them, then a VTG (timed by the RMC before it)
                    fh.write(rmc_with(t[i], lat[j, i], lon[j, i], "", ""))
                    fh.write(line(f"INVTG,{c},T,,M,{s},N,{float(s) * 1.852:.2f},K,A"))
                fh.write(gga(t[i], lat[j, i], lon[j, i]))
                fh.write(hdt(hdg[j, i]))
        paths.append(str(path))
    return paths, t, sog, cog


def analyze(tmp: Path, paths: list[str], kinds: list[str]) -> str:
    ins = "".join(f'[[ins]]\nname = "INS-{j}"\ndriver = "nmea0183"\nport = "/dev/null"\n' for j in (1, 2, 3))
    cfg = tmp / "trinav.toml"
    out = tmp / "fused.nmea"
    cfg.write_text(
        "[sampling]\ninterval = 10\nwindow = 120\nmax_age = 0.5\nmin_samples = 5\n"
        '[state]\npath = ""\n[fusion]\nblend_time = 0\n'
        + ins
        + f'[[output]]\ndriver = "file"\npath = "{out}"\nsentences = {json.dumps(kinds)}\n'
    )
    done = run_trinav("analyze", "--config", str(cfg), *paths)
    assert done.returncode == 0, done.stderr
    return out.read_text()


def day_seconds(hhmmss: object) -> float:
    text = str(hhmmss)
    return int(text[:2]) * 3600 + int(text[2:4]) * 60 + float(text[4:])


def expected_motion(weights: list[float], sog: list[float], cog: list[float]) -> tuple[float, float]:
    """SOG = Σ w·SOG, COG the direction of Σ w·SOG·(cos, sin) COG (daemon/core/fusion.py)."""
    speed = sum(w * s for w, s in zip(weights, sog, strict=True))
    north = sum(w * s * math.cos(math.radians(c)) for w, s, c in zip(weights, sog, cog, strict=True))
    east = sum(w * s * math.sin(math.radians(c)) for w, s, c in zip(weights, sog, cog, strict=True))
    return speed, math.degrees(math.atan2(east, north)) % 360.0


def position_weights(rows: list[dict[str, str]]) -> tuple[list[float], list[float]] | None:
    """(m_lat, m_lon) of the tick's PTNVA when all three are valid, else None."""
    if len(rows) != 3 or any(r["status"] != "A" for r in rows):
        return None
    return [float(r["m_lat"]) for r in rows], [float(r["m_lon"]) for r in rows]


def weights_of(m_lat: list[float], m_lon: list[float]) -> list[float]:
    """w_j ∝ 1/(m_lat² + m_lon²), the position weights (daemon/core/fusion.py)."""
    inv = [1.0 / (a**2 + b**2) for a, b in zip(m_lat, m_lon, strict=True)]
    return [w / sum(inv) for w in inv]


def motion_and_slack(
    m: tuple[list[float], list[float]] | None, sog: list[float], cog: list[float]
) -> tuple[float, float, float, float]:
    """(SOG, COG, and how far each may move as the m values, printed to 0.01, do: the sum of
    the changes from moving each m by 0.005)."""
    if m is None:
        speed, course = expected_motion([1 / 3] * 3, sog, cog)
        return speed, course, 0.0, 0.0
    speed, course = expected_motion(weights_of(*m), sog, cog)
    slack_s = slack_c = 0.0
    for channel in range(2):
        for j in range(3):
            moved = [list(m[0]), list(m[1])]
            moved[channel][j] += 0.005
            s2, c2 = expected_motion(weights_of(*moved), sog, cog)
            slack_s += abs(s2 - speed)
            slack_c += angle_diff(c2, course)
    return speed, course, slack_s, slack_c


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


@pytest.mark.timeout(120)
def test_fused_rmc_and_vtg_are_the_weighted_means_of_what_was_written(tmp_path: Path) -> None:
    paths, t, sog, cog = write_motion_logs(tmp_path)
    text = analyze(tmp_path, paths, ["RMC", "VTG", "TNVA"])
    index = {round(x % 86400.0): i for i, x in enumerate(t)}
    ticks: dict[int, list[dict[str, str]]] = {}
    for row in parse_tnv(text):
        if row["kind"] == "PTNVA":
            ticks.setdefault(round(day_seconds(row["time"])), []).append(row)
    rmcs = [RMC.parse(x)[1] for x in text.splitlines(keepends=True) if x.startswith("$INRMC")]
    vtgs = [VTG.parse(x)[1] for x in text.splitlines(keepends=True) if x.startswith("$INVTG")]
    assert len(rmcs) == len(vtgs) >= SECONDS - 2
    checked = 0
    errors: list[float] = []
    apart: list[float] = []  # |weighted − equal-weight SOG| where the weights are known
    for fused, vtg in zip(rmcs, vtgs, strict=True):
        epoch = round(day_seconds(fused["time"]))
        assert (vtg["sog"], vtg["cog"], vtg["mode"]) == (fused["sog"], fused["cog"], "E")
        assert vtg["sog_kmh"] == pytest.approx(round(float(str(fused["sog"])) * 1.852, 1), abs=0.11)
        weights = position_weights(ticks.get(epoch - epoch % 10, []))
        i = index[epoch]
        want_sog, want_cog, slack_s, slack_c = motion_and_slack(
            weights, sog[:, i].tolist(), cog[:, i].tolist()
        )
        # one decimal written (0.05), and the weights from m values printed to 0.01
        assert slack_s < 0.02 and slack_c < 0.1  # the printed m values say the weights closely
        assert fused["sog"] == pytest.approx(want_sog, abs=0.05 + slack_s + 1e-9), (epoch, weights)
        assert angle_diff(float(str(fused["cog"])), want_cog) <= 0.05 + slack_c + 1e-9, (epoch, weights)
        if weights is not None:
            checked += 1
            errors.append(float(str(fused["sog"])) - TRUE_SOG)
            equal = expected_motion([1 / 3] * 3, sog[:, i].tolist(), cog[:, i].tolist())[0]
            apart.append(abs(equal - want_sog))
    assert checked >= SECONDS - 70  # every epoch once the estimates are valid (after ~60 s)
    # the test can fail: with equal weights most of these epochs would be off by more
    assert sum(d > 0.1 for d in apart) >= checked // 2, sorted(apart)[:: max(1, len(apart) // 10)]
    print(
        f"\n{checked} epochs with 1/m² weights; fused SOG - truth ({TRUE_SOG} kn): mean "
        f"{np.mean(errors):+.3f} kn, RMS {math.sqrt(np.mean(np.square(errors))):.3f} kn; "
        f"equal weights would be {np.mean(apart):.3f} kn away on average"
    )
