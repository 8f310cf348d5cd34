"""IK of a whole tool path: the JointPath (every stroke on one IK branch, gun-off segments as waypoints).

Poses are world tcp poses in mm, IK branches the eight OPW slots (opl.robot.kinematics). A stroke is
solved on one branch from its first sample to its last, with j1..j6 unwrapped to the nearest neighbour
and shifted by whole turns (j4 +-200 deg, j6 +-400 deg allow two copies) to stay inside the limits. The
branch is chosen per patch: the one that reaches most of its strokes, then the one that keeps farthest
from joint limits and the wrist singularity (capped at a comfort margin), then the one nearest the
previous configuration. A spray footprint is symmetric, so by default a stroke may also be painted with
the gun turned half a turn about its spray axis (x, y -> -x, -y) when that is the more comfortable or
nearer configuration (`SegmentJoints.flipped`).

Gun-off segments (approach, transition, retreat, and turns lifted off the gun plane) become waypoints
for the timing to pass through: the corners of their polylines (`_corners`), less the ends they share
with the neighbouring strokes. A waypoint in the first half of a transition or turn, or on a retreat,
belongs to the stroke before it, the others to the stroke after; each is solved on its stroke's branch
where that branch reaches it within the limits (else on the nearest other one), nearest its neighbour
towards that stroke. A turn in the gun plane (a zigzag's U-turn) has no waypoints: the timing joins the
strokes directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from opl.errors import ConfigError, GeometryError, KinematicsError
from opl.robot.kinematics import (
    N_BRANCHES,
    TWO_PI,
    _TURN_SHIFTS,
    IKBranches,
    _no_branch_reason,
    _shift_into_limits,
    inverse_kinematics,
    poses_from,
)
from opl.robot.model import COMFORT_MARGIN_RAD, MAX_JOINT_STEP_RAD, RobotModel
from opl.toolpath import Segment, ToolPath, arc_length_mm, commanded_speeds_mm_s

# Densification of tool-path segments before IK (the timing spline needs a dense joint path).
DEFAULT_MAX_STEP_MM = 10.0
DEFAULT_MAX_STEP_RAD = math.radians(5.0)
# Gun-off waypoints: samples of an approach/transition/retreat/turn polyline within these of the
# chord and slerp between their neighbours are not corners (not visited).
CORNER_TOLERANCE_MM = 1.0
CORNER_TOLERANCE_RAD = math.radians(2.0)


@dataclass(frozen=True)
class SegmentJoints:
    """One reachable tool-path segment solved on one IK branch.

    segment_index: position in ToolPath.segments. positions_mm (m, 3) and rotations (m, 3, 3): the
    world tcp poses after densifying the segment's samples (steps <= max_step_mm / max_step_rad).
    source_index: (m,) where each dense sample lies along the original samples (i + fraction).
    q: (m, 6) rad. branch: OPW slot. limit_margin_rad: smallest distance of any joint to its limits;
    wrist_angle_rad: smallest |j5| (distance from the wrist singularity), over the segment. flipped: the
    gun is turned half a turn about its spray axis from the planned rotations (symmetric footprint).
    Strokes hold every dense sample; gun-off segments (approach, retreat, transition, lifted turns) their
    waypoints in order (source_index says which original samples), which the timing passes through.
    """

    segment_index: int
    kind: str
    patch: int
    stroke: int
    gun_on: bool
    speed_mm_s: float
    positions_mm: np.ndarray
    rotations: np.ndarray
    source_index: np.ndarray
    q: np.ndarray
    branch: int
    limit_margin_rad: float
    wrist_angle_rad: float
    flipped: bool = False
    clear: bool | None = None  # the solve's `self_clear` verdict on q (None: not asked)
    profile_mm_s: np.ndarray | None = None  # (m,) a stroke's commanded speed at each sample, where it varies

    @property
    def speeds_mm_s(self) -> np.ndarray:
        """(m,) the commanded tool speed at each sample (the stroke's profile, or speed_mm_s throughout)."""
        return commanded_speeds_mm_s(self.speed_mm_s, self.profile_mm_s, len(self.positions_mm))

    @property
    def arc_mm(self) -> np.ndarray:
        """(m,) cumulative tcp path length from the first sample (mm)."""
        return arc_length_mm(self.positions_mm)


@dataclass(frozen=True)
class UnreachableSegment:
    """A segment left out of the joint path, and why.

    samples: indices of the offending original samples (all of them when no single branch covers the
    segment although each sample is reachable). sample_ok: (n,) True where the original sample is
    reachable within the limits on some branch; sample_reasons: (n,) '' where ok.
    """

    segment_index: int
    kind: str
    patch: int
    stroke: int
    samples: tuple[int, ...]
    reason: str
    sample_ok: np.ndarray
    sample_reasons: tuple[str, ...]

    @property
    def message(self) -> str:
        if self.kind == "stroke":
            what = f"stroke {self.stroke} of patch {self.patch}"
        else:
            what = f"{self.kind} segment {self.segment_index} (patch {self.patch})"
        return f"{what}: {self.reason} at samples {_ranges(self.samples)}"


@dataclass(frozen=True)
class JointPath:
    """The tool path in joint space.

    segments: the reachable segments in tool-path order. unreachable: the left-out ones (the caller
    decides what to do with them). patch_branches: {patch id: preferred OPW slot}.
    """

    segments: tuple[SegmentJoints, ...]
    unreachable: tuple[UnreachableSegment, ...]
    patch_branches: dict = field(default_factory=dict)

    @property
    def strokes(self) -> tuple[SegmentJoints, ...]:
        return tuple(s for s in self.segments if s.kind == "stroke")

    @property
    def unreachable_strokes(self) -> tuple[UnreachableSegment, ...]:
        return tuple(u for u in self.unreachable if u.kind == "stroke")


def _ranges(idx) -> str:
    """'0-3, 7, 9-10' for sorted integer indices."""
    idx = list(idx)
    if not idx:
        return "-"
    parts, start, prev = [], idx[0], idx[0]
    for i in idx[1:] + [None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        parts.append(f"{start}" if start == prev else f"{start}-{prev}")
        if i is not None:
            start = prev = i
    return ", ".join(parts)


def densify(segment: Segment, max_step_mm: float = DEFAULT_MAX_STEP_MM,
            max_step_rad: float = DEFAULT_MAX_STEP_RAD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert samples so that no step exceeds `max_step_mm` or `max_step_rad`.

    Positions are interpolated linearly, rotations by slerp. Returns positions (m, 3) mm, rotations
    (m, 3, 3) and source_index (m,) (i + fraction along the original samples).
    """
    p, r = segment.positions_mm, segment.rotations
    n = len(p)
    if n == 0:
        raise GeometryError(f"{segment.kind} segment (patch {segment.patch}, stroke {segment.stroke}) "
                            "has no samples")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise GeometryError(f"{segment.kind} segment (patch {segment.patch}, stroke {segment.stroke}) "
                            "has non-finite poses")
    ortho = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((ortho > 1e-6) | (np.linalg.det(r) < 0))
    if bad.size:
        raise GeometryError(f"{segment.kind} segment (patch {segment.patch}, stroke {segment.stroke}): "
                            f"sample {bad[0]} rotation is not a proper rotation (error {ortho[bad[0]]:.2g})")
    if n == 1:
        return p.copy(), r.copy(), np.zeros(1)
    rot = Rotation.from_matrix(r)
    step_len = np.linalg.norm(np.diff(p, axis=0), axis=1)
    step_ang = (rot[:-1].inv() * rot[1:]).magnitude()
    n_sub = np.maximum(1, np.ceil(np.maximum(step_len / max_step_mm, step_ang / max_step_rad))).astype(int)
    frac = np.concatenate([np.arange(k) / k + i for i, k in enumerate(n_sub)] + [np.array([n - 1.0])])
    i0 = np.minimum(np.floor(frac).astype(int), n - 2)
    w = (frac - i0)[:, None]
    pos = p[i0] * (1 - w) + p[i0 + 1] * w
    rots = Slerp(np.arange(n, dtype=float), rot)(frac).as_matrix()
    return pos, rots, frac


@dataclass(frozen=True)
class _BranchFit:
    """One branch evaluated over a dense segment: q (m, 6) unwrapped and in limits, or a failure."""

    branch: int
    q: np.ndarray | None
    reason: str
    margin_rad: float = -math.inf
    wrist_rad: float = -math.inf

    @property
    def ok(self) -> bool:
        return self.q is not None

    @property
    def score(self) -> float:
        return min(self.margin_rad, self.wrist_rad, COMFORT_MARGIN_RAD)


def _fit_branch(robot: RobotModel, q_raw: np.ndarray, branch: int, q_near: np.ndarray | None) -> _BranchFit:
    """Unwrap one branch (m, 6) along the segment and shift whole turns into the limits, nearest q_near."""
    missing = np.isnan(q_raw).any(axis=1)
    if missing.any():
        return _BranchFit(branch, None, f"branch {branch} has no solution at {missing.sum()} samples")
    q = np.unwrap(q_raw, axis=0)
    if len(q) > 1:
        step = np.abs(np.diff(q, axis=0))
        worst = np.unravel_index(np.argmax(step), step.shape)
        if step[worst] > MAX_JOINT_STEP_RAD:
            i, j = int(worst[0]), int(worst[1])
            j5 = math.degrees(float(np.min(np.abs(q_raw[i:i + 2, 4]))))
            why = (f"crosses the wrist singularity (j5 = {j5:.1f} deg)" if j5 < 10.0 else
                   f"j{j + 1} jumps {math.degrees(step[worst]):.0f} deg between neighbouring samples")
            return _BranchFit(branch, None, f"branch {branch} {why}")
    lo, hi = robot.lower_rad, robot.upper_rad
    for j in range(6):
        qmin, qmax = q[:, j].min(), q[:, j].max()
        cands = TWO_PI * _TURN_SHIFTS
        ok = (qmin + cands >= lo[j]) & (qmax + cands <= hi[j])
        if not ok.any():
            if qmax - qmin > hi[j] - lo[j]:
                why = (f"j{j + 1} would sweep {math.degrees(qmax - qmin):.0f} deg "
                       f"(range {math.degrees(hi[j] - lo[j]):.0f} deg)")
            else:
                k = cands[np.argmin(np.maximum(lo[j] - (qmin + cands), (qmax + cands) - hi[j]))]
                v = qmin + k if qmin + k < lo[j] else qmax + k
                lim = lo[j] if qmin + k < lo[j] else hi[j]
                why = f"j{j + 1} = {math.degrees(v):.1f} deg beyond its limit {math.degrees(lim):.1f} deg"
            return _BranchFit(branch, None, f"branch {branch}: {why}")
        cands = cands[ok]
        if q_near is not None:
            k = cands[np.argmin(np.abs(q[0, j] + cands - q_near[j]))]
        else:  # centre the segment's range in the limits
            mid = 0.5 * (lo[j] + hi[j])
            k = cands[np.argmin(np.abs(0.5 * (qmin + qmax) + cands - mid))]
        q[:, j] += k
    margin = float(np.min(np.minimum(q - lo, hi - q)))
    a5 = np.abs(q[:, 4])
    wrist = float(np.min(np.minimum(a5, math.pi - a5)))
    return _BranchFit(branch, q, "", margin, wrist)


def _sample_reasons(robot: RobotModel, ik: IKBranches) -> tuple[np.ndarray, tuple[str, ...]]:
    reasons = tuple(_no_branch_reason(robot, ik, i) for i in range(len(ik.joints)))
    return np.array([r == "" for r in reasons]), reasons


@dataclass
class _Prepared:
    index: int
    segment: Segment
    positions: np.ndarray
    rotations: np.ndarray
    source: np.ndarray
    ik: IKBranches | None


def _unreachable(robot: RobotModel, prep: _Prepared, fits: list[_BranchFit]) -> UnreachableSegment:
    seg = prep.segment
    ik_orig = inverse_kinematics(robot, poses_from(seg.positions_mm, seg.rotations))
    ok, reasons = _sample_reasons(robot, ik_orig)
    bad = tuple(int(i) for i in np.flatnonzero(~ok))
    if bad:
        first = reasons[bad[0]]
        reason = first if all(reasons[i] == first for i in bad) else f"{first} (and others)"
    else:
        bad = tuple(range(len(seg.positions_mm)))
        detail = "; ".join(f.reason for f in fits if f.reason and "no solution" not in f.reason)
        reason = "no single IK branch covers the whole segment" + (f" ({detail})" if detail else "")
    return UnreachableSegment(prep.index, seg.kind, seg.patch, seg.stroke, bad, reason, ok, reasons)


def _dense_profile(seg: Segment, source: np.ndarray) -> np.ndarray | None:
    """A stroke's speed profile at its dense samples (source: i + fraction along the original samples):
    1 / speed is linear between the original samples, as the positions are."""
    if seg.profile_mm_s is None:
        return None
    u = 1.0 / np.asarray(seg.profile_mm_s, dtype=float)
    return 1.0 / np.interp(source, np.arange(len(u), dtype=float), u)


def _to_joints(prep: _Prepared, fit: _BranchFit, flipped: bool) -> SegmentJoints:
    seg = prep.segment
    return SegmentJoints(flipped=flipped,
        segment_index=prep.index, kind=seg.kind, patch=seg.patch, stroke=seg.stroke, gun_on=seg.gun_on,
        speed_mm_s=float(seg.speed_mm_s), positions_mm=prep.positions, rotations=prep.rotations,
        source_index=prep.source, q=fit.q, branch=fit.branch, limit_margin_rad=fit.margin_rad,
        wrist_angle_rad=fit.wrist_rad, profile_mm_s=_dense_profile(seg, prep.source),
    )


FLIP_ABOUT_SPRAY = np.diag([-1.0, -1.0, 1.0])  # half a turn about the tcp z axis


def _flipped(rotations: np.ndarray) -> np.ndarray:
    return rotations @ FLIP_ABOUT_SPRAY


def _fits(robot: RobotModel, prep: _Prepared, q_near: np.ndarray | None) -> list[_BranchFit]:
    return [_fit_branch(robot, prep.ik.joints[:, b, :], b, q_near) for b in range(N_BRANCHES)]


def _choose(fits: list[tuple[bool, _BranchFit]], q_near: np.ndarray, branch: int | None, self_clear=None):
    """Best (flip, fit, cleared): on `branch` if it fits, else any; most comfortable, then nearest q_near.
    With `self_clear` (a callable q (m, 6) -> bool), the best one that keeps the arm clear of itself, in
    that order (cleared True); where none does, the best one all the same (cleared False; the timing
    leaves such a stroke out where it checks obstacles). cleared is None without self_clear."""
    ok = [(fl, f) for fl, f in fits if f.ok]
    if not ok:
        return None

    def key(c):
        return (c[1].score, -float(np.linalg.norm(c[1].q[0] - q_near)))

    on_branch = sorted((c for c in ok if c[1].branch == branch), key=key, reverse=True)
    ordered = on_branch + sorted((c for c in ok if c[1].branch != branch), key=key, reverse=True)
    if self_clear is not None:
        for c in ordered:
            if self_clear(c[1].q):
                return (*c, True)
        return (*ordered[0], False)
    return (*ordered[0], None)


def _same_pose(seg_a: Segment, ka: int, kb: int, seg_b: Segment | None = None) -> bool:
    """Whether sample ka of seg_a and sample kb of seg_b (default seg_a) are the same pose."""
    seg_b = seg_a if seg_b is None else seg_b
    return bool(np.linalg.norm(seg_a.positions_mm[ka] - seg_b.positions_mm[kb]) < 1e-3
                and np.abs(seg_a.rotations[ka] - seg_b.rotations[kb]).max() < 1e-6)


def _solve_via(robot: RobotModel, position_mm, rotation, flips, q_near, prefer_branch: int | None = None):
    """(q, branch, flipped, rotation) of the in-limit solution nearest q_near of one pose, or None.

    With `prefer_branch`, a solution on that OPW slot wins over any other (nearest q_near among them)."""
    best, best_key = None, (True, math.inf)
    for fl in flips:
        r = _flipped(rotation[None])[0] if fl else rotation
        ik = inverse_kinematics(robot, poses_from(position_mm, r))
        for b in range(N_BRANCHES):
            q = ik.joints[0, b]
            if np.isnan(q).any():
                continue
            q = _shift_into_limits(robot, q, q_near)
            if q is None:
                continue
            key = (prefer_branch is not None and b != prefer_branch, float(np.linalg.norm(q - q_near)))
            if key < best_key:
                best, best_key = (q, b, fl, r), key
    return best


def solve_waypoint(robot: RobotModel, position_mm, rotation, q_near, prefer_branch: int | None = None,
                   symmetric_footprint: bool = True):
    """IK of one gun-off waypoint: (q (6,) rad, branch, flipped, rotation (3, 3)) or None if unreachable.

    position_mm (3,) world, rotation (3, 3) planned gun orientation. The solution is on `prefer_branch`
    where that branch reaches the pose within the limits, else on any branch; nearest `q_near` (6,) among
    them, also trying the gun turned half a turn about its spray axis when `symmetric_footprint`.
    """
    flips = (False, True) if symmetric_footprint else (False,)
    return _solve_via(robot, np.asarray(position_mm, dtype=float), np.asarray(rotation, dtype=float), flips,
                      np.asarray(q_near, dtype=float), prefer_branch)


def _corners(positions_mm: np.ndarray, rotations: np.ndarray, tol_mm: float = CORNER_TOLERANCE_MM,
             tol_rad: float = CORNER_TOLERANCE_RAD) -> list[int]:
    """Indices of the samples that shape a polyline of poses (its ends and its corners).

    A sample is dropped where it lies within tol_mm of the chord between the kept samples around it and
    its rotation within tol_rad of their slerp (Ramer-Douglas-Peucker on poses)."""
    n = len(positions_mm)
    if n <= 2:
        return list(range(n))
    keep = {0, n - 1}
    stack = [(0, n - 1)]
    rot = Rotation.from_matrix(rotations)
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        idx = np.arange(a + 1, b)
        chord = positions_mm[b] - positions_mm[a]
        length = float(np.linalg.norm(chord))
        rel = positions_mm[idx] - positions_mm[a]
        if length > 1e-9:
            w = np.clip(rel @ chord / length ** 2, 0.0, 1.0)
        else:
            w = np.zeros(len(idx))
        dev = np.linalg.norm(rel - w[:, None] * chord, axis=1)
        slerp = Slerp([0.0, 1.0], rot[[a, b]])(w)
        ang = (slerp.inv() * rot[idx]).magnitude()
        score = np.maximum(dev / tol_mm, ang / tol_rad)
        k = int(np.argmax(score))
        if score[k] > 1.0:
            keep.add(int(idx[k]))
            stack += [(a, int(idx[k])), (int(idx[k]), b)]
    return sorted(keep)


def turn_is_lifted(segment: Segment, tol_mm: float = CORNER_TOLERANCE_MM) -> bool:
    """Whether a turn's interior samples leave its strokes' gun plane (lifted back along -spray by more
    than tol_mm from both ends); a turn in the gun plane is only the planner's drawing of the join."""
    p, z = segment.positions_mm, segment.spray_axes
    if len(p) < 3:
        return False
    inner = p[1:-1]
    lift = np.minimum(-(inner - p[0]) @ z[0], -(inner - p[-1]) @ z[-1])
    return bool(lift.max() > tol_mm)


def solve_toolpath(robot: RobotModel, toolpath: ToolPath, q_start=None, symmetric_footprint: bool = True,
                   max_step_mm: float = DEFAULT_MAX_STEP_MM,
                   max_step_rad: float = DEFAULT_MAX_STEP_RAD, self_clear=None,
                   require_self_clear: bool = False) -> JointPath:
    """Solve the IK of `toolpath` (world poses, mm): every stroke densely on one branch, and the
    waypoints of the gun-off segments (module docstring) on the neighbouring strokes' branches.

    q_start (6,) rad: the configuration the program starts from (default: the robot's home); it breaks
    ties between equally comfortable branches. symmetric_footprint: a stroke may be painted with the gun
    turned half a turn about its spray axis (x, y -> -x, -y), which leaves a symmetric spray footprint
    unchanged; `SegmentJoints.flipped` says where, and its rotations are the gun's actual ones. Turns
    in the gun plane are not solved: the timing joins the strokes on either side directly. Unreachable
    strokes and waypoints are listed in `JointPath.unreachable` and left out. self_clear: a callable
    q (m, 6) -> bool (`opl.robot.collision.SelfClearance.clear`); where given, each stroke takes the
    preferred branch on which the arm keeps clear of itself over the whole stroke (the patch's branch
    first), and only where none does the preferred one (or, with require_self_clear, the stroke is
    unreachable: "every branch that reaches it runs the arm into itself"). Raises KinematicsError when no
    stroke can be reached.
    """
    q_home = robot.home_q_rad if q_start is None else np.asarray(q_start, dtype=float)
    segments = toolpath.segments
    for i, seg in enumerate(segments):
        if seg.kind == "stroke" and not (math.isfinite(seg.speed_mm_s) and seg.speed_mm_s > 0):
            raise ConfigError(f"stroke {seg.stroke} of patch {seg.patch} (segment {i}): "
                              f"speed_mm_s = {seg.speed_mm_s} must be a finite number > 0")
    flips = (False, True) if symmetric_footprint else (False,)
    stroke_idx = [i for i, s in enumerate(segments) if s.kind == "stroke"]
    preps: dict[tuple[int, bool], _Prepared] = {}
    for i in stroke_idx:
        pos, rot, src = densify(segments[i], max_step_mm, max_step_rad)
        for fl in flips:
            r = _flipped(rot) if fl else rot
            preps[i, fl] = _Prepared(i, segments[i], pos, r, src, inverse_kinematics(robot, poses_from(pos, r)))

    # Pass 1: one preferred branch per patch, from each branch's fit over the patch's strokes.
    patches: dict[int, list[int]] = {}
    for i in stroke_idx:
        patches.setdefault(segments[i].patch, []).append(i)
    fit0 = {(i, fl): _fits(robot, preps[i, fl], None) for i in stroke_idx for fl in flips}
    patch_branch: dict[int, int] = {}
    q_ref = q_home
    for patch, members in patches.items():
        best_key, best_b = None, 0
        for b in range(N_BRANCHES):
            scores = [max((fit0[i, fl][b].score for fl in flips if fit0[i, fl][b].ok), default=None)
                      for i in members]
            scores = [sc for sc in scores if sc is not None]
            if not scores:
                continue
            # Distance from where the robot comes from to the patch's first stroke on this branch.
            first = next(i for i in members if any(fit0[i, fl][b].ok for fl in flips))
            starts = [_fit_branch(robot, preps[first, fl].ik.joints[:, b, :], b, q_ref) for fl in flips]
            dist = min(float(np.linalg.norm(f.q[0] - q_ref)) for f in starts if f.ok)
            key = (len(scores), min(scores), -dist)
            if best_key is None or key > best_key:
                best_key, best_b = key, b
        patch_branch[patch] = best_b
        for i in reversed(members):
            oks = [fit0[i, fl][best_b] for fl in flips if fit0[i, fl][best_b].ok]
            if oks:
                q_ref = oks[0].q[-1]
                break

    # Pass 2: strokes on their patch's branch (else the best other one), continuous with the last one.
    solved: dict[int, SegmentJoints] = {}
    unreachable: dict[int, UnreachableSegment] = {}
    q_prev = q_home
    for i in stroke_idx:
        cands = [(fl, f) for fl in flips for f in _fits(robot, preps[i, fl], q_prev)]
        pick = _choose(cands, q_prev, patch_branch[segments[i].patch], self_clear)
        if pick is None:
            unreachable[i] = _unreachable(robot, preps[i, False], [f for _, f in cands])
            continue
        if require_self_clear and pick[2] is False:
            seg = segments[i]
            n = len(seg.positions_mm)
            why = "every branch that reaches it runs the arm into itself (self-collision)"
            unreachable[i] = UnreachableSegment(i, seg.kind, seg.patch, seg.stroke, tuple(range(n)), why,
                                                np.zeros(n, dtype=bool), (why,) * n)
            continue
        solved[i] = replace(_to_joints(preps[i, pick[0]], pick[1], pick[0]), clear=pick[2])
        q_prev = pick[1].q[-1]
    if stroke_idx and not solved:
        first = unreachable[stroke_idx[0]]
        raise KinematicsError(f"no stroke of the tool path can be reached: the part is out of reach "
                              f"({first.message})")

    # Pass 3: the waypoints of gun-off segments (the corners of their polylines, less the ends they share
    # with the neighbouring strokes and the previous segment's last waypoint). Turns only where lifted
    # off the gun plane. Waypoints in the first half of a transition or turn belong to the stroke before
    # it, the others (and an approach's) to the stroke after: each is solved on its stroke's branch where
    # that reaches it, nearest its neighbour towards that stroke.
    solved_idx = sorted(solved)
    last_via = None
    for i, seg in enumerate(segments):
        if i in solved:
            last_via = None
            continue
        if seg.kind == "stroke" or (seg.kind == "turn" and not turn_is_lifted(seg)):
            continue
        n = len(seg.positions_mm)
        ks = []
        for k in _corners(seg.positions_mm, seg.rotations):
            shared = False
            for end, nb in ((0, i - 1), (n - 1, i + 1)):
                if k == end and 0 <= nb < len(segments) and segments[nb].kind == "stroke":
                    other = segments[nb].positions_mm[-1 if nb < i else 0]
                    shared = bool(np.linalg.norm(other - seg.positions_mm[k]) < 1e-3)
            if shared or (ks and _same_pose(seg, ks[-1], k)):
                continue
            ks.append(k)
        if ks and last_via is not None and _same_pose(last_via[0], last_via[1], ks[0], seg):
            ks = ks[1:]
        if not ks:
            continue
        before = next((solved[k] for k in reversed(solved_idx) if k < i), None)
        after = next((solved[k] for k in solved_idx if k > i), None)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg.positions_mm, axis=0), axis=1))])
        frac = arc / arc[-1] if arc[-1] > 0 else np.linspace(0.0, 1.0, n)
        owner = {}
        for k in ks:
            to_after = after is not None and (seg.kind == "approach" or before is None
                                              or (seg.kind != "retreat" and frac[k] > 0.5))
            owner[k] = after if to_after else before
        sols: dict[int, tuple] = {}
        bad = []
        q_ref = before.q[-1] if before is not None else q_home
        for k in [k for k in ks if owner[k] is not after or after is None]:  # forward from the stroke before
            ref = owner[k]
            sol = _solve_via(robot, seg.positions_mm[k], seg.rotations[k], flips, q_ref,
                             ref.branch if ref is not None else None)
            if sol is None:
                bad.append(k)
                continue
            sols[k], q_ref = sol, sol[0]
        q_ref = after.q[0] if after is not None else q_ref
        for k in reversed([k for k in ks if owner[k] is after and after is not None]):  # back from the next
            sol = _solve_via(robot, seg.positions_mm[k], seg.rotations[k], flips, q_ref, after.branch)
            if sol is None:
                bad.append(k)
                continue
            sols[k], q_ref = sol, sol[0]
        if bad:
            ik = inverse_kinematics(robot, poses_from(seg.positions_mm, seg.rotations))
            ok, reasons = _sample_reasons(robot, ik)
            bad = sorted(bad)
            unreachable[i] = UnreachableSegment(i, seg.kind, seg.patch, seg.stroke, tuple(bad),
                                                reasons[bad[0]] or "no in-limit IK solution", ok, reasons)
        good = [k for k in ks if k in sols]
        if not good:
            continue
        q = np.array([sols[k][0] for k in good])
        a5 = np.abs(q[:, 4])
        solved[i] = SegmentJoints(
            segment_index=i, kind=seg.kind, patch=seg.patch, stroke=seg.stroke, gun_on=seg.gun_on,
            speed_mm_s=float(seg.speed_mm_s), positions_mm=seg.positions_mm[good],
            rotations=np.array([sols[k][3] for k in good]), source_index=np.asarray(good, dtype=float), q=q,
            branch=sols[good[0]][1], limit_margin_rad=float(np.min(np.minimum(q - robot.lower_rad,
                                                                              robot.upper_rad - q))),
            wrist_angle_rad=float(np.min(np.minimum(a5, math.pi - a5))), flipped=sols[good[0]][2])
        last_via = (seg, good[-1])
    return JointPath(
        segments=tuple(solved[i] for i in sorted(solved)),
        unreachable=tuple(unreachable[i] for i in sorted(unreachable)),
        patch_branches=patch_branch,
    )
