"""Where a part goes in front of the robot: `[part] position_mm = "auto"` (the default).

The part keeps its orientation (`rotation_deg`); only its position is chosen. Candidates put the part's
bounding box centred on the robot's y = 0 plane, its near side at a distance in front of the robot (+x)
and its bottom at a height above the floor; each is scored by the share of the area to paint whose
nozzle pose (the standoff out along the face normal, the gun spraying into the face) the arm reaches on
some IK branch inside its joint limits. A coarse grid, then a finer one around the best, and the best
candidate whose mesh keeps HOME_CLEARANCE_MM clear of the robot at its home pose wins. A part of which
nothing can be reached is an error, not an empty program.

The paint filters that depend on where the part is (`view_point_mm`) are applied at each candidate; the
line-of-sight filter (`visible_only`) is left to the run, as it needs ray casts per candidate.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from opl.errors import GeometryError
from opl.geometry.part import _check_raw, paint_mask, read_part_mesh
from opl.robot.kinematics import TWO_PI, inverse_kinematics
from opl.robot.model import CLEARANCE_MARGIN_MM
from opl.scene import Scene

#: Surface samples scored per candidate (the largest first, the rest by a fixed stride): enough for a
#: share to within a point or two, few enough for the whole search to take a fraction of a second.
SCORE_FACES = 400
#: The scored samples are triangles of the surface with no edge longer than this (mm).
SAMPLE_EDGE_MM = 60.0
#: The near side of the part's bounding box: this far in front of the robot's base at least (mm), and
#: the coarse grid's range and step for it and for the bottom's height above the floor.
NEAR_MM = (500.0, 1300.0, 100.0)
BOTTOM_MM = (0.0, 1300.0, 100.0)
#: A face counts as reachable only where its nozzle pose is at least this high: the gun's body, behind the
#: nozzle, needs room above the floor.
NOZZLE_FLOOR_MM = 300.0
#: The fine grid around the best coarse candidate: half its step either way, in this step.
FINE_STEP_MM = 50.0
#: A candidate within this share of the best is as good: the one nearest the grid's middle is kept.
SCORE_TIE = 0.005
#: A part placed automatically keeps this far from the robot at its home pose (mm), where the program
#: starts and ends: twice the collision margin, so that the first and last moves start clear of it.
HOME_CLEARANCE_MM = 2 * CLEARANCE_MARGIN_MM


@dataclass(frozen=True)
class Placement:
    """The chosen position (world mm of the mesh's origin after rotation and scale), the share of the
    scored area to paint the arm reaches there, and how many candidates were tried."""

    position_mm: tuple[float, float, float]
    reachable_fraction: float
    candidates: int


def reachable(robot, centres_mm: np.ndarray, normals: np.ndarray, standoff_mm: float) -> np.ndarray:
    """(n,) bool: the nozzle pose standoff_mm out along each face normal, spraying into the face, has an
    IK branch inside the joint limits (whole turns allowed; the gun's turn about its axis is free) and
    is at least NOZZLE_FLOOR_MM above the floor."""
    n = np.asarray(normals, dtype=float)
    z = -n
    helper = np.where(np.abs(z[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    poses = np.tile(np.eye(4), (len(n), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = x, y, z
    poses[:, :3, 3] = np.asarray(centres_mm, dtype=float) + standoff_mm * n
    q = inverse_kinematics(robot, poses).joints  # (n, 8, 6), NaN where a branch does not exist
    high = poses[:, 2, 3] >= NOZZLE_FLOOR_MM
    lo, hi = robot.lower_rad, robot.upper_rad
    span = hi - lo
    # some whole-turn copy of q lies in [lo, hi] iff (q - lo) mod 2 pi <= hi - lo (or the range is a turn)
    ok = (np.mod(q - lo, TWO_PI) <= span) | (span >= TWO_PI)
    return np.any(np.all(ok & ~np.isnan(q), axis=2), axis=1) & high


def _score_samples(areas: np.ndarray, mask: np.ndarray) -> np.ndarray:
    idx = np.flatnonzero(mask)
    if len(idx) <= SCORE_FACES:
        return idx
    order = idx[np.argsort(-areas[idx], kind="stable")]
    big = order[: SCORE_FACES // 4]
    rest = np.sort(order[SCORE_FACES // 4:])
    return np.concatenate([big, rest[:: max(1, len(rest) // (SCORE_FACES - len(big)))]])


def choose_position(robot, mesh: trimesh.Trimesh, paint, standoff_mm: float, name: str = "part",
                    clear_at_home=None) -> Placement:
    """The best position for a mesh already rotated and scaled (world mm, at its own origin), `paint`
    its PaintSpec. clear_at_home: callable(vertices_mm, faces) -> bool, True where the placed mesh keeps
    clear of the robot at home (default: not checked)."""
    from opl.geometry.samples import sample_surface

    lo, hi = mesh.bounds
    # score on the surface, not on the triangles: a wall of two triangles counts as its area
    samples = sample_surface(mesh, SAMPLE_EDGE_MM)
    centres0, source = samples.points_mm, samples.source_face
    normals = np.asarray(mesh.face_normals, dtype=float)[source]
    areas = samples.areas_mm2
    groups = np.zeros(len(mesh.faces), dtype=np.int64)
    no_rays = replace(paint, visible_only=False)
    y0 = -0.5 * (lo[1] + hi[1])
    tried: dict[tuple[float, float], float] = {}

    def score(near: float, bottom: float) -> float:
        key = (round(near, 6), round(bottom, 6))
        if key not in tried:
            shift = np.array([near - lo[0], y0, bottom - lo[2]])
            moved = trimesh.Trimesh(mesh.vertices + shift, mesh.faces, process=False)
            mask = paint_mask(moved, groups, ("mesh",), no_rays, name)[source]
            faces = _score_samples(areas, mask)
            if len(faces) == 0:
                tried[key] = 0.0
            else:
                ok = reachable(robot, centres0[faces] + shift, normals[faces], standoff_mm)
                tried[key] = float(areas[faces][ok].sum() / areas[faces].sum())
        return tried[key]

    def grid(near_range, bottom_range):
        return [(a, b) for a in np.arange(near_range[0], near_range[1] + 1e-9, near_range[2])
                for b in np.arange(bottom_range[0], bottom_range[1] + 1e-9, bottom_range[2])]

    coarse = grid(NEAR_MM, BOTTOM_MM)
    middle = np.array([0.5 * (NEAR_MM[0] + NEAR_MM[1]), 0.5 * (BOTTOM_MM[0] + BOTTOM_MM[1])])

    def ranked(cands):
        scores = np.array([score(a, b) for a, b in cands])
        best = scores.max()
        # as good as the best: the one nearest the grid's middle (deterministic)
        def key(i):
            tie = bool(scores[i] >= best - SCORE_TIE)
            return (0, float(np.hypot(*(np.array(cands[i]) - middle))), i) if tie else (1, -float(scores[i]), i)

        order = sorted(range(len(cands)), key=key)
        return [(cands[i], scores[i]) for i in order if scores[i] > 0]

    first = ranked(coarse)
    if not first:
        raise GeometryError(f"{name}: nothing of the faces to paint can be reached by the robot anywhere "
                            f"in front of it (tried {len(tried)} positions)")
    (a0, b0), _ = first[0]
    fine = [(a, b) for a, b in grid((a0 - NEAR_MM[2] / 2, a0 + NEAR_MM[2] / 2, FINE_STEP_MM),
                                    (max(BOTTOM_MM[0], b0 - BOTTOM_MM[2] / 2), b0 + BOTTOM_MM[2] / 2, FINE_STEP_MM))]
    for (near, bottom), s in ranked(fine) + first:
        shift = np.array([near - lo[0], y0, bottom - lo[2]])
        if clear_at_home is None or clear_at_home(mesh.vertices + shift, mesh.faces):
            return Placement(tuple(float(v) for v in shift), float(s), len(tried))
    raise GeometryError(f"{name}: every position where the robot reaches the part puts the part into the "
                        "robot at its home pose")


def _clear_at_home(robot, margin_mm: float = 1.0):
    def clear(vertices_mm, faces) -> bool:
        from opl.robot.collision import ClearanceChecker

        with ClearanceChecker(robot, part_mesh=trimesh.Trimesh(vertices_mm, faces, process=False), floor=False,
                              margin_mm=margin_mm) as checker:
            return not checker.contacts(robot.home_q_rad)

    return clear


#: Where open sheets are oriented for the placement search: the part's bounding box put this far in front
#: of the robot (near side, mm) and its bottom this high, centred on y = 0 (the view point is a world point).
ORIENT_NEAR_MM, ORIENT_BOTTOM_MM = 800.0, 300.0


def _oriented(mesh: trimesh.Trimesh, spec) -> trimesh.Trimesh:
    """The local mesh with its faces oriented as `opl.geometry.orientation.orient_faces` orients them at
    load time, the view point taken with the part at a nominal spot in front of the robot."""
    from opl.geometry.orientation import orient_faces

    lo, hi = mesh.bounds
    shift = np.array([ORIENT_NEAR_MM - lo[0], -0.5 * (lo[1] + hi[1]), ORIENT_BOTTOM_MM - lo[2]])
    nominal = trimesh.Trimesh(np.asarray(mesh.vertices) + shift, np.asarray(mesh.faces), process=False,
                              validate=False)
    got = orient_faces(nominal, view_point_mm=spec.paint.view_point_mm, facing=spec.paint.facing)
    if not got.flipped_count:
        return mesh
    return trimesh.Trimesh(np.asarray(mesh.vertices), got.faces, process=False, validate=False)


def place_part(scene: Scene, robot) -> tuple[Scene, Placement | None]:
    """The scene with its part placed for `robot` where its `[part] position_mm` is "auto"
    (`choose_position`), and the Placement; a scene with a position given comes back as it is, with None."""
    spec = scene.part
    if spec.position_mm is not None:
        return scene, None
    raw = _check_raw(read_part_mesh(spec), spec, spec.mesh_path.name)
    rot = Rotation.from_euler("xyz", spec.rotation_rad)
    local = rot.apply(np.asarray(raw.vertices, dtype=float) * (spec.unit_mm * spec.scale))
    mesh = trimesh.Trimesh(local, np.asarray(raw.faces, dtype=np.int64), process=True, validate=False)
    if spec.orient_faces:  # as loading will: the candidates are scored on the faces as they will be painted
        mesh = _oriented(mesh, spec)
    found = choose_position(robot, mesh, spec.paint, scene.standoff_mm, scene.source,
                            _clear_at_home(robot, HOME_CLEARANCE_MM))
    return replace(scene, part=replace(spec, position_mm=found.position_mm)), found


def check_clear_at_home(scene: Scene, robot, mesh) -> None:
    """GeometryError if the placed part (mesh, world mm) intersects the robot at its home pose."""
    if not _clear_at_home(robot)(np.asarray(mesh.vertices), np.asarray(mesh.faces)):
        raise GeometryError(f"{scene.source}: [part] position_mm = {[round(v, 3) for v in scene.part.position_mm]}: "
                            "the part intersects the robot at its home pose; move it out (or leave "
                            "position_mm out to have it placed)")
