"""Strokes within a patch: candidate rasters, mapped onto the surface, scored, the best one picked.

For one patch (opl.planning.segmentation.Patch):

1. Plane. The patch is projected onto its best-fit plane (normal = the patch's L2,1 normal, origin =
   its centroid) or, as the paper does, onto the coordinate plane (XOY, XOZ, YOZ) with the largest
   projected area (`projection` = "best-fit", "coordinate" or "both").
2. Directions. Strokes run along direction d in that plane, tried at the principal axes of the projected
   patch and at a sweep of angles over [0, pi) (`direction_step_rad`).
3. Raster lines. Strokes are parallel lines at the spacing w of `opl.gun.spacing` (the footprint's long axis
   across them), speed v, w measured along the surface across the strokes (`surface_spacing`; the
   plane's t is mapped through the surface's arc length). Across the strokes the raster covers the
   patch's extent plus a margin at each side, with exactly w between lines (so the film law of
   opl.gun.spacing holds); it is anchored on a shared side when only one side is shared, else centred
   (the lattice may fall short of the band by EDGE_SLACK w before a line is added):
     - free side (the part's edge, a face that is not painted, or a border sharper than
       `sharp_edge_rad`): margin = `edge_overspray_across_mm`, by default a_eff - w, where a_eff
       (`effective_half_width_mm`) is the lateral offset beyond which one pass lays less than half the
       film tolerance (about 0.92 a for the paper's gun): the outermost stroke lies at most w - a_eff
       inside the edge (or at least a_eff - w outside it when a_eff > w), so no stroke that would add
       more than that to the edge is missing and the edge keeps the raster's film;
     - shared side (a smooth border with another patch): margin = -w/2, the outermost stroke runs half a
       spacing inside the border, so the two patches' rasters continue each other's spacing across it;
     - closed side (a free edge at a concave corner, where the gun cannot pass: the outermost line keeps
       under half its length once the blocked samples are cut): the raster is anchored there instead,
       its outermost line w - a_eff inside the edge, moved in by 0.1 w steps up to w / 2 until clear.
   A band free at both sides (a panel, a narrow strip) is also rastered with a fitted lattice
   (`LatticeFit`): the fewest lines whose 1D film, the sum of one pass's lateral profile, keeps within
   the spacing ripple over the whole band, edges included, at any spacing (the ripple is not monotone in
   w), centred, the speed scaled to keep the film level; both lattices are candidates. A strip narrower
   than the footprint gets one stroke down its middle.
   Each line's stroke spans the patch within the band of half a spacing either side of it (gaps shorter
   than twice the along-stroke extension are bridged, longer ones split the stroke); an end on a shared
   border is where the line itself crosses the border.
4. Stroke ends. At a free edge the stroke runs on past the edge by `edge_overspray_along_mm`, by default
   the footprint's half-length b, so that the whole footprint passes over the edge and it gets the full
   film. At a shared border the stroke ends with the nozzle's axis on the border.
   Blending rule at shared borders: each side lays the half of its film ramp that reaches across the
   border (a stroke stopping on the border has passed only the leading half of its footprint over the
   border line; a raster whose outermost stroke is w/2 inside leaves the border with half the overlap);
   the two halves add up to the full film when the two rasters are parallel and in phase, and to the
   full film within the half ramps' mismatch otherwise. The coating simulation measures the result.
5. Surface. Each stroke is sampled every `step_mm` in the plane and each sample is cast along -normal
   onto the patch's faces (embree). Samples that miss (extensions beyond the patch) keep the height of
   the nearest patch vertex, so the gun keeps flying level past the edge. The gun axis is the patch's
   face normals smoothed over the footprint scale (a Gaussian of radius `normal_smoothing_mm`, default
   the footprint half-width, interpolated barycentrically), so it does not jitter with the mesh; the
   nozzle sits at the standoff along that axis and sprays along -axis, its long axis across the stroke.
   A patch whose normals spread more than 60 deg from its best-fit normal (a sheet rolling round an
   edge) is projected onto the plane bisecting its normals (`minimax_normal`) instead. A line on the
   patch that would lose most of its band to blocked samples (next to a concave corner) tilts the gun
   about its travel axis, 15, 30, 45 deg either way, aimed at the same points, and keeps the first tilt
   that clears 90 % of it (else the best).
6. Patterns. "zigzag" reverses every other line (short turns); "one-way" sprays every line the same
   way and flies back with the gun off over a lifted midpoint.
7. Scores (opl.planning.score). For every candidate (direction x pattern x projection): the paper's dc, ps,
   lm, its G across the patch's candidates, an estimated cycle time and the coverage (area fraction of
   the patch within 0.6 w of a stroke). Stroke samples where the nozzle would be inside the part, have
   part geometry in front of it closer than 0.8 x standoff (closer than its own aim point, for a sample
   aimed at the patch), bring the gun head (60 mm behind the nozzle) within ~30 mm of the part, or go
   below `min_nozzle_z_mm` are cut out (the stroke is split there and pieces that are only extension are
   dropped), which is where coverage can fall short. The chosen candidate: best coverage (within 1 %),
   then within `time_slack` of the fastest, then those along `preferred_axis` if any, then (with
   `film_select`) those whose predicted film after fitted speeds (`film_quality`) keeps the most of the
   patch within 0.8 x the film tolerance, then the largest G.
8. Corners. A boundary edge of a patch where the surface meets a wall (a ray across it, just off the
   face, hits a face turned back within 40 mm: `concave_edges`) is a concave corner; neither face's
   raster can put its footprint past it. `corner_stroke` lays one stroke along it, aimed at the corner
   line with the gun on the bisector of the two normals, running on b past its ends.
9. Film (`stroke_influence`, `fit_speeds`). The film a stroke lays at surface points at 1 mm/s, by the
   3D deposition law of opl.gun.deposition (with the part's self-occlusion, and no far end to the cone: paint
   that passes a narrow face lands on what lies behind it); the planner fits every stroke's speed to it.

Everything here is in the world frame, mm, s, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import trimesh
from scipy.optimize import lsq_linear
from scipy.spatial import cKDTree

from opl.gun.deposition import deposition_rate
from opl.errors import PlanningError
from opl.gun.models import GunModel
from opl.geometry.part import Part
from opl.geometry.rays import first_hits
from opl.planning.score import GScores, PlanFigures, cycle_time_s, g_scores, plan_figures, select
from opl.planning.segmentation import Patch
from opl.gun.spacing import SpacingResult

_INTERVAL_FLOATS = 1_000_000  # floats per chunk of _line_intervals
BAND_SAMPLES = 5  # lines sampled across each stroke's band of +-w/2
MIN_STROKE_MM = 1.0
#: The raster lattice (n - 1) w may fall short of the band it should span by this fraction of w in total
#: (half at each side) before another stroke is added: a band a few mm wider than the lattice would
#: otherwise cost a whole stroke for a film change far inside the tolerance.
EDGE_SLACK = 0.1
#: Stroke samples whose nozzle has part geometry in front of it closer than this fraction of the standoff
#: (or is inside the part) are trimmed from the stroke's ends.
NOZZLE_CLEARANCE = 0.8
#: A sample aimed at a point of the patch must see that point: no geometry in front of the nozzle closer
#: than the standoff less this slack (mm).
AIM_SLACK_MM = 20.0
#: The gun head: stroke samples where the HEAD_LENGTH_MM behind the nozzle (along -spray) comes closer
#: than about HEAD_CLEARANCE_MM to the part are cut too (two balls of HEAD_CLEARANCE_MM + L/4 centred a
#: quarter and three quarters along it; the head of robots/irb52 is a 60 mm cylinder of radius 25 mm);
#: the surface is sampled every HEAD_SAMPLE_MM for this (points at most ~HEAD_SAMPLE_MM / 2 apart).
HEAD_LENGTH_MM = 60.0
HEAD_CLEARANCE_MM = 30.0
HEAD_SAMPLE_MM = 10.0
#: Gun tilts about the travel axis tried, least first, for a raster line on the patch that keeps under
#: TILT_TRIGGER of its band with the gun along the normal (e.g. next to a concave corner): the first tilt
#: that keeps TILT_ENOUGH of it, else the one that keeps most.
TILTS_RAD = tuple(math.radians(a) for a in (0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0))
TILT_TRIGGER = 0.5
TILT_ENOUGH = 0.9
#: A face counts as covered when a stroke's aimed surface point is within this many spacings of it (the
#: raster leaves no point farther than w/2 from a stroke, plus slack for the sampling step).
COVER_RADIUS = 0.6
#: A side is closed (a concave corner) when its outermost raster line keeps under this fraction of its
#: length after the blocked nozzle samples are cut; the closed-side search moves the line in by CLOSED_STEP w.
CLOSED_KEPT_FRACTION = 0.5
#: Concave corners: an edge is one when a ray CORNER_LIFT_MM off the face, across the edge, meets a wall
#: within CORNER_GAP_MM (`concave_edges`).
CORNER_LIFT_MM = 5.0
CORNER_GAP_MM = 40.0
#: Fitted stroke speeds stay within these factors of the raster's speed.
SLOWEST = 0.5
FASTEST = 6.0
#: Half-widths of the saturating loss of `fit_speeds`, in tolerances, run in turn.
FIT_SCHEDULE = (2.0, 1.0, 0.5, 0.25)
FIT_MAX_ITER = 60
#: `fit_speeds(drop=True)` drops a stroke when that gains more than this area fraction within tolerance.
DROP_GAIN = 0.002
#: The film prediction that ranks candidate rasters samples the strokes every QUALITY_STEP_MM.
QUALITY_STEP_MM = 8.0
#: ... on at most about this many of the patch's faces (every k-th face of a larger patch), within this
#: fraction of the film tolerance (a plan that keeps the film well inside the band is the robust one).
QUALITY_MAX_FACES = 2000
QUALITY_MARGIN = 0.8
CLOSED_STEP = 0.1
#: A patch whose face normals reach farther than this from its best-fit normal (a sheet that turns round
#: a rolled edge) is projected onto the plane that bisects its normals instead (`minimax_normal`), so no
#: part of it is seen at a grazing angle.
WIDE_PATCH_RAD = math.radians(60.0)
#: Strokes within this angle of `preferred_axis` count as running along it.
PREFERRED_AXIS_RAD = math.radians(5.0)


@dataclass(frozen=True)
class RasterOptions:
    """Knobs of the raster (module docstring). None = automatic (footprint-derived)."""

    step_mm: float = 8.0
    direction_step_rad: float = math.radians(15.0)
    patterns: tuple[str, ...] = ("zigzag", "one-way")
    projection: str = "best-fit"
    edge_overspray_along_mm: float | None = None
    edge_overspray_across_mm: float | None = None
    sharp_edge_rad: float = math.radians(30.0)
    normal_smoothing_mm: float | None = None
    time_slack: float = 0.05
    score_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    travel_speed_mm_s: float = 500.0
    accel_mm_s2: float = 2000.0
    lift_mm: float = 100.0
    surface_spacing: bool = True
    film_tolerance: float | None = None
    min_nozzle_z_mm: float = -math.inf
    fit_lattice: bool = True
    film_select: bool = True
    preferred_axis: tuple[float, float, float] | None = None

    @classmethod
    def from_planning(cls, spec) -> "RasterOptions":
        """From an opl.scene.PlanningSpec."""
        return cls(
            step_mm=spec.step_mm,
            direction_step_rad=spec.direction_step_rad,
            patterns=tuple(spec.patterns),
            projection=spec.projection,
            edge_overspray_along_mm=spec.edge_overspray_along_mm,
            edge_overspray_across_mm=spec.edge_overspray_across_mm,
            sharp_edge_rad=spec.sharp_edge_rad,
            normal_smoothing_mm=spec.normal_smoothing_mm,
            time_slack=spec.time_slack,
            score_weights=tuple(spec.score_weights),
            travel_speed_mm_s=spec.travel_speed_mm_s,
            accel_mm_s2=spec.accel_mm_s2,
            lift_mm=spec.approach_mm,
            surface_spacing=spec.surface_spacing,
            preferred_axis=spec.preferred_stroke_axis,
            min_nozzle_z_mm=spec.min_nozzle_z_mm,
            film_select=spec.speed_fit,
        )


@dataclass(frozen=True)
class PlaneFrame:
    """A projection plane: origin (3,), in-plane unit axes u, v (3,), unit normal (3,) toward the gun."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    normal: np.ndarray
    kind: str

    def to2d(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float) - self.origin
        return np.stack([p @ self.u, p @ self.v], axis=-1)

    def height(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.origin) @ self.normal

    def to3d(self, st: np.ndarray, h: np.ndarray | float = 0.0) -> np.ndarray:
        st = np.asarray(st, dtype=float)
        return self.origin + st[..., :1] * self.u + st[..., 1:2] * self.v + np.asarray(h)[..., None] * self.normal


