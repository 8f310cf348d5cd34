"""Small meshes made in the tests (world mm), and a film check with the 3D deposition law."""

from __future__ import annotations

import numpy as np
import trimesh

from opl.gun.deposition import deposition_rate
from opl.geometry.part import part_from_mesh

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
SCENES = ROOT / "scenes"


def grid_faces(nu: int, nv: int) -> np.ndarray:
    tris = []
    for i in range(nu):
        for j in range(nv):
            a = i * (nv + 1) + j
            b, c, d = a + 1, a + nv + 1, a + nv + 2
            tris += [(a, c, d), (a, d, b)]
    return np.array(tris, dtype=np.int64)


def panel_mesh(width_mm=400.0, height_mm=300.0, step_mm=10.0, x_mm=1100.0, z0_mm=800.0) -> trimesh.Trimesh:
    """An upright panel at x = x_mm facing -x (toward the robot), width along y, height along z."""
    nu, nv = int(round(width_mm / step_mm)), int(round(height_mm / step_mm))
    y, z = np.meshgrid(np.linspace(-width_mm / 2, width_mm / 2, nu + 1),
                       np.linspace(z0_mm - height_mm / 2, z0_mm + height_mm / 2, nv + 1), indexing="ij")
    v = np.column_stack([np.full(y.size, x_mm), y.ravel(), z.ravel()])
    f = grid_faces(nu, nv)
    m = trimesh.Trimesh(v, f, process=False)
    if m.face_normals[0, 0] > 0:
        m = trimesh.Trimesh(v, f[:, ::-1], process=False)
    return m


def cylinder_mesh(radius_mm=300.0, length_mm=400.0, angle_rad=1.2, step_mm=10.0) -> trimesh.Trimesh:
    """A convex cylindrical shell (axis along y, bulging toward -x), centred at x = 1100, z = 800."""
    na = int(round(radius_mm * angle_rad / step_mm))
    nl = int(round(length_mm / step_mm))
    a, y = np.meshgrid(np.linspace(-angle_rad / 2, angle_rad / 2, na + 1),
                       np.linspace(-length_mm / 2, length_mm / 2, nl + 1), indexing="ij")
    x = 1100.0 + radius_mm - radius_mm * np.cos(a)
    z = 800.0 + radius_mm * np.sin(a)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    f = grid_faces(na, nl)
    m = trimesh.Trimesh(v, f, process=False)
    if m.face_normals[len(f) // 2, 0] > 0:
        m = trimesh.Trimesh(v, f[:, ::-1], process=False)
    return m


def box_mesh(extents=(300.0, 200.0, 150.0), center=(1100.0, 0.0, 800.0), step_mm=25.0) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=step_mm)
    return trimesh.Trimesh(np.asarray(v) + np.asarray(center), f, process=True)


def film_mm(gun, strokes, points, normals, step_mm=3.0) -> np.ndarray:
    """Film (mm) at surface points after flying the strokes at their speeds, or along their speed profiles
    (1 / speed linear in arc length between samples), by the rectangle rule in time."""
    film = np.zeros(len(points))
    for s in strokes:
        p, r = s.positions_mm, s.rotations
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        u = np.arange(0.0, arc[-1], step_mm) + step_mm / 2
        pi = np.stack([np.interp(u, arc, p[:, i]) for i in range(3)], 1)
        ri = r[np.clip(np.searchsorted(arc, u) - 1, 0, len(p) - 2)]
        dt = step_mm * np.interp(u, arc, 1.0 / s.speeds_mm_s)
        for a in range(0, len(u), 200):
            film += dt[a:a + 200] @ deposition_rate(gun, pi[a:a + 200], ri[a:a + 200], points, normals)
    return film


def part_of(mesh, mask=None, source="test-mesh"):
    return part_from_mesh(mesh, mask, source)
