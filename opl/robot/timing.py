"""Timing: a JointPath becomes one JointTrajectory sampled at a fixed rate.

Spray strokes run at their constant tool speed (Segment.speed_mm_s): toppra parametrises each stroke's
joint path with the tool speed as a first-order upper bound (x = s_dot^2 <= 1 with the path parameter
s = arc length / speed) plus the joint velocity and acceleration limits, so the speed is exactly the
commanded one wherever the limits allow and lower only where they do not (reported as SpeedShortfall).
Everything between strokes (turn-arounds, approach, retreat, patch-to-patch moves) is a chain of ruckig
jerk-limited point-to-point joint moves with the gun off (opl.robot.moves) through the joint path's
waypoints (the tool path's lifted points), passed at rest or, where verified faster, moving; a chain
joins the strokes at their ends with matched velocity and acceleration. Where no chain can join two
strokes at speed (a move that would overshoot a joint limit), the join speed is halved, down to rest, and
the stroke slows towards that end (reported as a shortfall).
With a part mesh, every gun-off chain is checked against the part and the floor; one that comes within
the margin is re-planned along RETRY_ROUTES (lifted twice as far, then via the robot's home
configuration), unless a stroke it joins is itself in contact, and the route with the fewest contacts is
kept (JointTrajectory.moves).
The program starts and ends at rest (at the robot's home unless told otherwise). It is sampled at a
fixed step, 250 Hz by default (4 ms, the interpolation period of common robot controllers: at 500 mm/s
the tool moves 2 mm per sample); the last sample is padded to the step and holds the final rest pose.

Limits used: TIMING_LIMIT_FRACTION (0.95) of the model's velocity and acceleration limits, and its jerk
limit, so that the resampled trajectory stays inside the true limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import sys
import types

import numpy as np
from scipy.spatial.transform import Rotation


class _Deferred(types.ModuleType):
    """Stands in for a module while toppra imports it; imports the real one on first attribute use."""

    def __getattr__(self, name: str):
        import importlib

        if name.startswith("__"):  # the import system's questions (__path__, ...) while it stands in
            raise AttributeError(name)
        return getattr(importlib.import_module(self.__name__), name)


def _import_toppra() -> None:
    """Import toppra without the matplotlib.pyplot it imports for its plotting helpers (0.4 s of `opl
    run`'s start-up; OPL never calls them, and draws its own plots in the helper process): toppra gets
    stand-ins that import the real modules if it ever uses them. Where matplotlib is loaded already,
    nothing changes; later imports of matplotlib get the real one."""
    hidden = [m for m in ("matplotlib", "matplotlib.pyplot") if m not in sys.modules]
    for m in hidden:
        sys.modules[m] = _Deferred(m)
    if len(hidden) == 2:
        sys.modules["matplotlib"].pyplot = sys.modules["matplotlib.pyplot"]
    try:
        import toppra.algorithm  # noqa: F401
        import toppra.constraint  # noqa: F401
    finally:
        for m in hidden:
            if isinstance(sys.modules.get(m), _Deferred):
                del sys.modules[m]


_import_toppra()
import toppra  # noqa: E402

from opl.errors import ConfigError, TimingError
from opl.robot.kinematics import (
    CORNER_TOLERANCE_MM,
    FLIP_ABOUT_SPRAY,
    JointPath,
    SegmentJoints,
    forward_kinematics,
    solve_pose,
    solve_waypoint,
)
from opl.robot.model import CLEARANCE_MARGIN_MM, TIMING_LIMIT_FRACTION, RobotModel
from opl.robot.moves import Chain, chain_moves, rest, ruckig_move

DEFAULT_SAMPLE_RATE_HZ = 250.0
# A stroke slower than this fraction of its commanded speed is reported as a shortfall.
SPEED_TOLERANCE = 0.01



@dataclass(frozen=True)
class SpeedShortfall:
    """Where a stroke cannot run at its commanded speed within the joint limits.

    start_mm/end_mm: the slowed stretch along the stroke (tcp arc length from its start);
    length_mm: the stroke's length. limiting: the joint limit that binds most there, e.g. "j4 velocity".
    """

    segment_index: int
    patch: int
    stroke: int
    start_mm: float
    end_mm: float
    length_mm: float
    min_speed_mm_s: float
    commanded_mm_s: float
    limiting: str

    @property
    def message(self) -> str:
        pct = 100.0 * (self.min_speed_mm_s / self.commanded_mm_s - 1.0)
        return (f"stroke {self.stroke} of patch {self.patch}: tool speed drops to {self.min_speed_mm_s:.0f} "
                f"mm/s ({pct:+.0f}% of {self.commanded_mm_s:.0f} mm/s) over {self.start_mm:.0f}-"
                f"{self.end_mm:.0f} mm of {self.length_mm:.0f} mm, limited by {self.limiting}")


@dataclass(frozen=True)
class JointTrajectory:
    """The whole robot program, sampled in time.

    time_s (n,) strictly increasing (a fixed step when produced by `time_joint_path`); q, qd, qdd
    (n, 6) rad, rad/s, rad/s^2; gun_on (n,) bool; patch (n,) int, -1 where the gun is off;
    tcp_position_mm (n, 3) and tcp_rotation (n, 3, 3): the tcp pose in the world frame (mm).
    shortfalls: strokes slowed below their commanded speed. sample_rate_hz: nan if not uniform.
    """

    time_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    gun_on: np.ndarray
    patch: np.ndarray
    tcp_position_mm: np.ndarray
    tcp_rotation: np.ndarray
    shortfalls: tuple[SpeedShortfall, ...] = ()
    sample_rate_hz: float = math.nan
    moves: tuple = ()  # GunOffMove per gun-off stretch, in program order (empty when read from a CSV)

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        n = len(t)
        shapes = {"q": (n, 6), "qd": (n, 6), "qdd": (n, 6), "tcp_position_mm": (n, 3), "tcp_rotation": (n, 3, 3)}
        object.__setattr__(self, "time_s", t)
        for name, shape in shapes.items():
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != shape:
                raise ValueError(f"JointTrajectory.{name} has shape {a.shape}, want {shape}")
            object.__setattr__(self, name, a)
        g = np.asarray(self.gun_on, dtype=bool)
        p = np.asarray(self.patch, dtype=int)
        if g.shape != (n,) or p.shape != (n,):
            raise ValueError(f"JointTrajectory gun_on/patch shapes {g.shape}, {p.shape}: want ({n},)")
        object.__setattr__(self, "gun_on", g)
        object.__setattr__(self, "patch", p)

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0]) if len(self.time_s) else 0.0

    @property
    def tcp_quaternion_xyzw(self) -> np.ndarray:
        """(n, 4) tcp orientation quaternions (x, y, z, w), w >= 0."""
        return canonical_quaternions(self.tcp_rotation)


def canonical_quaternions(rotations: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) with w >= 0 for (n, 3, 3) rotation matrices."""
    quat = Rotation.from_matrix(np.asarray(rotations, dtype=float).reshape(-1, 3, 3)).as_quat()
    return np.where(quat[:, 3:4] < 0, -quat, quat)


# --------------------------------------------------------------------------------------------------
# Strokes: toppra with the tool speed as a first-order constraint


class ToolSpeedConstraint(toppra.constraint.LinearConstraint):
    """x = s_dot^2 <= x_max everywhere: with s = arc length / speed, x_max = 1 caps the tool speed."""

    def __init__(self, dof: int, x_max: float = 1.0):
        super().__init__()
        self.dof = dof
        self.x_max = x_max

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        xbound = np.column_stack([np.zeros(len(gridpoints)), np.full(len(gridpoints), self.x_max)])
        return None, None, None, None, None, None, xbound


@dataclass(frozen=True)
class _StrokeTiming:
    """A timed stroke: path parameter s (seconds at nominal speed) at grid points, s_dot there, times."""

    seg: SegmentJoints
    spline: toppra.SplineInterpolator
    s: np.ndarray
    sd: np.ndarray
    t: np.ndarray
    sdd: np.ndarray  # (N,) constant within each grid interval

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd (m, 6) at times t (m,) from the stroke's start."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.t[-1])
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.sdd) - 1)
        dt = t - self.t[i]
        u = self.sdd[i]
        s = np.minimum(self.s[i] + self.sd[i] * dt + 0.5 * u * dt * dt, self.s[-1])
        sd = self.sd[i] + u * dt
        d1, d2 = self.spline(s, 1), self.spline(s, 2)
        return self.spline(s), d1 * sd[:, None], d2 * (sd * sd)[:, None] + d1 * u[:, None]

    def state(self, at_end: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, qd, qdd = self.evaluate(np.array([self.t[-1] if at_end else 0.0]))
        return q[0], qd[0], qdd[0]


def _stroke_path(seg: SegmentJoints) -> toppra.SplineInterpolator:
    """The stroke's joint path as a cubic spline of s = arc length / speed (s), knots at the samples."""
    arc = seg.arc_mm
    keep = np.concatenate([[True], np.diff(arc) > 1e-6])
    s = arc[keep] / seg.speed_mm_s
    if len(s) < 2:
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: length {arc[-1]:.3g} mm is too short to time")
    return toppra.SplineInterpolator(s, seg.q[keep], bc_type="not-a-knot" if len(s) > 3 else "natural")


def time_stroke(robot: RobotModel, seg: SegmentJoints, start_fraction: float = 1.0,
                end_fraction: float = 1.0) -> _StrokeTiming:
    """Time one stroke at its commanded speed, slower only where the joint limits require it.

    start_fraction/end_fraction: the largest speed to enter/leave with, as a fraction of the commanded
    speed (0: from/to rest); the stroke enters and leaves as fast as that and the limits allow.
    """
    path = _stroke_path(seg)
    s = path.ss_waypoints
    vlim = robot.velocity_rad_s * TIMING_LIMIT_FRACTION
    alim = robot.acceleration_rad_s2 * TIMING_LIMIT_FRACTION
    constraints = [
        toppra.constraint.JointVelocityConstraint(np.column_stack([-vlim, vlim])),
        toppra.constraint.JointAccelerationConstraint(np.column_stack([-alim, alim])),
        ToolSpeedConstraint(6),
    ]
    algo = toppra.algorithm.TOPPRA(constraints, path, gridpoints=s, solver_wrapper="seidel",
                                   parametrizer="ParametrizeConstAccel")
    x_feasible = algo.compute_feasible_sets()
    if np.isnan(x_feasible).any():
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: no feasible speed along the stroke")
    def attempt(sd_end: float):
        k = algo.compute_controllable_sets(sd_end, sd_end)
        if np.isnan(k).any():
            return None
        sd_start = math.sqrt(max(0.0, min(start_fraction ** 2, x_feasible[0, 1], k[0, 1])))
        _, sd, _ = algo.compute_parameterization(sd_start, sd_end)
        return None if sd is None or np.isnan(sd).any() else sd

    # The fastest end speed (up to the commanded one) from which the stroke can still be timed.
    hi = math.sqrt(max(0.0, min(end_fraction ** 2, x_feasible[-1, 1])))
    sd = attempt(hi)
    if sd is None:
        lo, sd = 0.0, attempt(0.0)
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            trial = attempt(mid)
            if trial is None:
                hi = mid
            else:
                lo, sd = mid, trial
    if sd is None:
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: toppra found no parametrisation")
    sd = np.maximum(np.asarray(sd, dtype=float), 0.0)
    ds = np.diff(s)
    vsum = sd[:-1] + sd[1:]
    if np.any(vsum <= 0):
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: the tool stops inside the stroke")
    t = np.concatenate([[0.0], np.cumsum(2.0 * ds / vsum)])
    sdd = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)
    return _StrokeTiming(seg, path, s, sd, t, sdd)