@dataclass(frozen=True)
class Stroke:
    """One spray pass. positions_mm (n, 3) nozzle; rotations (n, 3, 3) columns x (footprint long axis,
    across), y (travel), z (spray); surface_mm (n, 3) the aimed surface points; speed_mm_s; patch; line:
    the raster line it lies on (0 = the first line across); kind: "raster", or "corner" for a stroke along a
    concave corner (`corner_stroke`)."""

    positions_mm: np.ndarray
    rotations: np.ndarray
    surface_mm: np.ndarray
    speed_mm_s: float
    patch: int
    line: int
    kind: str = "raster"

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions_mm, axis=0), axis=1).sum())

    @property
    def start_mm(self) -> np.ndarray:
        return self.positions_mm[0]

    @property
    def end_mm(self) -> np.ndarray:
        return self.positions_mm[-1]

    @property
    def direction(self) -> np.ndarray:
        d = self.positions_mm[-1] - self.positions_mm[0]
        n = np.linalg.norm(d)
        return d / n if n > 0 else self.rotations[0, :, 1]

    def reversed(self) -> "Stroke":
        """The same pass flown the other way (travel and long axis flip, spray axis kept)."""
        r = self.rotations[::-1].copy()
        r[:, :, 0] *= -1.0
        r[:, :, 1] *= -1.0
        return Stroke(self.positions_mm[::-1].copy(), r, self.surface_mm[::-1].copy(), self.speed_mm_s,
                      self.patch, self.line, self.kind)


@dataclass(frozen=True)
class Candidate:
    """One raster plan for a patch. strokes in spray order (already oriented); connections: the gun-off
    moves between consecutive strokes, each an (k, 3) waypoint polyline (start, [lifted midpoint], end).
    figures: the paper's dc, ps, lm; time_s: estimated cycle time; direction_rad: stroke angle in the
    projection plane (from its u axis)."""

    patch: int
    projection: str
    direction_rad: float
    pattern: str
    strokes: tuple[Stroke, ...]
    connections: tuple[np.ndarray, ...]
    figures: PlanFigures
    time_s: float
    plane: PlaneFrame = field(repr=False)
    coverage: float = 1.0
    lattice: str = "periodic"
    film_within: float = math.nan

    @property
    def start_mm(self) -> np.ndarray:
        return self.strokes[0].start_mm

    @property
    def end_mm(self) -> np.ndarray:
        return self.strokes[-1].end_mm

    @property
    def stroke_length_mm(self) -> float:
        return sum(s.length_mm for s in self.strokes)

    @property
    def connect_length_mm(self) -> float:
        return sum(float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) for c in self.connections)

    def summary(self) -> dict:
        return {
            "projection": self.projection,
            "direction_deg": math.degrees(self.direction_rad),
            "pattern": self.pattern,
            "strokes": len(self.strokes),
            "dc": self.figures.dc,
            "ps": self.figures.ps,
            "lm_mm": self.figures.lm_mm,
            "stroke_length_mm": self.stroke_length_mm,
            "connect_length_mm": self.connect_length_mm,
            "time_s": self.time_s,
            "coverage": self.coverage,
            "lattice": self.lattice,
            "film_within": None if math.isnan(self.film_within) else self.film_within,
        }


@dataclass(frozen=True)
class PatchRaster:
    """All candidates of one patch with their G scores and the chosen one (`chosen` indexes candidates)."""

    patch: Patch
    candidates: tuple[Candidate, ...]
    scores: GScores
    chosen: int

    @property
    def best(self) -> Candidate:
        return self.candidates[self.chosen]

    def table(self) -> list[dict]:
        """One dict per candidate: its figures, normalised columns, G, time and whether it was chosen."""
        rows = []
        for i, c in enumerate(self.candidates):
            row = c.summary()
            row.update({"inv_dc_norm": float(self.scores.columns[i, 0]), "inv_ps_norm": float(self.scores.columns[i, 1]),
                        "lm_norm": float(self.scores.columns[i, 2]), "g": float(self.scores.g[i]),
                        "chosen": i == self.chosen})
            rows.append(row)
        return rows


# ------------------------------------------------------------------------------------ patch geometry


@dataclass(frozen=True)
class _PatchGeometry:
    """Direction-independent data of a patch: submesh with ray caster, smoothed vertex normals, boundary
    segments with their kind (True = free edge)."""

    sub: trimesh.Trimesh
    whole: trimesh.Trimesh  # the part's full mesh, for nozzle clearance
    vertex_normals: np.ndarray
    boundary: np.ndarray  # (e, 2, 3) segment end points
    free: np.ndarray  # (e,) bool
    surface_tree: cKDTree | None = None  # points on the part's surface near the patch (gun head clearance)
    min_nozzle_z_mm: float = -math.inf


