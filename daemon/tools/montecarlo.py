"""The validation matrix: the real pipeline on simulated voyages whose true errors are known.

A row of the matrix is one setting (error law × σ ratio × common-mode ρ × method) and one
fault case (none; a step, a ramp or a standing offset on one INS).  For each of ``runs``
voyages the simulator (trinav.tools.simulator) draws the three INS's errors; a
:class:`trinav.core.pipeline.Pipeline`, the objects ``trinav analyze`` runs, is given the fixes at
every tick, ``_tick`` (indices and integrity marks) and then ``_epoch`` (the fused fix) at the
same time; what it says is compared with the truth.  Every figure of a row is a mean over the
runs with its standard error from the spread between runs (the ticks of one voyage are
correlated, the voyages are independent).  docs/validation.md defines each column.

The fault cases of one voyage share its errors: the step and ramp cases continue a copy of
the no-fault pipeline from the fault's onset (the same state a separate run would have), so
they differ from the no-fault row by the fault alone and cost only the ticks after it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from trinav.config import parse
from trinav.core.geometry import DEG, meridian_radius, prime_vertical_radius
from trinav.core.pipeline import Pipeline
from trinav.core.records import DOUBTFUL, INVALID, VALID, FusedFix, InsFix, Sample
from trinav.tools.simulator import ErrorModel, Fault, Voyage, simulate

Array = npt.NDArray[np.float64]

START = 1765584000.0  # 2025-12-13 00:00 UTC
CHANNELS = ("lat", "lon", "hdg")
ERROR_LAWS = ("white", "gauss_markov", "schuler", "student", "uniform")
RATIOS: tuple[tuple[float, float, float], ...] = ((1.0, 1.0, 1.0), (1.0, 2.0, 1.3), (1.0, 2.0, 4.0))
RHOS = (0.0, 0.3)
METHODS = ("paper", "grubbs")
STEP_SIZES = (3.0, 5.0, 10.0)  # × the INS's true RMSE, in north and in east
RAMP_PER_HOUR = 1.0  # × the INS's true RMSE per hour
OFFSET_SIZE = 5.0  # × the INS's true RMSE, from the first tick
CHI2_2DOF_95 = 5.991  # chi-square quantile, 2 degrees of freedom, P = 0.95: the GST 95 % ellipse
MARK_CODE = {VALID: 0, DOUBTFUL: 1, INVALID: 2}

# The INS type of the matrix: the simulator's default model (north RMSE 100 m, east 140 m,
# heading 0.038°) with the heading drift's time constant equal to the position's (4 h).
BASE_MODEL = ErrorModel(gm_tau_hdg_s=4 * 3600.0)


@dataclass(frozen=True, slots=True)
class Geometry:
    """Ticks, window and voyage length: the paper's setting at a tick well below the Schuler
    period (84.4 min = 8.4 ticks of 600 s, so the Schuler oscillation is not aliased)."""

    interval: float = 600.0  # s between ticks
    window: float = 86_400.0  # s of the estimator's window
    days: float = 3.0  # voyage length
    epochs_per_tick: int = 1  # fusion epochs (``_epoch``) per tick, the first at the tick itself

    def __post_init__(self) -> None:
        if not (self.interval > 0 and self.window >= self.interval and self.days > 0):
            raise ValueError(f"a geometry needs interval > 0, window >= interval, days > 0: {self}")
        if self.epochs_per_tick < 1:
            raise ValueError(f"epochs_per_tick must be >= 1, got {self.epochs_per_tick}")

    @property
    def ticks(self) -> int:
        return max(1, math.floor(self.days * 86_400.0 / self.interval + 1e-9))

    @property
    def warmup(self) -> int:
        """Ticks of the first window: nothing before it is scored (except the fused steps)."""
        return min(self.ticks, round(self.window / self.interval))

    @property
    def onset(self) -> int:
        """The tick at which step and ramp faults begin: a quarter into the scored ticks, so
        that a healthy stretch precedes the fault and a long one follows it."""
        return self.warmup + (self.ticks - self.warmup) // 4


@dataclass(frozen=True, slots=True)
class FaultCase:
    kind: str  # "none", "step", "ramp", "offset"
    ins: int | None = None  # 0-based
    size: float = 0.0  # × RMSE (step, offset), × RMSE per hour (ramp)

    @property
    def name(self) -> str:
        if self.kind == "none" or self.ins is None:
            return "none"
        unit = "x/h" if self.kind == "ramp" else "x"
        return f"{self.kind} {self.size:g}{unit} INS{self.ins + 1}"

    def onset(self, geometry: Geometry) -> int:
        return 0 if self.kind == "offset" else geometry.onset

    def fault(self, rmse: Array, signs: Array, geometry: Geometry) -> Fault | None:
        """The simulator's fault for true RMSE ``rmse`` (n_ins, north/east) and this run's
        signs (north, east): the same size in units of RMSE in each position channel."""
        if self.kind == "none" or self.ins is None:
            return None
        north, east = (float(s * self.size * r) for s, r in zip(signs, rmse[self.ins], strict=True))
        start = self.onset(geometry) * geometry.interval
        if self.kind == "ramp":
            return Fault(self.ins, start, north_m_per_s=north / 3600.0, east_m_per_s=east / 3600.0)
        return Fault(self.ins, start, north_m=north, east_m=east)


def fault_cases(n_ins: int = 3) -> tuple[FaultCase, ...]:
    cases = [FaultCase("none")]
    cases += [FaultCase("step", j, size) for size in STEP_SIZES for j in range(n_ins)]
    cases += [FaultCase("ramp", j, RAMP_PER_HOUR) for j in range(n_ins)]
    cases += [FaultCase("offset", j, OFFSET_SIZE) for j in range(n_ins)]
    return tuple(cases)


@dataclass(frozen=True, slots=True)
class Setting:
    law: str
    ratio: tuple[float, ...]
    rho: float
    method: str

    def models(self) -> tuple[ErrorModel, ...]:
        return tuple(BASE_MODEL.scaled(r).under(self.law) for r in self.ratio)

    @property
    def ratio_name(self) -> str:
        return ":".join(f"{r:g}" for r in self.ratio)


def config_dict(
    method: str,
    geometry: Geometry,
    n_ins: int = 3,
    sections: dict[str, dict[str, Any]] | None = None,
    apriori: Sequence[Sequence[float]] | None = None,
) -> dict[str, Any]:
    """The pipeline's configuration of a row: ``sections`` (e.g. a config file's [integrity])
    under the matrix's own sampling and method; ``apriori`` the INS's a priori RMSE."""
    raw: dict[str, Any] = {k: dict(v) for k, v in (sections or {}).items() if k not in ("ins", "output")}
    raw["sampling"] = {**raw.get("sampling", {}), "interval": geometry.interval, "window": geometry.window}
    raw["estimator"] = {**raw.get("estimator", {}), "method": method}
    raw.pop("state", None)
    ins: list[dict[str, Any]] = []
    for j in range(n_ins):
        entry: dict[str, Any] = {"driver": "nmea0183", "port": "/dev/null"}
        if apriori is not None:
            keys = ("apriori_lat", "apriori_lon", "apriori_hdg")
            entry.update(zip(keys, map(float, apriori[j]), strict=True))
        ins.append(entry)
    raw["ins"] = ins
    return raw


# --- one voyage through the pipeline ----------------------------------------------------------


@dataclass(slots=True)
class Trace:
    """What the pipeline said at every tick of one voyage (NaN where it said nothing)."""

    marks: npt.NDArray[np.int8]  # (ticks, n_ins): 0 valid, 1 doubtful, 2 invalid
    rmse: Array  # (ticks, n_ins, 3): m_y per channel
    limit: Array  # (ticks, n_ins, 3): L per channel
    fused: Array  # (epochs, 2): fused lat, lon in degrees
    cov: Array  # (epochs, 3): σ²_N, σ²_E, cov_NE of the fused fix, m²
    used: npt.NDArray[np.bool_]  # (epochs, n_ins): INS in the fused position

    @staticmethod
    def empty(ticks: int, n_ins: int, epochs_per_tick: int = 1) -> Trace:
        nan = np.nan
        epochs = ticks * epochs_per_tick
        return Trace(
            np.zeros((ticks, n_ins), np.int8),
            np.full((ticks, n_ins, 3), nan),
            np.full((ticks, n_ins, 3), nan),
            np.full((epochs, 2), nan),
            np.full((epochs, 3), nan),
            np.zeros((epochs, n_ins), bool),
        )

    def copy(self) -> Trace:
        return Trace(*(getattr(self, f).copy() for f in ("marks", "rmse", "limit", "fused", "cov", "used")))


def drive(
    pipeline: Pipeline, voyage: Voyage, first: int, stop: int, trace: Trace, epochs_per_tick: int = 1
) -> None:
    """Ticks ``first`` … ``stop`` − 1 of ``voyage`` (simulated at ``epochs_per_tick`` epochs
    a tick) through the pipeline: at a tick ``_tick`` and then ``_epoch`` at the same time,
    between ticks ``_epoch`` alone; recorded in ``trace``."""
    n, per = voyage.n_ins, epochs_per_tick
    e0, e1 = first * per, stop * per
    t = voyage.t[e0:e1].tolist()
    lat = voyage.lat[:, e0:e1].T.tolist()
    lon = voyage.lon[:, e0:e1].T.tolist()
    hdg = voyage.hdg[:, e0:e1].T.tolist()
    for i in range(e1 - e0):
        sample = Sample(t[i], tuple(InsFix(lat[i][j], lon[i][j], hdg[i][j]) for j in range(n)))
        if i % per == 0:
            k = first + i // per
            tick = pipeline._tick(sample)
            for j, (mark, ix) in enumerate(zip(tick.marks, tick.indices, strict=True)):
                trace.marks[k, j] = MARK_CODE[mark]
                for c, ch in enumerate((ix.lat, ix.lon, ix.hdg)):
                    trace.rmse[k, j, c] = math.nan if ch.rmse is None else ch.rmse
                    trace.limit[k, j, c] = math.nan if ch.limiting_error is None else ch.limiting_error
        _record_fused(trace, e0 + i, pipeline._epoch(sample).fused)


def _record_fused(trace: Trace, k: int, fused: FusedFix | None) -> None:
    """Epoch ``k``'s fused fix, every field written (a copied trace holds another run's)."""
    trace.fused[k] = math.nan
    trace.cov[k] = math.nan
    trace.used[k] = False
    if fused is None or fused.lat is None or fused.lon is None:
        return
    trace.fused[k] = (fused.lat, fused.lon)
    if fused.cov_ne is not None:
        trace.cov[k] = fused.cov_ne
    trace.used[k, list(fused.used_position)] = True


# --- the figures of one run -------------------------------------------------------------------


def fused_error(trace: Trace, voyage: Voyage) -> Array:
    """(epochs, 2): the fused fix's true error north and east in metres (NaN without a fix)."""
    lat = voyage.true_lat
    north = (trace.fused[:, 0] - lat) * DEG * meridian_radius(lat)
    dlon = (trace.fused[:, 1] - voyage.true_lon + 180.0) % 360.0 - 180.0
    east = dlon * DEG * prime_vertical_radius(lat) * np.cos(lat * DEG)
    return np.stack([north, east], axis=1)


