"""Reach (`reach_tilt`, where the scene names a robot): a reach test from the scene's robot
(`robot_reach`), and the chosen rasters with every stroke the robot's IK cannot reach tilted about its
travel axis (or pitched along it) until it can (`reachable_rasters`, one `ReachFix` per such stroke).
"""

from __future__ import annotations

from dataclasses import dataclass

from opl.geometry.part import Part
from opl.planning.patterns import with_strokes
from opl.planning.strokes import PatchRaster, Stroke, pitched, tilted
from opl.planning.surface_map import TILTS_RAD, stroke_clear
from opl.scene import Scene
from opl.toolpath import Segment, ToolPath
from opl.workers import Helper


def robot_reach(scene: Scene):
    """A reach test for strokes from the scene's robot: a callable(stroke) -> bool, true when the
    robot's IK (opl.robot.joint_path.solve_toolpath) reaches the whole stroke on one branch within the
    joint limits with the arm clear of itself (opl.robot.collision.SelfClearance); None when the scene
    names no robot."""
    if scene.robot.urdf is None:
        return None
    from opl.errors import KinematicsError
    from opl.robot.collision import shared_self_clearance
    from opl.robot.joint_path import solve_toolpath
    from opl.robot.model import robot_for

    robot = robot_for(scene)
    arm = shared_self_clearance(robot)

    def reach(stroke: Stroke) -> bool:
        seg = Segment("stroke", stroke.positions_mm, stroke.rotations, stroke.speed_mm_s, True, stroke.patch, 0)
        try:
            return not solve_toolpath(robot, ToolPath((seg,)), self_clear=arm.clear,
                                      require_self_clear=True).unreachable
        except KinematicsError:
            return False

    return reach


@dataclass(frozen=True)
class ReachFix:
    """A stroke the robot could not reach along the surface normal: patch, stroke index (in the chosen
    candidate), the tilt used (rad, about the travel axis; None: none worked, the stroke is kept as it
    was), and the pitch (rad, about the footprint's long axis) where a pitch was needed instead."""

    patch: int
    stroke: int
    tilt_rad: float | None
    pitch_rad: float | None = None


def _reaches(stroke: Stroke, reach) -> bool:
    return bool(reach(stroke))


def reachable_rasters(rasters: tuple[PatchRaster, ...], reach, part: Part, tree, scene: Scene,
                      helper: Helper | None = None, shared_reach=None
                      ) -> tuple[tuple[PatchRaster, ...], tuple[ReachFix, ...]]:
    """The chosen rasters with every stroke the robot cannot reach tilted about its travel axis (least
    tilt first, TILTS_RAD) until it is reachable and still clear of the part; the connections between
    strokes follow. A stroke no tilt makes reachable is kept (the robot stages report it). The strokes
    as planned are tested first, shared with the helper (shared_reach: its `reach`)."""
    p = scene.planning
    if helper is None or shared_reach is None:
        helper, shared_reach = Helper(), reach
    flat = [s for r in rasters for s in r.best.strokes]
    reached = iter(helper.map(_reaches, flat, shared_reach))
    out, fixes = [], []
    for r in rasters:
        strokes = list(r.best.strokes)
        changed = False
        for i, s in enumerate(strokes):
            if next(reached):
                continue
            fix = pitch = None
            for tilt in TILTS_RAD[1:]:
                cand = tilted(s, tilt, scene.standoff_mm)
                if stroke_clear(part, tree, cand, scene.standoff_mm, p.min_nozzle_z_mm) and reach(cand):
                    strokes[i], fix, changed = cand, tilt, True
                    break
            if fix is None:  # then lean the spray along the travel (the wrist and gun move along the stroke)
                for angle in TILTS_RAD[1:]:
                    cand = pitched(s, angle, scene.standoff_mm)
                    if stroke_clear(part, tree, cand, scene.standoff_mm, p.min_nozzle_z_mm) and reach(cand):
                        strokes[i], fix, pitch, changed = cand, 0.0, angle, True
                        break
            fixes.append(ReachFix(r.patch.index, i, fix, pitch))
        if changed:
            r = with_strokes(r, strokes, p.approach_mm)
        out.append(r)
    return tuple(out), tuple(fixes)
