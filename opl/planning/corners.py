"""Concave corners (opl.planning.raster, step 8): the boundary edges of a patch where the surface meets a
wall (`concave_edges`), which neither face's raster can put its footprint past, and the stroke laid along
them with the gun on the bisector of the two normals (`corner_stroke`); the planner's `corner_strokes`
stage adds that stroke to the chosen rasters (`with_corner_strokes`).

Everything here is in the world frame, mm, s.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from opl.gun.models import GunModel
from opl.geometry.part import Part
from opl.geometry.rays import first_hits
from opl.planning.patch_geometry import _PatchGeometry
from opl.planning.patterns import with_strokes
from opl.planning.segmentation import Patch
from opl.planning.strokes import PatchRaster, Stroke
from opl.planning.surface_map import _blocked, _clear
from opl.scene import Scene

#: Concave corners: an edge is one when a ray CORNER_LIFT_MM off the face, across the edge, meets a wall
#: within CORNER_GAP_MM (`concave_edges`).
CORNER_LIFT_MM = 5.0
CORNER_GAP_MM = 40.0
#: A corner stroke whose aim points lie (median) within this of another's is the same corner.
CORNER_DUPLICATE_MM = 40.0


def concave_edges(part: Part, patch: Patch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The patch's boundary edges that end at a wall: concave corners (opl.planning.raster, step 8).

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


#: Concave edges belong to one corner line when their corner directions are within this angle (deg)
#: and they lie within CORNER_GAP_MM of the line.
CORNER_LINE_DEG = 15.0
#: At most this many edges seed the search for the corner line with the most edges (a fixed stride).
CORNER_SEEDS = 400


def _one_corner(mid: np.ndarray, n: np.ndarray, wall: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The concave edges on the one corner line with the most of them: a patch can meet walls along
    several lines (a tray's wall meets the bottom and both end walls), and one stroke laid along all of
    them at once zigzags between them (the nozzle doubles back where the robot must stop). The corner
    direction of an edge is the line where its face's and its wall's planes meet."""
    if len(mid) < 3:
        return mid, n, wall
    d = np.cross(n, wall)
    length = np.linalg.norm(d, axis=1)
    ok = length > 1e-6
    mid, n, wall, d = mid[ok], n[ok], wall[ok], d[ok] / length[ok, None]
    if len(mid) < 3:
        return mid, n, wall
    cos_max = math.cos(math.radians(CORNER_LINE_DEG))
    seeds = np.arange(0, len(mid), max(1, len(mid) // CORNER_SEEDS))
    best, best_count = None, -1
    for i in seeds:
        rel = mid - mid[i]
        lateral = np.linalg.norm(rel - (rel @ d[i])[:, None] * d[i], axis=1)
        member = (np.abs(d @ d[i]) >= cos_max) & (lateral <= CORNER_GAP_MM)
        count = int(member.sum())
        if count > best_count:
            best, best_count = member, count
    return mid[best], n[best], wall[best]


def corner_stroke(part: Part, patch: Patch, gun: GunModel, speed_mm_s: float, step_mm: float, line: int,
                  tree: cKDTree | None = None, min_z_mm: float = -math.inf) -> Stroke | None:
    """One stroke along the patch's concave corner with the gun on the corner's bisector
    (opl.planning.raster, step 8), or None where the patch has no corner at least 2 b long.

    The corner's edges are ordered along their principal axis; the aim points follow them every step_mm
    (nearest corner edge midpoint, smoothed over the footprint's half-length) and run on past both ends
    by b; the spray axis is minus the bisector of the face and wall normals there, the nozzle at the
    standoff along it. Samples where the nozzle or head would not be clear are cut; None if nothing of
    at least 2 b is left."""
    mid, n, wall = _one_corner(*concave_edges(part, patch))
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


def with_corner_strokes(rasters: tuple[PatchRaster, ...], part: Part, tree, scene: Scene, v_mm_s: float
                        ) -> tuple[PatchRaster, ...]:
    """The chosen rasters with a stroke along each concave corner (`corner_stroke`) added
    to the patch it bounds, at the start or the end of its strokes (whichever is nearer), flown toward the
    neighbouring stroke's end. A corner two patches share gets one stroke (the larger patch's)."""
    p = scene.planning
    by_area = sorted(range(len(rasters)), key=lambda i: -rasters[i].patch.area_mm2)
    out = list(rasters)
    taken: list[np.ndarray] = []
    for i in by_area:
        r = rasters[i]
        best = r.best
        line = max(s.line for s in best.strokes) + 1
        c = corner_stroke(part, r.patch, scene.gun, v_mm_s, p.step_mm, line, tree, p.min_nozzle_z_mm)
        if c is None:
            continue
        if any(np.median(cKDTree(t).query(c.surface_mm)[0]) < CORNER_DUPLICATE_MM for t in taken):
            continue
        taken.append(c.surface_mm)
        strokes = list(best.strokes)
        first, last = strokes[0].start_mm, strokes[-1].end_mm
        d_first = min(np.linalg.norm(c.start_mm - first), np.linalg.norm(c.end_mm - first))
        d_last = min(np.linalg.norm(c.start_mm - last), np.linalg.norm(c.end_mm - last))
        if d_last <= d_first:
            c = c if np.linalg.norm(c.start_mm - last) <= np.linalg.norm(c.end_mm - last) else c.reversed()
            strokes.append(c)
        else:
            c = c if np.linalg.norm(c.end_mm - first) <= np.linalg.norm(c.start_mm - first) else c.reversed()
            strokes.insert(0, c)
        out[i] = with_strokes(r, strokes, p.approach_mm)
    return tuple(out)
