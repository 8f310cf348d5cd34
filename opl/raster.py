"""Strokes within a patch: candidate rasters, mapped onto the surface, scored, the best one picked.

For one patch (opl.segmentation.Patch):

1. Plane. The patch is projected onto its best-fit plane (normal = the patch's L2,1 normal, origin =
   its centroid) or, as the paper does, onto the coordinate plane (XOY, XOZ, YOZ) with the largest
   projected area (`projection` = "best-fit", "coordinate" or "both").
2. Directions. Strokes run along direction d in that plane, tried at the principal axes of the projected
   patch and at a sweep of angles over [0, pi) (`direction_step_rad`).
3. Raster lines. Strokes are parallel lines at the spacing w of `opl.spacing` (the footprint's long axis
   across them), speed v, w measured along the surface across the strokes (`surface_spacing`; the
   plane's t is mapped through the surface's arc length). Across the strokes the raster covers the
   patch's extent plus a margin at each side, with exactly w between lines (so the film law of
   opl.spacing holds); it is anchored on a shared side when only one side is shared, else centred
   (the lattice may fall short of the band by EDGE_SLACK w before a line is added):
     - free side (the part's edge, a face that is not painted, or a border sharper than
       `sharp_edge_rad`): margin = `edge_overspray_across_mm`, by default a_eff - w, where a_eff
       (`effective_half_width_mm`) is the lateral offset beyond which one pass lays less than half the
       film tolerance (about 0.92 a for the paper's gun): the outermost stroke lies at most w - a_eff
       inside the edge (or at least a_eff - w outside it when a_eff > w), so no stroke that would add
       more than that to the edge is missing and the edge keeps the raster's film;
     - shared side (a smooth border with another patch): margin = -w/2, the outermost stroke runs half a
       spacing inside the border, so the two patches' rasters continue each other's spacing across it.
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
6. Patterns. "zigzag" reverses every other line (short turns); "one-way" sprays every line the same
   way and flies back with the gun off over a lifted midpoint.
7. Scores (opl.path_score). For every candidate (direction x pattern x projection): the paper's dc, ps,
   lm, its G across the patch's candidates, an estimated cycle time and the coverage (area fraction of
   the patch within 0.6 w of a stroke). Stroke samples where the nozzle would be inside the part or have
   part geometry closer than 0.8 x standoff in front of it are cut out (the stroke is split there and
   pieces that are only extension are dropped), which is where coverage can fall short. The chosen
   candidate: best coverage (within 1 %), then within `time_slack` of the fastest, then the largest G.

Everything here is in the world frame, mm, s, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from .errors import PlanningError
from .gun import GunModel
from .part import Part
from .path_score import GScores, PlanFigures, cycle_time_s, g_scores, plan_figures, select
from .segmentation import Patch
from .spacing import SpacingResult

BAND_SAMPLES = 5  # lines sampled across each stroke's band of +-w/2
MIN_STROKE_MM = 1.0
#: The raster lattice (n - 1) w may fall short of the band it should span by this fraction of w in total
#: (half at each side) before another stroke is added: a band a few mm wider than the lattice would
#: otherwise cost a whole stroke for a film change far inside the tolerance.
EDGE_SLACK = 0.1
#: Stroke samples whose nozzle has part geometry in front of it closer than this fraction of the standoff
#: (or is inside the part) are trimmed from the stroke's ends.
NOZZLE_CLEARANCE = 0.8
#: A face counts as covered when a stroke's aimed surface point is within this many spacings of it (the
#: raster leaves no point farther than w/2 from a stroke, plus slack for the sampling step).
COVER_RADIUS = 0.6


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
    the raster line it lies on (0 = the first line across)."""

    positions_mm: np.ndarray
    rotations: np.ndarray
    surface_mm: np.ndarray
    speed_mm_s: float
    patch: int
    line: int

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
                      self.patch, self.line)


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


def patch_geometry(part: Part, patch: Patch, labels: np.ndarray, options: RasterOptions, gun: GunModel) -> _PatchGeometry:
    faces = np.asarray(part.mesh.faces)[patch.faces]
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    sub = trimesh.Trimesh(np.asarray(part.mesh.vertices)[used], inv.reshape(-1, 3), process=False)
    radius = options.normal_smoothing_mm or gun.half_width_mm
    vn = _smoothed_vertex_normals(sub, radius, patch.normal)
    seg, free = _boundary(part, patch, labels, options.sharp_edge_rad)
    return _PatchGeometry(sub, part.mesh, vn, seg, free)


