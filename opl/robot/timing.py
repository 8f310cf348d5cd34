"""Timing: a JointPath becomes one JointTrajectory sampled at a fixed rate.

Spray strokes run at their constant tool speed (Segment.speed_mm_s): toppra parametrises each stroke's
joint path with the tool speed as a first-order upper bound (x = s_dot^2 <= 1 with the path parameter
s = arc length / speed) plus the joint velocity and acceleration limits, so the speed is exactly the
commanded one wherever the limits allow and lower only where they do not (reported as SpeedShortfall;
opl.robot.stroke_timing).
Everything between strokes (turn-arounds, approach, retreat, patch-to-patch moves) is a chain of ruckig
jerk-limited point-to-point joint moves with the gun off (opl.robot.moves) through the joint path's
waypoints (the tool path's lifted points), passed at rest or, where verified faster, moving; a chain
joins the strokes at their ends with matched velocity and acceleration. Where no chain can join two
strokes at speed (a move that would overshoot a joint limit), the join speed is halved, down to rest, and
the stroke slows towards that end (reported as a shortfall).
With a part mesh, every stroke's joint path is checked first against the part, the floor and the arm
itself: a stroke in contact is left out (JointTrajectory.skipped) and its ends are not passed. Every
gun-off chain is checked too; one that comes within the margin is re-planned along RETRY_ROUTES
(opl.robot.gun_off: lifted twice as far, then via the robot's home configuration), then on a free joint
path, and the route with the fewest contacts is kept (JointTrajectory.moves); where none clears a gap,
the strokes around it are joined at rest (a stroke end running in at speed can carry the arm into the
part before any route turns it away) and the gap is routed again.
The program starts and ends at rest (at the robot's home unless told otherwise). It is sampled at a
fixed step, 250 Hz by default (4 ms, the interpolation period of common robot controllers: at 500 mm/s
the tool moves 2 mm per sample); the last sample is padded to the step and holds the final rest pose.

Limits used: TIMING_LIMIT_FRACTION (0.95) of the model's velocity and acceleration limits, and its jerk
limit, so that the resampled trajectory stays inside the true limits.
"""

from __future__ import annotations

import math

import numpy as np

from opl.errors import ConfigError, TimingError
from opl.robot.gun_off import GunOffMove, _clear_moves, _Gap, _program
from opl.robot.joint_path import JointPath
from opl.robot.model import CLEARANCE_MARGIN_MM, RobotModel
from opl.robot.moves import Chain, chain_moves, rest
from opl.robot.stroke_timing import _shortfalls, time_stroke
from opl.robot.trajectory import JointTrajectory, SkippedStroke, _sample

DEFAULT_SAMPLE_RATE_HZ = 250.0
# Every how many of a stroke's joint-path configurations (at most 10 mm or 5 deg apart) are checked for
# contact before it is timed (and the last).
STROKE_CHECK_STRIDE = 2


# --------------------------------------------------------------------------------------------------
# The whole program


