"""Spraying an external corner in 3D, both faces at once (MODELS.md section 6, "beyond").

Geometry. Two half-plane faces meet along a straight edge at the dihedral angle theta (the solid's interior
angle, 60 to 150 degrees). In the cross-section frame the edge is the y axis through the origin, the
outward bisector is +z, and face f (1 or 2, sign -1 or +1) is {u t_f + y e_y : u >= 0} with the in-face
direction away from the edge t_f = (sign sin(theta/2), 0, -cos(theta/2)) and the outward normal
n_f = (sign cos(theta/2), 0, sin(theta/2)). The bisector makes alpha_th = pi/2 - theta/2 with each normal.

Strokes run parallel to the edge (a raster on each face approaching it). A stroke aims at the point u on its
face with its axis tilted by alpha from the face normal towards the edge (alpha_th: along the bisector) and
its apex at standoff H along the axis; an edge stroke aims at the edge along the bisector. The gun's long
axis lies across the stroke, in the cross-section plane.

Film. Every point of both faces takes paint from every stroke by the general 3D law of `opl.gun.deposition`
((H/H_s)^2 cos(eta)/cos(theta) on the reference-plane footprint), so paint thrown past the edge onto the
other face counts. Strokes are long (the film is taken far from their ends) so the film depends on u only.
For a straight stroke along the frame's y axis and a face whose normal is normal to y, the stroke integral
has a closed form: with (x_l, h) the point's local cross and axial coordinates,

    film = S(x_l H / h) / v * (H / h) * n . (apex - P) / h,    S(x) = int q(x, y) dy = gun.stroke_profile(x, 1)

(moving along the stroke changes only the local y; H_s = h and n . ray stay fixed, and dy_ref = (H/h) dt).
`stroke_film_sampled` integrates `opl.gun.deposition.deposition_rate` over sampled poses instead; the tests
hold the two together. At an external corner (a convex solid) a face point sees the apex exactly when the
apex is on the outer side of its face, which the law's cos(eta) > 0 already tests: no occlusion.

Paint. Per metre of edge, a stroke sprays flux * 1000 / v (mm^3). The paint that lands is (1/v) times the
integral of S over the cross directions whose rays hit a face (a ray's hit or miss depends only on its
projection on the cross-section, which depends only on x_ref), so the paint lost past the edge is exact;
the tests check it against the film integrated over both faces (`CornerMetrics` says how it is counted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from opl.gun.deposition import deposition_rate
from opl.errors import ConfigError, GeometryError
from opl.gun.models import GunModel, gun_preset
from opl.gun.spacing import periodic_spacing
from opl.toolpath import Segment

DIHEDRAL_RANGE_DEG = (60.0, 150.0)
EDGE = 0  # the face index of an edge stroke
#: The strategies `run_strategies` compares, in order. vertical_patch: gun normal to each face, the last
#: stroke half a spacing from the edge (a patch raster); vertical: the same with that distance tuned;
#: bisector: plus one edge stroke on the bisector (edge offset and its standoff tuned); variable_tilt: the
#: paper's zones (tilt ramping to the bisector near the edge), standoffs and first offset optimised;
#: variable_tilt_opt: the zone lengths (tilt profile) and the corner strokes' speeds optimised as well.
STRATEGIES = ("vertical_patch", "vertical", "bisector", "variable_tilt", "variable_tilt_opt")


def check_dihedral_deg(angle_deg: float, option: str = "angle_deg") -> float:
    """The dihedral angle in radians, or a ConfigError naming the option and value."""
    lo, hi = DIHEDRAL_RANGE_DEG
    if not (isinstance(angle_deg, (int, float)) and math.isfinite(angle_deg) and lo <= angle_deg <= hi):
        raise ConfigError(f"{option} = {angle_deg!r} must be a dihedral angle in [{lo:g}, {hi:g}] degrees")
    return math.radians(float(angle_deg))


@dataclass(frozen=True)
class ExternalCorner:
    """An external corner in its cross-section frame (module docstring); dihedral_rad: interior angle."""

    dihedral_rad: float

    def __post_init__(self) -> None:
        lo, hi = (math.radians(v) for v in DIHEDRAL_RANGE_DEG)
        if not (math.isfinite(self.dihedral_rad) and lo - 1e-12 <= self.dihedral_rad <= hi + 1e-12):
            raise ConfigError(f"dihedral_rad = {self.dihedral_rad!r} must be in [{lo:.4f}, {hi:.4f}] "
                              f"({DIHEDRAL_RANGE_DEG[0]:g} to {DIHEDRAL_RANGE_DEG[1]:g} degrees)")

    @property
    def tilt_max_rad(self) -> float:
        """alpha_th: the angle between a face normal and the bisector."""
        return math.pi / 2.0 - self.dihedral_rad / 2.0

    def face_axes(self, face: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_f, n_f) (3,) each: in-face direction away from the edge and outward normal of face 1 or 2."""
        if face not in (1, 2):
            raise ValueError(f"face {face!r} must be 1 or 2")
        sign = -1.0 if face == 1 else 1.0
        h = self.dihedral_rad / 2.0
        return (np.array([sign * math.sin(h), 0.0, -math.cos(h)]),
                np.array([sign * math.cos(h), 0.0, math.sin(h)]))

    def points(self, u_mm: np.ndarray, face: int) -> tuple[np.ndarray, np.ndarray]:
        """(points (n, 3), normals (n, 3)) at distances u (mm) from the edge on a face, in the y = 0 section."""
        t, n = self.face_axes(face)
        u = np.asarray(u_mm, dtype=float).reshape(-1)
        return u[:, None] * t, np.broadcast_to(n, (len(u), 3)).copy()