def run_figures(
    trace: Trace, voyage: Voyage, case: FaultCase, geometry: Geometry, probability: float
) -> dict[str, float]:
    """The figures of one voyage (docs/validation.md defines each); NaN where not defined."""
    ticks, n = trace.marks.shape
    per = geometry.epochs_per_tick
    w = geometry.warmup
    scored = np.arange(ticks) >= w
    faulty = case.ins if case.kind != "none" else None
    onset = case.onset(geometry)
    healthy_ins = np.array([j != faulty for j in range(n)])
    truth = np.array([[m.rms(c) for c in CHANNELS] for m in voyage.models])  # (n, 3)
    at_epochs = np.stack([voyage.err_north_m, voyage.err_east_m, voyage.err_hdg_deg], axis=-1)
    at_epochs = at_epochs.transpose(1, 0, 2)  # (epochs, n, 3)
    errors = at_epochs[::per]  # (ticks, n, 3)
    out: dict[str, float] = {}

    with np.errstate(invalid="ignore"):
        ratio = trace.rmse[scored] / truth  # (scored, n, 3)
    for j in range(n):
        for c, ch in enumerate(CHANNELS):
            col = ratio[:, j, c]
            col = col[np.isfinite(col)]
            out[f"bias_{ch}_ins{j + 1}"] = float(col.mean() - 1.0) if col.size else math.nan

    # coverage of L: healthy INS, every channel, scored ticks where L is known
    limit = trace.limit[:, healthy_ins]
    known = np.isfinite(limit) & scored[:, None, None]
    inside = (np.abs(errors[:, healthy_ins]) <= limit) & known
    out["coverage"] = float(inside.sum() / known.sum()) if known.any() else math.nan
    for c, ch in enumerate(CHANNELS):
        k_c = known[..., c].sum()
        out[f"coverage_{ch}"] = float(inside[..., c].sum() / k_c) if k_c else math.nan
    below = cells = 0
    for lo in range(w, ticks - w + 1, w):  # the scored ticks in windows of the window's length
        k_w = known[lo : lo + w].sum(axis=0)
        cov_w = inside[lo : lo + w].sum(axis=0) / np.maximum(k_w, 1)
        cells += int((k_w > 0).sum())
        below += int(((cov_w < probability) & (k_w > 0)).sum())
    out["below_p"] = below / cells if cells else math.nan

    # false marks: D/V of an INS at a scored tick where it carries no fault
    marked = trace.marks != 0
    clean = np.ones((ticks, n), bool)
    if faulty is not None:
        clean[onset:, faulty] = False
    clean &= scored[:, None]
    out["false_marks"] = float((marked & clean).sum() / clean.sum()) if clean.any() else math.nan

    if faulty is None:
        for key in ("misattributed_ticks", "misattributed_run", "delay", "detected", "within_3"):
            out[key] = math.nan
    else:
        fault_ticks = scored & (np.arange(ticks) >= onset)
        others = marked[:, healthy_ins].any(axis=1)
        wrong = others & ~marked[:, faulty] & fault_ticks
        out["misattributed_ticks"] = float(wrong.sum() / fault_ticks.sum()) if fault_ticks.any() else math.nan
        out["misattributed_run"] = float((others & fault_ticks).any())
        hits = np.flatnonzero(marked[onset:, faulty])
        out["detected"] = float(hits.size > 0)
        out["delay"] = float(hits[0]) if hits.size else math.nan
        out["within_3"] = float(hits.size > 0 and hits[0] <= 3)

    # fused steps between epochs not at an exclusion, against the healthy INS's own error change
    fe = fused_error(trace, voyage)
    step = np.hypot(*(fe[1:] - fe[:-1]).T)
    own = np.hypot(*(at_epochs[1:, :, :2] - at_epochs[:-1, :, :2]).transpose(2, 0, 1))
    # the unit: the largest error change of the INS the fused fix used at both epochs (a
    # faulty one not yet marked too: the fused fix carries its step at its weight until then)
    both = trace.used[:-1] & trace.used[1:]
    own = np.where(both, own, 0.0).max(axis=1)
    marked_at = np.repeat(marked, per, axis=0)  # the marks of the last tick at or before each epoch
    left = (trace.used[:-1] & ~trace.used[1:]).any(axis=1)  # an INS left the fused position
    excluded = left | ((~marked_at[:-1]) & marked_at[1:]).any(axis=1)
    ok = np.isfinite(step) & ~excluded
    out["fused_step_ratio"] = float(np.max(step[ok] / np.maximum(own[ok], 1e-9))) if ok.any() else math.nan
    out["fused_step_m"] = float(np.max(step[ok])) if ok.any() else math.nan
    # channel by channel too: with one position weight per INS the fused change is inside the
    # hull of the INS's changes in the plane and so in each channel; the column stays to show
    # both (a fusion with weights per channel could move √2 × as far in the plane)
    step_c = np.abs(fe[1:] - fe[:-1])
    own_c = np.abs(at_epochs[1:, :, :2] - at_epochs[:-1, :, :2])
    own_c = np.where(both[..., None], own_c, 0.0).max(axis=1)
    ratio_c = (step_c / np.maximum(own_c, 1e-9)).max(axis=1)
    out["fused_step_channel_ratio"] = float(np.max(ratio_c[ok])) if ok.any() else math.nan

    # the GST 95 % ellipse: e' C⁻¹ e ≤ χ²₂(0.95) at scored epochs with a covariance
    cov = trace.cov
    scored_epochs = np.repeat(scored, per)
    with_cov = scored_epochs & np.isfinite(cov).all(axis=1) & np.isfinite(fe).all(axis=1)
    a, b, c = cov[with_cov].T
    en, ee = fe[with_cov].T
    det = a * b - c * c
    with np.errstate(divide="ignore", invalid="ignore"):
        d2 = (b * en * en - 2.0 * c * en * ee + a * ee * ee) / det
    inside_gst = (det > 0.0) & (d2 <= CHI2_2DOF_95)
    out["gst_coverage"] = float(inside_gst.mean()) if with_cov.any() else math.nan
    out["gst_available"] = float(with_cov.sum() / scored_epochs.sum()) if scored.any() else math.nan
    return out