def plane_frames(patch: Patch, part: Part, projection: str) -> list[PlaneFrame]:
    """The projection planes asked for: "best-fit", "coordinate" or "both"."""
    frames = []
    kinds = ("best-fit", "coordinate") if projection == "both" else (projection,)
    for kind in kinds:
        if kind == "best-fit":
            n = patch.normal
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


def _line_intervals(tri_st: np.ndarray, t0: np.ndarray) -> list[np.ndarray]:
    """For each line t = t0[j], the merged s-intervals (k, 2) where it crosses the triangles (m, 3, 2)."""
    s, t = tri_st[..., 0], tri_st[..., 1]  # (m, 3)
    out = []
    s1, t1 = np.roll(s, -1, axis=1), np.roll(t, -1, axis=1)
    for tj in np.atleast_1d(t0):
        cross = ((t - tj) * (t1 - tj) <= 0) & (t != t1)
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = s + (tj - t) * (s1 - s) / (t1 - t)
        lo = np.where(cross, sx, np.inf).min(axis=1)
        hi = np.where(cross, sx, -np.inf).max(axis=1)
        ok = np.isfinite(lo) & np.isfinite(hi)
        out.append(_merge(np.column_stack([lo[ok], hi[ok]]), 1e-6))
    return out


def _merge(iv: np.ndarray, gap: float) -> np.ndarray:
    """Merge intervals (k, 2) whose gaps are <= gap."""
    if len(iv) == 0:
        return iv.reshape(0, 2)
    iv = iv[np.argsort(iv[:, 0], kind="stable")]
    reach = np.maximum.accumulate(iv[:, 1])
    start = np.concatenate([[True], iv[1:, 0] > reach[:-1] + gap])
    grp = np.cumsum(start) - 1
    lo = iv[start, 0]
    hi = np.array([reach[grp == g].max() for g in range(grp[-1] + 1)])
    return np.column_stack([lo, hi])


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


def raster_lines(tri_st: np.ndarray, seg_st: np.ndarray, free: np.ndarray, w: float, ext_along: float,
                 margin_free: float, arc: tuple[np.ndarray, np.ndarray] | None = None) -> list[_Line2D]:
    """2D strokes in (s, t) coordinates (s along the strokes) for a patch whose projected triangles are
    tri_st (m, 3, 2) and boundary segments seg_st (e, 2, 2) with kinds `free` (module docstring, step 3-4).

    arc: (t_grid, arc_grid) from `surface_arc`; the lines are then spaced w apart along the surface, not
    along the plane (None: the plane)."""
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
    span = hi - lo
    n = 1 + max(0, int(math.ceil(span / w - EDGE_SLACK)))  # the lattice may fall short by EDGE_SLACK w
    if free_lo and not free_hi:  # anchor the outermost stroke half a spacing inside a shared border
        a_s = hi - (n - 1 - np.arange(n)) * w
    elif free_hi and not free_lo:
        a_s = lo + np.arange(n) * w
    else:
        ac = 0.5 * (lo + hi) if span > 0 else to_arc(0.5 * (t_min + t_max))
        a_s = ac + (np.arange(n) - (n - 1) / 2.0) * w
    ts = to_t(a_s)
    eps = 1e-6 * max(1.0, t_max - t_min)
    lines = []
    bridge = 2.0 * max(ext_along, 1.0)
    for j, tj in enumerate(ts):
        b_lo, b_hi = tj - w / 2, tj + w / 2
        if b_hi < t_min:  # a line beyond the patch (margin at a free edge) serves the edge strip
            b_lo, b_hi = t_min, t_min + w / 2
        elif b_lo > t_max:
            b_lo, b_hi = t_max - w / 2, t_max
        samples = np.clip(np.linspace(b_lo, b_hi, BAND_SAMPLES), t_min + eps, t_max - eps)
        ivs = [iv for iv in _line_intervals(tri_st, samples) if len(iv)]
        if not ivs:
            continue
        merged = _merge(np.vstack(ivs), bridge)
        tq = float(np.clip(tj, t_min, t_max))
        ends = np.column_stack([merged.ravel(), np.full(merged.size, tq)])
        kinds = _nearest_free(ends, seg_st, free).reshape(-1, 2)
        centre = None
        if not kinds.all() and t_min < tj < t_max:
            centre = _line_intervals(tri_st, [tj])[0]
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
                lines.append(_Line2D(j, float(tj), float(s0), float(s1), float(c0), float(c1)))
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
    hit, ray_idx, tri_idx = geom.sub.ray.intersects_location(origins, dirs, multiple_hits=False)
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
    z = -normal
    y = d3[None, :] - np.einsum("ij,j->i", z, d3)[:, None] * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    rot = np.stack([x, y, z], axis=2)
    pos = surf + gun.standoff_mm * normal
    ok = ~_blocked(geom.whole, pos, z, gun.standoff_mm)
    strokes = []
    start = 0
    for ln, k in zip(lines, counts):
        sl = np.arange(start, start + k)
        start += k
        need = min(0.5 * w_mm, 0.5 * (min(ln.core1, ln.s1) - max(ln.core0, ln.s0)))
        # split at blocked samples; keep the runs that pass over the patch's band for at least half a
        # spacing (or half the band's length), not runs that are only extension
        run_id = np.cumsum(np.concatenate([[1], np.diff(ok[sl].astype(int)) != 0]))
        for r in np.unique(run_id[ok[sl]]):
            idx = sl[(run_id == r) & ok[sl]]
            if len(idx) >= 2 and core[idx].sum() * step >= need:
                a, b = idx[0], idx[-1] + 1
                strokes.append(Stroke(pos[a:b], rot[a:b], surf[a:b], float(speed), patch_index, ln.line))
    return strokes


