"""Occluders: the ray backends that tell whether a segment from the gun to a sample is blocked by the
occluding mesh, and the faces that no segment can be blocked to (`unoccludable_faces`).

A sample on a face whose plane has the whole occluding mesh on or behind it (a face on the convex hull)
cannot be occluded: the open segment from a gun in front of the plane lies strictly in front of it. That
removes every ray on flat and convex parts; the film engine (`opl.coating.engine`, its occlusion stage in
`opl.coating.occlusion`) casts rays only to the other samples.

Segments are cast with Embree's occlusion query with a segment length, shortened by RAY_END_MARGIN_MM
(`embreex`, the binding that `trimesh.ray.ray_pyembree` wraps). Measured with tools/bench_coating.py on
the seat's segments, Embree casts them fastest, trimesh `intersects_first` plus the hit distance is
slower, and PyBullet `rayTestBatch` (16383 rays a call at most) is the slowest by far; the three agree on
all but 5e-6 of the segments (grazing ones). So Embree is the default and PyBullet the fallback without
embreex.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from opl.errors import ConfigError

#: A segment counts as blocked only if the hit is more than this far (mm) before the sample.
RAY_END_MARGIN_MM = 0.05
#: Relative slack of the convex-hull test for faces that cannot be occluded (x the occluder's size).
HULL_TOLERANCE = 1e-9

OCCLUSION_BACKENDS = ("auto", "embree", "trimesh", "pybullet")


class EmbreeOccluder:
    """Segment occlusion against a triangle mesh with Embree's occlusion query (embreex). Coordinates are
    shifted to the mesh's centre before the float32 conversion."""

    def __init__(self, vertices_mm: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        vertices = np.asarray(vertices_mm, dtype=float)
        self._origin = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(
            scene=self._scene,
            vertices=(vertices - self._origin).astype(np.float32),
            indices=np.asarray(faces).astype(np.int32),
        )

    def blocked(self, origins_mm: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
        """(r,) bool: the segment from each origin to its target (r, 3) hits the mesh more than
        RAY_END_MARGIN_MM before the target."""
        o = np.asarray(origins_mm, dtype=float) - self._origin
        d = np.asarray(targets_mm, dtype=float) - self._origin - o
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        far = length - RAY_END_MARGIN_MM
        out = np.zeros(len(o), dtype=bool)
        live = far > 0
        if not live.all():
            o, d, length, far = o[live], d[live], length[live], far[live]
        if len(o):
            d /= length[:, None]
            res = self._scene.run(
                o.astype(np.float32), d.astype(np.float32), dists=far.astype(np.float32), query="OCCLUDED"
            )
            out[live] = np.asarray(res) != -1
        return out

    def close(self) -> None:
        pass


class TrimeshOccluder:
    """Segment occlusion with trimesh's `intersects_first` (Embree when installed, else trimesh's own
    triangle test) and the hit distance computed in double precision from the hit triangle's plane."""

    def __init__(self, vertices_mm: np.ndarray, faces: np.ndarray):
        import trimesh

        self._mesh = trimesh.Trimesh(np.asarray(vertices_mm, dtype=float), np.asarray(faces), process=False)
        self._v0 = self._mesh.triangles[:, 0]
        self._n = self._mesh.face_normals

    def blocked(self, origins_mm: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
        o = np.asarray(origins_mm, dtype=float)
        d = np.asarray(targets_mm, dtype=float) - o
        length = np.linalg.norm(d, axis=1)
        u = d / np.where(length > 0, length, 1.0)[:, None]
        tri = self._mesh.ray.intersects_first(o, u)
        hit = tri >= 0
        t = np.full(len(o), np.inf)
        if hit.any():
            k = tri[hit]
            den = (u[hit] * self._n[k]).sum(axis=1)
            num = ((self._v0[k] - o[hit]) * self._n[k]).sum(axis=1)
            t[hit] = np.where(np.abs(den) > 1e-12, num / np.where(np.abs(den) > 1e-12, den, 1.0), 0.0)
        return t < length - RAY_END_MARGIN_MM

    def close(self) -> None:
        pass


class BulletOccluder:
    """Segment occlusion with PyBullet's rayTestBatch on a concave static mesh (in metres, in its own
    DIRECT client). Batches of at most 16383 rays (larger calls lose results)."""

    BATCH = 16383

    def __init__(self, vertices_mm: np.ndarray, faces: np.ndarray, threads: int = 1):
        import pybullet

        self._p = pybullet
        self._threads = threads
        from opl.robot.bullet import static_mesh_bodies

        self._client = pybullet.connect(pybullet.DIRECT)
        static_mesh_bodies(self._client, np.asarray(vertices_mm, dtype=float) * 1e-3, faces)

    def blocked(self, origins_mm: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
        o = np.asarray(origins_mm, dtype=float)
        d = np.asarray(targets_mm, dtype=float) - o
        length = np.linalg.norm(d, axis=1)
        live = length > RAY_END_MARGIN_MM
        end = o + d * np.where(live, 1.0 - RAY_END_MARGIN_MM / np.where(live, length, 1.0), 0.0)[:, None]
        out = np.zeros(len(o), dtype=bool)
        idx = np.flatnonzero(live)
        for a in range(0, len(idx), self.BATCH):
            sel = idx[a : a + self.BATCH]
            res = self._p.rayTestBatch(
                (o[sel] * 1e-3).tolist(),
                (end[sel] * 1e-3).tolist(),
                numThreads=self._threads,
                physicsClientId=self._client,
            )
            out[sel] = np.fromiter((r[0] != -1 for r in res), dtype=bool, count=len(sel))
        return out

    def close(self) -> None:
        if self._client is not None:
            self._p.disconnect(physicsClientId=self._client)
            self._client = None


def make_occluder(vertices_mm: np.ndarray, faces: np.ndarray, backend: str = "auto"):
    """An occluder over the mesh: backend "embree" (default when embreex imports), "trimesh" or
    "pybullet" (the fallback)."""
    if backend not in OCCLUSION_BACKENDS:
        raise ConfigError(f"occlusion backend {backend!r} not in {OCCLUSION_BACKENDS}")
    if backend == "auto":
        try:
            import embreex  # noqa: F401

            backend = "embree"
        except ImportError:
            backend = "pybullet"
    cls = {"embree": EmbreeOccluder, "trimesh": TrimeshOccluder, "pybullet": BulletOccluder}[backend]
    return cls(vertices_mm, faces)


def unoccludable_faces(
    vertices_mm: np.ndarray, faces: np.ndarray, occluder_vertices_mm: np.ndarray, chunk: int = 4096
) -> np.ndarray:
    """(F,) bool: faces whose plane has every occluder vertex on or behind it (up to HULL_TOLERANCE x the
    occluder's size). A segment from any point in front of such a face to a point on it meets no occluder."""
    occ = np.asarray(occluder_vertices_mm, dtype=float)
    centre = 0.5 * (occ.min(axis=0) + occ.max(axis=0))
    occ = occ - centre
    try:
        hull = occ[ConvexHull(occ).vertices]
    except (QhullError, ValueError):
        try:
            hull = occ[ConvexHull(occ, qhull_options="QJ").vertices]
        except (QhullError, ValueError):
            hull = occ
    size = float(np.linalg.norm(occ.max(axis=0) - occ.min(axis=0)))
    tri = np.asarray(vertices_mm, dtype=float)[np.asarray(faces)] - centre
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    ok = norm > 0
    normal = normal / np.where(ok, norm, 1.0)[:, None]
    limit = HULL_TOLERANCE * size + 1e-9
    offset = (tri[:, 0] * normal).sum(axis=1)
    # a few hull vertices first (extreme along 26 directions): most faces of a non-convex part fail there
    dirs = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if i or j or k], float)
    probe = hull[np.unique(np.argmax(hull @ dirs.T, axis=0))]
    cand = np.flatnonzero(ok & ((probe @ normal.T).max(axis=0) - offset <= limit))
    out = np.zeros(len(tri), dtype=bool)
    step = max(1, chunk * 256 // max(len(hull), 1))
    for a in range(0, len(cand), step):
        c = cand[a : a + step]
        out[c] = (hull @ normal[c].T).max(axis=0) - offset[c] <= limit  # (h, c) heights over the planes
    return out