def _shortfalls(robot: RobotModel, st: _StrokeTiming) -> list[SpeedShortfall]:
    seg = st.seg
    slow = st.sd < 1.0 - SPEED_TOLERANCE
    if not slow.any():
        return []
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], slow.astype(int), [0]])))
    d1, d2 = st.spline(st.s, 1), st.spline(st.s, 2)
    sdd_node = np.concatenate([st.sdd, st.sdd[-1:]])
    vel = np.abs(d1 * st.sd[:, None]) / robot.velocity_rad_s
    acc = np.abs(d2 * (st.sd ** 2)[:, None] + d1 * sdd_node[:, None]) / robot.acceleration_rad_s2
    for a, b in zip(edges[::2], edges[1::2]):
        lo, hi = max(a - 1, 0), min(b, len(st.s) - 1)
        v_ratio, a_ratio = vel[lo:hi + 1].max(axis=0), acc[lo:hi + 1].max(axis=0)
        jv, ja = int(np.argmax(v_ratio)), int(np.argmax(a_ratio))
        limiting = (f"j{jv + 1} velocity" if v_ratio[jv] >= a_ratio[ja] else f"j{ja + 1} acceleration")
        out.append(SpeedShortfall(
            segment_index=seg.segment_index, patch=seg.patch, stroke=seg.stroke,
            start_mm=float(st.s[a] * seg.speed_mm_s), end_mm=float(st.s[b - 1] * seg.speed_mm_s),
            length_mm=float(st.s[-1] * seg.speed_mm_s), min_speed_mm_s=float(st.sd[a:b].min() * seg.speed_mm_s),
            commanded_mm_s=seg.speed_mm_s, limiting=limiting))
    return out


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
# The whole program


