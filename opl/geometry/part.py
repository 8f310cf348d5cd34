"""The part to paint: its mesh in world millimetres, with face normals, areas, groups and the paint mask.

`read_mesh(path)` is the only reader (trimesh; obj, stl, ply, glb; STEP and IGES tessellated by
opl.geometry.cad, in mm from the file's own unit). An OBJ's `o` objects and a GLB's or a CAD
assembly's nodes become face groups; a single-mesh file is one group named after the file's stem. `build_part`
is pure: it checks the raw mesh (empty, non-finite, out-of-range indices, an implausible size for the
declared units), drops zero-area faces (unless `[part] drop_degenerate_faces = false`), places it in the
world, merges duplicate vertices, orients the faces (opl.geometry.orientation: consistent winding, closed
bodies outward, open sheets toward the robot) and works out which faces are painted (opl.scene.PaintSpec).
`load_part(scene)` = read + build.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from opl.errors import ConfigError, GeometryError
from opl.geometry.orientation import orient_faces
from opl.scene import (CAD_SUFFIXES, STEP_ANGULAR_TOLERANCE_DEG, STEP_LINEAR_TOLERANCE_MM, PaintSpec, PartSpec,
                       Scene)

#: Plausible largest extent of a part, mm. Outside it the declared units are probably wrong.
PLAUSIBLE_EXTENT_MM = (5.0, 20000.0)
#: A face whose area is below this fraction of (largest extent)^2 is degenerate.
DEGENERATE_AREA_FRACTION = 1e-12


@dataclass(frozen=True)
class RawMesh:
    """A mesh as read from its file, in the file's units. vertices (n, 3); faces (f, 3) int;
    face_group (f,) int index into group_names."""

    vertices: np.ndarray
    faces: np.ndarray
    face_group: np.ndarray
    group_names: tuple[str, ...]


@dataclass(frozen=True)
class Part:
    """The part in the world frame (mm). Treat the arrays and the mesh as read-only.

    mesh: trimesh.Trimesh, duplicate vertices merged, faces in file order. face_normals (f, 3) unit;
    face_areas_mm2 (f,); face_centers_mm (f, 3); face_group (f,) int into group_names; paint_mask (f,)
    bool: faces to paint. source: the mesh file's name for messages. degenerate_faces_dropped: zero-area
    faces of the file left out; flipped_faces: faces whose winding was reversed relative to the file.
    """

    mesh: trimesh.Trimesh
    face_normals: np.ndarray
    face_areas_mm2: np.ndarray
    face_centers_mm: np.ndarray
    face_group: np.ndarray
    group_names: tuple[str, ...]
    paint_mask: np.ndarray
    source: str = "part"
    degenerate_faces_dropped: int = 0
    flipped_faces: int = 0

    @property
    def painted_faces(self) -> np.ndarray:
        """(m,) int indices of the painted faces, increasing."""
        return np.flatnonzero(self.paint_mask)

    @property
    def n_faces(self) -> int:
        return len(self.face_areas_mm2)

    @property
    def painted_area_mm2(self) -> float:
        return float(self.face_areas_mm2[self.paint_mask].sum())

    @property
    def extent_mm(self) -> np.ndarray:
        return np.ptp(self.mesh.vertices, axis=0)


# ---------------------------------------------------------------------------------------------- read


def read_mesh(path: str | Path, step_linear_tolerance_mm: float = STEP_LINEAR_TOLERANCE_MM,
              step_angular_tolerance_rad: float = np.radians(STEP_ANGULAR_TOLERANCE_DEG)) -> RawMesh:
    """Read a mesh file (no processing: vertices and faces as stored, in the file's units) with its face
    groups. A CAD file is tessellated within the tolerances and comes in mm, whatever its own unit."""
    path = Path(path)
    if not path.is_file():
        raise GeometryError(f"{path.name}: mesh file not found ({path})")
    cad = path.suffix.lower() in CAD_SUFFIXES
    if cad:
        from opl.geometry.cad import GLB_UNIT_MM, read_cad

        loaded, unit = read_cad(path, step_linear_tolerance_mm, step_angular_tolerance_rad), GLB_UNIT_MM
    else:
        try:
            kwargs = {"split_objects": True} if path.suffix.lower() == ".obj" else {}
            loaded, unit = trimesh.load(str(path), force="scene", process=False, **kwargs), 1.0
        except Exception as exc:  # trimesh raises many kinds on a broken file
            raise GeometryError(f"{path.name}: cannot read the mesh ({type(exc).__name__}: {exc})") from None
    verts, faces, groups, names = [], [], [], []
    offset = 0
    nodes = list(loaded.graph.nodes_geometry)
    for node in nodes:
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = trimesh.transform_points(np.asarray(geom.vertices, dtype=float), transform) * unit
        f = np.asarray(geom.faces, dtype=np.int64)
        verts.append(v)
        faces.append(f + offset)
        groups.append(np.full(len(f), len(names)))
        names.append(str(node) if len(nodes) > 1 else path.stem)
        offset += len(v)
    if not faces:
        return RawMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64), ())
    return RawMesh(np.vstack(verts), np.vstack(faces), np.concatenate(groups), tuple(names))


# ------------------------------------------------------------------------------------------- build


def degenerate_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f,) bool: faces of (nearly) zero area, relative to the square of the mesh's largest extent (any
    length unit)."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    extent = float(np.ptp(v[np.unique(f)], axis=0).max()) if len(f) else 0.0
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return area <= DEGENERATE_AREA_FRACTION * extent**2


def _check_raw(raw: RawMesh, spec: PartSpec, source: str) -> RawMesh:
    v = np.asarray(raw.vertices, dtype=float)
    f = np.asarray(raw.faces)
    if len(f) == 0 or len(v) == 0:
        raise GeometryError(f"{source}: the mesh is empty ({len(v)} vertices, {len(f)} faces)")
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise GeometryError(f"{source}: vertices {v.shape} and faces {f.shape}: want (n, 3) and (f, 3) triangles")
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if len(bad):
        raise GeometryError(
            f"{source}: {len(bad)} vertices are not finite (first: vertex {bad[0]} = {v[bad[0]].tolist()})"
        )
    if f.min() < 0 or f.max() >= len(v):
        raise GeometryError(f"{source}: faces index vertices {f.min()}..{f.max()}, the mesh has {len(v)}")
    extent = float(np.ptp(v[np.unique(f)], axis=0).max()) * spec.unit_mm * spec.scale
    lo, hi = PLAUSIBLE_EXTENT_MM
    if not lo <= extent <= hi:
        hint = ""
        if spec.mesh_path.suffix.lower() in CAD_SUFFIXES:
            hint = "; that is the CAD file's own size, in its own unit: check the file, or set [part] scale"
        elif spec.units == "mm" and extent < lo:
            hint = '; is the mesh in metres? set [part] units = "m"'
        elif spec.units == "m" and extent > hi:
            hint = '; is the mesh in millimetres? set [part] units = "mm"'
        raise GeometryError(
            f"{source}: largest extent {extent:.4g} mm (units = \"{spec.units}\", scale {spec.scale:g}) is "
            f"implausible for a part (want {lo:g} to {hi:g} mm){hint}"
        )
    degenerate = degenerate_faces(v, f)
    if degenerate.any():
        idx = np.flatnonzero(degenerate)
        if not spec.drop_degenerate_faces:
            raise GeometryError(
                f"{source}: {len(idx)} degenerate faces (zero area; first: face {idx[0]}); fix the mesh or set "
                f"[part] drop_degenerate_faces = true (the default) to leave them out"
            )
        keep = ~degenerate
        if not keep.any():
            raise GeometryError(f"{source}: every face is degenerate (zero area)")
        return RawMesh(v, f[keep], np.asarray(raw.face_group)[keep], raw.group_names)
    return RawMesh(v, f, np.asarray(raw.face_group), raw.group_names)


def place_vertices(vertices: np.ndarray, spec: PartSpec) -> np.ndarray:
    """File units -> world mm: scale, rotate (extrinsic x-y-z, rad), translate."""
    if spec.position_mm is None:
        raise ConfigError(f"{spec.mesh_path.name}: [part] position_mm = \"auto\" is chosen for the robot "
                          "first (opl.planning.placement.place_part)")
    rot = Rotation.from_euler("xyz", spec.rotation_rad)
    return rot.apply(np.asarray(vertices, dtype=float) * (spec.unit_mm * spec.scale)) + np.asarray(spec.position_mm)


def paint_mask(
    mesh: trimesh.Trimesh, face_group: np.ndarray, group_names: tuple[str, ...], paint: PaintSpec, source: str
) -> np.ndarray:
    """(f,) bool: the faces that pass every filter of `paint` (see PaintSpec)."""
    n = len(mesh.faces)
    mask = np.ones(n, dtype=bool)
    for key, names in (("groups", paint.groups), ("exclude_groups", paint.exclude_groups)):
        if names is None:
            continue
        unknown = [g for g in names if g not in group_names]
        if unknown:
            raise ConfigError(
                f"{source}: [part.paint] {key}: no face group {unknown[0]!r} in the mesh "
                f"(groups: {', '.join(group_names)})"
            )
    if paint.groups is not None:
        ids = [group_names.index(g) for g in paint.groups]
        mask &= np.isin(face_group, ids)
    if paint.exclude_groups:
        ids = [group_names.index(g) for g in paint.exclude_groups]
        mask &= ~np.isin(face_group, ids)
    normals = np.asarray(mesh.face_normals)
    centers = np.asarray(mesh.triangles_center)
    cos_max = np.cos(paint.max_angle_rad)
    if paint.facing is not None:
        mask &= normals @ np.asarray(paint.facing) > cos_max + 1e-12
    if paint.view_point_mm is not None:
        to_view = np.asarray(paint.view_point_mm) - centers
        dist = np.linalg.norm(to_view, axis=1)
        to_view = to_view / np.where(dist > 0, dist, 1.0)[:, None]
        mask &= np.einsum("ij,ij->i", normals, to_view) > cos_max + 1e-12
        if paint.visible_only and mask.any():
            idx = np.flatnonzero(mask)
            eps = 1e-3 * float(np.ptp(mesh.vertices, axis=0).max())
            origins = centers[idx] + normals[idx] * eps
            hit, ray_idx, _ = mesh.ray.intersects_location(origins, to_view[idx], multiple_hits=False)
            if len(ray_idx):
                # blocked if a hit lies between the face and the view point
                d_hit = np.linalg.norm(hit - origins[ray_idx], axis=1)
                blocked = ray_idx[d_hit < dist[idx][ray_idx] - eps]
                mask[idx[blocked]] = False
    return mask


def build_part(raw: RawMesh, spec: PartSpec, source: str = "part") -> Part:
    """Check, place, orient and mask a raw mesh (pure; see the module docstring)."""
    checked = _check_raw(raw, spec, source)
    dropped = len(raw.faces) - len(checked.faces)
    raw = checked
    world = place_vertices(raw.vertices, spec)
    mesh = trimesh.Trimesh(world, np.asarray(raw.faces, dtype=np.int64), process=True, validate=False)
    if len(mesh.faces) != len(raw.faces):  # merging never drops faces; guard the face-group alignment
        raise GeometryError(f"{source}: {len(raw.faces) - len(mesh.faces)} faces lost while merging vertices")
    flipped = 0
    if spec.orient_faces:
        # before the paint mask: its facing and view-point filters read the normals
        orientation = orient_faces(mesh, view_point_mm=spec.paint.view_point_mm, facing=spec.paint.facing)
        flipped = orientation.flipped_count
        if flipped:  # a mesh that needs no flip stays the same object, byte for byte
            mesh = trimesh.Trimesh(np.asarray(mesh.vertices), orientation.faces, process=False, validate=False)
    mask = paint_mask(mesh, raw.face_group, raw.group_names, spec.paint, source)
    if not mask.any():
        raise GeometryError(f"{source}: no face passes the [part.paint] filters: nothing to paint")
    return Part(
        mesh=mesh,
        face_normals=np.asarray(mesh.face_normals, dtype=float),
        face_areas_mm2=np.asarray(mesh.area_faces, dtype=float),
        face_centers_mm=np.asarray(mesh.triangles_center, dtype=float),
        face_group=np.asarray(raw.face_group, dtype=np.int64),
        group_names=raw.group_names,
        paint_mask=mask,
        source=source,
        degenerate_faces_dropped=dropped,
        flipped_faces=flipped,
    )


def part_from_mesh(mesh: trimesh.Trimesh, paint_mask_: np.ndarray | None = None, source: str = "mesh") -> Part:
    """A Part from a mesh already in world mm (tests, generated shapes), its winding kept as given.
    paint_mask_ default: all faces."""
    spec = PartSpec(mesh_path=Path(source), orient_faces=False)
    raw = RawMesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64),
                  np.zeros(len(mesh.faces), dtype=np.int64), ("mesh",))
    part = build_part(raw, spec, source)
    if paint_mask_ is not None:
        m = np.asarray(paint_mask_, dtype=bool)
        if m.shape != (part.n_faces,) or not m.any():
            raise GeometryError(f"{source}: paint mask shape {m.shape}, want ({part.n_faces},) with a painted face")
        part = replace(part, paint_mask=m)
    return part


def read_part_mesh(spec: PartSpec) -> RawMesh:
    """The raw mesh of a scene's part: `read_mesh` with the part's tessellation keys."""
    return read_mesh(spec.mesh_path, spec.step_linear_tolerance_mm, spec.step_angular_tolerance_rad)


def load_part(scene: Scene) -> Part:
    """Read the scene's mesh and build the Part (the I/O edge of the pipeline)."""
    return build_part(read_part_mesh(scene.part), scene.part, scene.part.mesh_path.name)
