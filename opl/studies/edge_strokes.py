"""For the planner (`opl.planning.edges`): the variable-tilt stroke set of a real external edge, the 3D corner
study's layout (`opl.studies.corner3d`, `opl.studies.tilt`) placed in the world frame."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from opl.errors import ConfigError, GeometryError
from opl.gun.models import GunModel
from opl.gun.spacing import periodic_spacing
from opl.studies.corner3d import DIHEDRAL_RANGE_DEG, CornerStroke, CornerStudy, ExternalCorner, _both_faces
from opl.studies.tilt import _TiltProblem, _optimise_tilt
from opl.toolpath import Segment


@dataclass(frozen=True)
class EdgeStrokeSet:
    """Variable-tilt strokes for one external edge, in the world frame.

    segments: one `opl.toolpath.Segment` (kind "stroke", gun on) per stroke: nozzle positions (n, 3) along
    the edge and gun frames (n, 3, 3), moving along each frame's y axis; strokes: the same strokes in the
    cross-section frame (face 1, face 2 or EDGE, offset, tilt, standoff, speed), in segment order;
    raster_start_mm: the distance from the edge at which each face's ordinary vertical raster (spacing
    spacing_mm) should take over; dihedral_rad; section_frame (3, 3): world directions of the cross-section
    axes (columns x: face 1 to face 2, y: along the edge, z: outward bisector); origin_mm: the edge start.
    """

    segments: tuple[Segment, ...]
    strokes: tuple[CornerStroke, ...]
    raster_start_mm: float
    spacing_mm: float
    dihedral_rad: float
    section_frame: np.ndarray
    origin_mm: np.ndarray


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(-1)
    n = float(np.linalg.norm(v)) if v.shape == (3,) else 0.0
    if not (v.shape == (3,) and np.all(np.isfinite(v)) and n > 1e-12):
        raise GeometryError(f"{name} = {v.tolist()} must be a finite non-zero 3-vector")
    return v / n


def section_frame(normal_1, normal_2, edge_direction) -> tuple[np.ndarray, float]:
    """(R (3, 3), dihedral_rad) for an external corner with outward face normals n1, n2 along an edge:
    R's columns are the cross-section axes in the world (x from face 1 towards face 2, y along the edge,
    z the outward bisector), so world = origin + R @ section. The dihedral is pi minus the angle between
    the normals; the faces are taken on the sides that make the corner external."""
    n1, n2 = _unit(normal_1, "normal_1"), _unit(normal_2, "normal_2")
    d = _unit(edge_direction, "edge direction")
    if abs(n1 @ d) > 1e-6 or abs(n2 @ d) > 1e-6:
        raise GeometryError(f"face normals {n1.round(4).tolist()} and {n2.round(4).tolist()} must be normal "
                            f"to the edge direction {d.round(4).tolist()}")
    dihedral = math.pi - math.acos(float(np.clip(n1 @ n2, -1.0, 1.0)))
    lo, hi = DIHEDRAL_RANGE_DEG
    if not (lo - 1e-9 <= math.degrees(dihedral) <= hi + 1e-9):
        raise GeometryError(f"edge dihedral angle {math.degrees(dihedral):.1f} deg is outside [{lo:g}, {hi:g}]")
    z = _unit(n1 + n2, "bisector")
    x = _unit(n2 - n1, "cross direction")
    y = np.cross(z, x)
    return np.column_stack([x, y, z]), dihedral


def edge_strokes(
    edge_start_mm,
    edge_end_mm,
    normal_1,
    normal_2,
    gun: GunModel,
    standoff_mm: float,
    target_mm: float = 0.1,
    spacing_mm: float | None = None,
    speed_mm_s: float | None = None,
    step_mm: float = 10.0,
    optimise: bool = False,
    seed: int = 0,
    map=None,
) -> EdgeStrokeSet:
    """The variable-tilt stroke set for an external edge.

    edge_start_mm, edge_end_mm: (3,) the edge's ends; normal_1, normal_2: outward normals of the two faces;
    gun, standoff_mm: the gun and its nominal standoff; target_mm: film target; spacing_mm, speed_mm_s:
    the faces' raster (default: `opl.gun.spacing.periodic_spacing` at +-2 %); step_mm: pose spacing along each
    stroke. Without `optimise` the strokes are the paper's layout at the nominal standoff and raster speed
    (edge stroke on the bisector, face strokes at k w tilted by the zones' profile); with it the offsets,
    standoffs, tilt profile and speeds come from `variable_tilt_strategy(..., optimise_profiles=True)` for
    this dihedral, with standoffs within +-25 % of standoff_mm and speeds within a factor 3 of the raster
    speed. Raises GeometryError for a degenerate edge or a dihedral outside [60, 150] deg. map: a map-like
    callable, map(fn, items, *args) -> list, that may share out each swarm generation (the result is the
    same without).
    """
    a = np.asarray(edge_start_mm, dtype=float).reshape(-1)
    b = np.asarray(edge_end_mm, dtype=float).reshape(-1)
    if a.shape != (3,) or b.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise GeometryError(f"edge ends {a.tolist()}, {b.tolist()} must be finite 3-vectors")
    length = float(np.linalg.norm(b - a))
    if length < 1e-6:
        raise GeometryError(f"edge from {a.tolist()} to {b.tolist()} has zero length")
    if not (math.isfinite(step_mm) and step_mm > 0):
        raise ConfigError(f"step_mm = {step_mm!r} must be > 0")
    if not (math.isfinite(standoff_mm) and standoff_mm > 0):
        raise ConfigError(f"standoff_mm = {standoff_mm!r} must be > 0")
    rot, dihedral = section_frame(normal_1, normal_2, b - a)
    if spacing_mm is None or speed_mm_s is None:
        r = periodic_spacing(gun, target_mm, tolerance=0.02)
        spacing_mm = r.w_mm if spacing_mm is None else spacing_mm
        speed_mm_s = r.v_mm_s if speed_mm_s is None else speed_mm_s
    study = CornerStudy(gun=gun, corner=ExternalCorner(dihedral), target_mm=target_mm, spacing_mm=spacing_mm,
                        speed_mm_s=speed_mm_s, standoff_mm=standoff_mm,
                        standoff_bounds_mm=(0.75 * standoff_mm, 1.25 * standoff_mm),
                        speed_bounds_mm_s=(speed_mm_s / 3.0, 3.0 * speed_mm_s))
    if optimise:
        problem, opt = _optimise_tilt(study, True, "pso", seed, map)
        p = opt.x
    else:
        problem = _TiltProblem(study, free_zones=False, free_speed=False)
        p = np.r_[spacing_mm, np.full(problem.m + 1, standoff_mm)]
    face1, rest = problem.strokes(p)
    speeds, _ = problem.speeds(face1, rest)
    face1 = [replace(s, speed_mm_s=float(v)) for s, v in zip(face1, speeds)]
    first = float(p[0])
    strokes = _both_faces(face1)
    raster_start = first + problem.m * spacing_mm
    # positions along the edge, moving along +y of each gun frame
    y_world = rot[:, 1]
    forward = (b - a) @ y_world >= 0
    # at most step_mm apart; the relative slack keeps an edge that is a whole number of steps long (to
    # rounding) from gaining one pose, which would shrink every step by 1/n
    s_along = np.linspace(0.0, length, max(int(math.ceil(length / step_mm * (1.0 - 1e-12))) + 1, 2))
    start = a if forward else b
    segments = []
    for i, st in enumerate(strokes):
        apex, frame = st.pose(study.corner)
        world_frame = rot @ frame
        apex_world = start + rot @ np.array([apex[0], 0.0, apex[2]])
        pos = apex_world[None, :] + s_along[:, None] * y_world[None, :]
        segments.append(Segment("stroke", pos, np.broadcast_to(world_frame, (len(pos), 3, 3)).copy(),
                                st.speed_mm_s, True, -1, i))
    return EdgeStrokeSet(tuple(segments), tuple(strokes), float(raster_start), float(spacing_mm), dihedral,
                         rot, start.copy())