def run_voyage(
    setting: Setting,
    cases: Sequence[FaultCase],
    run: int,
    seed: int,
    geometry: Geometry,
    sections: dict[str, dict[str, Any]] | None = None,
    apriori: bool = False,
) -> dict[FaultCase, dict[str, float]]:
    """One voyage of ``setting`` under every fault case: the figures per case."""
    models = setting.models()
    n = len(models)
    duration = geometry.ticks * geometry.interval
    rmse = np.array([[m.rms("north"), m.rms("east")] for m in models])
    truth = [[m.rms(c) for c in CHANNELS] for m in models] if apriori else None
    config = parse(config_dict(setting.method, geometry, n, sections, truth))
    probability = config.estimator.probability
    signs = np.random.default_rng(np.random.SeedSequence(seed + run, spawn_key=(7,))).choice([-1.0, 1.0], 2)

    def voyage(case: FaultCase) -> Voyage:
        fault = case.fault(rmse, signs, geometry)
        rate = geometry.epochs_per_tick / geometry.interval
        return simulate(
            START,
            duration,
            rate,
            seed=seed + run,
            models=models,
            common=setting.rho,
            faults=() if fault is None else (fault,),
        )

    def pipeline() -> Pipeline:
        return Pipeline(config, kinds=())  # the same numbers; no sentence is rendered

    out: dict[FaultCase, dict[str, float]] = {}
    clean = voyage(FaultCase("none"))
    forked = [c for c in cases if c.kind in ("step", "ramp")]
    onset = geometry.onset
    per = geometry.epochs_per_tick
    base, trace = pipeline(), Trace.empty(geometry.ticks, n, per)
    drive(base, clean, 0, onset, trace, per)
    at_onset = copy.deepcopy(base) if forked else None
    drive(base, clean, onset, geometry.ticks, trace, per)
    for case in cases:
        if case.kind == "none":
            out[case] = run_figures(trace, clean, case, geometry, probability)
        elif case.kind in ("step", "ramp"):
            v, tr = voyage(case), trace.copy()
            drive(copy.deepcopy(at_onset), v, onset, geometry.ticks, tr, per)  # type: ignore[arg-type]  # the trace is a copy of the declared type, mypy loses it
            out[case] = run_figures(tr, v, case, geometry, probability)
        else:
            v, tr = voyage(case), Trace.empty(geometry.ticks, n, per)
            drive(pipeline(), v, 0, geometry.ticks, tr, per)
            out[case] = run_figures(tr, v, case, geometry, probability)
    return out


