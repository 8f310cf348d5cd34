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

The strategies the study compares are in `opl.studies.corner_strategies` (the variable tilt in
`opl.studies.tilt`); the planner's variable-tilt stroke set for a real edge is `opl.studies.edge_strokes`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from opl.gun.deposition import deposition_rate
from opl.errors import ConfigError
from opl.gun.models import GunModel, gun_preset
from opl.gun.spacing import periodic_spacing

DIHEDRAL_RANGE_DEG = (60.0, 150.0)
EDGE = 0  # the face index of an edge stroke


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
# Strategy results: face-1 strokes mirrored onto face 2, and how they coat the band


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