@dataclass(frozen=True)
class CornerStroke:
    """One stroke parallel to the edge, in the cross-section frame.

    face: 1, 2, or EDGE (0, aimed at the edge along the bisector); offset_mm: the aim point's distance from
    the edge on its face; tilt_rad: the axis's tilt from the face normal towards the edge (ignored for an
    edge stroke); standoff_mm: apex to aim point along the axis; speed_mm_s: tool speed.
    """

    face: int
    offset_mm: float
    tilt_rad: float
    standoff_mm: float
    speed_mm_s: float

    def pose(self, corner: ExternalCorner) -> tuple[np.ndarray, np.ndarray]:
        """(apex (3,), frame (3, 3)): frame columns x (across the stroke), y (along the edge), z (spray)."""
        if self.face == EDGE:
            aim, axis = np.zeros(3), np.array([0.0, 0.0, 1.0])
        else:
            t, n = corner.face_axes(self.face)
            aim = self.offset_mm * t
            axis = math.cos(self.tilt_rad) * n - math.sin(self.tilt_rad) * t
        z = -axis
        y = np.array([0.0, 1.0, 0.0])
        x = np.cross(y, z)
        return aim + self.standoff_mm * axis, np.column_stack([x, y, z])


def _poses(corner: ExternalCorner, strokes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    apex, frames = zip(*(s.pose(corner) for s in strokes))
    return np.array(apex), np.array(frames), np.array([s.speed_mm_s for s in strokes], dtype=float)


def stroke_films(gun: GunModel, apex_mm: np.ndarray, frames: np.ndarray, speeds_mm_s: np.ndarray,
                 points_mm: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Film (mm) of long strokes along their frames' y axes at points whose normals are normal to y.

    apex (m, 3), frames (m, 3, 3), speeds (m,), points and normals (n, 3) -> (m, n). Closed form (module
    docstring); zero behind the gun or on a face turned away from it.
    """
    apex = np.asarray(apex_mm, dtype=float).reshape(-1, 3)
    frames = np.asarray(frames, dtype=float).reshape(-1, 3, 3)
    v = np.asarray(speeds_mm_s, dtype=float).reshape(-1)
    ray = np.asarray(points_mm, dtype=float)[None, :, :] - apex[:, None, :]
    lx = np.einsum("mnk,mk->mn", ray, frames[:, :, 0])
    h = np.einsum("mnk,mk->mn", ray, frames[:, :, 2])
    facing = -np.einsum("mnk,nk->mn", ray, np.asarray(normals, dtype=float))
    ok = (h > 1e-9) & (facing > 0)
    h = np.where(ok, h, 1.0)
    big_h = gun.standoff_mm
    film = gun.stroke_profile(lx * big_h / h, 1.0) * (big_h / h) * (facing / h) / v[:, None]
    return np.where(ok, film, 0.0)


def stroke_film_sampled(gun: GunModel, corner: ExternalCorner, stroke: CornerStroke, points_mm: np.ndarray,
                        normals: np.ndarray, half_length_mm: float = 600.0, step_mm: float = 1.0) -> np.ndarray:
    """Film (mm) of one stroke at points in the y = 0 section by direct integration of
    `deposition_rate` over poses sampled every step_mm along the edge within +-half_length_mm."""
    apex, frame = stroke.pose(corner)
    ys = np.arange(-half_length_mm, half_length_mm + 0.5 * step_mm, step_mm)
    poses = apex[None, :] + ys[:, None] * frame[:, 1][None, :]
    rate = deposition_rate(gun, poses, np.broadcast_to(frame, (len(ys), 3, 3)), points_mm, normals)
    return np.trapezoid(rate, ys, axis=0) / stroke.speed_mm_s


def landed_fraction(gun: GunModel, corner: ExternalCorner, stroke: CornerStroke, samples: int = 2001) -> float:
    """Share of the stroke's paint whose rays hit one of the faces (exact up to the quadrature in x_ref)."""
    apex, frame = stroke.pose(corner)
    xr = np.linspace(-gun.half_width_mm, gun.half_width_mm, samples)
    s = gun.stroke_profile(xr, 1.0)
    d = xr[:, None] * frame[:, 0][None, :] + gun.standoff_mm * frame[:, 2][None, :]  # ray directions (k, 3)
    hit = np.zeros(len(xr), dtype=bool)
    for face in (1, 2):
        t, n = corner.face_axes(face)
        # apex + lam d = u t in the (x, z) section: solve [d, -t] [lam, u]^T = -apex
        det = d[:, 0] * (-t[2]) - d[:, 2] * (-t[0])
        safe = np.where(np.abs(det) > 1e-12, det, 1.0)
        lam = ((-apex[0]) * (-t[2]) - (-apex[2]) * (-t[0])) / safe
        u = (d[:, 0] * (-apex[2]) - d[:, 2] * (-apex[0])) / safe
        hit |= (np.abs(det) > 1e-12) & (lam > 0) & (u >= 0) & (d @ n < 0)
    return float(np.trapezoid(np.where(hit, s, 0.0), xr) / np.trapezoid(s, xr))


# ----------------------------------------------------------------------------------------------------
# The study: a corner, a gun, a target, an interior raster, a sample band


@dataclass(frozen=True)
class CornerStudy:
    """What every strategy is judged on.

    gun; corner; target_mm; spacing_mm, speed_mm_s: the interior raster (w, v) that gives the target on a
    plane; standoff_mm: H0; band_mm, step_mm: the sample band on both faces (cells of step_mm from the
    edge out to band_mm; the film is y-independent, so length fractions are area fractions);
    ramp_mm, constant_mm: the paper's zones d1, d2 (constant tilt within constant_mm of the edge, ramp to
    vertical over the next ramp_mm); standoff_bounds_mm: allowed standoffs; tolerance: the +- band for
    the "within" metric; speed_bounds_mm_s: allowed speeds for the speed-optimising strategy.
    """

    gun: GunModel
    corner: ExternalCorner
    target_mm: float
    spacing_mm: float
    speed_mm_s: float
    standoff_mm: float
    band_mm: float = 300.0
    step_mm: float = 1.0
    ramp_mm: float = 200.0
    constant_mm: float = 170.0
    standoff_bounds_mm: tuple[float, float] = (150.0, 250.0)
    tolerance: float = 0.10
    speed_bounds_mm_s: tuple[float, float] = (1.0, 1e9)
    _cache: dict = field(default_factory=dict, init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        for key in ("target_mm", "spacing_mm", "speed_mm_s", "standoff_mm", "band_mm", "step_mm", "ramp_mm",
                    "constant_mm"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"corner study {key} = {value!r} must be a finite number > 0")
        if not (0.0 < self.tolerance < 1.0):
            raise ConfigError(f"corner study tolerance = {self.tolerance!r} must be in (0, 1)")
        for key in ("standoff_bounds_mm", "speed_bounds_mm_s"):
            lo, hi = getattr(self, key)
            if not (0.0 < lo < hi):
                raise ConfigError(f"corner study {key} = {(lo, hi)!r} must satisfy 0 < min < max")

    @property
    def u_mm(self) -> np.ndarray:
        """(k,) cell centres of the band on one face."""
        return np.arange(self.step_mm / 2.0, self.band_mm, self.step_mm)

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (2k, 3), normals (2k, 3)): the band on face 1 then face 2."""
        if "samples" not in self._cache:
            p1, n1 = self.corner.points(self.u_mm, 1)
            p2, n2 = self.corner.points(self.u_mm, 2)
            self._cache["samples"] = (np.vstack([p1, p2]), np.vstack([n1, n2]))
        return self._cache["samples"]

    @property
    def raster_reach_mm(self) -> float:
        """How far beyond the band the raster must go for the band's film to be complete."""
        hmax = max(self.standoff_bounds_mm[1], self.standoff_mm)
        return self.gun.half_width_mm * hmax / self.gun.standoff_mm * 1.5 + self.spacing_mm

    def raster(self, first_mm: float, face: int, skip_first: bool = False) -> list[CornerStroke]:
        """Vertical strokes at first + k w on a face, out past the band."""
        last = self.band_mm + self.raster_reach_mm
        n = int(math.floor((last - first_mm) / self.spacing_mm)) + 1
        ks = range(1 if skip_first else 0, n)
        return [CornerStroke(face, first_mm + k * self.spacing_mm, 0.0, self.standoff_mm, self.speed_mm_s)
                for k in ks]

    def edge_stroke(self, standoff_mm: float | None = None, speed_mm_s: float | None = None) -> CornerStroke:
        return CornerStroke(EDGE, 0.0, self.corner.tilt_max_rad, standoff_mm or self.standoff_mm,
                            speed_mm_s or self.speed_mm_s)

    def tilt_at(self, u_mm: float, constant_mm: float | None = None, ramp_mm: float | None = None) -> float:
        """The paper's tilt profile: alpha_th within d2 = constant_mm of the edge, a linear ramp to 0 over the
        next d1 = ramp_mm, then 0 (the study's zones unless given)."""
        a = self.corner.tilt_max_rad
        d2 = self.constant_mm if constant_mm is None else constant_mm
        d1 = self.ramp_mm if ramp_mm is None else ramp_mm
        if u_mm <= d2:
            return a
        if u_mm >= d2 + d1:
            return 0.0
        return a * (1.0 - (u_mm - d2) / d1)

    def films(self, strokes) -> np.ndarray:
        """(m, 2k) film of each stroke on the band samples."""
        pts, nrm = self.samples()
        apex, frames, v = _poses(self.corner, strokes)
        return stroke_films(self.gun, apex, frames, v, pts, nrm)

    def film(self, strokes) -> np.ndarray:
        """(2k,) total film on the band samples (face 1 then face 2)."""
        return self.films(strokes).sum(axis=0)

    def deviation(self, film: np.ndarray) -> np.ndarray:
        """Mean over the band of (film / target - 1)^2 (the paper's squared deviation, relative); film
        (..., 2k) -> (...)."""
        return np.mean((np.asarray(film) / self.target_mm - 1.0) ** 2, axis=-1)


def make_study(gun: GunModel | str = "gasparetto2010", dihedral_deg: float = 90.0, target_mm: float = 0.1,
               raster_tolerance: float = 0.02, **options) -> CornerStudy:
    """A study with the interior raster from `opl.gun.spacing.periodic_spacing` (film within +-raster_tolerance
    of target on a plane). options: any other `CornerStudy` field."""
    gun = gun_preset(gun) if isinstance(gun, str) else gun
    corner = ExternalCorner(check_dihedral_deg(dihedral_deg))
    r = periodic_spacing(gun, target_mm, tolerance=raster_tolerance)
    options.setdefault("speed_bounds_mm_s", (r.v_mm_s / 3.0, 3.0 * r.v_mm_s))
    return CornerStudy(gun=gun, corner=corner, target_mm=target_mm, spacing_mm=r.w_mm, speed_mm_s=r.v_mm_s,
                       standoff_mm=gun.standoff_mm, **options)


# ----------------------------------------------------------------------------------------------------
# Metrics


@dataclass(frozen=True)
class CornerMetrics:
    """How a stroke set coats the band.

    within_fraction: share of the band (both faces) within +-tolerance of target; rel_std: standard
    deviation of film / target; mean_rel: mean film / target; min_rel, max_rel: extremes of film / target;
    edge_rel: film / target in the cells at the edge (mean of both faces); deviation: mean
    (film/target - 1)^2. Paint, per metre of edge: deposited_mm3_per_m, the film on the band;
    lost_mm3_per_m, what the strokes throw past both faces (only strokes near the edge lose any);
    sprayed_mm3_per_m = deposited + lost, the paint the band costs (the raster far from the edge is the same
    for every strategy and loses nothing, so this counts what the corner costs without depending on
    where the raster's strokes happen to fall); transfer_efficiency = deposited / sprayed; strokes: the
    strokes aimed within the band (the edge stroke counted once).
    """

    within_fraction: float
    rel_std: float
    mean_rel: float
    min_rel: float
    max_rel: float
    edge_rel: float
    deviation: float
    deposited_mm3_per_m: float
    lost_mm3_per_m: float
    sprayed_mm3_per_m: float
    transfer_efficiency: float
    strokes: int

    def as_dict(self) -> dict:
        return {
            "within_tolerance_fraction": self.within_fraction,
            "rel_std": self.rel_std,
            "mean_rel": self.mean_rel,
            "min_rel": self.min_rel,
            "max_rel": self.max_rel,
            "edge_rel": self.edge_rel,
            "deviation_rel2": self.deviation,
            "deposited_mm3_per_m": self.deposited_mm3_per_m,
            "lost_mm3_per_m": self.lost_mm3_per_m,
            "sprayed_mm3_per_m": self.sprayed_mm3_per_m,
            "transfer_efficiency": self.transfer_efficiency,
            "strokes_in_band": self.strokes,
        }


def measure(study: CornerStudy, strokes) -> CornerMetrics:
    """The metrics of a stroke set on the study's band."""
    strokes = list(strokes)
    film = study.film(strokes)
    rel = film / study.target_mm
    k = len(study.u_mm)
    flux = study.gun.flux_mm3_s()
    deposited = float(np.sum(film) * study.step_mm * 1000.0)
    lost = sum(flux * 1000.0 / s.speed_mm_s * (1.0 - landed_fraction(study.gun, study.corner, s)) for s in strokes)
    sprayed = deposited + lost
    return CornerMetrics(
        within_fraction=float(np.mean(np.abs(rel - 1.0) <= study.tolerance)),
        rel_std=float(np.std(rel)),
        mean_rel=float(np.mean(rel)),
        min_rel=float(rel.min()),
        max_rel=float(rel.max()),
        edge_rel=float(0.5 * (rel[0] + rel[k])),
        deviation=float(study.deviation(film)),
        deposited_mm3_per_m=deposited,
        lost_mm3_per_m=float(lost),
        sprayed_mm3_per_m=float(sprayed),
        transfer_efficiency=float(deposited / sprayed) if sprayed > 0 else float("nan"),
        strokes=sum(1 for s in strokes if s.offset_mm < study.band_mm),
    )


# ----------------------------------------------------------------------------------------------------
# Strategies


@dataclass(frozen=True)
class StrategyResult:
    """A strategy's stroke set (one face's strokes mirrored onto the other) and how it coats the band.

    name; strokes: every stroke (both faces, edge stroke once); metrics; parameters: what was chosen
    (unit-suffixed keys); film_rel: (2k,) film / target on the band, face 1 then face 2.
    """

    name: str
    strokes: tuple[CornerStroke, ...]
    metrics: CornerMetrics
    parameters: dict
    film_rel: np.ndarray


def _mirror(stroke: CornerStroke) -> CornerStroke:
    return stroke if stroke.face == EDGE else replace(stroke, face=3 - stroke.face)


def _both_faces(strokes) -> list[CornerStroke]:
    strokes = list(strokes)
    return strokes + [_mirror(s) for s in strokes if s.face != EDGE]


def _result(study: CornerStudy, name: str, face1_strokes, parameters: dict) -> StrategyResult:
    strokes = tuple(_both_faces(face1_strokes))
    return StrategyResult(name, strokes, measure(study, strokes), parameters,
                          study.film(strokes) / study.target_mm)


def _swap_faces(film: np.ndarray) -> np.ndarray:
    """Film of the mirrored strokes: face 1 and face 2 halves exchanged (the corner is symmetric)."""
    k = film.shape[-1] // 2
    return np.concatenate([film[..., k:], film[..., :k]], axis=-1)


def _symmetric_film(study: CornerStudy, face1_strokes) -> np.ndarray:
    """(2k,) film of face-1 strokes plus their mirrors (edge strokes counted once)."""
    strokes = list(face1_strokes)
    if not strokes:
        return np.zeros(2 * len(study.u_mm))
    films = study.films(strokes)
    edge = np.array([s.face == EDGE for s in strokes])
    return films[edge].sum(axis=0) + films[~edge].sum(axis=0) + _swap_faces(films[~edge].sum(axis=0))


def _scan_offset(objective, w: float, step: float = 1.0) -> float:
    """Minimise a 1-D objective on [0, w]: a scan at `step`, then a bounded refinement."""
    from scipy.optimize import minimize_scalar

    grid = np.arange(0.0, w + 0.5 * step, step)
    values = np.array([objective(e) for e in grid])
    i = int(np.argmin(values))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    if hi > lo:
        res = minimize_scalar(objective, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
        if res.fun < values[i]:
            return float(res.x)
    return float(grid[i])


def vertical_strategy(study: CornerStudy, edge_offset_mm: float | None = None) -> StrategyResult:
    """Gun normal to each face at H0, raster up to the edge: strokes at e + k w on both faces. The edge
    offset e (the last stroke's distance from the edge) is tuned in [0, w] to the least squared deviation
    unless given: the fairest version of this baseline."""

    def objective(e: float) -> float:
        return float(study.deviation(_symmetric_film(study, study.raster(e, 1))))

    e = _scan_offset(objective, study.spacing_mm) if edge_offset_mm is None else float(edge_offset_mm)
    return _result(study, "vertical", study.raster(e, 1), {"edge_offset_mm": e})


def bisector_strategy(study: CornerStudy, edge_offset_mm: float | None = None) -> StrategyResult:
    """Constant tilt on the bisector: one edge stroke with the gun along the bisector at the raster speed,
    plus the vertical rasters at e + k w on both faces. The edge offset e (in [0, w]) and the edge stroke's
    standoff (in the study's bounds) are tuned to the least squared deviation (a scan, then Nelder-Mead);
    with edge_offset_mm given, only the standoff is tuned."""
    from scipy.optimize import minimize

    lo, hi = study.standoff_bounds_mm
    w = study.spacing_mm

    def objective(e: float, h: float) -> float:
        edge = study.edge_stroke(standoff_mm=h)
        return float(study.deviation(study.film([edge]) + _symmetric_film(study, study.raster(e, 1))))

    hs = np.linspace(lo, hi, 11)
    if edge_offset_mm is None:
        es = np.arange(0.0, w + 0.5, 2.0)
        grid = np.array([[objective(e, h) for h in hs] for e in es])
        i, j = np.unravel_index(int(np.argmin(grid)), grid.shape)
        start = np.array([es[i], hs[j]])
    else:
        start = np.array([float(edge_offset_mm), hs[int(np.argmin([objective(edge_offset_mm, h) for h in hs]))]])
    bounds = [(0.0, w) if edge_offset_mm is None else (start[0], start[0]), (lo, hi)]
    res = minimize(lambda p: objective(*p), start, method="Nelder-Mead", bounds=bounds,
                   options={"xatol": 1e-3, "fatol": 1e-12})
    e, h = (res.x if res.fun < objective(*start) else start)
    strokes = [study.edge_stroke(standoff_mm=float(h))] + study.raster(float(e), 1)
    return _result(study, "bisector", strokes, {"edge_offset_mm": float(e), "edge_standoff_mm": float(h)})


def _corner_count(study: CornerStudy) -> int:
    """M: the face strokes of the nominal raster (at k w, k >= 1) that lie in the paper's two zones."""
    return sum(1 for k in range(1, 1000) if k * study.spacing_mm < study.ramp_mm + study.constant_mm)


@dataclass(frozen=True)
class _TiltProblem:
    """The parameter vector of the variable-tilt strategies and how it becomes strokes.

    p = [e, H_edge, H_1 .. H_M] (+ [d2, d1] with free zones): the edge stroke on the bisector, the M corner
    strokes at e + k w (k < M) with the tilt profile of the zones, then the vertical raster.
    """

    study: CornerStudy
    free_zones: bool
    free_speed: bool

    @property
    def m(self) -> int:
        return _corner_count(self.study)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        st, m = self.study, self.m
        hlo, hhi = st.standoff_bounds_mm
        zone = st.ramp_mm + st.constant_mm
        lo = [0.3 * st.spacing_mm] + [hlo] * (m + 1) + ([0.0, 1.0] if self.free_zones else [])
        hi = [1.5 * st.spacing_mm] + [hhi] * (m + 1) + ([zone, zone] if self.free_zones else [])
        return np.array(lo), np.array(hi)

    def strokes(self, p: np.ndarray) -> tuple[list[CornerStroke], list[CornerStroke]]:
        """(corner strokes: edge first then face 1, vertical raster beyond them), all at the raster speed."""
        st, m = self.study, self.m
        e, hs = float(p[0]), p[1 : m + 2]
        d2, d1 = (float(p[m + 2]), float(p[m + 3])) if self.free_zones else (None, None)
        corner = [st.edge_stroke(standoff_mm=float(hs[0]))]
        for k in range(m):
            u = e + k * st.spacing_mm
            corner.append(CornerStroke(1, u, st.tilt_at(u, d2, d1), float(hs[k + 1]), st.speed_mm_s))
        return corner, st.raster(e + m * st.spacing_mm, 1)

    def speeds(self, corner, rest) -> tuple[np.ndarray, np.ndarray]:
        """(speeds (M+1,), film (2k,)): the corner strokes' speeds, best in least squares within the study's
        speed bounds when free_speed, else the raster speed."""
        st = self.study
        if not self.free_speed:
            return np.full(len(corner), st.speed_mm_s), _symmetric_film(st, corner + rest)
        from scipy.optimize import lsq_linear

        unit = st.films([replace(s, speed_mm_s=1.0) for s in corner])
        unit[1:] += _swap_faces(unit[1:])
        base = _symmetric_film(st, rest)
        vlo, vhi = st.speed_bounds_mm_s
        res = lsq_linear(unit.T / st.target_mm, 1.0 - base / st.target_mm, bounds=(1.0 / vhi, 1.0 / vlo))
        return 1.0 / res.x, base + res.x @ unit

    def deviation(self, pop: np.ndarray) -> np.ndarray:
        return np.array([float(self.study.deviation(self.speeds(*self.strokes(p))[1])) for p in pop])

    def result(self, name: str, p: np.ndarray, opt) -> StrategyResult:
        corner, rest = self.strokes(p)
        speeds, _ = self.speeds(corner, rest)
        corner = [replace(s, speed_mm_s=float(v)) for s, v in zip(corner, speeds)]
        m = self.m
        params = {
            "first_offset_mm": float(p[0]),
            "constant_zone_mm": float(p[m + 2]) if self.free_zones else self.study.constant_mm,
            "ramp_zone_mm": float(p[m + 3]) if self.free_zones else self.study.ramp_mm,
            "offsets_mm": [round(s.offset_mm, 3) for s in corner],
            "standoffs_mm": [round(s.standoff_mm, 3) for s in corner],
            "tilts_deg": [round(math.degrees(s.tilt_rad), 3) for s in corner],
            "speeds_mm_s": [round(s.speed_mm_s, 3) for s in corner],
            "optimiser": opt.method,
            "evaluations": opt.evaluations,
            "objective_rel2": opt.value,
        }
        return _result(self.study, name, corner + rest, params)


def variable_tilt_strategy(study: CornerStudy, optimise_profiles: bool = False, method: str = "pso",
                           seed: int = 0) -> StrategyResult:
    """The continuous variable tilt: the paper's zones on strokes parallel to the edge. An edge stroke on the
    bisector, M face strokes (those of the nominal raster within d1 + d2 of the edge) tilted by the zones'
    profile (`CornerStudy.tilt_at`), then the vertical raster.

    Optimised for the least squared deviation by `method` ("pso": the paper's swarm, 40 x 50, seeded; "de":
    scipy differential_evolution, seeded): the first face stroke's offset e and every corner stroke's
    standoff. With optimise_profiles ("variable_tilt_opt") the zone lengths d2, d1 (the tilt profile) are
    optimised too, and every corner stroke's speed is the least-squares best within the study's speed
    bounds for each candidate (the speed profile)."""
    problem, opt = _optimise_tilt(study, optimise_profiles, method, seed)
    return problem.result("variable_tilt_opt" if optimise_profiles else "variable_tilt", opt.x, opt)


#: A swarm generation is cut into this many pieces for the two processes (each takes the next when free;
#: more pieces cost more in transfers than they gain in balance).
SWARM_PIECES = 2


def _deviations(pop: np.ndarray, problem: "_TiltProblem") -> np.ndarray:
    return problem.deviation(pop)


def _optimise_tilt(study: CornerStudy, optimise_profiles: bool, method: str, seed: int, helper=None):
    from opl.studies.corner2d import de_minimise, pso_minimise

    problem = _TiltProblem(study, optimise_profiles, optimise_profiles)
    lo, hi = problem.bounds()
    if method == "pso":
        fun = problem.deviation
        if helper is not None and helper.parallel:  # each generation's particles shared out, in order
            ref = helper.share("corner.tilt_problem", problem)

            def fun(pop):
                return np.concatenate(helper.map(_deviations, np.array_split(pop, SWARM_PIECES), ref))
        opt = pso_minimise(fun, lo, hi, np.random.default_rng(seed))
    elif method == "de":
        opt = de_minimise(problem.deviation, lo, hi, seed=seed, maxiter=60, popsize=8)
    else:
        raise ConfigError(f"unknown optimiser {method!r} (known: pso, de)")
    return problem, opt


def run_strategies(study: CornerStudy, seed: int = 0, method: str = "pso") -> list[StrategyResult]:
    """Every strategy of STRATEGIES on one study, in that order."""
    return [
        replace(vertical_strategy(study, study.spacing_mm / 2.0), name="vertical_patch"),
        vertical_strategy(study),
        bisector_strategy(study),
        variable_tilt_strategy(study, method=method, seed=seed),
        variable_tilt_strategy(study, optimise_profiles=True, method=method, seed=seed),
    ]


# ----------------------------------------------------------------------------------------------------
# For the planner: the variable-tilt stroke set of a real edge


@dataclass(frozen=True)
class EdgeStrokeSet:
    """Variable-tilt strokes for one external edge, in the world frame.

    segments: one `opl.toolpath.Segment` (kind "stroke", gun on) per stroke: nozzle positions (n, 3) along
    the edge and gun frames (n, 3, 3), moving along each frame's y axis; strokes: the same strokes in the
    cross-section frame (face 1, face 2 or EDGE, offset, tilt, standoff, speed), in segment order;
    raster_start_mm: the distance from the edge at which each face's ordinary vertical raster (spacing
    spacing_mm) should take over; dihedral_rad; section_frame (3, 3): world directions of the cross-section
    axes (columns x: face 1 to face 2, y: along the edge, z: outward bisector); origin_mm: the edge start.
    """

    segments: tuple[Segment, ...]
    strokes: tuple[CornerStroke, ...]
    raster_start_mm: float
    spacing_mm: float
    dihedral_rad: float
    section_frame: np.ndarray
    origin_mm: np.ndarray


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(-1)
    n = float(np.linalg.norm(v)) if v.shape == (3,) else 0.0
    if not (v.shape == (3,) and np.all(np.isfinite(v)) and n > 1e-12):
        raise GeometryError(f"{name} = {v.tolist()} must be a finite non-zero 3-vector")
    return v / n


def section_frame(normal_1, normal_2, edge_direction) -> tuple[np.ndarray, float]:
    """(R (3, 3), dihedral_rad) for an external corner with outward face normals n1, n2 along an edge:
    R's columns are the cross-section axes in the world (x from face 1 towards face 2, y along the edge,
    z the outward bisector), so world = origin + R @ section. The dihedral is pi minus the angle between
    the normals; the faces are taken on the sides that make the corner external."""
    n1, n2 = _unit(normal_1, "normal_1"), _unit(normal_2, "normal_2")
    d = _unit(edge_direction, "edge direction")
    if abs(n1 @ d) > 1e-6 or abs(n2 @ d) > 1e-6:
        raise GeometryError(f"face normals {n1.round(4).tolist()} and {n2.round(4).tolist()} must be normal "
                            f"to the edge direction {d.round(4).tolist()}")
    dihedral = math.pi - math.acos(float(np.clip(n1 @ n2, -1.0, 1.0)))
    lo, hi = DIHEDRAL_RANGE_DEG
    if not (lo - 1e-9 <= math.degrees(dihedral) <= hi + 1e-9):
        raise GeometryError(f"edge dihedral angle {math.degrees(dihedral):.1f} deg is outside [{lo:g}, {hi:g}]")
    z = _unit(n1 + n2, "bisector")
    x = _unit(n2 - n1, "cross direction")
    y = np.cross(z, x)
    return np.column_stack([x, y, z]), dihedral


def edge_strokes(
    edge_start_mm,
    edge_end_mm,
    normal_1,
    normal_2,
    gun: GunModel,
    standoff_mm: float,
    target_mm: float = 0.1,
    spacing_mm: float | None = None,
    speed_mm_s: float | None = None,
    step_mm: float = 10.0,
    optimise: bool = False,
    seed: int = 0,
    helper=None,
) -> EdgeStrokeSet:
    """The variable-tilt stroke set for an external edge.

    edge_start_mm, edge_end_mm: (3,) the edge's ends; normal_1, normal_2: outward normals of the two faces;
    gun, standoff_mm: the gun and its nominal standoff; target_mm: film target; spacing_mm, speed_mm_s:
    the faces' raster (default: `opl.gun.spacing.periodic_spacing` at +-2 %); step_mm: pose spacing along each
    stroke. Without `optimise` the strokes are the paper's layout at the nominal standoff and raster speed
    (edge stroke on the bisector, face strokes at k w tilted by the zones' profile); with it the offsets,
    standoffs, tilt profile and speeds come from `variable_tilt_strategy(..., optimise_profiles=True)` for
    this dihedral, with standoffs within +-25 % of standoff_mm and speeds within a factor 3 of the raster
    speed. Raises GeometryError for a degenerate edge or a dihedral outside [60, 150] deg. helper: an
    `opl.workers.Helper` that evaluates part of each swarm generation (the result is the same without).
    """
    a = np.asarray(edge_start_mm, dtype=float).reshape(-1)
    b = np.asarray(edge_end_mm, dtype=float).reshape(-1)
    if a.shape != (3,) or b.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise GeometryError(f"edge ends {a.tolist()}, {b.tolist()} must be finite 3-vectors")
    length = float(np.linalg.norm(b - a))
    if length < 1e-6:
        raise GeometryError(f"edge from {a.tolist()} to {b.tolist()} has zero length")
    if not (math.isfinite(step_mm) and step_mm > 0):
        raise ConfigError(f"step_mm = {step_mm!r} must be > 0")
    if not (math.isfinite(standoff_mm) and standoff_mm > 0):
        raise ConfigError(f"standoff_mm = {standoff_mm!r} must be > 0")
    rot, dihedral = section_frame(normal_1, normal_2, b - a)
    if spacing_mm is None or speed_mm_s is None:
        r = periodic_spacing(gun, target_mm, tolerance=0.02)
        spacing_mm = r.w_mm if spacing_mm is None else spacing_mm
        speed_mm_s = r.v_mm_s if speed_mm_s is None else speed_mm_s
    study = CornerStudy(gun=gun, corner=ExternalCorner(dihedral), target_mm=target_mm, spacing_mm=spacing_mm,
                        speed_mm_s=speed_mm_s, standoff_mm=standoff_mm,
                        standoff_bounds_mm=(0.75 * standoff_mm, 1.25 * standoff_mm),
                        speed_bounds_mm_s=(speed_mm_s / 3.0, 3.0 * speed_mm_s))
    if optimise:
        problem, opt = _optimise_tilt(study, True, "pso", seed, helper)
        p = opt.x
    else:
        problem = _TiltProblem(study, free_zones=False, free_speed=False)
        p = np.r_[spacing_mm, np.full(problem.m + 1, standoff_mm)]
    face1, rest = problem.strokes(p)
    speeds, _ = problem.speeds(face1, rest)
    face1 = [replace(s, speed_mm_s=float(v)) for s, v in zip(face1, speeds)]
    first = float(p[0])
    strokes = _both_faces(face1)
    raster_start = first + problem.m * spacing_mm
    # positions along the edge, moving along +y of each gun frame
    y_world = rot[:, 1]
    forward = (b - a) @ y_world >= 0
    # at most step_mm apart; the relative slack keeps an edge that is a whole number of steps long (to
    # rounding) from gaining one pose, which would shrink every step by 1/n
    s_along = np.linspace(0.0, length, max(int(math.ceil(length / step_mm * (1.0 - 1e-12))) + 1, 2))
    start = a if forward else b
    segments = []
    for i, st in enumerate(strokes):
        apex, frame = st.pose(study.corner)
        world_frame = rot @ frame
        apex_world = start + rot @ np.array([apex[0], 0.0, apex[2]])
        pos = apex_world[None, :] + s_along[:, None] * y_world[None, :]
        segments.append(Segment("stroke", pos, np.broadcast_to(world_frame, (len(pos), 3, 3)).copy(),
                                st.speed_mm_s, True, -1, i))
    return EdgeStrokeSet(tuple(segments), tuple(strokes), float(raster_start), float(spacing_mm), dihedral,
                         rot, start.copy())
