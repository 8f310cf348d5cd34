"""Raster lines mapped onto the surface, and the clearance tests of the nozzle and gun head
(opl.planning.raster, steps 5 and 7).

The 2D strokes are sampled, cast onto the patch along -normal and given gun poses (`_map_lines`); samples
where the nozzle would be inside the part or too close to it (`_blocked`), where the gun head would come
too close to the part or the nozzle below the lowest height allowed (`_clear`) are cut out, and a line
next to a concave corner tilts the gun about its travel axis to clear it. `stroke_clear` tests a whole
stroke. Everything here is in the world frame, mm, rad.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from opl.gun.models import GunModel
from opl.geometry.part import Part
from opl.geometry.rays import first_hits
from opl.planning.patch_geometry import _PatchGeometry
from opl.planning.strokes import PlaneFrame, Stroke, _Line2D

#: Stroke samples whose nozzle has part geometry in front of it closer than this fraction of the standoff
#: (or is inside the part) are trimmed from the stroke's ends.
NOZZLE_CLEARANCE = 0.8
#: A sample aimed at a point of the patch must see that point: no geometry in front of the nozzle closer
#: than the standoff less this slack (mm).
AIM_SLACK_MM = 20.0
#: The gun head: stroke samples where the HEAD_LENGTH_MM behind the nozzle (along -spray) comes closer
#: than about HEAD_CLEARANCE_MM to the part are cut too (two balls of HEAD_CLEARANCE_MM + L/4 centred a
#: quarter and three quarters along it; the head of robots/irb52 is a 60 mm cylinder of radius 25 mm);
#: the surface is sampled every HEAD_SAMPLE_MM (opl.planning.patch_geometry) for this (points at most
#: ~HEAD_SAMPLE_MM / 2 apart).
HEAD_LENGTH_MM = 60.0
HEAD_CLEARANCE_MM = 30.0
#: Gun tilts about the travel axis tried, least first, for a raster line on the patch that keeps under
#: TILT_TRIGGER of its band with the gun along the normal (e.g. next to a concave corner): the first tilt
#: that keeps TILT_ENOUGH of it, else the one that keeps most.
TILTS_RAD = tuple(math.radians(a) for a in (0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0))
TILT_TRIGGER = 0.5
TILT_ENOUGH = 0.9


def _extend_off_patch(st: np.ndarray, got: np.ndarray, surf: np.ndarray, normal: np.ndarray, counts: list[int],
                      plane: PlaneFrame, d2: np.ndarray, d3: np.ndarray, verts: np.ndarray, hv: np.ndarray) -> None:
    """Aim points and normals (in place) of the samples whose cast missed the patch (a line's run-in and
    overrun beyond its edges): the line goes on straight along the surface tangent at its nearest hit,
    with that hit's normal, so the gun keeps its heading and attitude off the patch. A line that misses
    the patch altogether lies on the patch's plane at the height of the patch nearest to it, spraying along
    the plane's normal. (Taking the nearest vertex's height and normal instead made run-ins jump between
    the patch's edge vertices: strokes that doubled back, where the robot must stop and the film blobs.)"""
    start = 0
    tree = None
    for k in counts:
        sl = np.arange(start, start + k)
        start += k
        hits = sl[got[sl]]
        misses = sl[~got[sl]]
        if not len(misses):
            continue
        if not len(hits):
            if tree is None:
                tree = cKDTree(plane.to2d(verts))
            _, vi = tree.query(st[misses])
            surf[misses] = plane.to3d(st[misses], np.full(len(misses), float(np.median(hv[vi]))))
            normal[misses] = plane.normal
            continue
        s_hit = st[hits] @ d2  # positions along the line (mm, in the plane), increasing
        s_miss = st[misses] @ d2
        k_ = np.clip(np.searchsorted(s_hit, s_miss), 1, max(1, len(hits) - 1))
        nearest = np.where(np.abs(s_hit[k_ - 1] - s_miss) <= np.abs(s_hit[np.minimum(k_, len(hits) - 1)] - s_miss),
                           k_ - 1, np.minimum(k_, len(hits) - 1))
        h = hits[nearest]
        n = normal[h]
        t = d3[None, :] - (n @ d3)[:, None] * n  # the travel direction in the tangent plane at the hit
        norm = np.linalg.norm(t, axis=1)
        along = np.where(norm > 1e-9, (t @ d3) / np.maximum(norm, 1e-12), 0.0)
        step = s_miss - s_hit[nearest]
        flat = along < 0.2  # the surface is nearly across the travel there: stay on the plane
        direction = np.where(flat[:, None], d3[None, :], t / np.maximum(norm, 1e-12)[:, None]
                             / np.where(flat, 1.0, np.maximum(along, 1e-12))[:, None])
        surf[misses] = surf[h] + step[:, None] * direction
        normal[misses] = n


def _map_lines(lines: list[_Line2D], plane: PlaneFrame, theta: float, geom: _PatchGeometry, gun: GunModel,
               speed: float, step: float, patch_index: int, w_mm: float) -> list[Stroke]:
    """Sample the 2D strokes, cast them onto the patch and build the gun poses (opl.planning.raster, step 5)."""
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
    normal[got] /= np.linalg.norm(normal[got], axis=1, keepdims=True)
    if not got.all():
        _extend_off_patch(st, got, surf, normal, counts, plane, d2, d3, verts, hv)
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


def stroke_clear(part: Part, tree: cKDTree, stroke: Stroke, standoff_mm: float, min_z_mm: float = -math.inf) -> bool:
    """Whether every sample of the stroke keeps the nozzle and gun head clear of the part (`_blocked`,
    `_clear`, with the aim points taken as on the surface)."""
    z = stroke.rotations[:, :, 2]
    geom = _PatchGeometry(None, part.mesh, None, None, None, tree, min_z_mm)
    on = np.ones(len(z), dtype=bool)
    return bool((~_blocked(part.mesh, stroke.positions_mm, z, standoff_mm, on)
                 & _clear(geom, stroke.positions_mm, z)).all())