def _blocked(mesh: trimesh.Trimesh, nozzle: np.ndarray, spray: np.ndarray, standoff: float) -> np.ndarray:
    """(n,) bool: nozzle positions inside the part (the first face behind the nozzle is met from inside)
    or with part geometry in front of the nozzle at less than NOZZLE_CLEARANCE x standoff."""
    n = len(nozzle)
    bad = np.zeros(n, dtype=bool)
    back = -spray
    hit, ri, ti = mesh.ray.intersects_location(nozzle, back, multiple_hits=False)
    if len(ri):
        inside = np.einsum("ij,ij->i", back[ri], np.asarray(mesh.face_normals)[ti]) > 0
        bad[ri[inside]] = True
    hit, ri, ti = mesh.ray.intersects_location(nozzle, spray, multiple_hits=False)
    if len(ri):
        d = np.linalg.norm(hit - nozzle[ri], axis=1)
        bad[ri[d < NOZZLE_CLEARANCE * standoff]] = True
    return bad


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
    conns = []
    for a, b in zip(ordered[:-1], ordered[1:]):
        same_line = a.line == b.line
        if pattern == "one-way" and not same_line:
            conns.append(_lifted(a.end_mm, b.start_mm, plane_normal, lift_mm))
        else:
            conns.append(np.vstack([a.end_mm, b.start_mm]))
    return ordered, conns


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
               options: RasterOptions = RasterOptions()) -> PatchRaster:
    """All candidate rasters of a patch, scored, with the chosen one (module docstring).

    labels: (n_faces,) patch index of every part face, -1 for faces not painted (to tell shared borders
    from free edges). spacing: w_mm and v_mm_s of the raster.
    """
    geom = patch_geometry(part, patch, labels, options, gun)
    w, v = spacing.w_mm, spacing.v_mm_s
    ext_along = gun.half_length_mm if options.edge_overspray_along_mm is None else options.edge_overspray_along_mm
    if options.edge_overspray_across_mm is None:
        margin = effective_half_width_mm(gun, w, spacing.tolerance) - w
    else:
        margin = options.edge_overspray_across_mm
    tri3 = np.asarray(part.mesh.vertices)[np.asarray(part.mesh.faces)[patch.faces]]
    areas = part.face_areas_mm2[patch.faces]
    face_n = part.face_normals[patch.faces]
    centers = part.face_centers_mm[patch.faces]
    cands: list[Candidate] = []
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
            lines = raster_lines(tri_st, seg2 @ rot.T, geom.free, w, ext_along, margin, arc)
            if not lines:
                continue
            strokes = _map_lines(lines, plane, theta, geom, gun, v, options.step_mm, patch.index, w)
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
                cands.append(Candidate(patch.index, plane.kind, theta, pattern, tuple(ordered), tuple(conns), figs,
                                       t, plane, cover))
    if not cands:
        why = ("the nozzle would be inside or right behind the part on every raster line" if blocked_everywhere
               else "no raster line crosses it")
        raise PlanningError(f"patch {patch.index} ({len(patch.faces)} faces, {patch.area_mm2:.0f} mm^2): {why}")
    scores = g_scores([c.figures for c in cands], options.score_weights)
    chosen = select(scores.g, np.array([c.time_s for c in cands]), options.time_slack,
                    np.array([c.coverage for c in cands]))
    return PatchRaster(patch, tuple(cands), scores, chosen)
