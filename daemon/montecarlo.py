"""Monte-Carlo validation of the method on the simulator, where the true errors are known.

For an error law (gaussian, schuler = arcsine-like, heavy = Student-t tails), a window of n
ticks and an estimation method (the seed's "paper" k, or "grubbs"), ``trial`` simulates
``runs`` independent voyages of n ticks, feeds the estimator the INS's fixes at the ticks
(exactly the pure estimator ``analyze`` uses), and compares:

* the estimated RMSE m_y at the last tick with the true RMSE (the model's ensemble RMS):
  bias = mean(m_y / m − 1), spread = std(m_y / m), per INS and channel;
* the limiting error L with the true error at every tick once n ≥ min_samples: coverage =
  the fraction of |error| ≤ L, which should be at least P.

``python -m trinav.montecarlo`` prints the Monte-Carlo table of the README.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trinav.config import parse
from trinav.estimator import Estimator
from trinav.records import InsFix, Sample
from trinav.simulator import DEFAULT_MODELS, ErrorModel, simulate

START = 1765584000.0  # 2025-12-13 00:00 UTC
CHANNELS = ("lat", "lon", "hdg")


@dataclass(frozen=True, slots=True)
class Trial:
    law: str
    n: int
    method: str
    runs: int
    ratio: np.ndarray  # (runs, n_ins, 3): m_y / true RMSE at the last tick
    covered: np.ndarray  # (runs, n_ins, 3): fraction of ticks with |error| ≤ L
    probability: float

    def bias(self) -> np.ndarray:
        """(n_ins, 3): mean(m_y/m) − 1."""
        return np.asarray(self.ratio.mean(axis=0) - 1.0)

    def spread(self) -> np.ndarray:
        return np.asarray(self.ratio.std(axis=0, ddof=1))

    def coverage(self) -> np.ndarray:
        """(3,): the fraction of true errors within L, pooled over runs and INS."""
        return np.asarray(self.covered.mean(axis=(0, 1)))

    def coverage_margin(self, sigmas: float = 3.0) -> np.ndarray:
        """``sigmas`` standard errors of the pooled coverage, from its spread between runs (the
        ticks of one run are correlated, the runs are independent)."""
        per_run = self.covered.mean(axis=1)  # (runs, 3)
        return np.asarray(sigmas * per_run.std(axis=0, ddof=1) / math.sqrt(self.runs))


def _config(n: int, interval: float, method: str) -> dict[str, Any]:
    return {
        "sampling": {"interval": interval, "window": n * interval, "max_age": 1.0, "min_samples": 10},
        "estimator": {"method": method},
        "ins": [{"driver": "nmea0183", "port": "/dev/null"} for _ in range(3)],
    }


def trial(
    law: str,
    n: int,
    runs: int,
    method: str = "paper",
    models: Sequence[ErrorModel] = DEFAULT_MODELS,
    interval: float = 3600.0,
    seed: int = 1000,
) -> Trial:
    cfg = parse(_config(n, interval, method))
    applied = [m.under(law) for m in models]
    truth = np.array([[m.rms(c) for c in CHANNELS] for m in applied])  # (n_ins, 3)
    ratio = np.empty((runs, len(models), 3))
    covered = np.empty((runs, len(models), 3))
    for r in range(runs):
        voyage = simulate(START, n * interval, 1.0 / interval, seed=seed + r, models=models, law=law)
        est = Estimator(len(models), cfg.estimator, cfg.sampling)
        lat, lon, hdg = voyage.lat.tolist(), voyage.lon.tolist(), voyage.hdg.tolist()
        errors = (voyage.err_north_m, voyage.err_east_m, voyage.err_hdg_deg)
        inside = np.zeros((len(models), 3))
        counted = 0
        indices = []
        for i, t in enumerate(voyage.t.tolist()):
            fixes = tuple(InsFix(lat[j][i], lon[j][i], hdg[j][i]) for j in range(len(models)))
            indices = est.update(Sample(t, fixes))
            if indices[0].n < cfg.sampling.min_samples:
                continue
            counted += 1
            for j, ix in enumerate(indices):
                for c, ch in enumerate((ix.lat, ix.lon, ix.hdg)):
                    inside[j, c] += abs(errors[c][j, i]) <= (ch.limiting_error or 0.0)
        covered[r] = inside / max(counted, 1)
        for j, ix in enumerate(indices):
            for c, ch in enumerate((ix.lat, ix.lon, ix.hdg)):
                ratio[r, j, c] = (ch.rmse or math.nan) / truth[j, c]
    return Trial(law, n, method, runs, ratio, covered, cfg.estimator.probability)


def _col(a: np.ndarray, c: int, signed: bool = False) -> str:
    return "/".join(f"{v:+.2f}" if signed else f"{v:.2f}" for v in a[:, c])


def table(
    runs: int = 200, ns: Sequence[int] = (24, 96, 192), methods: Sequence[str] = ("paper", "grubbs")
) -> str:
    rows = [
        "| law | n | method | bias m_y/m − 1, lat (INS 1/2/3) | spread, lat | bias, lon | spread, lon "
        "| coverage of L (lat/lon/hdg) ± 3 s.e. |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for law in ("gaussian", "schuler", "heavy"):
        for n in ns:
            for method in methods:
                tr = trial(law, n, runs, method)
                b, s, cov, margin = tr.bias(), tr.spread(), tr.coverage(), tr.coverage_margin()

                rows.append(
                    f"| {law} | {n} | {method} | {_col(b, 0, True)} | {_col(s, 0)} | {_col(b, 1, True)} "
                    f"| {_col(s, 1)} | "
                    + "/".join(f"{c:.3f}" for c in cov)
                    + f" ± {max(margin):.3f} |"
                )
    return "\n".join(rows)


if __name__ == "__main__":
    print(table(int(sys.argv[1]) if len(sys.argv) > 1 else 200))
