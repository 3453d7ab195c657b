"""The fused position and heading: the inverse-variance weighted mean of the INS valid at
one epoch, with its covariance.  Pure: fixes, marks and the current indices in, a FusedFix out
(the Fusion object keeps only the weights it blends and the INS's last coordinates).

Per INS j used (delivering and marked valid), one weight for the position and one for the
heading:
    position target w_j ∝ 1 / (m_y,lat,j² + m_y,lon,j²)   (m_y the current RMSE estimate of
                                             INS j in metres; the scalar weight that minimises
                                             the expected squared horizontal error
                                             Σ w_j²·(m_lat,j² + m_lon,j²)), Σ w = 1
    heading target  w_j ∝ 1 / m_y,hdg,j²
    ŷ   = Σ w_j·y_j                         (longitude and heading as wrapped differences)
    σ²_N = Σ w_j²·m_lat,j²,  σ²_E = Σ w_j²·m_lon,j²,  cov_NE = Σ w_j²·r_j·m_lat,j·m_lon,j,
    σ²_hdg = Σ w_j²·m_hdg,j²                (independent INS errors, as the method assumes)
North and east share the weight so that the fused step in the plane is a convex
combination of the INS's own step vectors (weights of their own per channel would let it
reach √2 × the longest of them with no weight change at all).  Until every INS used has
valid estimates, the target weights are equal and the covariance unknown.  The m_y are
estimates with ν_j degrees of freedom (ChannelIndices.dof), so the covariance is widened
to a predictive one, per channel c with ν_c = (Σ v_j)² / Σ v_j²/ν_j, v_j = w_j²·m_y,jc²
(Satterthwaite):
    σ²_N, σ²_E × c₂(P, ν) = ν·((1 − P)^(−2/ν) − 1) / (−2·ln(1 − P))
                          (the P-quantile of eᵀĈ⁻¹e = 2·F(2, ν) over that of χ²₂: the
                           P-ellipse covers the fused error with probability P)
    cov_NE × √(c₂(ν_N)·c₂(ν_E)),  σ²_hdg × T(P, ν)²  (T as for L, docs/method.md)
Speed and course over ground, of the INS used for the position that give them, with
their position weights w_j renormalised over them:
    SOG = Σ w_j·SOG_j
    COG = atan2(Σ w_j·SOG_j·sin COG_j, Σ w_j·SOG_j·cos COG_j)   (the mean velocity's direction:
                                             a ship at rest, Σ w·SOG = 0, has none)
Fewer than two INS usable: no fused fix (the alerts say why).

The slew: between two epochs the fused fix moves by
    Δŷ = a + λ·b,   a = Σ p_j·Δy_j,   b = Σ Δw_j·y_j
(p the last epoch's weights renormalised over the INS used now, 0 for an INS new to it;
Δy_j the INS's own step since the last epoch; Δw_j = s·(w_j,target − p_j) the epoch's blend
step, s = dt/blend_time at most 1, 1 when blend_time is 0).  a is a weighted mean of the
INS's own steps; λ ∈ [0, 1] is the largest share of the weight change that keeps Δŷ in
the convex hull of the Δy_j (j over the INS used at both epochs): for the position in the
plane (north and east in metres; the hull widened by HULL_SLACK, 1 µm, own steps on one
line a segment), for the heading between the smallest and the largest Δy_j.  The
ship's own motion is common to every Δy_j and a hull moves with its points, so the rule
holds the same for the fused error: it changes by a weighted mean of the INS's error
changes, and in the plane by no more than the longest of them.  (The hull is the
largest such set: a step outside it is longer than every INS's for some motion of the
ship.)  A blend finishes later, it never jumps; with two INS used the hull is a segment
and the position weights move only along it, in general not at all.  An exclusion is
the one step.  While the fault test is undecided (an INS failed a test and none is blamed
yet) λ = 0: the weights hold, never moving toward an INS that may be the faulty one, and
the fused fix is doubtful: its covariance gains the scatter of the INS about it,
    C += Σ_j d_j·d_jᵀ      (d_j INS j's offset from the fused fix, north and east in m;
                            heading: σ²_hdg += Σ_j d_hdg,j²)
so that every INS used lies inside the 1-σ ellipse (C ⪰ d_j·d_jᵀ gives d_jᵀC⁻¹d_j ≤ 1):
the fused fix's error, which a fault on one INS makes as large as the offsets of the
others, is then covered whichever INS is at fault.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from trinav.core.estimator import prediction_factor
from trinav.core.geometry import DEG, radii, wrap180
from trinav.core.records import VALID, FusedFix, InsFix, InsIndices

MIN_FUSED = 2  # INS needed for a fused fix: one INS alone is not a cross-checked position


def _weighted_angle(values: Sequence[float], weights: Sequence[float]) -> float:
    """Weighted mean of angles in degrees as differences from the first, wrapped."""
    ref = values[0]
    total = math.fsum(weights)
    mean = ref + math.fsum(w * wrap180(v - ref) for v, w in zip(values, weights, strict=True)) / total
    return mean


def motion(
    fixes: Sequence[InsFix], used: Sequence[int], weights: Sequence[float]
) -> tuple[float | None, float | None]:
    """(SOG knots, COG degrees true) of the fused fix at the position ``weights`` (the
    module's formulas); None where no INS used gives it."""
    speeds = [(fixes[j].sog, w) for j, w in zip(used, weights, strict=True)]
    given = [(v, w) for v, w in speeds if v is not None]
    total = math.fsum(w for _, w in given)
    sog = math.fsum(v * w for v, w in given) / total if given and total > 0 else None
    tracks = [
        (fixes[j].sog * w, math.radians(fixes[j].cog))  # type: ignore[operator, arg-type]
        for j, (v, w) in zip(used, speeds, strict=True)
        if v is not None and fixes[j].cog is not None
    ]
    north = math.fsum(s * math.cos(c) for s, c in tracks)
    east = math.fsum(s * math.sin(c) for s, c in tracks)
    cog = math.degrees(math.atan2(east, north)) % 360.0 if north or east else None
    if cog is not None and cog >= 360.0:
        cog = 0.0
    return sog, cog


def ellipse(cov_ne: tuple[float, float, float]) -> tuple[float, float, float]:
    """(σ semi-major m, σ semi-minor m, orientation of the semi-major axis in degrees from
    true north, clockwise, [0, 180)) of the covariance (σ²_N, σ²_E, cov_NE)."""
    a, b, c = cov_ne
    half_sum, half_diff = (a + b) / 2.0, (a - b) / 2.0
    root = math.hypot(half_diff, c)
    major = math.sqrt(max(half_sum + root, 0.0))
    minor = math.sqrt(max(half_sum - root, 0.0))
    theta = 0.5 * math.degrees(math.atan2(2.0 * c, a - b)) % 180.0
    return major, minor, theta


def ellipse_factor(probability: float, dof: float) -> float:
    """c₂(P, ν) = ν·((1 − P)^(−2/ν) − 1) / (−2·ln(1 − P)), ν at least 1; 1 for ν = ∞: the
    widening of a 2-D covariance estimated with ν degrees of freedom for its P-ellipse to
    hold the error with probability P (eᵀĈ⁻¹e = 2·F(2, ν), whose P-quantile is the
    numerator; χ²₂'s is the denominator)."""
    if math.isinf(dof):
        return 1.0
    nu = max(dof, 1.0)
    tail = -math.log1p(-probability)
    return nu * math.expm1(2.0 * tail / nu) / (2.0 * tail)


def pooled_dof(variances: Sequence[float], dofs: Sequence[float]) -> float:
    """Satterthwaite's ν of Σ v_j when each v_j has ν_j degrees of freedom: (Σ v)² / Σ v²/ν."""
    spread = math.fsum(v * v / d for v, d in zip(variances, dofs, strict=True) if not math.isinf(d))
    return math.fsum(variances) ** 2 / spread if spread > 0.0 else math.inf


def slew(shift: float, own: Sequence[float], weights: Sequence[float]) -> float:
    """λ ∈ [0, 1]: the share of an epoch's weight change whose shift of the fused fix is
    ``shift`` (Σ Δw_j·y_j) that keeps the fused step Σ p_j·Δy_j + λ·shift within the INS's
    own steps ``own`` (Δy_j), ``weights`` the last epoch's p_j of those INS (module
    docstring); 0 when no INS has a step to compare with.  One channel (the heading)."""
    if shift == 0.0:
        return 1.0
    if not own:
        return 0.0
    mean = math.fsum(p * d for p, d in zip(weights, own, strict=True))
    room = max(own) - mean if shift > 0.0 else min(own) - mean
    return min(1.0, max(0.0, room / shift))


Vector = tuple[float, float]  # north, east in metres
# m: how far the fused step may leave the hull of the INS's own steps, and own steps that
# close to one line count as on it (coordinates in degrees round to ~1e-9 m)
HULL_SLACK = 1e-6


def _dot(u: Vector, v: Vector) -> float:
    return u[0] * v[0] + u[1] * v[1]


def slew_plane(shift: Vector, own: Sequence[Vector], weights: Sequence[float]) -> float:
    """λ ∈ [0, 1]: the share of an epoch's weight change whose shift of the fused fix is
    ``shift`` (Σ Δw_j·y_j, north and east) that keeps the fused step
    a + λ·shift, a = Σ p_j·Δy_j, inside the convex hull of the INS's own steps ``own``
    (Δy_j), ``weights`` the last epoch's p_j of those INS (module docstring); 0 when no INS
    has a step to compare with.  The hull is cut by its supporting lines (through two own
    steps with all the others on one side), each ``HULL_SLACK`` outward; own steps on one
    line leave only that line's segment, all equal only the point a itself."""
    if shift == (0.0, 0.0):
        return 1.0
    if not own:
        return 0.0
    start = (
        math.fsum(p * d[0] for p, d in zip(weights, own, strict=True)),
        math.fsum(p * d[1] for p, d in zip(weights, own, strict=True)),
    )
    share = 1.0

    def keep(normal: Vector, bound: float) -> None:  # normal·(a + λ·shift) ≤ bound
        nonlocal share
        rate = _dot(normal, shift)
        if rate > 0.0:
            share = min(share, (bound - _dot(normal, start)) / rate)

    longest: Vector = (0.0, 0.0)
    flat = True  # every own step on one line
    for i, p in enumerate(own):
        for q in own[i + 1 :]:
            edge = (q[0] - p[0], q[1] - p[1])
            length = math.hypot(*edge)
            if length <= HULL_SLACK:
                continue
            if length > math.hypot(*longest):
                longest = edge
            normal = (-edge[1], edge[0])
            sides = [_dot(normal, (d[0] - p[0], d[1] - p[1])) for d in own]
            slack = HULL_SLACK * length  # |normal| = length
            if max(sides) <= slack:
                keep(normal, _dot(normal, p) + slack)
            if min(sides) >= -slack:
                keep((-normal[0], -normal[1]), -_dot(normal, p) + slack)
            flat = flat and max(sides) <= slack and min(sides) >= -slack
    if longest == (0.0, 0.0):
        return 0.0
    if flat:  # a segment: its two ends
        along = [_dot(longest, d) for d in own]
        slack = HULL_SLACK * math.hypot(*longest)
        keep(longest, max(along) + slack)
        keep((-longest[0], -longest[1]), -min(along) + slack)
    return min(1.0, max(0.0, share))


def _estimates(
    used: Sequence[int], indices: Sequence[InsIndices | None], channels: Sequence[str], min_samples: int
) -> tuple[list[list[float]] | None, list[list[float]]]:
    """Per channel the σ of the INS ``used`` and their degrees of freedom (∞ where not known);
    no σ until every INS used has a valid estimate."""
    sigmas: list[list[float]] = [[] for _ in channels]
    dofs: list[list[float]] = [[] for _ in channels]
    for j in used:
        ix = indices[j]
        if ix is None or not ix.valid:
            break
        chans = [getattr(ix, c) for c in channels]
        if any(not ch.rmse or ch.n < min_samples for ch in chans):
            break
        for c, ch in enumerate(chans):
            sigmas[c].append(float(ch.rmse))
            dofs[c].append(math.inf if ch.dof is None else float(ch.dof))
    else:
        return sigmas, dofs
    return None, dofs


def _inverse(variances: Sequence[float]) -> list[float]:
    """The weights ∝ 1/variance, summing to 1."""
    inv = [1.0 / v for v in variances]
    total = math.fsum(inv)
    return [w / total for w in inv]


class Fusion:
    """The fused fix at each epoch, its weights blended over ``blend_time`` seconds at most.

    One weight per INS for the position (north and east alike: the fused step is then a
    convex combination of the INS's own steps in the plane) and one for the heading.  A
    weight moves toward its target (normalised 1/(m_y,lat² + m_y,lon²), 1/m_y,hdg²) by
    dt/blend_time of the way each epoch, and by less where that would move the fused fix
    outside the INS's own steps (the slew, module docstring), so the fused fix moves as the
    ship does when estimates turn valid, windows update or an INS returns (it starts at
    weight 0).  While the fault test is undecided (``update``'s ``doubtful``) the weights
    hold and the covariance covers every INS used.  The one step allowed is an exclusion:
    an INS marked doubtful or invalid, or not delivering, leaves at once and the others'
    weights are renormalised.  The covariance is that of the weights actually used:
    σ² = Σ w_j²·σ_j² (weights summing to 1), cov_NE = Σ w_j²·r_j·σ_N,j·σ_E,j, widened for
    the σ_j being estimates so that its ``probability`` ellipse is predictive (module
    docstring)."""

    def __init__(self, n_ins: int, blend_time: float, min_samples: int, probability: float = 0.95) -> None:
        self.n_ins = n_ins
        self.probability = probability
        self.blend_time = blend_time
        self.min_samples = min_samples
        self.position: dict[int, float] = {}  # INS → weight, normalised
        self.heading: dict[int, float] = {}
        # the coordinates of the INS used at the last epoch: their own steps to this one
        self.position_at: dict[int, tuple[float, float]] = {}  # INS → (lat, lon)
        self.heading_at: dict[int, float] = {}
        self.last: float | None = None

    @staticmethod
    def _blend(
        current: dict[int, float],
        used: list[int],
        target: list[float],
        step: float,
        hold: bool,
        share: Callable[[list[float], list[float]], float],
    ) -> list[float]:
        """This epoch's weights over ``used``: from the last epoch's (renormalised over
        ``used``, 0 for an INS new to it) toward ``target`` by ``step`` of the way times the
        slew's λ = ``share``(those weights, the weight change) (module docstring); held while
        ``hold``."""
        kept = {j: current[j] for j in used if j in current}
        if not kept:  # nothing to blend from: the targets at once
            out = list(target)
        else:
            prev = [kept.get(j, 0.0) for j in used]
            total = math.fsum(prev)
            prev = [p / total for p in prev] if total > 0 else [1.0 / len(used)] * len(used)
            change = [(t - p) * step for p, t in zip(prev, target, strict=True)]
            lam = 0.0 if hold else share(prev, change)
            out = [p + d * lam for p, d in zip(prev, change, strict=True)]
        current.clear()
        current.update(zip(used, out, strict=True))
        return out

    def update(
        self,
        t: float,
        fixes: Sequence[InsFix],
        marks: Sequence[str],
        indices: Sequence[InsIndices | None],
        doubtful: bool = False,
    ) -> FusedFix | None:
        """The fused fix at epoch ``t``, or None when fewer than two INS can be used.
        ``doubtful``: the fault test is undecided (an INS failed it, none is blamed yet):
        the weights hold and the covariance covers every INS used (module docstring)."""
        pos = [
            j for j, f in enumerate(fixes) if f.lat is not None and f.lon is not None and marks[j] == VALID
        ]
        hdg = [j for j, f in enumerate(fixes) if f.heading is not None and marks[j] == VALID]
        dt = t - self.last if self.last is not None else math.inf
        self.last = t
        step = 1.0 if self.blend_time <= 0.0 else min(1.0, max(dt, 0.0) / self.blend_time)
        if len(pos) < MIN_FUSED:
            self.position.clear()
            self.position_at.clear()
        if len(hdg) < MIN_FUSED:
            self.heading.clear()
            self.heading_at.clear()
        if len(pos) < MIN_FUSED and len(hdg) < MIN_FUSED:
            return None
        lat = lon = heading = var_hdg = sog = cog = None
        cov: tuple[float, float, float] | None = None
        if len(pos) >= MIN_FUSED:
            lats: list[float] = [fixes[j].lat for j in pos]  # type: ignore[misc]  # None ruled out just before; mypy does not narrow indexed or generated values
            lons: list[float] = [fixes[j].lon for j in pos]  # type: ignore[misc]  # None ruled out just before; mypy does not narrow indexed or generated values
            before = [self.position_at.get(j) for j in pos]
            # north and east in metres from the first INS (one linear map for all: the hull,
            # and so λ, are those of the degrees)
            m_radius, n_radius = radii(lats[0])
            to_n, to_e = DEG * m_radius, DEG * n_radius * math.cos(lats[0] * DEG)
            places = [
                ((y - lats[0]) * to_n, wrap180(x - lons[0]) * to_e) for y, x in zip(lats, lons, strict=True)
            ]
            moves = [
                None if b is None else ((y - b[0]) * to_n, wrap180(x - b[1]) * to_e)
                for y, x, b in zip(lats, lons, before, strict=True)
            ]

            def share_plane(prev: list[float], change: list[float]) -> float:
                shift = (
                    math.fsum(d * y[0] for d, y in zip(change, places, strict=True)),
                    math.fsum(d * y[1] for d, y in zip(change, places, strict=True)),
                )
                own = [(p, m) for p, m in zip(prev, moves, strict=True) if m is not None]
                return slew_plane(shift, [m for _, m in own], [p for p, _ in own])

            sigmas, dofs = _estimates(pos, indices, ("lat", "lon"), self.min_samples)
            target = (
                [1.0 / len(pos)] * len(pos)
                if sigmas is None
                else _inverse([n * n + e * e for n, e in zip(*sigmas, strict=True)])
            )
            w = self._blend(self.position, pos, target, step, doubtful, share_plane)
            self.position_at = {j: (y, x) for j, y, x in zip(pos, lats, lons, strict=True)}
            lat = math.fsum(wj * y for wj, y in zip(w, lats, strict=True))
            lon = wrap180(_weighted_angle(lons, w))
            if lon == 180.0:
                lon = -180.0
            sog, cog = motion(fixes, pos, w)
            if sigmas is not None:
                s_n, s_e = sigmas
                r = [indices[j].correlation or 0.0 for j in pos]  # type: ignore[union-attr]  # None ruled out just before; mypy does not narrow indexed or generated values
                v_n = [(wj * s) ** 2 for wj, s in zip(w, s_n, strict=True)]
                v_e = [(wj * s) ** 2 for wj, s in zip(w, s_e, strict=True)]
                c_n = ellipse_factor(self.probability, pooled_dof(v_n, dofs[0]))
                c_e = ellipse_factor(self.probability, pooled_dof(v_e, dofs[1]))
                cov = (
                    c_n * math.fsum(v_n),
                    c_e * math.fsum(v_e),
                    math.sqrt(c_n * c_e)
                    * math.fsum(wj * wj * rj * x * y for wj, rj, x, y in zip(w, r, s_n, s_e, strict=True)),
                )
                if doubtful:
                    cov = _with_scatter(cov, lat, lon, lats, lons)
        else:
            pos = []
        if len(hdg) >= MIN_FUSED:
            headings: list[float] = [fixes[j].heading for j in hdg]  # type: ignore[misc]  # None ruled out just before; mypy does not narrow indexed or generated values
            prior = [self.heading_at.get(j) for j in hdg]
            values = [wrap180(h - headings[0]) for h in headings]
            turns = [None if b is None else wrap180(h - b) for h, b in zip(headings, prior, strict=True)]

            def share_heading(prev: list[float], change: list[float]) -> float:
                shift = math.fsum(d * y for d, y in zip(change, values, strict=True))
                own = [(p, m) for p, m in zip(prev, turns, strict=True) if m is not None]
                return slew(shift, [m for _, m in own], [p for p, _ in own])

            sigmas, dofs = _estimates(hdg, indices, ("hdg",), self.min_samples)
            target = [1.0 / len(hdg)] * len(hdg) if sigmas is None else _inverse([s * s for s in sigmas[0]])
            w_h = self._blend(self.heading, hdg, target, step, doubtful, share_heading)
            self.heading_at = dict(zip(hdg, headings, strict=True))
            heading = _weighted_angle(headings, w_h) % 360.0
            if heading >= 360.0:
                heading = 0.0
            if sigmas is not None:
                v_h = [(wj * s) ** 2 for wj, s in zip(w_h, sigmas[0], strict=True)]
                nu = pooled_dof(v_h, dofs[0])
                widening = 1.0 if math.isinf(nu) else prediction_factor(self.probability, nu) ** 2
                var_hdg = widening * math.fsum(v_h)
                if doubtful:
                    var_hdg += math.fsum(wrap180(h - heading) ** 2 for h in headings)
        else:
            hdg = []
        return FusedFix(
            time=t,
            lat=lat,
            lon=lon,
            heading=heading,
            used_position=tuple(pos),
            used_heading=tuple(hdg),
            cov_ne=cov,
            var_hdg=var_hdg,
            sog=sog,
            cog=cog,
        )


def _with_scatter(
    cov: tuple[float, float, float], lat: float, lon: float, lats: Sequence[float], lons: Sequence[float]
) -> tuple[float, float, float]:
    """``cov`` + Σ_j d_j·d_jᵀ, d_j the offset (north, east in m) of the INS at ``lats``,
    ``lons`` from the fused fix at ``lat``, ``lon``: the doubtful fix's covariance."""
    m_radius, n_radius = radii(lat)
    north = [(y - lat) * DEG * m_radius for y in lats]
    east = [wrap180(x - lon) * DEG * n_radius * math.cos(lat * DEG) for x in lons]
    return (
        cov[0] + math.fsum(d * d for d in north),
        cov[1] + math.fsum(d * d for d in east),
        cov[2] + math.fsum(a * b for a, b in zip(north, east, strict=True)),
    )


def fuse(
    t: float,
    fixes: Sequence[InsFix],
    marks: Sequence[str],
    indices: Sequence[InsIndices | None],
    min_samples: int,
    probability: float = 0.95,
) -> FusedFix | None:
    """One epoch with nothing to blend from: the target weights at once."""
    return Fusion(len(fixes), 0.0, min_samples, probability).update(t, fixes, marks, indices)
