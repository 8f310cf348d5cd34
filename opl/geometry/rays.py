"""First-hit ray casts against a part mesh, without trimesh's per-call bookkeeping.

`trimesh`'s `mesh.ray.intersects_location(..., multiple_hits=False)` hashes the mesh's arrays on every
call (its caches check that the mesh has not changed): about 20 us a look-up, several per call, which on
the planner's thousands of small casts costs more than the rays. `first_hits` does the same computation
with the same Embree scene (trimesh's own wrapper, so the hits are bitwise those of
`intersects_location`) and the triangle planes read once per mesh. The mesh must not change in place
after its first cast (OPL's meshes never do). Without embreex it falls back to trimesh's casts.
"""

from __future__ import annotations

import weakref

import numpy as np
from trimesh import intersections, util

#: Cached casters, by id of the mesh (with a weak reference to tell a new mesh from a reused id).
_CASTERS: dict[int, tuple[weakref.ref, "_Caster"]] = {}
_PRUNE_AT = 64


class _Caster:
    def __init__(self, mesh):
        self.mesh = weakref.ref(mesh)  # the cache must not keep meshes alive
        self.embree = type(mesh.ray).__module__.endswith("ray_pyembree")
        if self.embree:
            self.scene = mesh.ray._scene  # trimesh's scaled float32 Embree scene
            self.plane_origins = np.asarray(mesh.triangles[:, 0, :])
            self.plane_normals = np.asarray(mesh.face_normals)

    def first_hits(self, origins: np.ndarray, directions: np.ndarray):
        if not self.embree:
            return self.mesh().ray.intersects_location(origins, directions, multiple_hits=False)
        origins = np.array(origins, dtype=np.float64)
        directions = util.unitize(np.array(directions, dtype=np.float64))
        if origins.shape != directions.shape:
            raise ValueError("ray origins and directions differ in shape")
        query = self.scene.run(origins, directions)
        rays = np.flatnonzero(query != -1)
        tris = query[rays]
        points, valid = intersections.planes_lines(
            plane_origins=self.plane_origins[tris],
            plane_normals=self.plane_normals[tris],
            line_origins=origins[rays],
            line_directions=directions[rays],
        )
        return np.asarray(points).reshape(-1, 3), rays[valid], tris[valid]


def first_hits(mesh, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(locations (h, 3), ray indices (h,), triangle indices (h,)) of the first face each ray meets, as
    `mesh.ray.intersects_location(origins, directions, multiple_hits=False)` returns them."""
    entry = _CASTERS.get(id(mesh))
    if entry is None or entry[0]() is not mesh:
        if len(_CASTERS) >= _PRUNE_AT:
            for key in [k for k, (ref, _) in _CASTERS.items() if ref() is None]:
                del _CASTERS[key]
        entry = (weakref.ref(mesh), _Caster(mesh))
        _CASTERS[id(mesh)] = entry
    return entry[1].first_hits(origins, directions)
