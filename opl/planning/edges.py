"""Sharp external edges between painted faces, and the variable-tilt strokes that spray across them.

Detection (`sharp_edges`). A mesh edge is sharp when both its faces are painted, it is convex (external:
the solid's interior angle there is under 180 deg) and its dihedral angle (pi minus the angle between the
two face normals) lies in [60 deg, dihedral_max] (opl.studies.corner3d models 60..150 deg). Sharp mesh edges that
share a vertex, run within STRAIGHT_RAD of each other and have the same two face normals (within
NORMAL_RAD) are chained; a chain is cut into straight runs (no vertex farther than STRAIGHT_MM from the
chord), and runs shorter than min_length_mm are dropped. Each run is a `SharpEdge`: its ends, the two
sides' mean normals (made normal to the edge), its dihedral and the patch on each side.

Strokes (`edge_stroke_set`). opl.studies.edge_strokes.edge_strokes optimises the variable-tilt set for the edge's
dihedral (edge stroke on the bisector, face strokes at tuned offsets, standoffs and speeds) on two
half-planes, with each face's ordinary raster taking over at `raster_start_mm` from the edge; the
optimisation depends on the dihedral only (rounded to 1 deg, cached), so each edge maps the same
section layout onto its own frame. The strokes run the edge's length plus `extend_mm` past each end (the
footprint's half-length by default, as a raster runs past a free edge).

Narrow faces. The corner model assumes both faces run on past the band; an edge where either adjacent
patch reaches less than MIN_FACE_SPACINGS raster spacings from it (a strip narrower than the footprint:
a 40 mm backrest top) is left to the rasters, whose strip rule and film-chosen tilts are made for it.

Band (`EdgeSet.in_band`, `keep_out`). The two adjacent patches' raster strokes give way to the edge
strokes: their samples aimed within raster_start - w/2 of the edge are cut (a line parallel to the edge
then lies within w/2 of raster_start, a line across it ends where a parallel line's band would start).
Where a face keeps a raster line parallel to the edge just past the band, that face's edge strokes are
spread evenly between the first face stroke and that line (`EdgeSet.meeting`), so the spacing runs on
without a gap or an overlap of up to w; the planner's speed fit then settles the film over the real faces.

Into the rasters (`with_edge_strokes`, the planner's `edge_strokes` stage). Each edge's strokes kept (aimed
at the painted surface and clear of the part) are zigzagged across the edge and added to one adjacent
patch; an `EdgePlan` records what each edge got.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from opl.studies.corner3d import DIHEDRAL_RANGE_DEG, CornerStroke, ExternalCorner
from opl.studies.edge_strokes import edge_strokes, section_frame
from opl.gun.models import GunModel
from opl.gun.spacing import SpacingResult
from opl.geometry.part import Part
from opl.planning.patterns import with_strokes
from opl.planning.strokes import PatchRaster, Stroke
from opl.planning.surface_map import stroke_clear
from opl.scene import Scene

#: Sharp mesh edges chain when their directions are within STRAIGHT_RAD and their normals within NORMAL_RAD.
STRAIGHT_RAD = math.radians(5.0)
NORMAL_RAD = math.radians(10.0)
#: A run's vertices stay within this of its chord (else it is split at the farthest one).
STRAIGHT_MM = 5.0
#: An edge is sprayed with edge strokes only where both adjacent patches reach this many spacings from it.
MIN_FACE_SPACINGS = 1.0
#: A face's raster line counts as parallel to an edge within this angle.
PARALLEL_RAD = math.radians(15.0)
#: An edge set's stroke (or a trimmed raster piece) is kept only where it is aimed within this fraction of
#: the raster spacing of the painted surface.
ON_SURFACE_SPACINGS = 0.3


@dataclass(frozen=True)
class SharpEdge:
    """A straight sharp external edge between painted faces: start_mm, end_mm (3,); normal_1, normal_2
    (3,) the outward unit normals of its two sides, normal to the edge; dihedral_rad (interior angle);
    patches: the patch on side 1 and side 2 (-1 where no labels were given)."""

    start_mm: np.ndarray
    end_mm: np.ndarray
    normal_1: np.ndarray
    normal_2: np.ndarray
    dihedral_rad: float
    patches: tuple[int, int]

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(self.end_mm - self.start_mm))

    @property
    def direction(self) -> np.ndarray:
        return (self.end_mm - self.start_mm) / self.length_mm

    def in_face(self, face: int) -> np.ndarray:
        """(3,) unit direction in side 1 or 2, normal to the edge, away from it (into that face)."""
        n, other = (self.normal_1, self.normal_2) if face == 1 else (self.normal_2, self.normal_1)
        t = np.cross(n, self.direction)
        t /= np.linalg.norm(t)
        return -t if t @ other > 0 else t

    def as_dict(self) -> dict:
        return {"start_mm": self.start_mm.round(3).tolist(), "end_mm": self.end_mm.round(3).tolist(),
                "length_mm": self.length_mm, "dihedral_deg": math.degrees(self.dihedral_rad),
                "patches": list(self.patches)}


class _Union:
    def __init__(self, n: int):
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def join(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _split_straight(points: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges (i, j) of an ordered polyline cut where a vertex lies farther than STRAIGHT_MM from
    its piece's chord (Douglas-Peucker)."""
    out, stack = [], [(0, len(points) - 1)]
    while stack:
        i, j = stack.pop()
        a, b = points[i], points[j]
        chord = b - a
        n = np.linalg.norm(chord)
        if j - i < 2 or n < 1e-9:
            out.append((i, j))
            continue
        rel = points[i + 1:j] - a
        d = np.linalg.norm(rel - np.outer(rel @ chord / n**2, chord), axis=1)
        k = int(np.argmax(d))
        if d[k] <= STRAIGHT_MM:
            out.append((i, j))
        else:
            stack += [(i + 1 + k, j), (i, i + 1 + k)]
    return sorted(out)


