"""Surface samples of a part: the points at which the coating engine predicts the film.

The part's triangle mesh is subdivided (`trimesh.remesh.subdivide_to_size`, which bisects every edge longer
than the limit at a shared midpoint, so a watertight mesh stays watertight) until no edge is longer than
`max_edge_mm`. Each face of the subdivided mesh is one sample: its centroid (mm), its unit normal and its
area (mm^2). Every sample remembers the original face it came from, so film values map back to the part's
faces ("which faces are painted") and vertices (per-vertex colours), and the subdivided mesh is kept for
viewers that colour its vertices.

The edge limit is a fraction of the gun footprint (`max_edge_for_gun`): about 10 mm for the default gun,
whose footprint's short semi-axis is 46.6 mm. The film is a smooth function over that scale, so a sample's
point value stands for its face.

Normals follow the mesh's winding (counter-clockwise seen from outside gives outward normals); a face whose
normal points away from the gun receives no paint, so a part with inverted winding must be fixed first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh.remesh import subdivide_to_size

from opl.errors import ConfigError, GeometryError
from opl.gun.models import GunModel

#: Default sample edge as a fraction of the footprint's smaller semi-axis (0.2 x 46.57 mm = 9.3 mm for
#: GUN_PRESETS["gasparetto2010"]).
EDGE_FRACTION_OF_FOOTPRINT = 0.2


@dataclass(frozen=True)
class SurfaceSamples:
    """Film sample points on a part (one per face of the subdivided mesh).

    points_mm: (n, 3) face centroids. normals: (n, 3) unit face normals. areas_mm2: (n,) face areas.
    source_face: (n,) int, the original mesh face each sample lies on.
    vertices_mm: (v, 3) and faces: (n, 3) int, the subdivided mesh (sample i is face i).
    source_vertices_mm: (V, 3) and source_faces: (F, 3) int, the original mesh.
    max_edge_mm: the edge limit used for the subdivision.
    """

    points_mm: np.ndarray
    normals: np.ndarray
    areas_mm2: np.ndarray
    source_face: np.ndarray
    vertices_mm: np.ndarray
    faces: np.ndarray
    source_vertices_mm: np.ndarray
    source_faces: np.ndarray
    max_edge_mm: float

    def __post_init__(self) -> None:
        n = len(self.points_mm)
        shapes = {
            "points_mm": (self.points_mm, (n, 3)),
            "normals": (self.normals, (n, 3)),
            "areas_mm2": (self.areas_mm2, (n,)),
            "source_face": (self.source_face, (n,)),
            "faces": (self.faces, (n, 3)),
        }
        for key, (value, shape) in shapes.items():
            if np.shape(value) != shape:
                raise GeometryError(f"surface samples: {key} has shape {np.shape(value)}, want {shape}")

    @property
    def count(self) -> int:
        return len(self.points_mm)

    @property
    def total_area_mm2(self) -> float:
        return float(self.areas_mm2.sum())

    @property
    def n_source_faces(self) -> int:
        return len(self.source_faces)

    def mask_from_source_faces(self, face_mask: np.ndarray) -> np.ndarray:
        """(n,) bool sample mask from an (F,) bool mask, or an array of indices, over the original faces."""
        face_mask = np.asarray(face_mask)
        if face_mask.dtype != bool:
            index = face_mask.astype(int)
            face_mask = np.zeros(self.n_source_faces, dtype=bool)
            face_mask[index] = True
        if face_mask.shape != (self.n_source_faces,):
            raise GeometryError(
                f"face mask has shape {face_mask.shape}, want ({self.n_source_faces},) (one per original face)"
            )
        return face_mask[self.source_face]

    def source_face_values(self, values: np.ndarray) -> np.ndarray:
        """Area-weighted mean of per-sample values (n,) over each original face -> (F,); nan for a face
        without area."""
        return _weighted_mean(self.source_face, self._check(values), self.areas_mm2, self.n_source_faces)

    def vertex_values(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex values of the subdivided mesh (v,): area-weighted mean over each vertex's faces."""
        values = self._check(values)
        return _weighted_mean(
            self.faces.ravel(), np.repeat(values, 3), np.repeat(self.areas_mm2, 3), len(self.vertices_mm)
        )

    def source_vertex_values(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex values of the original mesh (V,): area-weighted mean over the samples of every
        original face that touches the vertex."""
        values = self._check(values)
        corners = self.source_faces[self.source_face]  # (n, 3) original vertex ids of each sample's face
        return _weighted_mean(
            corners.ravel(), np.repeat(values, 3), np.repeat(self.areas_mm2, 3), len(self.source_vertices_mm)
        )

    def _check(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        if values.shape != (self.count,):
            raise GeometryError(f"per-sample values have shape {values.shape}, want ({self.count},)")
        return values


def _weighted_mean(index: np.ndarray, values: np.ndarray, weights: np.ndarray, size: int) -> np.ndarray:
    total = np.bincount(index, weights=weights * values, minlength=size)
    weight = np.bincount(index, weights=weights, minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 0, total / np.where(weight > 0, weight, 1.0), np.nan)


def max_edge_for_gun(gun: GunModel, fraction: float = EDGE_FRACTION_OF_FOOTPRINT) -> float:
    """Sample edge limit (mm): `fraction` of the footprint's smaller semi-axis."""
    if not (math.isfinite(fraction) and fraction > 0):
        raise ConfigError(f"sample edge fraction = {fraction!r} must be a finite number > 0")
    return fraction * min(gun.half_width_mm, gun.half_length_mm)


def sample_surface(
    mesh: trimesh.Trimesh | tuple[np.ndarray, np.ndarray], max_edge_mm: float
) -> SurfaceSamples:
    """Subdivide `mesh` (a Trimesh or (vertices (V, 3) mm, faces (F, 3) int)) until no edge is longer than
    max_edge_mm, and return one sample per face of the result."""
    if isinstance(mesh, trimesh.Trimesh):
        vertices, faces = mesh.vertices, mesh.faces
    else:
        vertices, faces = mesh
    vertices = np.array(vertices, dtype=float)
    faces = np.array(faces)
    if not (isinstance(max_edge_mm, (int, float)) and math.isfinite(max_edge_mm) and max_edge_mm > 0):
        raise ConfigError(f"max_edge_mm = {max_edge_mm!r} must be a finite number > 0")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
        raise GeometryError(f"mesh vertices have shape {vertices.shape}, want (V >= 3, 3)")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise GeometryError(f"mesh faces have shape {faces.shape}, want (F >= 1, 3)")
    if not np.issubdtype(faces.dtype, np.integer) or faces.min() < 0 or faces.max() >= len(vertices):
        raise GeometryError(f"mesh faces index vertices outside 0..{len(vertices) - 1}")
    if not np.isfinite(vertices).all():
        raise GeometryError("mesh vertices contain nan or inf")
    faces = faces.astype(np.int64)

    corners = vertices[faces]
    source_cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    source_area2 = np.linalg.norm(source_cross, axis=1)
    if not (source_area2 > 0).any():
        raise GeometryError("mesh has no face with positive area")
    longest = float(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max())
    iterations = max(1, math.ceil(math.log2(max(longest / max_edge_mm, 1.0))) + 2)
    new_vertices, new_faces, index = subdivide_to_size(
        vertices, faces, max_edge=max_edge_mm, max_iter=iterations, return_index=True
    )
    new_faces = np.asarray(new_faces, dtype=np.int64)
    index = np.asarray(index, dtype=np.int64)
    tri = new_vertices[new_faces]
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max()
    if edges > max_edge_mm * (1.0 + 1e-9):
        raise GeometryError(f"subdivision left an edge of {edges:.3f} mm > max_edge_mm = {max_edge_mm}")

    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    # a sub-face lies in its parent's plane: take the parent's normal where the sub-face is (nearly) degenerate
    parent_normal = source_cross[index] / np.where(source_area2[index] > 0, source_area2[index], 1.0)[:, None]
    tiny = area2 <= 1e-12 * max(float(area2.max()), 1e-300)
    normals = np.where(tiny[:, None], parent_normal, cross / np.where(tiny, 1.0, area2)[:, None])
    return SurfaceSamples(
        points_mm=tri.mean(axis=1),
        normals=normals,
        areas_mm2=0.5 * area2,
        source_face=index,
        vertices_mm=np.asarray(new_vertices, dtype=float),
        faces=new_faces,
        source_vertices_mm=vertices,
        source_faces=faces,
        max_edge_mm=float(max_edge_mm),
    )