def _boundary(part: Part, patch: Patch, labels: np.ndarray, sharp_rad: float) -> tuple[np.ndarray, np.ndarray]:
    mesh = part.mesh
    in_patch = np.zeros(part.n_faces, dtype=bool)
    in_patch[patch.faces] = True
    adj = np.asarray(mesh.face_adjacency).reshape(-1, 2)
    adj_e = np.asarray(mesh.face_adjacency_edges).reshape(-1, 2)
    a_in, b_in = in_patch[adj[:, 0]], in_patch[adj[:, 1]]
    cross = a_in != b_in
    inside = np.where(a_in[cross], adj[cross, 0], adj[cross, 1])
    outside = np.where(a_in[cross], adj[cross, 1], adj[cross, 0])
    edges = [adj_e[cross]]
    cos = np.einsum("ij,ij->i", part.face_normals[inside], part.face_normals[outside])
    free = [(labels[outside] < 0) | (cos < math.cos(sharp_rad))]
    # mesh boundary edges of the patch (edges used by one face only)
    pe = np.sort(np.asarray(mesh.faces)[patch.faces][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    all_e = np.asarray(mesh.edges_sorted)
    keys_all = all_e[:, 0].astype(np.int64) * len(mesh.vertices) + all_e[:, 1]
    uniq, counts = np.unique(keys_all, return_counts=True)
    keys_p = pe[:, 0].astype(np.int64) * len(mesh.vertices) + pe[:, 1]
    once = counts[np.searchsorted(uniq, keys_p)] == 1
    edges.append(pe[once])
    free.append(np.ones(once.sum(), dtype=bool))
    e = np.vstack(edges)
    return np.asarray(mesh.vertices)[e], np.concatenate(free)


def _smoothed_vertex_normals(sub: trimesh.Trimesh, radius: float, reference: np.ndarray) -> np.ndarray:
    """Face normals smoothed with a Gaussian (sigma = radius / 2, cut at radius), pooled on a voxel grid of
    radius / 4 first so the cost does not grow with the mesh density; evaluated at the vertices."""
    c = np.asarray(sub.triangles_center)
    an = np.asarray(sub.face_normals) * np.asarray(sub.area_faces)[:, None]
    cell = radius / 4.0
    key = np.floor((c - c.min(axis=0)) / cell).astype(np.int64)
    _, vox = np.unique(key, axis=0, return_inverse=True)
    vox = vox.ravel()
    nv = vox.max() + 1
    area = np.bincount(vox, weights=sub.area_faces, minlength=nv)
    vc = np.stack([np.bincount(vox, weights=sub.area_faces * c[:, i], minlength=nv) for i in range(3)], 1) / area[:, None]
    vn = np.stack([np.bincount(vox, weights=an[:, i], minlength=nv) for i in range(3)], 1)
    verts = np.asarray(sub.vertices)
    pairs = cKDTree(verts).sparse_distance_matrix(cKDTree(vc), radius, output_type="coo_matrix")
    sigma = radius / 2.0
    w = np.exp(-0.5 * (pairs.data / sigma) ** 2)
    out = np.zeros((len(verts), 3))
    for i in range(3):
        np.add.at(out[:, i], pairs.row, w * vn[pairs.col, i])
    # a vertex with no voxel in reach (cannot happen: its own faces are near) falls back to the reference
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(norm > 1e-12, out / np.maximum(norm, 1e-12), reference)
    return out


def patch_geometry(part: Part, patch: Patch, labels: np.ndarray, options: RasterOptions, gun: GunModel,
                   tree: cKDTree | None = None) -> _PatchGeometry:
    faces = np.asarray(part.mesh.faces)[patch.faces]
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    sub = trimesh.Trimesh(np.asarray(part.mesh.vertices)[used], inv.reshape(-1, 3), process=False)
    radius = options.normal_smoothing_mm or gun.half_width_mm
    vn = _smoothed_vertex_normals(sub, radius, patch.normal)
    seg, free = _boundary(part, patch, labels, options.sharp_edge_rad)
    return _PatchGeometry(sub, part.mesh, vn, seg, free, surface_tree(part)[0] if tree is None else tree,
                          options.min_nozzle_z_mm)


def surface_tree(part: Part, step_mm: float = HEAD_SAMPLE_MM) -> tuple[cKDTree, np.ndarray, np.ndarray]:
    """A KD-tree of points every <= step_mm on the part's faces (the centres of the faces subdivided to
    that edge), the points (m, 3) mm and their faces' unit normals (m, 3): for clearance tests of the gun
    head and of gun-off moves."""
    v, f, idx = trimesh.remesh.subdivide_to_size(np.asarray(part.mesh.vertices), np.asarray(part.mesh.faces),
                                                 max_edge=step_mm, return_index=True)
    pts = np.asarray(v)[f].mean(axis=1)
    return cKDTree(pts), pts, part.face_normals[idx]


def minimax_normal(normals: np.ndarray, start: np.ndarray, iterations: int = 200) -> np.ndarray:
    """The unit direction whose largest angle to the unit normals (m, 3) is (about) the smallest: the
    centre of their smallest enclosing cone (Badoiu-Clarkson: step toward the farthest normal by 1/(k+1))."""
    nr = np.asarray(normals, dtype=float)
    n = np.asarray(start, dtype=float) / np.linalg.norm(start)
    for k in range(1, iterations + 1):
        far = nr[int(np.argmin(nr @ n))]
        n = n + (far - n) / (k + 1)
        n /= np.linalg.norm(n)
    return n


def plane_frames(patch: Patch, part: Part, projection: str) -> list[PlaneFrame]:
    """The projection planes asked for: "best-fit", "coordinate" or "both"."""
    frames = []
    kinds = ("best-fit", "coordinate") if projection == "both" else (projection,)
    for kind in kinds:
        if kind == "best-fit":
            n = patch.normal
            if patch.max_deviation_rad > WIDE_PATCH_RAD:  # a patch that turns a corner: the bisecting plane
                n = minimax_normal(part.face_normals[patch.faces], n)
        else:  # the paper's rule: the coordinate plane with the largest projected area
            nr = part.face_normals[patch.faces]
            a = part.face_areas_mm2[patch.faces]
            proj = np.abs(nr).T @ a
            axis = int(np.argmax(proj))
            n = np.zeros(3)
            n[axis] = 1.0 if (nr[:, axis] * a).sum() >= 0 else -1.0
        ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(ref, n)
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        frames.append(PlaneFrame(patch.centroid_mm.copy(), u, v, n.copy(), kind))
    return frames


# ----------------------------------------------------------------------------------- 2D raster lines


def _line_intervals(tri_st: np.ndarray, t0: np.ndarray, chunk: int | None = None) -> list[np.ndarray]:
    """For each line t = t0[j], the merged s-intervals (k, 2) where it crosses the triangles (m, 3, 2).
    Vectorised over chunks of consecutive lines (`chunk` of them; default about _INTERVAL_FLOATS floats'
    worth), each crossed only with the triangles whose t-range meets the chunk's: give lines that lie
    close together consecutively."""
    s, t = tri_st[..., 0], tri_st[..., 1]  # (m, 3)
    s1, t1 = np.roll(s, -1, axis=1), np.roll(t, -1, axis=1)
    ds, dt, edge = s1 - s, t1 - t, t != t1
    t_lo, t_hi = t.min(axis=1), t.max(axis=1)
    t0 = np.atleast_1d(np.asarray(t0, dtype=float))
    out = []
    if chunk is None:
        chunk = max(1, _INTERVAL_FLOATS // max(1, 3 * len(s)))
    for a in range(0, len(t0), chunk):
        tc = t0[a:a + chunk]
        near = np.flatnonzero((t_hi >= tc.min()) & (t_lo <= tc.max()))  # the others cannot cross
        ss, tt, tt1, dss, dtt, ee = s[near], t[near], t1[near], ds[near], dt[near], edge[near]
        tj = tc[:, None, None]
        cross = ((tt - tj) * (tt1 - tj) <= 0) & ee
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = ss + (tj - tt) * dss / dtt
        lo = np.where(cross, sx, np.inf).min(axis=2, initial=np.inf)
        hi = np.where(cross, sx, -np.inf).max(axis=2, initial=-np.inf)
        ok = np.isfinite(lo) & np.isfinite(hi)
        for r in range(len(lo)):
            out.append(_merge(np.column_stack([lo[r][ok[r]], hi[r][ok[r]]]), 1e-6))
    return out


def _merge(iv: np.ndarray, gap: float) -> np.ndarray:
    """Merge intervals (k, 2) whose gaps are <= gap."""
    if len(iv) == 0:
        return iv.reshape(0, 2)
    iv = iv[np.argsort(iv[:, 0], kind="stable")]
    reach = np.maximum.accumulate(iv[:, 1])
    start = np.concatenate([[True], iv[1:, 0] > reach[:-1] + gap])
    lo = iv[start, 0]
    last = np.append(np.flatnonzero(start)[1:] - 1, len(iv) - 1)  # reach is non-decreasing: a group's max
    return np.column_stack([lo, reach[last]])


def _nearest_free(points: np.ndarray, seg: np.ndarray, free: np.ndarray) -> np.ndarray:
    """For 2D points (k, 2): is the nearest boundary segment (e, 2, 2) a free edge?"""
    if len(seg) == 0:
        return np.ones(len(points), dtype=bool)
    a, b = seg[:, 0], seg[:, 1]
    ab = b - a
    l2 = np.maximum((ab**2).sum(axis=1), 1e-18)
    ap = points[:, None, :] - a[None]
    tt = np.clip((ap * ab[None]).sum(-1) / l2[None], 0.0, 1.0)
    d = ((ap - tt[..., None] * ab[None]) ** 2).sum(-1)
    return free[np.argmin(d, axis=1)]


def _side(seg_t: np.ndarray, seg_len: np.ndarray, free: np.ndarray, edge: float, side: int, w: float
          ) -> tuple[bool, float]:
    """Kind of the raster's side (side = -1: low t, +1: high t) and where its border lies.

    Looks at the boundary segments within w/2 of the extreme t, weighted by length: mostly free edge ->
    (True, the extreme t); mostly shared -> (False, the length-weighted mean t of those shared segments,
    which both patches of a border see alike)."""
    near = (seg_t.max(axis=1) >= edge - w / 2) if side > 0 else (seg_t.min(axis=1) <= edge + w / 2)
    if not near.any() or seg_len[near & free].sum() >= 0.5 * seg_len[near].sum():
        return True, edge
    shared = near & ~free
    mid = seg_t[shared].mean(axis=1)
    return False, float(np.average(mid, weights=np.maximum(seg_len[shared], 1e-12)))


@dataclass(frozen=True)
class _Line2D:
    """A 2D stroke: line index, t, s0, s1 (with extensions already applied); core0, core1: the part
    of it over the patch's band (without the extensions)."""

    line: int
    t: float
    s0: float
    s1: float
    core0: float = -math.inf
    core1: float = math.inf
    speed_scale: float = 1.0


def surface_arc(tri_st: np.ndarray, normals_etn: np.ndarray, areas: np.ndarray, w: float, bin_mm: float = 5.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Arc length across the strokes on the surface as a function of the plane's t: (t_grid, arc_grid).

    A face whose normal, in the (along, across, plane normal) frame, is normals_etn contributes the stretch
    sqrt(1 + slope^2) with slope = n_across / n_normal (how much surface one mm of t covers); stretches
    are area-averaged in bins of bin_mm along t and integrated. Beyond the patch (and in empty bins) the
    stretch is 1."""
    tc = tri_st[..., 1].mean(axis=1)
    lo, hi = float(tri_st[..., 1].min()) - 3 * w, float(tri_st[..., 1].max()) + 3 * w
    nb = max(1, int(math.ceil((hi - lo) / bin_mm)))
    edges = lo + np.arange(nb + 1) * bin_mm
    nz = np.where(np.abs(normals_etn[:, 2]) > 0.2, np.abs(normals_etn[:, 2]), 0.2)  # cap the stretch at ~5
    stretch = np.sqrt(1.0 + (normals_etn[:, 1] / nz) ** 2)
    b = np.clip(((tc - lo) / bin_mm).astype(int), 0, nb - 1)
    wsum = np.bincount(b, weights=areas, minlength=nb)
    ssum = np.bincount(b, weights=areas * stretch, minlength=nb)
    k = np.where(wsum > 0, ssum / np.where(wsum > 0, wsum, 1.0), 1.0)
    arc = np.concatenate([[0.0], np.cumsum(k * bin_mm)])
    return edges, arc


@dataclass(frozen=True)
class LatticeFit:
    """Stroke lines across a band free at both sides (module docstring, step 3): the fewest lines whose
    1D film (the sum of one pass's lateral profile over the lines) keeps within +-tolerance over the
    whole band, edges included, with the line spacing free (w_min .. 2 a) and the speed setting the level.

    gun: its `stroke_profile`; w_mm, v_mm_s: the periodic raster's spacing and speed (the speed scale of a
    fit is relative to them); tolerance: the ripple allowed."""

    gun: GunModel
    w_mm: float
    v_mm_s: float
    tolerance: float
    w_min_mm: float = 40.0
    sample_mm: float = 2.0

    def fit(self, lo: float, hi: float, inset_lo: float | None = None, inset_hi: float | None = None
            ) -> tuple[np.ndarray, float, float]:
        """(centres (n,), speed scale, film ripple) for the band [lo, hi] (mm along the surface); a side
        with an inset keeps its outermost line at least that far inside (a closed side)."""
        span = max(hi - lo, 0.0)
        x = np.linspace(lo, hi, max(3, int(math.ceil(span / self.sample_mm)) + 1))
        mid = 0.5 * (lo + hi)
        w_hi = 2.0 * self.gun.half_width_mm
        ws = np.arange(self.w_min_mm, w_hi + 0.5, 1.0)
        n_lo = max(1, int(math.ceil(span / w_hi)))  # fewer lines than this leave a gap
        n_max = max(n_lo, int(math.ceil(span / self.w_mm)) + 2)
        best = None
        for n in range(n_lo, n_max + 1):
            wn = np.array([0.0]) if n == 1 else ws
            c = mid + (np.arange(n)[None, :] - (n - 1) / 2.0) * wn[:, None]  # (k, n)
            ok = np.ones(len(wn), dtype=bool)
            if inset_lo is not None:
                ok &= c[:, 0] >= lo + inset_lo - 1e-9
            if inset_hi is not None:
                ok &= c[:, -1] <= hi - inset_hi + 1e-9
            if not ok.any():
                continue
            c = c[ok]
            f = self.gun.stroke_profile(x[None, :, None] - c[:, None, :], 1.0).sum(axis=2)  # (k, m)
            fmax, fmin = f.max(axis=1), f.min(axis=1)
            dev = np.where(fmax > 0, (fmax - fmin) / np.maximum(fmax + fmin, 1e-300), 1.0)
            i = int(np.argmin(dev))
            cand = (float(dev[i]), n, c[i], 0.5 * float(fmax[i] + fmin[i]))
            if best is None or cand[0] < best[0] - 1e-4:
                best = cand
            if cand[0] <= self.tolerance:
                best = cand
                break
        if best is None:  # the insets leave no room: one line at the middle
            p = self.gun.stroke_profile(x - mid, 1.0)
            best = (1.0, 1, np.array([mid]), 0.5 * float(p.max() + p.min()))
        dev, _, centres, level = best
        p = self.gun.stroke_profile(np.linspace(0.0, self.w_mm, 401)[:, None] - self.w_mm * np.arange(-3, 4), 1.0)
        periodic = 0.5 * float(p.sum(axis=1).max() + p.sum(axis=1).min())
        return centres, level / periodic, dev


def raster_lines(tri_st: np.ndarray, seg_st: np.ndarray, free: np.ndarray, w: float, ext_along: float,
                 margin_free: float, arc: tuple[np.ndarray, np.ndarray] | None = None,
                 closed: tuple[float | None, float | None] = (None, None),
                 lattice: LatticeFit | None = None) -> list[_Line2D]:
    """2D strokes in (s, t) coordinates (s along the strokes) for a patch whose projected triangles are
    tri_st (m, 3, 2) and boundary segments seg_st (e, 2, 2) with kinds `free` (module docstring, step 3-4).

    arc: (t_grid, arc_grid) from `surface_arc`; the lines are then spaced w apart along the surface, not
    along the plane (None: the plane). closed: for the low-t and high-t sides, None (open) or the inset
    (mm along the surface) of the outermost stroke from a free edge the gun cannot pass (a concave
    corner, step 3): the raster is anchored there. lattice: where given, a band free at both sides gets
    its lines from `LatticeFit.fit` (spacing and speed fitted to the band) instead of the periodic w."""
    t_all = tri_st[..., 1]
    t_min, t_max = float(t_all.min()), float(t_all.max())
    if arc is None:
        arc = (np.array([t_min - 1e6, t_max + 1e6]), np.array([0.0, t_max - t_min + 2e6]))
    to_arc = lambda t: np.interp(t, arc[0], arc[1])  # noqa: E731
    to_t = lambda a: np.interp(a, arc[1], arc[0])  # noqa: E731
    seg_t = seg_st[..., 1]
    seg_len = np.linalg.norm(seg_st[:, 1] - seg_st[:, 0], axis=1)
    free_lo, t_lo = _side(seg_t, seg_len, free, t_min, -1, w)
    free_hi, t_hi = _side(seg_t, seg_len, free, t_max, 1, w)
    lo = to_arc(t_lo) - margin_free if free_lo else to_arc(t_lo) + w / 2
    hi = to_arc(t_hi) + margin_free if free_hi else to_arc(t_hi) - w / 2
    anchor_lo, anchor_hi = not free_lo, not free_hi
    if free_lo and closed[0] is not None:
        lo, anchor_lo = to_arc(t_lo) + closed[0], True
    if free_hi and closed[1] is not None:
        hi, anchor_hi = to_arc(t_hi) - closed[1], True
    span = hi - lo
    n = 1 + max(0, int(math.ceil(span / w - EDGE_SLACK)))  # the lattice may fall short by EDGE_SLACK w
    scale = 1.0
    if lattice is not None and free_lo and free_hi:
        a_s, scale, _ = lattice.fit(to_arc(t_lo), to_arc(t_hi), closed[0], closed[1])
    elif anchor_hi and not anchor_lo:  # anchor the outermost stroke half a spacing inside a shared border
        a_s = hi - (n - 1 - np.arange(n)) * w
    elif anchor_lo and not anchor_hi:
        a_s = lo + np.arange(n) * w
    else:
        ac = 0.5 * (lo + hi) if span > 0 else to_arc(0.5 * (t_min + t_max))
        a_s = ac + (np.arange(n) - (n - 1) / 2.0) * w
    ts = to_t(a_s)
    eps = 1e-6 * max(1.0, t_max - t_min)
    lines = []
    bridge = 2.0 * max(ext_along, 1.0)
    band = []
    for tj in ts:
        b_lo, b_hi = tj - w / 2, tj + w / 2
        if b_hi < t_min:  # a line beyond the patch (margin at a free edge) serves the edge strip
            b_lo, b_hi = t_min, t_min + w / 2
        elif b_lo > t_max:
            b_lo, b_hi = t_max - w / 2, t_max
        band.append(np.clip(np.linspace(b_lo, b_hi, BAND_SAMPLES), t_min + eps, t_max - eps))
    # per line, its band samples and the line itself, crossed with the triangles near them at once
    k = BAND_SAMPLES + 1
    crossings = _line_intervals(tri_st, np.concatenate([np.append(b, tj) for b, tj in zip(band, ts)]), chunk=k)
    for j, tj in enumerate(ts):
        ivs = [iv for iv in crossings[j * k:j * k + BAND_SAMPLES] if len(iv)]
        if not ivs:
            continue
        merged = _merge(np.vstack(ivs), bridge)
        tq = float(np.clip(tj, t_min, t_max))
        ends = np.column_stack([merged.ravel(), np.full(merged.size, tq)])
        kinds = _nearest_free(ends, seg_st, free).reshape(-1, 2)
        centre = None
        if not kinds.all() and t_min < tj < t_max:
            centre = crossings[j * k + BAND_SAMPLES]
        for (c0, c1), (f0, f1) in zip(merged, kinds):
            if centre is not None and len(centre) and not (f0 and f1):
                # a shared end stops where the line itself meets the border, not at the band's farthest
                # extent (which overshoots into the neighbour along a slanted border)
                inner = centre[(centre[:, 1] >= c0) & (centre[:, 0] <= c1)]
                if len(inner):
                    c0 = c0 if f0 else max(c0, float(inner[:, 0].min()))
                    c1 = c1 if f1 else min(c1, float(inner[:, 1].max()))
            s0 = c0 - (ext_along if f0 else 0.0)
            s1 = c1 + (ext_along if f1 else 0.0)
            if s1 - s0 >= MIN_STROKE_MM:
                lines.append(_Line2D(j, float(tj), float(s0), float(s1), float(c0), float(c1), scale))
    return lines


# ------------------------------------------------------------------------------- mapping to surface


def _map_lines(lines: list[_Line2D], plane: PlaneFrame, theta: float, geom: _PatchGeometry, gun: GunModel,
               speed: float, step: float, patch_index: int, w_mm: float) -> list[Stroke]:
    """Sample the 2D strokes, cast them onto the patch and build the gun poses (module docstring, step 5)."""
    d2 = np.array([math.cos(theta), math.sin(theta)])
    e2 = np.array([-math.sin(theta), math.cos(theta)])
    d3 = d2[0] * plane.u + d2[1] * plane.v
    counts, st, core = [], [], []
    for ln in lines:
        k = max(2, int(math.ceil((ln.s1 - ln.s0) / step)) + 1)
        s = np.linspace(ln.s0, ln.s1, k)
        st.append(s[:, None] * d2 + ln.t * e2)
        core.append((s >= ln.core0 - 1e-9) & (s <= ln.core1 + 1e-9))
        counts.append(k)
    st = np.vstack(st)
    core = np.concatenate(core)
    verts = np.asarray(geom.sub.vertices)
    hv = plane.height(verts)
    top = float(hv.max()) + 10.0
    origins = plane.to3d(st, np.full(len(st), top))
    dirs = np.broadcast_to(-plane.normal, origins.shape)
    hit, ray_idx, tri_idx = first_hits(geom.sub, origins, dirs)
    surf = np.empty((len(st), 3))
    normal = np.empty((len(st), 3))
    got = np.zeros(len(st), dtype=bool)
    if len(ray_idx):
        got[ray_idx] = True
        surf[ray_idx] = hit
        tris = np.asarray(geom.sub.vertices)[geom.sub.faces[tri_idx]]
        bary = trimesh.triangles.points_to_barycentric(tris, hit)
        nv = np.einsum("ij,ijk->ik", bary, geom.vertex_normals[geom.sub.faces[tri_idx]])
        normal[ray_idx] = nv
    miss = np.flatnonzero(~got)
    if len(miss):
        tree = cKDTree(plane.to2d(verts))
        _, vi = tree.query(st[miss])
        surf[miss] = plane.to3d(st[miss], hv[vi])
        normal[miss] = geom.vertex_normals[vi]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    z0 = -normal
    y = d3[None, :] - np.einsum("ij,j->i", z0, d3)[:, None] * z0
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x0 = np.cross(y, z0)

    def poses(idx: np.ndarray, tilt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nozzle positions, frames and clear flags of samples idx with the spray axis tilted by `tilt`
        about the travel axis (the aim point stays)."""
        c, s_ = math.cos(tilt), math.sin(tilt)
        z = c * z0[idx] + s_ * x0[idx]
        x = np.cross(y[idx], z)
        pos = surf[idx] - gun.standoff_mm * z
        ok = ~_blocked(geom.whole, pos, z, gun.standoff_mm, got[idx]) & _clear(geom, pos, z)
        return pos, np.stack([x, y[idx], z], axis=2), ok

    strokes = []
    start = 0
    for ln, k in zip(lines, counts):
        sl = np.arange(start, start + k)
        start += k
        need = min(0.5 * w_mm, 0.5 * (min(ln.core1, ln.s1) - max(ln.core0, ln.s0)))
        # the gun tilts about the travel axis (least tilt first) where the head would otherwise come too
        # close to the part (a concave corner) over most of the line's band; only a line on the patch tilts
        best = None
        band = float(core[sl].sum())
        for tilt in (TILTS_RAD if got[sl].any() else TILTS_RAD[:1]):  # a line beyond the patch: no tilt
            pos, rot, ok = poses(sl, tilt)
            kept = float(core[sl][ok].sum())
            if best is None or kept > best[0] + 0.5:
                best = (kept, pos, rot, ok)
            if kept >= (TILT_TRIGGER if tilt == 0.0 else TILT_ENOUGH) * band:
                break
        _, pos, rot, ok = best
        # split at blocked samples; keep the runs that pass over the patch's band for at least half a
        # spacing (or half the band's length), not runs that are only extension
        run_id = np.cumsum(np.concatenate([[1], np.diff(ok.astype(int)) != 0]))
        for r in np.unique(run_id[ok]):
            loc = np.flatnonzero((run_id == r) & ok)
            if len(loc) >= 2 and core[sl[loc]].sum() * step >= need:
                a, b = loc[0], loc[-1] + 1
                strokes.append(Stroke(pos[a:b], rot[a:b], surf[sl[a]:sl[a] + (b - a)], float(speed * ln.speed_scale),
                                      patch_index, ln.line))
    return strokes


def _line_blocked(lines: list[_Line2D], strokes: list[Stroke], line: int) -> bool:
    """Whether raster line `line` lost most of its length to blocked nozzle samples (under half kept)."""
    total = sum(ln.s1 - ln.s0 for ln in lines if ln.line == line)
    kept = sum(s.length_mm for s in strokes if s.line == line)
    return total > 0 and kept < CLOSED_KEPT_FRACTION * total


def _closed_side_raster(tri_st, seg_st, geom: _PatchGeometry, w: float, ext_along: float, margin: float, arc,
                        plane: PlaneFrame, theta: float, gun: GunModel, speed: float, step: float,
                        patch_index: int, lattice: LatticeFit | None = None) -> tuple[list[_Line2D], list[Stroke]]:
    """Raster lines and their strokes (module docstring, step 3), re-anchored at a free side the gun cannot
    pass: when the outermost line at a free side is mostly blocked (a concave corner: the nozzle would be
    inside the neighbouring geometry), the lattice is anchored at that side with its outermost line
    w - a_eff inside the edge (the free-edge rule without the margin beyond it), moved further in by
    steps of CLOSED_STEP w up to w / 2 until that line is clear."""
    lines = raster_lines(tri_st, seg_st, geom.free, w, ext_along, margin, arc, lattice=lattice)
    if not lines:
        return lines, []
    strokes = _map_lines(lines, plane, theta, geom, gun, speed, step, patch_index, w)
    first, last = min(ln.line for ln in lines), max(ln.line for ln in lines)
    closed_lo, closed_hi = _line_blocked(lines, strokes, first), _line_blocked(lines, strokes, last)
    if not (closed_lo or closed_hi) or (first == last):
        return lines, strokes
    inset0 = max(0.0, -margin)
    for k in range(int(math.floor((w / 2 - inset0) / (CLOSED_STEP * w))) + 1):
        inset = inset0 + k * CLOSED_STEP * w
        closed = (inset if closed_lo else None, inset if closed_hi else None)
        cand = raster_lines(tri_st, seg_st, geom.free, w, ext_along, margin, arc, closed, lattice)
        if not cand:
            continue
        got = _map_lines(cand, plane, theta, geom, gun, speed, step, patch_index, w)
        a, b = min(ln.line for ln in cand), max(ln.line for ln in cand)
        if not ((closed_lo and _line_blocked(cand, got, a)) or (closed_hi and _line_blocked(cand, got, b))):
            return cand, got
    return lines, strokes


def _clear(geom: _PatchGeometry, nozzle: np.ndarray, spray: np.ndarray) -> np.ndarray:
    """(n,) bool: the gun head (the HEAD_LENGTH_MM behind the nozzle along -spray) keeps HEAD_CLEARANCE_MM
    from the part's surface, and the nozzle is at or above min_nozzle_z_mm."""
    ok = nozzle[:, 2] >= geom.min_nozzle_z_mm
    if geom.surface_tree is None:
        return ok
    for k in (0.25 * HEAD_LENGTH_MM, 0.75 * HEAD_LENGTH_MM):  # a ball of HEAD_CLEARANCE_MM + L/4 round each
        d, _ = geom.surface_tree.query(nozzle[ok] - k * spray[ok],
                                       distance_upper_bound=HEAD_CLEARANCE_MM + 0.25 * HEAD_LENGTH_MM)
        sub = np.flatnonzero(ok)
        ok[sub[np.isfinite(d)]] = False
    return ok


def _blocked(mesh: trimesh.Trimesh, nozzle: np.ndarray, spray: np.ndarray, standoff: float,
             on_surface: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: nozzle positions inside the part (the first face behind the nozzle is met from inside)
    or with part geometry in front of the nozzle at less than NOZZLE_CLEARANCE x standoff; where
    on_surface (n,) is true (the sample aims at a point on the patch) the spray must reach that point:
    nothing in front of the nozzle closer than standoff - AIM_SLACK_MM."""
    n = len(nozzle)
    bad = np.zeros(n, dtype=bool)
    back = -spray
    hit, ri, ti = first_hits(mesh, nozzle, back)
    if len(ri):
        inside = np.einsum("ij,ij->i", back[ri], np.asarray(mesh.face_normals)[ti]) > 0
        bad[ri[inside]] = True
    hit, ri, ti = first_hits(mesh, nozzle, spray)
    if len(ri):
        d = np.linalg.norm(hit - nozzle[ri], axis=1)
        limit = np.full(len(ri), NOZZLE_CLEARANCE * standoff)
        if on_surface is not None:
            limit = np.where(on_surface[ri], standoff - AIM_SLACK_MM, limit)
        bad[ri[d < limit]] = True
    return bad


# --------------------------------------------------------------------------------------------- film


def film_figures(film_mm: np.ndarray, areas_mm2: np.ndarray, target_mm: float, tolerance: float) -> dict:
    """Area-weighted mean, min, max (relative to target) and the area fraction within +-tolerance."""
    rel = np.asarray(film_mm, dtype=float) / target_mm
    a = np.asarray(areas_mm2, dtype=float)
    return {"mean_rel": float(np.average(rel, weights=a)), "min_rel": float(rel.min()), "max_rel": float(rel.max()),
            "within_tolerance_area_fraction": float(a[np.abs(rel - 1.0) <= tolerance].sum() / a.sum())}


def _resample(stroke: Stroke, step_mm: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Poses every step_mm along a stroke (cell centres): positions (k, 3), rotations (k, 3, 3), cell length."""
    p, r = stroke.positions_mm, stroke.rotations
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    k = max(1, int(math.ceil(arc[-1] / step_mm)))
    ds = arc[-1] / k
    u = (np.arange(k) + 0.5) * ds
    pos = np.stack([np.interp(u, arc, p[:, i]) for i in range(3)], axis=1)
    rot = r[np.clip(np.searchsorted(arc, u) - 1, 0, len(p) - 2)]
    return pos, rot, ds


def stroke_influence(gun: GunModel, strokes: list[Stroke], points_mm: np.ndarray, normals: np.ndarray,
                     mesh=None, step_mm: float = 4.0, occlusion_step_mm: float = 24.0) -> np.ndarray:
    """(m, k) film (mm) that each of k strokes lays at m surface points when flown at 1 mm/s, by the 3D
    deposition law (opl.gun.deposition), with the part's self-occlusion when mesh is given (a ray from the
    point to the nozzle that meets the part first blocks it, tested every occlusion_step_mm of the stroke)."""
    pts = np.asarray(points_mm, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    out = np.zeros((len(pts), len(strokes)))
    for j, s in enumerate(strokes):
        pos, rot, ds = _resample(s, step_mm)
        near = _in_cone(gun, pos, rot, pts, step_mm)
        if len(near) == 0:
            continue
        every = max(1, int(round(occlusion_step_mm / step_mm)))
        film = np.zeros(len(near))
        for a in range(0, len(pos), 64):
            rate = deposition_rate(gun, pos[a:a + 64], rot[a:a + 64], pts[near], nrm[near])  # (c, n)
            if mesh is not None:
                rate *= _visible(mesh, pos[a:a + 64], pts[near], nrm[near], rate > 0, every)
            film += rate.sum(axis=0) * ds
        out[near, j] = film
    return out


def _in_cone(gun: GunModel, pos: np.ndarray, rot: np.ndarray, pts: np.ndarray, step_mm: float) -> np.ndarray:
    """Indices of the points that may lie in the spray cone of some pose of a stroke (a superset: the cone
    of every ~50 mm of the stroke, widened by the motion between those poses and 10 %). The cone has no
    far end: paint that passes a narrow face lands on whatever lies behind it."""
    every = max(1, int(50.0 // step_mm))
    keys = np.arange(0, len(pos), every)
    slope = 1.1 * max(gun.half_width_mm, gun.half_length_mm) / gun.standoff_mm
    pad = every * step_mm
    near = np.zeros(len(pts), dtype=bool)
    for k in keys:
        ray = pts - pos[k]
        h = ray @ rot[k][:, 2]
        lat = np.linalg.norm(ray - h[:, None] * rot[k][:, 2][None, :], axis=1)
        near |= (h > 0) & (lat <= slope * h + pad)
    return np.flatnonzero(near)


def _visible(mesh, apex: np.ndarray, pts: np.ndarray, nrm: np.ndarray, wet: np.ndarray, every: int) -> np.ndarray:
    """(c, n) 1.0 where the segment from each point to each apex is clear of the part, tested at every
    `every`-th apex and held for the apexes around it; 0.0 where blocked."""
    c = len(apex)
    keys = np.arange(0, c, every)
    vis = np.ones(wet.shape)
    for i, key in enumerate(keys):
        rows = slice(key, min(c, key + every))
        cols = np.flatnonzero(wet[rows].any(axis=0))
        if len(cols) == 0:
            continue
        origin = pts[cols] + 0.5 * nrm[cols]
        ray = apex[min(c - 1, key + every // 2)] - origin
        dist = np.linalg.norm(ray, axis=1)
        hit, ri, _ = first_hits(mesh, origin, ray / dist[:, None])
        if len(ri):
            blocked = np.linalg.norm(hit - origin[ri], axis=1) < dist[ri] - 1.0
            vis[rows, cols[ri[blocked]]] = 0.0
    return vis


def fit_speeds(influence: np.ndarray, areas_mm2: np.ndarray, target_mm: float, speeds_mm_s: np.ndarray,
               tolerance: float = 0.05, slowest: float = SLOWEST, fastest: float = FASTEST,
               v_max_mm_s: float = math.inf, drop: bool = False, thorough: bool = True) -> np.ndarray:
    """Stroke speeds (k,) that put as much of the area as they can within target +- tolerance (`_fit`);
    with drop, also strokes left out (speed inf): greedily, the stroke whose dropping (and a quick refit
    of the others) gains most, while that gains more than DROP_GAIN of the area (a strip its
    neighbours' overspray already paints, or a stroke whose own overspray costs more than it paints)."""
    v = _fit(influence, areas_mm2, target_mm, speeds_mm_s, tolerance, slowest, fastest, v_max_mm_s, thorough)
    if not drop:
        return v
    v0 = np.asarray(speeds_mm_s, dtype=float)
    area = np.asarray(areas_mm2, dtype=float)
    rel = influence / target_mm

    def within(vv):
        u = np.where(np.isfinite(vv), 1.0 / vv, 0.0)
        return float(area[np.abs(rel @ u - 1.0) <= tolerance].sum() / area.sum())

    best, best_in = v, within(v)
    while True:
        on = np.flatnonzero(np.isfinite(best))
        cap = np.minimum(fastest * v0, v_max_mm_s)
        trial = list(on)
        if len(on) <= 1:
            return best
        tries = []
        for j in trial:
            keep = on[on != j]
            vv = np.full(len(v0), np.inf)
            vv[keep] = _fit(influence[:, keep], areas_mm2, target_mm, v0[keep], tolerance, slowest, fastest,
                            v_max_mm_s, False)
            tries.append((within(vv), j))
        got, j = max(tries, key=lambda t: t[0])
        if got <= best_in + DROP_GAIN:
            return best
        keep = on[on != j]
        vv = np.full(len(v0), np.inf)
        vv[keep] = _fit(influence[:, keep], areas_mm2, target_mm, v0[keep], tolerance, slowest, fastest, v_max_mm_s,
                        True)
        best, best_in = vv, max(got, within(vv))


def _projected_descent(fun, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int) -> np.ndarray:
    """Minimise fun(x) -> (value, gradient) over the box lo <= x <= hi: projected gradient steps with the
    Barzilai-Borwein step length and backtracking (each step lowers the value). Numpy only: a few dozen
    variables, where a general solver's per-iteration overhead dominates."""
    x = np.clip(x0, lo, hi)
    f, g = fun(x)
    scale = float(np.max(hi - lo)) if np.isfinite(hi - lo).all() else 1.0
    step = 0.1 * scale / max(float(np.linalg.norm(g)), 1e-300)
    for _ in range(iterations):
        while True:
            xn = np.clip(x - step * g, lo, hi)
            fn, gn = fun(xn)
            if fn <= f or step < 1e-12 * scale:
                break
            step *= 0.5
        dx, dg = xn - x, gn - g
        if np.abs(dx).max() <= 1e-9 * scale:
            return xn
        denom = float(dx @ dg)
        step = float(dx @ dx) / denom if denom > 1e-300 else 2.0 * step
        x, f, g = xn, fn, gn
    return x


def _fit(influence: np.ndarray, areas_mm2: np.ndarray, target_mm: float, speeds_mm_s: np.ndarray,
         tolerance: float, slowest: float, fastest: float, v_max_mm_s: float, thorough: bool = True) -> np.ndarray:
    """Stroke speeds (k,) that put as much of the area as they can within target +- tolerance.

    The film is linear in u = 1 / v: film = influence (m, k) @ u (influence at 1 mm/s). Starts: the
    bounded least-squares fit of sum a (film / target - 1)^2, and unless not thorough the raster's speeds
    and the fit with each stroke in turn at its fastest (on every other half-width of the schedule);
    from each, projected gradient descent (`_projected_descent`) on a saturating loss
    sum a (1 - exp(-(max(0, |e| - h) / h)^2)), e = film / target - 1, h a half-width, which counts a point far outside the band no more than one just outside (it is lost either
    way), so a few overlaps at borders do not drag the rest of the film off target. The speeds with the
    largest area fraction within the band win (the raster's speeds if nothing beats them). The loss's
    half-width h starts wide and narrows (FIT_SCHEDULE x tolerance, each run from the last), which steers
    clear of the poor local optima a narrow band alone falls into. Each speed
    stays within [slowest, fastest] x its raster speed and at or under v_max_mm_s."""
    v0 = np.asarray(speeds_mm_s, dtype=float)
    area = np.asarray(areas_mm2, dtype=float)
    area = area / area.sum()
    rel = influence / target_mm
    used = np.abs(rel).sum(axis=0) > 0
    u0 = 1.0 / v0
    if not used.any():
        return v0.copy()
    # points no stroke reaches add a constant to every objective below: leave them out
    reached = np.abs(rel).sum(axis=1) > 0
    rel, area = np.ascontiguousarray(rel[reached]), area[reached]
    rel_t = np.ascontiguousarray(rel.T)
    lo = 1.0 / np.minimum(fastest * v0, v_max_mm_s)
    hi = 1.0 / (slowest * v0)
    lo, hi = np.where(used, lo, u0), np.where(used, hi, u0)
    w = np.sqrt(area)
    ls = u0.copy()
    ls[used] = lsq_linear(rel[:, used] * w[:, None], w, bounds=(lo[used], hi[used]), method="bvls").x
    total = float(area.sum())

    def within(u):
        return float(area[np.abs(rel @ u - 1.0) <= tolerance].sum())

    def loss(u, half):  # the saturating loss and its gradient, with as few array passes as possible
        e = rel @ u
        e -= 1.0
        excess = np.abs(e)
        excess -= half
        np.maximum(excess, 0.0, out=excess)
        excess *= 1.0 / half
        g = np.exp(-(excess * excess))
        g *= area
        f = total - float(g.sum())
        g *= excess
        g *= 2.0 / half
        np.copysign(g, e, out=g)
        return f, rel_t @ g

    best, best_in = u0, within(u0)
    starts = [(ls, FIT_SCHEDULE)] + ([(np.clip(u0, lo, hi), FIT_SCHEDULE)] if thorough else [])
    for j in np.flatnonzero(used) if thorough else ():  # each stroke nearly off: another basin to start from
        off = ls.copy()
        off[j] = lo[j]
        starts.append((off, FIT_SCHEDULE[1::2]))
    for start, schedule in starts:
        u = start
        if within(u) > best_in + 1e-12:
            best, best_in = u, within(u)
        for factor in schedule:  # wide band first, then narrower: fewer poor local optima
            u = _projected_descent(lambda x: loss(x, factor * tolerance), u, lo, hi, FIT_MAX_ITER)
            got = within(u)
            if got > best_in + 1e-12:
                best, best_in = u, got
    return 1.0 / best


# ------------------------------------------------------------------------------------------ corners


def concave_edges(part: Part, patch: Patch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The patch's boundary edges that end at a wall: concave corners (module docstring, step 8).

    For every boundary edge of the patch (an edge of one of its faces that no other of its faces shares)
    a ray starts CORNER_LIFT_MM off the face and as far inside the edge and runs outward across the edge
    in the face's plane; the edge is concave when the ray meets, within CORNER_GAP_MM, a face of the part turned back
    toward the patch (normal . outward < -0.5). Returns midpoints (k, 3), the patch face normals (k, 3)
    and the wall normals (k, 3) there."""
    mesh = part.mesh
    faces = np.asarray(mesh.faces)[patch.faces]
    verts = np.asarray(mesh.vertices)
    e = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1).reshape(-1, 2)  # (3f, 2)
    opp = faces[:, [2, 0, 1]].reshape(-1)
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    edge = cnt[inv.ravel()] == 1
    if not edge.any():
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    fi = np.repeat(np.arange(len(faces)), 3)[edge]
    a, b, c = verts[e[edge, 0]], verts[e[edge, 1]], verts[opp[edge]]
    n = part.face_normals[patch.faces][fi]
    mid = 0.5 * (a + b)
    t = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    out = mid - c
    out -= np.einsum("ij,ij->i", out, t)[:, None] * t
    out -= np.einsum("ij,ij->i", out, n)[:, None] * n
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    origin = mid + CORNER_LIFT_MM * (n - out)  # from just inside the edge: a wall may stand on it
    hit, ri, ti = first_hits(mesh, origin, out)
    keep = np.zeros(len(mid), dtype=bool)
    wall = np.zeros((len(mid), 3))
    if len(ri):
        wn = np.asarray(mesh.face_normals)[ti]
        near = np.linalg.norm(hit - origin[ri], axis=1) <= CORNER_GAP_MM + CORNER_LIFT_MM
        ok = near & (np.einsum("ij,ij->i", wn, out[ri]) < -0.5)
        keep[ri[ok]] = True
        wall[ri[ok]] = wn[ok]
    return mid[keep], n[keep], wall[keep]


def corner_stroke(part: Part, patch: Patch, gun: GunModel, speed_mm_s: float, step_mm: float, line: int,
                  tree: cKDTree | None = None, min_z_mm: float = -math.inf) -> Stroke | None:
    """One stroke along the patch's concave corner with the gun on the corner's bisector (module
    docstring, step 8), or None where the patch has no corner at least 2 b long.

    The corner's edges are ordered along their principal axis; the aim points follow them every step_mm
    (nearest corner edge midpoint, smoothed over the footprint's half-length) and run on past both ends
    by b; the spray axis is minus the bisector of the face and wall normals there, the nozzle at the
    standoff along it. Samples where the nozzle or head would not be clear are cut; None if nothing of
    at least 2 b is left."""
    mid, n, wall = concave_edges(part, patch)
    b = gun.half_length_mm
    if len(mid) < 2:
        return None
    c0 = mid.mean(axis=0)
    _, _, vt = np.linalg.svd(mid - c0, full_matrices=False)
    d = vt[0]
    u = (mid - c0) @ d
    if u.max() - u.min() < 2.0 * b:
        return None
    order = np.argsort(u)
    u, mid, n, wall = u[order], mid[order], n[order], wall[order]
    us = np.arange(u.min() - b, u.max() + b + 1e-9, step_mm)
    w = np.exp(-0.5 * ((us[:, None] - u[None, :]) / b) ** 2)
    w /= w.sum(axis=1, keepdims=True)
    lateral = mid - c0 - u[:, None] * d[None, :]
    surf = c0 + us[:, None] * d[None, :] + w @ lateral  # beyond the ends: the line carries on straight
    bis = w @ (n + wall)
    bis /= np.linalg.norm(bis, axis=1, keepdims=True)
    z = -bis
    y = d[None, :] - np.einsum("ij,j->i", z, d)[:, None] * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    rot = np.stack([x, y, z], axis=2)
    pos = surf - gun.standoff_mm * z
    stroke = Stroke(pos, rot, surf, float(speed_mm_s), patch.index, line, "corner")
    if tree is None:
        return stroke
    geom = _PatchGeometry(None, part.mesh, None, None, None, tree, min_z_mm)
    ok = ~_blocked(part.mesh, pos, z, gun.standoff_mm) & _clear(geom, pos, z)
    run = np.cumsum(np.concatenate([[1], np.diff(ok.astype(int)) != 0]))
    best = None
    for r_ in np.unique(run[ok]):
        idx = np.flatnonzero(run == r_)
        if best is None or len(idx) > len(best):
            best = idx
    if best is None or len(best) * step_mm < 2.0 * b:
        return None
    a0, a1 = best[0], best[-1] + 1
    return Stroke(pos[a0:a1], rot[a0:a1], surf[a0:a1], float(speed_mm_s), patch.index, line, "corner")


# ----------------------------------------------------------------------------------------- patterns


def _lifted(a: np.ndarray, b: np.ndarray, up: np.ndarray, lift: float) -> np.ndarray:
    return np.vstack([a, 0.5 * (a + b) + lift * up, b])


def order_strokes(strokes: list[Stroke], pattern: str, plane_normal: np.ndarray, lift_mm: float
                  ) -> tuple[list[Stroke], list[np.ndarray]]:
    """Spray order and orientation of the strokes (given along +d, sorted by line then s) for a pattern,
    and the gun-off connections between consecutive strokes."""
    by_line: dict[int, list[Stroke]] = {}
    for s in strokes:
        by_line.setdefault(s.line, []).append(s)
    ordered = []
    for i, line in enumerate(sorted(by_line)):
        pieces = by_line[line]
        if pattern == "zigzag" and i % 2 == 1:
            pieces = [p.reversed() for p in pieces[::-1]]
        ordered.extend(pieces)
    return ordered, connections(ordered, pattern, plane_normal, lift_mm)


def connections(ordered: list[Stroke], pattern: str, plane_normal: np.ndarray, lift_mm: float) -> list[np.ndarray]:
    """The gun-off moves between consecutive strokes in spray order: straight in the gun plane, or over
    a lifted midpoint between lines of a one-way raster."""
    conns = []
    for a, b in zip(ordered[:-1], ordered[1:]):
        if pattern == "one-way" and a.line != b.line:
            conns.append(_lifted(a.end_mm, b.start_mm, plane_normal, lift_mm))
        else:
            conns.append(np.vstack([a.end_mm, b.start_mm]))
    return conns


def tilted(stroke: Stroke, tilt_rad: float, standoff_mm: float) -> Stroke:
    """The stroke with its spray axis tilted by tilt_rad about the travel axis, aimed at the same surface
    points (the nozzle moves round them at the standoff)."""
    r = stroke.rotations
    c, s_ = math.cos(tilt_rad), math.sin(tilt_rad)
    z = c * r[:, :, 2] + s_ * r[:, :, 0]
    x = np.cross(r[:, :, 1], z)
    rot = np.stack([x, r[:, :, 1], z], axis=2)
    return replace(stroke, positions_mm=stroke.surface_mm - standoff_mm * z, rotations=rot)


def pitched(stroke: Stroke, pitch_rad: float, standoff_mm: float) -> Stroke:
    """The stroke with its spray axis pitched by pitch_rad about the footprint's long axis (x: the spray
    leans along the travel direction y), aimed at the same surface points: lifts or lowers the nozzle and
    the gun behind it on a stroke along a wall (a leg's face near the robot's base or the floor)."""
    r = stroke.rotations
    c, s_ = math.cos(pitch_rad), math.sin(pitch_rad)
    z = c * r[:, :, 2] + s_ * r[:, :, 1]
    y = np.cross(z, r[:, :, 0])
    rot = np.stack([r[:, :, 0], y, z], axis=2)
    return replace(stroke, positions_mm=stroke.surface_mm - standoff_mm * z, rotations=rot)


def stroke_clear(part: Part, tree: cKDTree, stroke: Stroke, standoff_mm: float, min_z_mm: float = -math.inf) -> bool:
    """Whether every sample of the stroke keeps the nozzle and gun head clear of the part (`_blocked`,
    `_clear`, with the aim points taken as on the surface)."""
    z = stroke.rotations[:, :, 2]
    geom = _PatchGeometry(None, part.mesh, None, None, None, tree, min_z_mm)
    on = np.ones(len(z), dtype=bool)
    return bool((~_blocked(part.mesh, stroke.positions_mm, z, standoff_mm, on)
                 & _clear(geom, stroke.positions_mm, z)).all())


# -------------------------------------------------------------------------------------------- public


def directions(tri_st: np.ndarray, areas: np.ndarray, step_rad: float) -> list[float]:
    """Stroke angles in [0, pi): a sweep at step_rad, then the projected patch's principal axes unless
    the sweep already has an angle within 1 degree of them."""
    c = tri_st.mean(axis=1)
    mu = np.average(c, axis=0, weights=areas)
    cov = np.cov((c - mu).T, aweights=areas) if len(c) > 1 else np.eye(2)
    evals, evecs = np.linalg.eigh(np.atleast_2d(cov))
    major = float(math.atan2(evecs[1, -1], evecs[0, -1]) % math.pi)
    if math.pi - major < 1e-9:
        major = 0.0
    cand = list(np.arange(0.0, math.pi - 1e-9, step_rad)) + [major, (major + math.pi / 2) % math.pi]
    out = []
    for a in cand:
        if all(min(abs(a - b), math.pi - abs(a - b)) > math.radians(1.0) for b in out):
            out.append(float(a))
    return out


def coverage(strokes: list[Stroke], centers_mm: np.ndarray, areas_mm2: np.ndarray, radius_mm: float) -> float:
    """Area fraction of the faces (centres (m, 3)) within radius_mm of a stroke's aimed surface points."""
    pts = np.vstack([s.surface_mm for s in strokes])
    d, _ = cKDTree(pts).query(centers_mm, distance_upper_bound=radius_mm)
    return float(areas_mm2[np.isfinite(d)].sum() / areas_mm2.sum())


def effective_half_width_mm(gun: GunModel, w_mm: float, tolerance: float = 0.05) -> float:
    """The lateral offset beyond which one pass lays less than tolerance / 2 of the raster's film (mm).

    A stroke missing beyond the edge then costs the edge at most half the film tolerance. For the
    paper's gun (a = 122 mm, w = 140 mm, tolerance 0.05) this is about 0.92 a."""
    if not (0 < tolerance < 1):
        tolerance = 0.05
    x = np.linspace(0.0, gun.half_width_mm, 2001)
    t = gun.stroke_profile(x, 1.0)
    film = 2.0 * np.trapezoid(t, x) / w_mm  # mean film of the periodic raster (v = 1)
    ok = np.flatnonzero(t >= 0.5 * tolerance * film)
    return float(x[ok[-1]]) if len(ok) else float(gun.half_width_mm)


def plan_patch(part: Part, patch: Patch, labels: np.ndarray, gun: GunModel, spacing: SpacingResult,
               options: RasterOptions = RasterOptions(), tree: cKDTree | None = None) -> PatchRaster:
    """All candidate rasters of a patch, scored, with the chosen one (module docstring).

    labels: (n_faces,) patch index of every part face, -1 for faces not painted (to tell shared borders
    from free edges). spacing: w_mm and v_mm_s of the raster. tree: `surface_tree(part)[0]`, built here when
    not given (a planner of several patches builds it once).
    """
    geom = patch_geometry(part, patch, labels, options, gun, tree)
    w, v = spacing.w_mm, spacing.v_mm_s
    ext_along = gun.half_length_mm if options.edge_overspray_along_mm is None else options.edge_overspray_along_mm
    if options.edge_overspray_across_mm is None:
        tol = spacing.tolerance if options.film_tolerance is None else options.film_tolerance
        margin = effective_half_width_mm(gun, w, tol) - w
    else:
        margin = options.edge_overspray_across_mm
    lattice = None
    if options.fit_lattice:
        lattice = LatticeFit(gun, w, v, spacing.tolerance if math.isfinite(spacing.tolerance) else spacing.max_rel_dev)
    tri3 = np.asarray(part.mesh.vertices)[np.asarray(part.mesh.faces)[patch.faces]]
    areas = part.face_areas_mm2[patch.faces]
    face_n = part.face_normals[patch.faces]
    centers = part.face_centers_mm[patch.faces]
    cands: list[Candidate] = []
    axes: list[np.ndarray] = []  # each candidate's stroke direction in the world
    keys: list[tuple] = []  # candidates with the same key have the same strokes (they differ in pattern)
    blocked_everywhere = False
    for plane in plane_frames(patch, part, options.projection):
        tri2 = plane.to2d(tri3)
        seg2 = plane.to2d(geom.boundary)
        for theta in directions(tri2, areas, options.direction_step_rad):
            rot = np.array([[math.cos(theta), math.sin(theta)], [-math.sin(theta), math.cos(theta)]])
            tri_st = tri2 @ rot.T
            d3 = math.cos(theta) * plane.u + math.sin(theta) * plane.v
            e3 = -math.sin(theta) * plane.u + math.cos(theta) * plane.v
            etn = face_n @ np.column_stack([d3, e3, plane.normal])
            arc = surface_arc(tri_st, etn, areas, w) if options.surface_spacing else None
            done: list[np.ndarray] = []
            for lat_kind, lat in (("periodic", None), ("fitted", lattice)):
                if lat_kind == "fitted" and lattice is None:
                    continue
                lines, strokes = _closed_side_raster(tri_st, seg2 @ rot.T, geom, w, ext_along, margin, arc,
                                                     plane, theta, gun, v, options.step_mm, patch.index, lat)
                if not lines:
                    continue
                ts = np.array(sorted({ln.t for ln in lines}))
                if any(len(d) == len(ts) and np.allclose(d, ts, atol=0.5) for d in done):
                    continue  # the fitted lattice is the periodic one (a shared side)
                done.append(ts)
                if not strokes:
                    blocked_everywhere = True
                    continue
                cover = coverage(strokes, centers, areas, COVER_RADIUS * w)
                for pattern in options.patterns:
                    ordered, conns = order_strokes(strokes, pattern, plane.normal, options.lift_mm)
                    legs = []
                    for i, s in enumerate(ordered):
                        legs.append(s.positions_mm)
                        if i < len(conns):
                            legs.append(conns[i])
                    figs = plan_figures(legs, [s.direction for s in ordered])
                    conn_len = [float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) for c in conns]
                    t = cycle_time_s([s.length_mm for s in ordered], v, conn_len, options.travel_speed_mm_s,
                                     options.accel_mm_s2)
                    cands.append(Candidate(patch.index, plane.kind, theta, pattern, tuple(ordered), tuple(conns),
                                           figs, t, plane, cover, lat_kind))
                    axes.append(d3)
                    keys.append((plane.kind, round(theta, 9), lat_kind))
    if not cands:
        why = ("the nozzle would be inside or right behind the part on every raster line" if blocked_everywhere
               else "no raster line crosses it")
        raise PlanningError(f"patch {patch.index} ({len(patch.faces)} faces, {patch.area_mm2:.0f} mm^2): {why}")
    scores = g_scores([c.figures for c in cands], options.score_weights)
    preferred = None
    if options.preferred_axis is not None:
        axis = np.asarray(options.preferred_axis, dtype=float)
        cos = np.abs(np.array(axes) @ (axis / np.linalg.norm(axis)))
        preferred = cos >= math.cos(PREFERRED_AXIS_RAD)
    film: dict[tuple, float] = {}

    def quality(idx: np.ndarray) -> np.ndarray:
        for i in idx:
            if keys[i] not in film:
                film[keys[i]] = film_quality(part, patch, cands[i].strokes, gun, spacing.target_mm, film_tol)
        return np.array([film[keys[i]] for i in idx])

    film_tol = QUALITY_MARGIN * (spacing.tolerance if options.film_tolerance is None else options.film_tolerance)
    chosen = select(scores.g, np.array([c.time_s for c in cands]), options.time_slack,
                    np.array([c.coverage for c in cands]), preferred=preferred,
                    quality=quality if options.film_select else None)
    cands = [replace(c, film_within=film.get(k, math.nan)) for c, k in zip(cands, keys)]
    return PatchRaster(patch, tuple(cands), scores, chosen)


def film_quality(part: Part, patch: Patch, strokes, gun: GunModel, target_mm: float, tolerance: float) -> float:
    """The predicted area fraction of the patch's faces within target +- tolerance after the strokes are
    flown at fitted speeds (`stroke_influence` with the part's occlusion on a coarser step, `fit_speeds`;
    every k-th face of a patch of more than QUALITY_MAX_FACES)."""
    faces = patch.faces[:: max(1, int(math.ceil(len(patch.faces) / QUALITY_MAX_FACES)))]
    infl = stroke_influence(gun, list(strokes), part.face_centers_mm[faces], part.face_normals[faces], part.mesh,
                            step_mm=QUALITY_STEP_MM, occlusion_step_mm=4 * QUALITY_STEP_MM)
    v0 = np.array([s.speed_mm_s for s in strokes])
    area = part.face_areas_mm2[faces]
    v = fit_speeds(infl, area, target_mm, v0, tolerance)
    return film_figures(infl @ (1.0 / v), area, target_mm, tolerance)["within_tolerance_area_fraction"]