def sharp_edges(part: Part, labels: np.ndarray | None = None, dihedral_max_rad: float = math.radians(150.0),
                min_length_mm: float = 100.0) -> tuple[SharpEdge, ...]:
    """The part's straight sharp external edges between painted faces (module docstring), longest first."""
    mesh = part.mesh
    adj = np.asarray(mesh.face_adjacency).reshape(-1, 2)
    if len(adj) == 0:
        return ()
    pairs = np.asarray(mesh.face_adjacency_edges).reshape(-1, 2)
    dihedral = math.pi - np.asarray(mesh.face_adjacency_angles, dtype=float)
    lo = math.radians(DIHEDRAL_RANGE_DEG[0])
    sharp = (part.paint_mask[adj].all(axis=1) & np.asarray(mesh.face_adjacency_convex, dtype=bool)
             & (dihedral <= dihedral_max_rad + 1e-9) & (dihedral >= lo - 1e-9))
    idx = np.flatnonzero(sharp)
    if len(idx) == 0:
        return ()
    verts = np.asarray(mesh.vertices, dtype=float)
    fn = part.face_normals
    e_v = pairs[idx]
    d = verts[e_v[:, 1]] - verts[e_v[:, 0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    fa, fb = adj[idx, 0], adj[idx, 1]
    union = _Union(len(idx))
    by_vertex: dict[int, list[int]] = {}
    for k, (i, j) in enumerate(e_v):
        by_vertex.setdefault(int(i), []).append(k)
        by_vertex.setdefault(int(j), []).append(k)
    cos_s, cos_n = math.cos(STRAIGHT_RAD), math.cos(NORMAL_RAD)

    def same_faces(a: int, b: int) -> bool:
        na, nb = (fn[fa[a]], fn[fb[a]]), (fn[fa[b]], fn[fb[b]])
        direct = na[0] @ nb[0] > cos_n and na[1] @ nb[1] > cos_n
        crossed = na[0] @ nb[1] > cos_n and na[1] @ nb[0] > cos_n
        return bool(direct or crossed)

    for ks in by_vertex.values():
        for x in range(len(ks)):
            for y in range(x + 1, len(ks)):
                a, b = ks[x], ks[y]
                if abs(d[a] @ d[b]) > cos_s and same_faces(a, b):
                    union.join(a, b)
    groups: dict[int, list[int]] = {}
    for k in range(len(idx)):
        groups.setdefault(union.find(k), []).append(k)
    out = []
    for members in groups.values():
        ref_d = d[members[0]]
        ref_n = fn[fa[members[0]]]
        mid = 0.5 * (verts[e_v[members, 0]] + verts[e_v[members, 1]])
        order = np.argsort(mid @ ref_d, kind="stable")
        members = [members[i] for i in order]
        # the ordered vertex chain (each mesh edge's two ends, in the direction of ref_d)
        chain = []
        for k in members:
            i, j = e_v[k] if d[k] @ ref_d > 0 else e_v[k][::-1]
            if not chain:
                chain.append(int(i))
            chain.append(int(j))
        pts = verts[chain]
        for i, j in _split_straight(pts):
            ks = members[i:j]
            a, b = pts[i], pts[j]
            length = float(np.linalg.norm(b - a))
            if length < min_length_mm or not ks:
                continue
            line = (b - a) / length
            side1 = np.where([fn[fa[k]] @ ref_n >= fn[fb[k]] @ ref_n for k in ks], fa[ks], fb[ks])
            side2 = np.where(side1 == fa[ks], fb[ks], fa[ks])
            normals = []
            for side in (side1, side2):
                n = (fn[side] * part.face_areas_mm2[side][:, None]).sum(axis=0)
                n -= (n @ line) * line
                normals.append(n / np.linalg.norm(n))
            dih = math.pi - math.acos(float(np.clip(normals[0] @ normals[1], -1.0, 1.0)))
            pat = tuple(-1 if labels is None else int(np.bincount(labels[s] + 1).argmax()) - 1
                        for s in (side1, side2))
            out.append(SharpEdge(a.copy(), b.copy(), normals[0], normals[1], dih, pat))
    out.sort(key=lambda e: (-round(e.length_mm, 6), tuple(np.round(e.start_mm, 6))))
    return tuple(out)


# ------------------------------------------------------------------------------------------ strokes


#: The section layouts computed in this process (`_section_layout`), at most LAYOUTS_KEPT, oldest out first.
_LAYOUTS: dict[tuple, tuple[tuple[CornerStroke, ...], float]] = {}
LAYOUTS_KEPT = 32


def _section_layout(dihedral_deg: float, gun: GunModel, standoff_mm: float, target_mm: float, spacing_mm: float,
                    speed_mm_s: float, seed: int, map=None) -> tuple[tuple[CornerStroke, ...], float]:
    """The optimised variable-tilt strokes of a corner of this dihedral in its section frame, and the
    distance at which the faces' rasters take over (opl.studies.edge_strokes.edge_strokes on a unit edge); kept for
    the same arguments (map, a map-like callable, only shares out the work: it does not change the result)."""
    key = (dihedral_deg, gun, standoff_mm, target_mm, spacing_mm, speed_mm_s, seed)
    if key not in _LAYOUTS:
        corner = ExternalCorner(math.radians(dihedral_deg))
        n1, n2 = corner.face_axes(1)[1], corner.face_axes(2)[1]
        es = edge_strokes([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], n1, n2, gun, standoff_mm, target_mm, spacing_mm,
                          speed_mm_s, step_mm=1.0, optimise=True, seed=seed, map=map)
        while len(_LAYOUTS) >= LAYOUTS_KEPT:
            _LAYOUTS.pop(next(iter(_LAYOUTS)))
        _LAYOUTS[key] = (es.strokes, float(es.raster_start_mm))
    return _LAYOUTS[key]


@dataclass(frozen=True)
class EdgeSet:
    """The variable-tilt strokes of one sharp edge (module docstring).

    edge; strokes: section-frame strokes (opl.studies.corner3d.CornerStroke: face 1, face 2 or EDGE, offset,
    tilt, standoff, speed); raster_start_mm; spacing_mm; frame (3, 3): the section axes in the world
    (x: face 1 to face 2, y: along the edge, z: outward bisector); extend_mm: how far the strokes run
    past the edge's ends."""

    edge: SharpEdge
    strokes: tuple[CornerStroke, ...]
    raster_start_mm: float
    spacing_mm: float
    frame: np.ndarray
    extend_mm: float

    @property
    def corner(self) -> ExternalCorner:
        lo, hi = (math.radians(v) for v in DIHEDRAL_RANGE_DEG)
        return ExternalCorner(min(max(self.edge.dihedral_rad, lo), hi))

    @property
    def cut_mm(self) -> float:
        """Raster samples aimed closer to the edge than this are cut."""
        return self.raster_start_mm - 0.5 * self.spacing_mm

    def coordinates(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(along (n,), distance (n,)): position along the edge from its start and distance from its line."""
        rel = np.asarray(points_mm, dtype=float) - self.edge.start_mm
        s = rel @ self.edge.direction
        r = rel - np.outer(s, self.edge.direction)
        return s, np.linalg.norm(r, axis=1)

    def in_band(self, points_mm: np.ndarray) -> np.ndarray:
        """(n,) bool: points within cut_mm of the edge line, alongside the edge or its extensions."""
        s, dist = self.coordinates(points_mm)
        return (s >= -self.extend_mm) & (s <= self.edge.length_mm + self.extend_mm) & (dist < self.cut_mm)

    def meeting(self, face: int, raster_mm: float | None) -> "EdgeSet":
        """The set with face `face`'s strokes spread evenly from its first stroke to a raster line at
        raster_mm from the edge (unchanged when None: no parallel line there)."""
        own = sorted((s for s in self.strokes if s.face == face), key=lambda s: s.offset_mm)
        if raster_mm is None or not own:
            return self
        first = own[0].offset_mm
        step = (raster_mm - first) / len(own)
        moved = {id(s): replace(s, offset_mm=first + k * step) for k, s in enumerate(own)}
        return replace(self, strokes=tuple(moved.get(id(s), s) for s in self.strokes))

    def world_strokes(self, step_mm: float, patch: int, first_line: int) -> list[Stroke]:
        """The set's strokes as planner strokes (kind "edge") along the edge in the world, in set order."""
        e = self.edge
        n = max(int(math.ceil((e.length_mm + 2.0 * self.extend_mm) / step_mm * (1.0 - 1e-12))) + 1, 2)
        s = np.linspace(-self.extend_mm, e.length_mm + self.extend_mm, n)
        along = e.start_mm[None, :] + s[:, None] * e.direction[None, :]
        out = []
        for i, st in enumerate(self.strokes):
            apex, frame = st.pose(self.corner)
            world = self.frame @ frame
            if world[:, 1] @ e.direction < 0:  # the section's y runs against the edge: travel along it
                world = world * np.array([-1.0, -1.0, 1.0])
            apex_w = self.frame @ np.array([apex[0], 0.0, apex[2]])
            aim_w = apex_w + st.standoff_mm * (self.frame @ frame[:, 2])
            pos = along + apex_w[None, :]
            out.append(Stroke(pos, np.broadcast_to(world, (n, 3, 3)).copy(), along + aim_w[None, :],
                              float(st.speed_mm_s), int(patch), first_line + i, "edge"))
        return out


def edge_stroke_set(edge: SharpEdge, gun: GunModel, standoff_mm: float, target_mm: float, spacing_mm: float,
                    speed_mm_s: float, extend_mm: float | None = None, seed: int = 0, map=None) -> EdgeSet:
    """The variable-tilt set for an edge (module docstring): the section layout of opl.studies.corner3d for its
    dihedral (rounded to 1 deg) in the edge's own section frame. map: a map-like callable that may share out
    the layout's swarm optimisation."""
    frame, _ = section_frame(edge.normal_1, edge.normal_2, edge.direction)
    deg = float(np.clip(round(math.degrees(edge.dihedral_rad)), *DIHEDRAL_RANGE_DEG))
    strokes, start = _section_layout(deg, gun, float(standoff_mm), float(target_mm), float(spacing_mm),
                                     float(speed_mm_s), int(seed), map)
    ext = gun.half_length_mm if extend_mm is None else float(extend_mm)
    return EdgeSet(edge, strokes, start, float(spacing_mm), frame, ext)


def parallel_line_mm(es: EdgeSet, face: int, strokes) -> float | None:
    """The distance from the edge of the nearest raster stroke on face `face` that runs parallel to the
    edge alongside it, just past the cut (within one spacing), or None."""
    t = es.edge.in_face(face)
    best = None
    for s in strokes:
        if s.kind != "raster" or abs(s.direction @ es.edge.direction) < math.cos(PARALLEL_RAD):
            continue
        along, dist = es.coordinates(s.surface_mm)
        beside = (along >= 0.0) & (along <= es.edge.length_mm)
        if beside.sum() < 2:
            continue
        rel = s.surface_mm[beside] - es.edge.start_mm
        if np.median(rel @ t) <= 0.5 * np.median(dist[beside]):  # on the other face's side
            continue
        u = float(np.median(dist[beside]))
        if es.cut_mm - 1.0 <= u <= es.raster_start_mm + es.spacing_mm and (best is None or u < best):
            best = u
    return best


def face_extent_mm(part: Part, faces: np.ndarray, edge: SharpEdge, face: int) -> float:
    """How far the given faces (a patch on side `face`) reach from the edge into that side, alongside the
    edge: the largest in-face distance of their centres (0 when none lies beside the edge)."""
    rel = part.face_centers_mm[faces] - edge.start_mm
    along = rel @ edge.direction
    beside = (along >= 0.0) & (along <= edge.length_mm)
    if not beside.any():
        return 0.0
    return float(max(0.0, (rel[beside] @ edge.in_face(face)).max()))


def keep_out(strokes, sets, min_piece_mm: float, surface: cKDTree, near_mm: float) -> list[Stroke]:
    """The strokes with every sample aimed inside a set's band cut out (`EdgeSet.in_band`); a stroke is
    split where it crosses a band, and pieces shorter than min_piece_mm or aimed nowhere within near_mm
    of the painted surface (`surface`) are dropped. Strokes other than raster strokes are kept whole."""
    out = []
    for s in strokes:
        if s.kind != "raster" or not sets:
            out.append(s)
            continue
        bad = np.zeros(len(s.positions_mm), dtype=bool)
        for es in sets:
            bad |= es.in_band(s.surface_mm)
        if not bad.any():
            out.append(s)
            continue
        run = np.cumsum(np.concatenate([[1], np.diff(bad.astype(int)) != 0]))
        for r in np.unique(run[~bad]):
            ix = np.flatnonzero(run == r)
            if len(ix) < 2:
                continue
            piece = Stroke(s.positions_mm[ix], s.rotations[ix], s.surface_mm[ix], s.speed_mm_s, s.patch, s.line, s.kind)
            if piece.length_mm < min_piece_mm or surface.query(piece.surface_mm)[0].min() > near_mm:
                continue
            out.append(piece)
    return out


def on_surface(stroke: Stroke, surface: cKDTree, near_mm: float, edge: SharpEdge) -> bool:
    """Whether the stroke's aim points alongside the edge lie (median) within near_mm of the painted
    surface (a face stroke aimed past a narrow face is not)."""
    rel = stroke.surface_mm - edge.start_mm
    s = rel @ edge.direction
    beside = (s >= 0.0) & (s <= edge.length_mm)
    pts = stroke.surface_mm[beside] if beside.sum() >= 2 else stroke.surface_mm
    return bool(np.median(surface.query(pts)[0]) <= near_mm)


def zigzag(strokes: list[Stroke], sets_order: list[float]) -> list[Stroke]:
    """The set's strokes sorted by their position across the edge (sets_order: one key per stroke, e.g.
    the section x of the aim point), every other one reversed: short turns from one face over the edge
    to the other."""
    order = sorted(range(len(strokes)), key=lambda i: sets_order[i])
    return [strokes[i] if k % 2 == 0 else strokes[i].reversed() for k, i in enumerate(order)]


def faces_near_edges(part: Part, edges, distance_mm: float) -> np.ndarray:
    """(n_faces,) bool: painted faces whose centre lies within distance_mm of an edge (alongside it)."""
    mask = np.zeros(part.n_faces, dtype=bool)
    c = part.face_centers_mm
    for e in edges:
        rel = c - e.start_mm
        s = rel @ e.direction
        dist = np.linalg.norm(rel - np.outer(s, e.direction), axis=1)
        mask |= (s >= 0.0) & (s <= e.length_mm) & (dist <= distance_mm)
    return mask & part.paint_mask


@dataclass(frozen=True)
class EdgePlan:
    """The edge strokes laid at one sharp edge (`with_edge_strokes`): the edge, the set's raster_start_mm, the patch
    the strokes were added to (-1: none), how many of the set's strokes were kept (aimed at the painted
    surface and clear of the part) of how many, and why none were laid ("" when some were)."""

    edge: SharpEdge
    raster_start_mm: float
    patch: int
    strokes: int
    of: int
    skipped: str = ""

    def as_dict(self) -> dict:
        start = None if math.isnan(self.raster_start_mm) else self.raster_start_mm
        return self.edge.as_dict() | {"raster_start_mm": start, "patch": self.patch,
                                      "strokes": self.strokes, "of": self.of, "skipped": self.skipped}


def with_edge_strokes(rasters: tuple[PatchRaster, ...], part: Part, labels: np.ndarray, tree, scene: Scene,
                      spacing: SpacingResult, map=None) -> tuple[tuple[PatchRaster, ...], tuple[EdgePlan, ...]]:
    """The chosen rasters with the variable-tilt strokes of every sharp external edge (module docstring): the
    two adjacent patches' raster strokes cut out of the edge's band, each face's edge strokes spread to
    meet a raster line parallel to the edge just past it, the strokes aimed at the painted surface and
    clear of the part kept, zigzagged across the edge and added to the larger adjacent patch that still
    has strokes, at the start or the end of its strokes (whichever is nearer). A patch left with no
    stroke is dropped (the edge strokes paint it). An edge beside a patch that reaches under
    MIN_FACE_SPACINGS spacings from it is left to the rasters (module docstring, Narrow faces)."""
    p = scene.planning
    edges = sharp_edges(part, labels, p.edge_dihedral_max_rad, p.edge_min_length_mm)
    if not edges:
        return rasters, ()
    w, v = spacing.w_mm, spacing.v_mm_s
    index = {r.patch.index: i for i, r in enumerate(rasters)}
    sets, report = [], []
    for e in edges:
        reach = [face_extent_mm(part, rasters[index[q]].patch.faces, e, f) if q in index else 0.0
                 for f, q in zip((1, 2), e.patches)]
        if min(reach) < MIN_FACE_SPACINGS * w:
            report.append(EdgePlan(e, math.nan, -1, 0, 0,
                                   f"a side reaches {min(reach):.0f} mm from the edge, under {MIN_FACE_SPACINGS:g} "
                                   f"spacing ({w:.0f} mm): left to the rasters"))
            continue
        sets.append(edge_stroke_set(e, scene.gun, scene.standoff_mm, scene.coating.target_mm, w, v,
                                    p.edge_overspray_along_mm, p.seed, map))
    painted = cKDTree(part.face_centers_mm[part.paint_mask])
    near = ON_SURFACE_SPACINGS * w
    strokes = {r.patch.index: list(r.best.strokes) for r in rasters}
    for pid in strokes:
        mine = [es for es in sets if pid in es.edge.patches]
        strokes[pid] = keep_out(strokes[pid], mine, 2.0 * scene.gun.half_length_mm, painted, near)
    extra: dict[int, list[Stroke]] = {}
    for es in sets:
        for face, pid in zip((1, 2), es.edge.patches):
            es = es.meeting(face, parallel_line_mm(es, face, strokes.get(pid, [])))
        owners = [q for q in es.edge.patches if q in strokes]
        if not owners:
            continue
        owner = max(owners, key=lambda q: (len(strokes[q]) > 0, rasters[index[q]].patch.area_mm2, -q))
        line = max([s.line for s in strokes[owner]] + [s.line for s in extra.get(owner, [])] + [-1]) + 1
        world = es.world_strokes(p.step_mm, owner, line)
        keep = [i for i, s in enumerate(world) if on_surface(s, painted, near, es.edge)
                and stroke_clear(part, tree, s, es.strokes[i].standoff_mm, p.min_nozzle_z_mm)]
        if not keep:
            report.append(EdgePlan(es.edge, es.raster_start_mm, owner, 0, len(world)))
            continue
        across = [float((world[i].surface_mm[0] - es.edge.start_mm) @ es.frame[:, 0]) for i in keep]
        extra.setdefault(owner, []).extend(zigzag([world[i] for i in keep], across))
        report.append(EdgePlan(es.edge, es.raster_start_mm, owner, len(keep), len(world)))
    out = []
    for r in rasters:
        pid = r.patch.index
        own, add = strokes[pid], extra.get(pid, [])
        if add and own:
            first, last = own[0].start_mm, own[-1].end_mm
            options = [(np.linalg.norm(seq[0].start_mm - last), "end", seq) for seq in (add, _flipped(add))]
            options += [(np.linalg.norm(seq[-1].end_mm - first), "start", seq) for seq in (add, _flipped(add))]
            _, where, seq = min(options, key=lambda o: o[0])
            own = own + seq if where == "end" else seq + own
        elif add:
            own = add
        if not own:
            continue
        out.append(with_strokes(r, own, p.approach_mm))
    return tuple(out), tuple(report)


def _flipped(strokes: list[Stroke]) -> list[Stroke]:
    """The same strokes flown in the opposite order and direction."""
    return [s.reversed() for s in strokes[::-1]]
