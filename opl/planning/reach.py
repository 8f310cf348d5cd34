"""Reach (`reach_tilt`, where the scene names a robot): a reach test from the scene's robot
(`robot_reach`), and the chosen rasters with every stroke the robot's IK cannot reach tilted about its
travel axis (or pitched along it) until it can (`reachable_rasters`, one `ReachFix` per such stroke);
a stroke that would bring the arm into the part first leans within the planning's tilt cone
(`cone_leans`, `max_gun_tilt_rad`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from opl.geometry.part import Part
from opl.planning.patterns import with_strokes
from opl.planning.strokes import PatchRaster, Stroke, leaned, pitched, tilted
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
    lean_rad: tuple[float, float] | None = None  # (angle, azimuth) of the cone lean that cleared a contact
    aims_mm: np.ndarray | None = None  # (n, 3) the surface points a dropped stroke aimed at (its unpainted area)


def cone_leans(cone_rad: float) -> list[tuple[float, float]]:
    """The leans (angle, azimuth; rad) tried for a stroke that brings the arm into the part, least first:
    half the cone toward the footprint's long axis and the travel, both ways, then the cone's rim in eight
    directions."""
    if cone_rad <= 0.0:
        return []
    quarter = [k * math.pi / 2 for k in (0, 2, 1, 3)]
    eighth = [k * math.pi / 4 for k in (0, 4, 2, 6, 1, 3, 5, 7)]
    return [(0.5 * cone_rad, a) for a in quarter] + [(cone_rad, a) for a in eighth]


def _reaches(stroke: Stroke, reach: StrokeReach) -> str:
    return reach.check(stroke)


def _fixed(item: tuple[Stroke, str], reach: StrokeReach, part: Part, tree, scene: Scene):
    """The first variant of a stroke the reach test failed (item: the stroke and why it failed) that the robot reaches clear of the part:
    (stroke, tilt_rad, pitch_rad, lean_rad), or (None, None, None, None). A stroke in contact leans within the
    tilt cone first (`cone_leans`); then the reach tilts about the travel axis and the pitches along it,
    with their own bounds (those the cone covered already are not tried again)."""
    stroke, why = item
    p = scene.planning

    def ok(cand: Stroke) -> bool:
        return stroke_clear(part, tree, cand, scene.standoff_mm, p.min_nozzle_z_mm) and reach(cand)

    if why == "contact":
        for angle, azimuth in cone_leans(p.max_gun_tilt_rad):
            cand = leaned(stroke, angle, azimuth, scene.standoff_mm)
            if ok(cand):
                return cand, 0.0, None, (angle, azimuth)
    beyond = [a for a in TILTS_RAD[1:] if why != "contact" or abs(a) > p.max_gun_tilt_rad + 1e-9]
    for tilt in beyond:
        cand = tilted(stroke, tilt, scene.standoff_mm)
        if ok(cand):
            return cand, tilt, None, None
    for angle in beyond:  # along the travel: the wrist and gun move along the stroke
        cand = pitched(stroke, angle, scene.standoff_mm)
        if ok(cand):
            return cand, 0.0, angle, None
    return None, None, None, None


def reachable_rasters(rasters: tuple[PatchRaster, ...], reach, part: Part, tree, scene: Scene,
                      helper: Helper | None = None, shared_reach=None, refs: tuple = ()
                      ) -> tuple[tuple[PatchRaster, ...], tuple[ReachFix, ...]]:
    """The chosen rasters with every stroke the robot cannot reach changed until it is (`_fixed`: leaned
    within the tilt cone where the arm would touch the part, tilted about its travel axis, least tilt first,
    TILTS_RAD, or pitched along it) and still clear of the part; the connections between strokes follow.
    A stroke nothing makes reachable is marked (Stroke.reachable False), so that the speed fit lets its
    neighbours paint what they can of its strip instead of counting on film it will never lay, and kept
    for the robot stages to report; one the arm reaches only through the part is left out
    (ReachFix.dropped), and a raster left without strokes is left out too. The strokes as planned are
    tested first, then the variants of those that fail, both shared with the helper (shared_reach: its
    `reach`; refs: its (part, tree))."""
    p = scene.planning
    if helper is None or shared_reach is None:
        helper, shared_reach, refs = Helper(), reach, ()
    refs = refs or (part, tree)
    flat = [s for r in rasters for s in r.best.strokes]
    whys = helper.map(_reaches, flat, shared_reach)
    failing = [k for k, why in enumerate(whys) if why]
    found = dict(zip(failing, helper.map(_fixed, [(flat[k], whys[k]) for k in failing], shared_reach, *refs, scene)))
    out, fixes, k = [], [], 0
    for r in rasters:
        strokes = list(r.best.strokes)
        changed = False
        drop = []
        for i, s in enumerate(strokes):
            why = whys[k]
            k += 1
            if not why:
                continue
            cand, fix, pitch, lean = found[k - 1]
            if cand is not None:
                strokes[i], changed = cand, True
            elif why == "contact":
                drop.append(i)
            else:
                strokes[i], changed = replace(s, reachable=False), True
            dropped = cand is None and why == "contact"
            fixes.append(ReachFix(r.patch.index, i, fix, pitch, dropped=dropped, reason=why, lean_rad=lean,
                                  aims_mm=s.surface_mm if dropped else None))
        if drop:
            strokes = [st for i, st in enumerate(strokes) if i not in drop]
            changed = True
            if not strokes:
                continue
        if changed:
            r = with_strokes(r, strokes, p.approach_mm)
        out.append(r)
    return tuple(out), tuple(fixes)
