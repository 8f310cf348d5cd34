"""Gun-off moves: everything between strokes (turn-arounds, approach, retreat, patch-to-patch moves).

Each is a chain of ruckig jerk-limited point-to-point joint moves with the gun off (opl.robot.moves)
through the joint path's waypoints (the tool path's lifted points), passed at rest or, where verified
faster, moving; a chain joins the strokes at their ends with matched velocity and acceleration (the
joins are made in opl.robot.timing). With a part mesh, every gun-off chain is checked against the part,
the floor and the arm itself; one that comes within the margin is re-planned along RETRY_ROUTES (lifted
twice as far, then via the robot's home configuration), then, where none clears it, along a free joint
path (`_free_route`: RRT-Connect in opl.robot.free_path), unless a stroke it joins is itself in contact,
and the route with the fewest contacts is kept (JointTrajectory.moves). transition_time_s estimates one
rest-to-rest move between two poses for the planner's sequencing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from opl.errors import TimingError
from opl.robot.joint_path import (
    CORNER_TOLERANCE_MM,
    FLIP_ABOUT_SPRAY,
    JointPath,
    SegmentJoints,
    solve_waypoint,
)
from opl.robot.kinematics import solve_pose
from opl.robot.model import CLEARANCE_MARGIN_MM, RobotModel
from opl.robot.moves import Chain, chain_moves, rest, ruckig_move


# --------------------------------------------------------------------------------------------------
# Moves: ruckig point-to-point, chained through waypoints (opl.robot.moves)


def transition_time_s(robot: RobotModel, pose_from, pose_to, q_from=None,
                      symmetric_footprint: bool = True) -> float:
    """Duration (s) of a rest-to-rest ruckig joint move between two world tcp poses (4, 4) mm.

    The start configuration is the IK solution nearest `q_from` (default: home), the target the one
    nearest the start (also trying the gun turned half a turn about its spray axis when
    `symmetric_footprint`). For the planner's `sequencing_cost = "time"`.
    """
    qa = solve_pose(robot, pose_from, q_near=q_from)
    targets = [np.asarray(pose_to, dtype=float)]
    if symmetric_footprint:
        flipped = targets[0].copy()
        flipped[:3, :3] = flipped[:3, :3] @ FLIP_ABOUT_SPRAY
        targets.append(flipped)
    best, error = math.inf, None
    for target in targets:
        try:
            qb = solve_pose(robot, target, q_near=qa)
        except Exception as exc:  # KinematicsError: try the other orientation
            error = exc
            continue
        move = ruckig_move(robot, rest(qa), rest(qb))
        if move is not None:
            best = min(best, move.duration_s)
    if math.isinf(best):
        if error is not None:
            raise error
        raise TimingError("no ruckig move found between the two poses")
    return best


# --------------------------------------------------------------------------------------------------
# Gun-off stretches of the program, and their clearance


@dataclass(frozen=True)
class GunOffMove:
    """One gun-off stretch of the program: from a stroke (or the program's start) to the next stroke
    (or the program's end), through its waypoints.

    after_stroke / before_stroke: (patch, stroke) of the strokes around it, None at the program's
    start / end. segments: the tool-path segment indices whose waypoints it visits. start_s, duration_s:
    where it lies in the program. waypoints: how many it passes through (at rest or moving).
    route: "planned" (the tool path's waypoints), "lift x2" (lifted twice as far back along the
    spray axis), "lift x2 via home" / "lift x4 via home" (and through the robot's home configuration),
    "direct" (no waypoints: the shortest stay where a stroke it joins is itself in contact), "free path"
    (a collision-free joint path found by search).
    checked: whether it was checked against the obstacles; contact_samples: checked samples (at
    CLEARANCE_CHECK_RATE_HZ, its end states excluded) with a link within the margin (check_collisions
    on the trajectory says which links and how close).
    """

    after_stroke: tuple[int, int] | None
    before_stroke: tuple[int, int] | None
    segments: tuple[int, ...]
    start_s: float
    duration_s: float
    waypoints: int
    route: str = "planned"
    checked: bool = False
    contact_samples: int = 0

    @property
    def message(self) -> str:
        a = "start" if self.after_stroke is None else f"stroke {self.after_stroke[1]} of patch {self.after_stroke[0]}"
        b = "end" if self.before_stroke is None else f"stroke {self.before_stroke[1]} of patch {self.before_stroke[0]}"
        text = (f"gun-off move from {a} to {b} (t = {self.start_s:.2f}-{self.start_s + self.duration_s:.2f} s, "
                f"{self.waypoints} waypoints, {self.route})")
        if self.contact_samples:
            text += f": {self.contact_samples} samples within the margin"
        return text


# Gun-off moves are checked against obstacles at this rate (s^-1).
CLEARANCE_CHECK_RATE_HZ = 100.0
# The lift (mm) of a retried move where the tool path gives none (the planner's default approach_mm).
DEFAULT_LIFT_MM = 100.0
# Retried routes: (name, lift multiple, via the robot's home configuration).
# "direct" (no waypoints) comes last: the shortest stay near the part when no lift clears it.
RETRY_ROUTES = (("lift x2", 2.0, False), ("lift x2 via home", 2.0, True), ("lift x4 via home", 4.0, True),
                ("direct", None, False))


@dataclass
class _Gap:
    """The gun-off stretch between strokes `before` and `after` (indices into the program's strokes)."""

    vias: list  # (q (6,), position_mm (3,), rotation (3, 3), segment index)
    before: int | None = None
    after: int | None = None


def _program(joint_path: JointPath) -> tuple[list[SegmentJoints], list[_Gap]]:
    """Strokes in order and the len(strokes) + 1 gaps around them, each with its gun-off waypoints."""
    strokes: list[SegmentJoints] = []
    gaps = [_Gap([])]
    for seg in joint_path.segments:
        if seg.kind == "stroke":
            gaps[-1].after = len(strokes)
            strokes.append(seg)
            gaps.append(_Gap([], before=len(strokes) - 1))
        else:
            for k in range(len(seg.q)):
                via = (np.asarray(seg.q[k], dtype=float), seg.positions_mm[k], seg.rotations[k], seg.segment_index)
                if not (gaps[-1].vias and np.allclose(via[0], gaps[-1].vias[-1][0], atol=1e-9)):
                    gaps[-1].vias.append(via)
    return strokes, gaps


def _lift_of(position_mm, stroke_end: tuple[np.ndarray, np.ndarray]) -> float:
    """How far `position_mm` lies back along the spray axis of a stroke end (position, rotation), or 0
    if it is not on that axis (within CORNER_TOLERANCE_MM)."""
    p, r = stroke_end
    d = np.asarray(position_mm, dtype=float) - p
    along = -float(d @ r[:, 2])
    off = float(np.linalg.norm(d + along * r[:, 2]))
    return along if along > 0 and off < CORNER_TOLERANCE_MM else 0.0


class GapRouter:
    """`_gap_route` for one program's gaps as a callable object, for a map-like callable to send once: it
    opens its ClearanceChecker (robot, part, floor, margin) on its first call in a process and keeps it
    open there, or uses the one it is given (`checker`, this process's); the checker does not travel."""

    def __init__(self, robot: RobotModel, part_mesh, floor: bool, margin_mm: float, lift_mm: float,
                 checker=None) -> None:
        self.robot, self.part_mesh, self.floor, self.margin_mm, self.lift_mm = robot, part_mesh, floor, margin_mm, lift_mm
        self._checker = checker

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_checker": None}

    def __call__(self, item: tuple) -> tuple[str, Chain, int]:
        if self._checker is None:
            self._checker = _open_checker(self.robot, self.part_mesh, self.floor, self.margin_mm)
        return _gap_route(item, self.robot, self._checker, self.lift_mm)


def _clear_moves(robot: RobotModel, checker, chains: dict, ends, strokes: list[SegmentJoints],
                 gaps: list[_Gap], part_mesh=None, floor: bool = False, margin_mm: float = CLEARANCE_MARGIN_MM,
                 map=None) -> tuple[dict[int, str], dict[int, int]]:
    """Check every gun-off chain with `checker` (a collision.ClearanceChecker on part_mesh, floor and
    margin_mm) and re-plan the ones in contact (in place in `chains`): the planned route, then
    RETRY_ROUTES, keeping the one with the fewest contact samples. Where a stroke a chain joins is itself
    in contact no lift clears it; only the direct move is tried then. Returns the route name and the
    contact samples per gap. map: a map-like callable map(fn, items) -> list that may share the gaps out
    (a process other than this one opens a checker of its own)."""
    lift_default = _planned_lift(strokes, gaps) or DEFAULT_LIFT_MM
    order = sorted(chains, key=lambda g: -chains[g].duration_s)  # the longest moves first
    items = [(chains[g], ends(g), gaps[g], {k: strokes[k] for k in (gaps[g].before, gaps[g].after) if k is not None})
             for g in order]
    router = GapRouter(robot, part_mesh, floor, margin_mm, lift_default, checker)
    routed = [router(item) for item in items] if map is None else map(router, items)
    routes, found = {}, {}
    for g, (name, chain, got) in zip(order, routed):
        chains[g], routes[g], found[g] = chain, name, got
    return {g: routes[g] for g in chains}, {g: found[g] for g in chains}


def _gap_route(item: tuple, robot: RobotModel, checker, lift_default: float) -> tuple[str, Chain, int]:
    """One gap of `_clear_moves`: (route name, chain, contact samples) of the route kept."""
    chain, (start, end), gap, strokes = item
    found = _chain_contacts(checker, chain)
    name = "planned"
    if found == 0:
        return name, chain, 0
    if checker.in_contact(start[0]) or checker.in_contact(end[0]):
        alternatives = [("direct", np.zeros((0, 6)))] if gap.vias else []
    else:
        alternatives = _retry_routes(robot, strokes, gap, lift_default)
    for alt_name, vias in alternatives:
        alt = chain_moves(robot, start, vias, end)
        if alt is None:
            continue
        got = _chain_contacts(checker, alt, limit=found)
        if got < found:
            chain, name, found = alt, alt_name, got
        if got == 0:
            break
    if found and not (checker.in_contact(start[0]) or checker.in_contact(end[0])):
        alt = _free_route(robot, checker, start, end, strokes, gap, lift_default)
        if alt is not None:
            got = _chain_contacts(checker, alt, limit=found)
            if got < found:
                chain, name, found = alt, "free path", got
    return name, chain, found


# The free route's waypoints are put this close (rad, any joint) along its clear segments when the
# chain through its corners alone, passed moving, comes within the margin.
FREE_ROUTE_STEP_RAD = 0.15


def _free_route(robot: RobotModel, checker, start, end, strokes: dict, gap: _Gap, lift: float) -> Chain | None:
    """A chain along a free joint path (opl.robot.free_path) from the lifted end of the stroke before the
    gap (or its end, or the start state, where the lifted point is not clear) to the lifted start of the
    stroke after it, verified clear at CLEARANCE_CHECK_RATE_HZ; None if no clear chain is found."""
    from opl.robot.free_path import densified, free_path

    ends = _gap_ends(strokes, gap)
    lifted = []
    for s, p, r, q in ends:
        sol = solve_waypoint(robot, p - lift * r[:, 2], r, q, prefer_branch=s.branch)
        lifted.append(None if sol is None or checker.in_contact(sol[0]) else np.asarray(sol[0], dtype=float))
    exit_ = lifted[0] if gap.before is not None else None
    entry = lifted[-1] if gap.after is not None else None
    tried = []
    # from the lifted points first, then from the stroke ends themselves (a clear first edge there)
    for a, b in ((exit_, entry), (None, None)):
        qa = np.asarray(start[0], dtype=float) if a is None else a
        qb = np.asarray(end[0], dtype=float) if b is None else b
        if any(np.array_equal(qa, x) and np.array_equal(qb, y) for x, y in tried):
            continue
        tried.append((qa, qb))
        path = free_path(checker.in_contact, qa, qb, robot.lower_rad, robot.upper_rad)
        if path is None:
            continue
        # the path's points as waypoints, less the stroke ends themselves
        lo, hi = (0 if a is not None else 1), (None if b is not None else -1)
        # the corners passed moving (fastest), then points FREE_ROUTE_STEP_RAD apart passed moving, then
        # the corners at rest with every leg on its straight, checked segment
        for vias, pass_through, straight in ((path[lo:hi], True, False),
                                             (densified(path, FREE_ROUTE_STEP_RAD)[lo:hi], True, False),
                                             (path[lo:hi], False, True)):
            a, b = (start, end) if not straight else (_still(start), _still(end))
            chain = chain_moves(robot, a, vias, b, pass_through=pass_through, straight=straight)
            if chain is not None and _chain_contacts(checker, chain, limit=0) == 0:
                return chain
    return None


def _still(state):
    """A joint state at rest (velocity zero within float noise) with its acceleration zeroed too: a
    stroke joined at rest still ends with toppra's last deceleration, and a leg that starts from it leaves
    its straight, checked joint segment (the join then steps the acceleration, within its limit)."""
    q, qd, qdd = state
    return (q, qd, np.zeros(6)) if np.abs(qd).max() < 1e-9 else state


def _open_checker(robot: RobotModel, part_mesh, floor: bool, margin_mm: float):
    """A ClearanceChecker, open for as long as the process that opened it lives (`GapRouter`)."""
    from opl.robot.collision import ClearanceChecker

    return ClearanceChecker(robot, part_mesh=part_mesh, floor=floor, margin_mm=margin_mm,
                            self_collision=True).__enter__()


def _planned_lift(strokes: list[SegmentJoints], gaps: list[_Gap]) -> float:
    """The largest lift (mm) of any waypoint behind the stroke end it leaves or enters (0 if none)."""
    best = 0.0
    for gap in gaps:
        for v in gap.vias:
            if gap.before is not None:
                s = strokes[gap.before]
                best = max(best, _lift_of(v[1], (s.positions_mm[-1], s.rotations[-1])))
            if gap.after is not None:
                s = strokes[gap.after]
                best = max(best, _lift_of(v[1], (s.positions_mm[0], s.rotations[0])))
    return best


def _gap_ends(strokes, gap: _Gap) -> list[tuple]:
    """(stroke, position (3,), rotation (3, 3), q (6,)) of the stroke ends a gap joins: the end of the
    stroke before it, then the start of the one after (either may be missing)."""
    ends = []
    if gap.before is not None:
        s = strokes[gap.before]
        ends.append((s, s.positions_mm[-1], s.rotations[-1], s.q[-1]))
    if gap.after is not None:
        s = strokes[gap.after]
        ends.append((s, s.positions_mm[0], s.rotations[0], s.q[0]))
    return ends


def _retry_routes(robot: RobotModel, strokes: list[SegmentJoints], gap: _Gap, lift_default: float):
    """(name, waypoints (k, 6)) of the RETRY_ROUTES for one gap, those whose lifted points are reachable."""
    ends = _gap_ends(strokes, gap)
    lift = 0.0
    on_axis = []
    for v in gap.vias:
        lifts = [_lift_of(v[1], (p, r)) for _, p, r, _ in ends]
        on_axis.append(max(lifts, default=0.0) > 0)
        lift = max([lift] + lifts)
    lift = lift or lift_default
    fixed = [v[0] for v, ax in zip(gap.vias, on_axis) if not ax]
    for name, factor, via_home in RETRY_ROUTES:
        if factor is None:
            if gap.vias:
                yield name, np.zeros((0, 6))
            continue
        lifted = []
        for s, p, r, q in ends:
            sol = solve_waypoint(robot, p - factor * lift * r[:, 2], r, q, prefer_branch=s.branch)
            lifted.append(None if sol is None else sol[0])
        if any(q is None for q in lifted):
            continue
        exit_ = lifted[:1] if gap.before is not None else []
        entry = lifted[-1:] if gap.after is not None else []
        middle = [robot.home_q_rad] if via_home else fixed
        vias = []
        for q in exit_ + middle + entry:
            if not (vias and np.allclose(q, vias[-1], atol=1e-9)):
                vias.append(np.asarray(q, dtype=float))
        yield name, np.array(vias).reshape(-1, 6)


def _chain_contacts(checker, chain: Chain, limit: int | None = None) -> int:
    """Samples with a link within the margin along a chain at CLEARANCE_CHECK_RATE_HZ, its end states
    excluded; counting stops past `limit`."""
    n = int(math.ceil(chain.duration_s * CLEARANCE_CHECK_RATE_HZ))
    if n < 2:
        return 0
    q, _, _ = chain.evaluate(np.linspace(0.0, chain.duration_s, n + 1)[1:-1])
    count = 0
    for qi in q:
        if checker.in_contact(qi):
            count += 1
            if limit is not None and count > limit:
                break
    return count
