"""Reach (`reach_tilt`, where the scene names a robot): a reach test from the scene's robot
(`robot_reach`), and the chosen rasters with every stroke the robot's IK cannot reach tilted about its
travel axis (or pitched along it) until it can (`reachable_rasters`, one `ReachFix` per such stroke).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from opl.geometry.part import Part
from opl.planning.patterns import with_strokes
from opl.planning.strokes import PatchRaster, Stroke, pitched, tilted
from opl.planning.surface_map import TILTS_RAD, stroke_clear
from opl.scene import Scene
from opl.toolpath import Segment, ToolPath
from opl.workers import Helper


class StrokeReach:
    """The reach test of a scene's robot: `check(stroke)` is "" when the robot's IK
    (opl.robot.joint_path.solve_toolpath) reaches the whole stroke on one branch within the joint limits
    with the arm clear of itself (opl.robot.collision.SelfClearance) and, given the part, with no link
    within the collision margin of the part or the floor (opl.robot.collision.ClearanceChecker) along it; else
    "unreachable" or "contact". Called, it says whether the check passed."""

    def __init__(self, robot, part_mesh=None):
        from opl.robot.collision import ArmClearance, shared_self_clearance

        self.robot = robot
        from opl.robot.model import PLANNED_CLEARANCE_MM

        self.arm = shared_self_clearance(robot, PLANNED_CLEARANCE_MM)
        self.clearance = None if part_mesh is None else ArmClearance(robot, part_mesh, PLANNED_CLEARANCE_MM,
                                                                      arm=self.arm)

    def check(self, stroke: Stroke) -> str:
        from opl.errors import KinematicsError
        from opl.robot.joint_path import solve_toolpath

        seg = Segment("stroke", stroke.positions_mm, stroke.rotations, stroke.speed_mm_s, True, stroke.patch, 0)
        try:
            jp = solve_toolpath(self.robot, ToolPath((seg,)), self_clear=self.arm.clear, require_self_clear=True)
        except KinematicsError:
            return "unreachable"
        if jp.unreachable:
            return "unreachable"
        if self.clearance is not None and self.clearance.touches_obstacle(jp.segments[0].q):
            return "contact"
        return ""

    def __call__(self, stroke: Stroke) -> bool:
        return self.check(stroke) == ""


def robot_reach(scene: Scene, part: Part | None = None) -> StrokeReach | None:
    """The scene's robot's reach test (`StrokeReach`), checked against `part` where given; None when the
    scene names no robot."""
    if scene.robot.urdf is None:
        return None
    from opl.robot.model import robot_for

    return StrokeReach(robot_for(scene), None if part is None else part.mesh)


@dataclass(frozen=True)
class ReachFix:
    """A stroke the robot could not reach along the surface normal: patch, stroke index (in the chosen
    candidate), the tilt used (rad, about the travel axis; None: none worked: the stroke is marked
    unreachable, or left out where only contact stood in the way),
    and the pitch (rad, about the footprint's long axis) where a pitch was needed instead. reason: what the
    reach test found for the stroke as planned ("unreachable": outside the joint limits or only with the
    arm in itself; "contact": only with the arm touching the part or the floor)."""

    patch: int
    stroke: int
    tilt_rad: float | None
    pitch_rad: float | None = None
    dropped: bool = False  # reachable only with the arm touching the part: left out of the program
    reason: str = ""


def _reaches(stroke: Stroke, reach: StrokeReach) -> str:
    return reach.check(stroke)


def reachable_rasters(rasters: tuple[PatchRaster, ...], reach, part: Part, tree, scene: Scene,
                      helper: Helper | None = None, shared_reach=None
                      ) -> tuple[tuple[PatchRaster, ...], tuple[ReachFix, ...]]:
    """The chosen rasters with every stroke the robot cannot reach tilted about its travel axis (least
    tilt first, TILTS_RAD) until it is reachable and still clear of the part; the connections between
    strokes follow. A stroke no tilt or pitch makes reachable is marked (Stroke.reachable False), so that
    the speed fit lets its neighbours paint what they can of its strip instead of counting on film it
    will never lay, and kept for the robot stages to report; one the arm reaches only through the part
    is left out (ReachFix.dropped), and a raster left without strokes is left out too. The strokes as planned are tested first, shared with the helper
    (shared_reach: its `reach`)."""
    p = scene.planning
    if helper is None or shared_reach is None:
        helper, shared_reach = Helper(), reach
    flat = [s for r in rasters for s in r.best.strokes]
    reached = iter(helper.map(_reaches, flat, shared_reach))
    out, fixes = [], []
    for r in rasters:
        strokes = list(r.best.strokes)
        changed = False
        drop = []
        for i, s in enumerate(strokes):
            why = next(reached)
            if not why:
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
            if fix is None and why == "contact":
                drop.append(i)
            elif fix is None:
                strokes[i], changed = replace(s, reachable=False), True
            fixes.append(ReachFix(r.patch.index, i, fix, pitch, dropped=fix is None and why == "contact", reason=why))
        if drop:
            strokes = [st for i, st in enumerate(strokes) if i not in drop]
            changed = True
            if not strokes:
                continue
        if changed:
            r = with_strokes(r, strokes, p.approach_mm)
        out.append(r)
    return tuple(out), tuple(fixes)