@dataclass(frozen=True)
class GunOffMove:
    """One gun-off stretch of the program: from a stroke (or the program's start) to the next stroke
    (or the program's end), through its waypoints.

    after_stroke / before_stroke: (patch, stroke) of the strokes around it, None at the program's
    start / end. segments: the tool-path segment indices whose waypoints it visits. start_s, duration_s:
    where it lies in the program. waypoints: how many it passes through (at rest or moving).
    route: "planned" (the tool path's waypoints), "lift x2" (lifted twice as far back along the
    spray axis), "lift x2 via home" / "lift x4 via home" (and through the robot's home configuration),
    "direct" (no waypoints: the shortest stay where a stroke it joins is itself in contact).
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


def time_joint_path(robot: RobotModel, joint_path: JointPath,
                    sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, q_start=None,
                    end_at_home: bool = True, part_mesh=None, floor: bool | None = None,
                    margin_mm: float = CLEARANCE_MARGIN_MM, helper=None) -> JointTrajectory:
    """Time `joint_path` into one JointTrajectory sampled every 1 / sample_rate_hz seconds.

    The program starts at rest at `q_start` (default: home) and ends at rest at home (or at its last
    pose when `end_at_home` is False). Strokes keep their commanded tool speed except where a joint
    limit forbids it (JointTrajectory.shortfalls). Gun-off moves pass through the joint path's waypoints
    (opl.robot.moves). With `part_mesh` (trimesh-like, world mm) each gun-off move is checked against
    it and the floor (`floor`, default: with a part) at CLEARANCE_CHECK_RATE_HZ; a move with a link
    within `margin_mm` is re-planned along RETRY_ROUTES and the route with the fewest contacts kept
    (JointTrajectory.moves says which, and what remains). Raises TimingError if a piece cannot be timed.
    helper: an opl.workers.Helper that checks a share of the moves (the trajectory is the same without).
    """
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ConfigError(f"sample_rate_hz = {sample_rate_hz} must be > 0")
    q_start = robot.home_q_rad if q_start is None else np.asarray(q_start, dtype=float)
    if not robot.within_limits(q_start)[0]:
        raise ConfigError(f"q_start = {np.round(q_start, 4).tolist()} rad is outside the joint limits")
    strokes, gaps = _program(joint_path)
    check = part_mesh is not None or bool(floor)
    use_floor = part_mesh is not None if floor is None else bool(floor)
    shared = None
    if check and helper is not None and helper.parallel:  # the helper opens its checker while the moves are made
        shared = helper.share_call("timing.checker", _open_checker, robot, part_mesh, use_floor, margin_mm)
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
    timed = {k: time_stroke(robot, strokes[k], *moving[k]) for k in range(len(strokes))}

    def ends(g: int):
        gap = gaps[g]
        start = rest(q_start) if gap.before is None else timed[gap.before].state(True)
        end = target_end if gap.after is None else timed[gap.after].state(False)
        return start, end

    chains: dict[int, Chain] = {}
    retry = False
    for attempt in range(12 * len(gaps) + 2):  # each retry slows one join; a stroke end has ~6 steps to rest
        chains, retry = {}, False
        for g, gap in enumerate(gaps):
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
            break
    if retry:
        raise TimingError("no jerk-limited moves join the strokes even with every join slowed to rest")
    routes, found = {g: "planned" for g in chains}, {}
    if check and chains:
        from opl.robot.collision import ClearanceChecker  # PyBullet only where obstacles are checked

        with ClearanceChecker(robot, part_mesh=part_mesh, floor=use_floor, margin_mm=margin_mm,
                              self_collision=True) as checker:
            if shared is not None:
                helper.set_local(shared.key, checker)
            routes, found = _clear_moves(robot, checker, chains, ends, strokes, gaps, helper, shared)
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
    return _sample(robot, pieces, q_start, sample_rate_hz, shortfalls, tuple(reports))


def _clear_moves(robot: RobotModel, checker, chains: dict, ends, strokes: list[SegmentJoints],
                 gaps: list[_Gap], helper=None, shared_checker=None) -> tuple[dict[int, str], dict[int, int]]:
    """Check every gun-off chain with `checker` (a collision.ClearanceChecker) and re-plan the ones in
    contact (in place in `chains`): the planned route, then RETRY_ROUTES, keeping the one with the
    fewest contact samples. Where a stroke a chain joins is itself in contact no lift clears it; only
    the direct move is tried then. Returns the route name and the contact samples per gap. The gaps are
    shared with `helper` (an opl.workers.Helper; shared_checker: its checker)."""
    from opl.workers import Helper

    if helper is None or shared_checker is None:
        helper, shared_checker = Helper(), checker
    lift_default = _planned_lift(strokes, gaps) or DEFAULT_LIFT_MM
    order = sorted(chains, key=lambda g: -chains[g].duration_s)  # the longest moves first
    items = [(chains[g], ends(g), gaps[g], {k: strokes[k] for k in (gaps[g].before, gaps[g].after) if k is not None})
             for g in order]
    routes, found = {}, {}
    for g, (name, chain, got) in zip(order, helper.map(_gap_route, items, robot, shared_checker, lift_default)):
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
    return name, chain, found


def _open_checker(robot: RobotModel, part_mesh, floor: bool, margin_mm: float):
    """A ClearanceChecker for the helper process, open for as long as it lives."""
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


def _retry_routes(robot: RobotModel, strokes: list[SegmentJoints], gap: _Gap, lift_default: float):
    """(name, waypoints (k, 6)) of the RETRY_ROUTES for one gap, those whose lifted points are reachable."""
    ends = []
    lift = 0.0
    if gap.before is not None:
        s = strokes[gap.before]
        ends.append((s, s.positions_mm[-1], s.rotations[-1], s.q[-1]))
    if gap.after is not None:
        s = strokes[gap.after]
        ends.append((s, s.positions_mm[0], s.rotations[0], s.q[0]))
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


def _sample(robot: RobotModel, pieces: list, q_start, rate: float, shortfalls, moves=()) -> JointTrajectory:
    durations = np.array([p[0].duration_s for p in pieces])
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    total = float(starts[-1])
    n = int(math.ceil(total * rate - 1e-9)) + 1
    t = np.arange(n) / rate
    q, qd, qdd = np.empty((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
    gun = np.zeros(n, dtype=bool)
    patch = np.full(n, -1, dtype=int)
    if not pieces:
        q[:] = q_start
    which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, max(len(pieces) - 1, 0))
    for k, (piece, gun_on, pid) in enumerate(pieces):
        sel = np.flatnonzero((which == k) & (t <= total))
        if sel.size:
            q[sel], qd[sel], qdd[sel] = piece.evaluate(t[sel] - starts[k])
            gun[sel], patch[sel] = gun_on, pid
    if pieces:
        tail = t > total  # padding to the fixed step: hold the final state (at rest)
        if tail.any():
            q_end, _, _ = pieces[-1][0].evaluate(np.array([pieces[-1][0].duration_s]))
            q[tail], qd[tail], qdd[tail] = q_end[0], 0.0, 0.0
    poses = forward_kinematics(robot, q)
    return JointTrajectory(time_s=t, q=q, qd=qd, qdd=qdd, gun_on=gun, patch=patch,
                           tcp_position_mm=poses[:, :3, 3], tcp_rotation=poses[:, :3, :3],
                           shortfalls=shortfalls, sample_rate_hz=rate, moves=moves)