def time_joint_path(robot: RobotModel, joint_path: JointPath,
                    sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, q_start=None,
                    end_at_home: bool = True, part_mesh=None, floor: bool | None = None,
                    margin_mm: float = CLEARANCE_MARGIN_MM, map=None, strokes_cleared: bool = False) -> JointTrajectory:
    """Time `joint_path` into one JointTrajectory sampled every 1 / sample_rate_hz seconds.

    The program starts at rest at `q_start` (default: home) and ends at rest at home (or at its last
    pose when `end_at_home` is False). Strokes keep their commanded tool speed except where a joint
    limit forbids it (JointTrajectory.shortfalls). Gun-off moves pass through the joint path's waypoints
    (opl.robot.moves). With `part_mesh` (trimesh-like, world mm) each gun-off move is checked against
    it and the floor (`floor`, default: with a part) at CLEARANCE_CHECK_RATE_HZ (opl.robot.gun_off); a
    move with a link within `margin_mm` is re-planned along RETRY_ROUTES and the route with the fewest
    contacts kept (JointTrajectory.moves says which, and what remains). A stroke that cannot be timed is
    left out (JointTrajectory.skipped) and the arm passes its ends with the gun off; raises TimingError
    only if no gun-off move can join what remains.
    map: a map-like callable, map(fn, items) -> list, that may share out the moves' checks (the
    trajectory is the same without). strokes_cleared: the joint path was solved with a `self_clear` that
    checks the same obstacles at the same margin (opl.robot.collision.ArmClearance on part_mesh): a
    stroke it found clear (SegmentJoints.clear) is not checked again.
    """
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ConfigError(f"sample_rate_hz = {sample_rate_hz} must be > 0")
    q_start = robot.home_q_rad if q_start is None else np.asarray(q_start, dtype=float)
    if not robot.within_limits(q_start)[0]:
        raise ConfigError(f"q_start = {np.round(q_start, 4).tolist()} rad is outside the joint limits")
    strokes, gaps = _program(joint_path)
    check = part_mesh is not None or bool(floor)
    use_floor = part_mesh is not None if floor is None else bool(floor)
    # Program ends: from rest at q_start; to rest at home, or at the last waypoint, or the last stroke's end.
    first, last = gaps[0], gaps[-1]
    if first.vias and np.allclose(first.vias[0][0], q_start, atol=1e-9):
        first.vias = first.vias[1:]
    target_end = None
    if end_at_home:
        target_end = rest(robot.home_q_rad)
        if last.vias and np.allclose(last.vias[-1][0], robot.home_q_rad, atol=1e-9):
            last.vias = last.vias[:-1]
    elif last.vias:
        target_end = rest(last.vias[-1][0])
        last.vias = last.vias[:-1]
    # Joins with the strokes: at the commanded speed unless no move can join them at it; then the join
    # speed is halved (down to rest) on the stroke side(s).
    moving = {k: [1.0, 1.0] for k in range(len(strokes))}
    if strokes and target_end is None:
        moving[len(strokes) - 1][1] = 0.0
    timed, skipped = {}, []
    checker = None
    if check:
        from opl.robot.collision import ClearanceChecker  # PyBullet only where obstacles are checked

        checker = ClearanceChecker(robot, part_mesh=part_mesh, floor=use_floor, margin_mm=margin_mm,
                                   self_collision=True)
    try:
        return _timed_program(robot, strokes, gaps, q_start, target_end, moving, timed, skipped, checker,
                              part_mesh, use_floor, margin_mm, map, sample_rate_hz, strokes_cleared)
    finally:
        if checker is not None:
            checker.close()


def _stroke_contact(checker, seg, stride: int = STROKE_CHECK_STRIDE) -> str:
    """Why a stroke's joint path cannot be run for contact ("" if it keeps clear): the first of every
    `stride`-th configuration (and the last) with a link within the checker's margin of an obstacle."""
    q = np.asarray(seg.q, dtype=float)
    for k in [*range(0, len(q) - 1, stride), len(q) - 1]:
        if checker.in_contact(q[k]):
            found = checker.contacts(q[k])
            what = "an obstacle" if not found else (
                f"itself ({found[0].obstacle[5:]})" if found[0].obstacle.startswith("self:") else f"the {found[0].obstacle}")
            link = f" ({found[0].link})" if found else ""
            return (f"the arm{link} would come within {checker.margin_mm:.0f} mm of {what} at "
                    f"{float(seg.arc_mm[k]):.0f} mm along it")
    return ""


