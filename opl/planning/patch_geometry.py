"""A patch's geometry for the raster (opl.planning.raster, steps 1 and 5): its submesh, its face normals
smoothed over the footprint scale, its boundary segments (free edge or shared border), points on the part's
surface for the clearance tests, and the projection planes (best-fit, coordinate, or the plane that
bisects the normals of a patch that turns a corner).

Everything here is in the world frame, mm, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from opl.gun.models import GunModel
from opl.geometry.part import Part
from opl.planning.segmentation import Patch
from opl.planning.strokes import PlaneFrame, RasterOptions

#: The part's surface is sampled every HEAD_SAMPLE_MM (points at most ~HEAD_SAMPLE_MM / 2 apart) for the
#: gun head's clearance test (opl.planning.surface_map).
HEAD_SAMPLE_MM = 10.0
#: A patch whose face normals reach farther than this from its best-fit normal (a sheet that turns round
#: a rolled edge) is projected onto the plane that bisects its normals instead (`minimax_normal`), so no
#: part of it is seen at a grazing angle.
WIDE_PATCH_RAD = math.radians(60.0)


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
