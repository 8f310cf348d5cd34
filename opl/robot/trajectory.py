"""The timed robot program: JointTrajectory (joint and tcp samples in time, gun on/off, patch), its
speed shortfalls, and the sampling of timed pieces (strokes and gun-off moves) at a fixed step.

`_sample` samples timed pieces (anything with duration_s and evaluate(t) -> q, qd, qdd) one after the
other at a fixed rate, the tcp pose by forward kinematics; the last sample is padded to the step and
holds the final rest pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from opl.robot.kinematics import forward_kinematics
from opl.robot.model import RobotModel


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
class SkippedStroke:
    """A stroke the timing could not run, left out of the program (the run goes on without it)."""

    patch: int
    stroke: int
    length_mm: float
    reason: str

    @property
    def message(self) -> str:
        return f"stroke {self.stroke} of patch {self.patch} ({self.length_mm:.0f} mm) skipped: {self.reason}"


@dataclass(frozen=True)
class JointTrajectory:
    """The whole robot program, sampled in time.

    time_s (n,) strictly increasing (a fixed step when produced by `time_joint_path`); q, qd, qdd
    (n, 6) rad, rad/s, rad/s^2; gun_on (n,) bool; patch (n,) int, -1 where the gun is off;
    tcp_position_mm (n, 3) and tcp_rotation (n, 3, 3): the tcp pose in the world frame (mm).
    shortfalls: strokes slowed below their commanded speed. sample_rate_hz: nan if not uniform.
    skipped: strokes left out (`SkippedStroke`): the arm passes their ends with the gun off.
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
    skipped: tuple = ()  # SkippedStroke per stroke left out of the program because it could not be timed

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


def _sample(robot: RobotModel, pieces: list, q_start, rate: float, shortfalls, moves=(), skipped=()) -> JointTrajectory:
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
                           shortfalls=shortfalls, sample_rate_hz=rate, moves=moves,
                           skipped=tuple(skipped))