# --- rows: the runs of one setting and case -----------------------------------------------------


@dataclass(frozen=True, slots=True)
class Row:
    setting: Setting
    case: FaultCase
    figures: dict[str, Array] = field(default_factory=dict)  # per figure: its value in every run

    @property
    def runs(self) -> int:
        return len(next(iter(self.figures.values()))) if self.figures else 0

    def mean(self, key: str) -> float:
        v = self.figures[key]
        v = v[np.isfinite(v)]
        return float(v.mean()) if v.size else math.nan

    def se(self, key: str) -> float:
        v = self.figures[key]
        v = v[np.isfinite(v)]
        return float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan

    def maximum(self, key: str) -> float:
        v = self.figures[key]
        v = v[np.isfinite(v)]
        return float(v.max()) if v.size else math.nan

    def count(self, key: str) -> int:
        """Runs in which the 0/1 figure ``key`` is 1."""
        return int(np.nansum(self.figures[key]))


def _task(args: tuple[Setting, tuple[FaultCase, ...], int, int, Geometry, Any, bool]) -> Any:
    setting, cases, run, seed, geometry, sections, apriori = args
    return setting, run, run_voyage(setting, cases, run, seed, geometry, sections, apriori)


def matrix(
    settings: Sequence[Setting],
    cases: Sequence[FaultCase],
    runs: int,
    seed: int = 1000,
    geometry: Geometry = Geometry(),
    sections: dict[str, dict[str, Any]] | None = None,
    apriori: bool = False,
    jobs: int = 1,
    progress: Callable[[int], None] | None = None,
) -> list[Row]:
    """Every setting × case, ``runs`` voyages each (run r has seed ``seed + r`` in every row)."""
    tasks = [(s, tuple(cases), r, seed, geometry, sections, apriori) for s in settings for r in range(runs)]
    collected: dict[Setting, list[dict[FaultCase, dict[str, float]]]] = {s: [{}] * runs for s in settings}
    results: Iterable[Any]
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(jobs)
        results = pool.map(_task, tasks, chunksize=1)
    else:
        pool = None
        results = map(_task, tasks)
    try:
        for done, (setting, run, figures) in enumerate(results, start=1):
            collected[setting][run] = figures
            if progress is not None:
                progress(done)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    rows = []
    for s in settings:
        for case in cases:
            per_run = [collected[s][r][case] for r in range(runs)]
            keys = per_run[0].keys()
            rows.append(Row(s, case, {k: np.array([f[k] for f in per_run]) for k in keys}))
    return rows