def _timed_program(robot, strokes, gaps, q_start, target_end, moving, timed, skipped, checker, part_mesh,
                   use_floor, margin_mm, map, sample_rate_hz, strokes_cleared: bool = False) -> JointTrajectory:
    """The body of `time_joint_path` from the strokes' timing on (`checker`: the open ClearanceChecker
    where obstacles are checked, else None)."""
    touching = set()
    for k in range(len(strokes)):
        known = strokes_cleared and strokes[k].clear is True
        why = "" if checker is None or known else _stroke_contact(checker, strokes[k])
        if why:  # never run through the part: the stroke is left out and its ends are not passed either
            seg = strokes[k]
            skipped.append(SkippedStroke(seg.patch, seg.stroke, float(seg.arc_mm[-1]), why))
            touching.add(k)
            continue
        try:
            timed[k] = time_stroke(robot, strokes[k], *moving[k])
        except TimingError as exc:  # one stroke that cannot be timed never ends the run: it is left out
            seg = strokes[k]
            skipped.append(SkippedStroke(seg.patch, seg.stroke, float(seg.arc_mm[-1]),
                                         str(exc).split(": ", 1)[-1]))
    if skipped:
        strokes, gaps, timed, moving = _without(strokes, gaps, timed, moving, touching)
        if strokes and target_end is None and moving[len(strokes) - 1][1] > 0.0:  # the program ends at rest
            moving[len(strokes) - 1][1] = 0.0
            timed[len(strokes) - 1] = time_stroke(robot, strokes[-1], *moving[len(strokes) - 1])

    def ends(g: int):
        gap = gaps[g]
        start = rest(q_start) if gap.before is None else timed[gap.before].state(True)
        end = target_end if gap.after is None else timed[gap.after].state(False)
        return start, end

    # A gap no route clears is never run through: the stroke it leads to is left out (reported) and the
    # gap joins the next one, until every gap clears or no stroke is left to drop.
    while True:
        chains, routes, found = _routed(robot, strokes, gaps, timed, moving, ends, checker, part_mesh, use_floor,
                                        margin_mm, map)
        blocked = [g for g, n in found.items() if n]
        drop = {gaps[g].after if gaps[g].after is not None else gaps[g].before for g in blocked} - {None}
        if not drop or len(drop) >= len(strokes):
            break
        for kk in sorted(drop):
            seg = strokes[kk]
            skipped.append(SkippedStroke(seg.patch, seg.stroke, float(seg.arc_mm[-1]),
                                         "no gun-off move reaches it without the arm touching the part or itself"))
            del timed[kk]
        strokes, gaps, timed, moving = _without(strokes, gaps, timed, moving, drop)
        if strokes and target_end is None and moving[len(strokes) - 1][1] > 0.0:  # the program ends at rest
            moving[len(strokes) - 1][1] = 0.0
            timed[len(strokes) - 1] = time_stroke(robot, strokes[-1], *moving[len(strokes) - 1])
    pieces: list = []
    reports: list[GunOffMove] = []
    clock = 0.0
    for g, gap in enumerate(gaps):
        if g in chains:
            chain = chains[g]
            pieces += [(m, False, -1) for m in chain.moves if m.duration_s > 0]
            count = found.get(g, 0)
            reports.append(GunOffMove(
                after_stroke=None if gap.before is None else (strokes[gap.before].patch, strokes[gap.before].stroke),
                before_stroke=None if gap.after is None else (strokes[gap.after].patch, strokes[gap.after].stroke),
                segments=tuple(sorted({v[3] for v in gap.vias})), start_s=clock, duration_s=chain.duration_s,
                waypoints=len(chain.moves) - 1, route=routes[g], checked=g in found, contact_samples=count))
            clock += chain.duration_s
        if gap.after is not None:
            seg = strokes[gap.after]
            pieces.append((timed[gap.after], seg.gun_on, seg.patch if seg.gun_on else -1))
            clock += timed[gap.after].duration_s
    shortfalls = tuple(sf for k in range(len(strokes)) for sf in _shortfalls(robot, timed[k]))
    return _sample(robot, pieces, q_start, sample_rate_hz, shortfalls, tuple(reports), skipped)


def _routed(robot, strokes, gaps, timed, moving, ends, checker, part_mesh, use_floor, margin_mm, map):
    """The gun-off chains of every gap, checked and re-routed where obstacles are checked (`_clear_moves`):
    (chains, routes, found), found[g] the contact samples left on gap g's route. A stroke that runs into a
    gap at speed can carry the arm into the part before any route can turn it away: where no route cleared
    a gap, the strokes around it are joined at rest (re-timed in `timed`, `moving`) and it is routed again."""
    chains = _join(robot, strokes, gaps, timed, moving, ends, range(len(gaps)))
    routes, found = {g: "planned" for g in chains}, {}
    if checker is None or not chains:
        return chains, routes, found
    routes, found = _clear_moves(robot, checker, chains, ends, strokes, gaps, part_mesh, use_floor, margin_mm, map)
    touched = set()
    for g in (g for g, n in found.items() if n):
        for kk, side in ((gaps[g].before, 1), (gaps[g].after, 0)):
            if kk is not None and moving[kk][side] > 0.0:
                moving[kk][side] = 0.0
                touched.add(kk)
    for kk in touched:
        timed[kk] = time_stroke(robot, strokes[kk], *moving[kk])
    again = [g for g in chains if gaps[g].before in touched or gaps[g].after in touched]
    if again:
        redo = _join(robot, strokes, gaps, timed, moving, ends, again)
        r2, f2 = _clear_moves(robot, checker, redo, ends, strokes, gaps, part_mesh, use_floor, margin_mm, map)
        chains.update(redo)
        routes.update(r2)
        found.update(f2)
    return chains, routes, found


def _join(robot: RobotModel, strokes: list, gaps: list, timed: dict, moving: dict, ends, which) -> dict[int, Chain]:
    """The gun-off chains of the gaps `which` through their waypoints (`chain_moves`). Where no chain can
    join two strokes at speed, the join is slowed (halved, down to rest) and the strokes re-timed (in
    `timed` and `moving`); raises TimingError if even joins at rest give none."""
    which = list(which)
    for attempt in range(12 * len(which) + 2):  # each retry slows one join; a stroke end has ~6 steps to rest
        chains, retry = {}, False
        for g in which:
            gap = gaps[g]
            start, end = ends(g)
            if end is None:
                continue
            chain = chain_moves(robot, start, [v[0] for v in gap.vias], end)
            if chain is None:
                # Fall back to stopping at the join: re-time the neighbouring strokes to end/start at rest.
                changed = False
                for kk, side in ((gap.before, 1), (gap.after, 0)):
                    if kk is not None and moving[kk][side] > 0.0:
                        moving[kk][side] = 0.5 * moving[kk][side] if moving[kk][side] > 0.1 else 0.0
                        timed[kk] = time_stroke(robot, strokes[kk], *moving[kk])
                        changed = True
                if not changed:
                    raise TimingError(f"no jerk-limited move found from {np.round(start[0], 3).tolist()} rad "
                                      f"through {len(gap.vias)} waypoints to {np.round(end[0], 3).tolist()} rad")
                retry = True
                break
            chains[g] = chain
        if not retry:
            return chains
    raise TimingError("no jerk-limited moves join the strokes even with every join slowed to rest")


def _without(strokes: list, gaps: list, timed: dict, moving: dict, touching: set = frozenset()):
    """The program less the strokes that have no timing: the gaps on either side of each become one,
    through the stroke's first and last poses with the gun off (not for the strokes in `touching`, whose
    poses bring the arm into the part). Returns (strokes, gaps, timed, moving), re-indexed."""
    keep = [k for k in range(len(strokes)) if k in timed]
    new_index = {k: i for i, k in enumerate(keep)}
    merged: list[_Gap] = []
    for gap in gaps:
        if merged and gap.before is not None and gap.before not in timed:
            seg = strokes[gap.before]
            ends = [] if gap.before in touching else [
                (np.asarray(seg.q[j], dtype=float), seg.positions_mm[j], seg.rotations[j], seg.segment_index)
                for j in (0, -1)]
            merged[-1].vias += ends + gap.vias
            merged[-1].after = gap.after
        else:
            merged.append(_Gap(list(gap.vias), gap.before, gap.after))
    for gap in merged:
        gap.before = None if gap.before is None else new_index[gap.before]
        gap.after = None if gap.after is None or gap.after not in timed else new_index[gap.after]
    return ([strokes[k] for k in keep], merged, {new_index[k]: timed[k] for k in keep},
            {new_index[k]: moving[k] for k in keep})