# --- the table ----------------------------------------------------------------------------------


def _pm(value: float, se: float, fmt: str, scale: float = 1.0) -> str:
    if not math.isfinite(value):
        return "–"
    text = format(value * scale, fmt)
    return f"{text} ± {format(se * scale, fmt)}" if math.isfinite(se) else text


def _bias(row: Row, ch: str, n: int) -> str:
    keys = [f"bias_{ch}_ins{j + 1}" for j in range(n)]
    means = [row.mean(k) for k in keys]
    ses = [row.se(k) for k in keys]
    if not all(math.isfinite(m) for m in means):
        return "–"
    worst = max((s for s in ses if math.isfinite(s)), default=math.nan)
    text = "/".join(f"{m:+.2f}" for m in means)
    return f"{text} ± {worst:.2f}" if math.isfinite(worst) else text


MARKDOWN_HEADER = (
    "| law | σ ratio | ρ | method | fault | bias m_y lat (INS 1/2/3) | bias m_y lon | coverage of L "
    "| windows < P | false D/V % | misattr. ticks % | misattr. runs | delay (ticks) | detected (≤ 3 ticks) "
    "| fused step × own | fused step m | GST 95 % |"
)


def markdown(rows: Sequence[Row]) -> str:
    lines = [MARKDOWN_HEADER, "|" + "---|" * MARKDOWN_HEADER.count(" | ") + "---|"]
    for row in rows:
        s, n = row.setting, len(row.setting.ratio)
        fault = row.case.kind != "none"
        runs = row.runs
        cells = [
            s.law,
            s.ratio_name,
            f"{s.rho:g}",
            s.method,
            row.case.name,
            _bias(row, "lat", n),
            _bias(row, "lon", n),
            _pm(row.mean("coverage"), row.se("coverage"), ".3f"),
            _pm(row.mean("below_p"), row.se("below_p"), ".2f"),
            _pm(row.mean("false_marks"), row.se("false_marks"), ".2f", 100.0),
            (
                _pm(row.mean("misattributed_ticks"), row.se("misattributed_ticks"), ".1f", 100.0)
                if fault
                else "–"
            ),
            f"{row.count('misattributed_run')}/{runs}" if fault else "–",
            _pm(row.mean("delay"), row.se("delay"), ".1f") if fault else "–",
            f"{row.count('detected')}/{runs} ({row.count('within_3')})" if fault else "–",
            _pm(row.mean("fused_step_ratio"), row.se("fused_step_ratio"), ".2f")
            + f" (max {row.maximum('fused_step_ratio'):.2f}; per channel max"
            + f" {row.maximum('fused_step_channel_ratio'):.2f})",
            _pm(row.mean("fused_step_m"), row.se("fused_step_m"), ".0f")
            + f" (max {row.maximum('fused_step_m'):.0f})",
            _pm(row.mean("gst_coverage"), row.se("gst_coverage"), ".3f"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def csv_rows(rows: Sequence[Row]) -> list[list[str]]:
    """One header and one line per row: every figure's mean and standard error (and the
    maximum over runs for the fused steps), runs, and the counts of the 0/1 figures."""
    if not rows:
        return []
    keys = list(rows[0].figures)
    header = ["law", "ratio", "rho", "method", "fault", "fault_kind", "fault_ins", "fault_size", "runs"]
    for k in keys:
        header += [k, f"{k}_se"]
    header += ["fused_step_ratio_max", "fused_step_m_max", "fused_step_channel_ratio_max"]
    out = [header]
    for row in rows:
        s, c = row.setting, row.case
        line = [
            s.law,
            s.ratio_name,
            f"{s.rho:g}",
            s.method,
            c.name,
            c.kind,
            "" if c.ins is None else str(c.ins + 1),
            f"{c.size:g}",
            str(row.runs),
        ]
        for k in keys:
            line += [_num(row.mean(k)), _num(row.se(k))]
        steps = ("fused_step_ratio", "fused_step_m", "fused_step_channel_ratio")
        line += [_num(row.maximum(k)) for k in steps]
        out.append(line)
    return out


def _num(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.6g}"
