"""Forward and inverse kinematics of the robot's tcp (analytic, OPW).

Poses are (4, 4) homogeneous transforms in mm: the tcp frame (z = spray direction, x = footprint long
axis, y = motion direction) in the world frame unless a name says `base`. The robot base frame has the
world's axes and sits at `RobotModel.base_position_mm`.

IK branches are the eight OPW slots of py-opw-kinematics (`slot = 4 * wrist_flip + 2 * shoulder +
elbow`). The IK of a whole tool path (one branch per stroke, gun-off waypoints) is opl.robot.joint_path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from py_opw_kinematics import KinematicModel, Robot
from scipy.spatial.transform import RigidTransform

from opl.errors import ConfigError, KinematicsError
from opl.robot.model import OPW_FLANGE_TO_LINK6, RobotModel

N_BRANCHES = 8
TWO_PI = 2.0 * math.pi
_TURN_SHIFTS = np.arange(-2, 3)  # whole-turn copies tried for every joint


# --------------------------------------------------------------------------------------------------
# The analytic solver for one robot model


_SOLVERS: dict = {}


def _solver(robot: RobotModel) -> tuple[Robot, np.ndarray]:
    """The py-opw-kinematics robot (radians, mm) and the (4, 4) OPW-flange-to-tcp transform, cached.

    The tcp transform is composed here rather than passed as py-opw-kinematics' `ee_transform`: that
    applies the tool translation in the rotated tool frame (t + R R_ee t_ee), not as T @ T_ee.
    """
    p = robot.opw_parameters_mm
    key = (tuple(sorted(p.items())), tuple(robot.opw_offsets_rad), tuple(robot.opw_flip_axes),
           robot.flange_to_tcp.tobytes())
    if key not in _SOLVERS:
        model = KinematicModel(
            a1=float(p["a1"]), a2=float(p["a2"]), b=float(p["b"]), c1=float(p["c1"]),
            c2=float(p["c2"]), c3=float(p["c3"]), c4=float(p["c4"]),
            offsets=tuple(float(v) for v in robot.opw_offsets_rad),
            flip_axes=tuple(bool(v) for v in robot.opw_flip_axes),
        )
        _SOLVERS[key] = (Robot(model, degrees=False), OPW_FLANGE_TO_LINK6 @ robot.flange_to_tcp)
    return _SOLVERS[key]


def poses_from(positions_mm, rotations) -> np.ndarray:
    """(n, 4, 4) transforms from (n, 3) positions (mm) and (n, 3, 3) rotation matrices."""
    p = np.asarray(positions_mm, dtype=float).reshape(-1, 3)
    r = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    t = np.zeros((len(p), 4, 4))
    t[:, :3, :3] = r
    t[:, :3, 3] = p
    t[:, 3, 3] = 1.0
    return t


def world_to_base(robot: RobotModel, poses_world: np.ndarray) -> np.ndarray:
    """(n, 4, 4) world poses (mm) expressed in the robot base frame."""
    t = np.array(poses_world, dtype=float).reshape(-1, 4, 4)
    t[:, :3, 3] -= robot.base_position_mm
    return t


def base_to_world(robot: RobotModel, poses_base: np.ndarray) -> np.ndarray:
    """(n, 4, 4) base-frame poses (mm) expressed in the world."""
    t = np.array(poses_base, dtype=float).reshape(-1, 4, 4)
    t[:, :3, 3] += robot.base_position_mm
    return t


def forward_kinematics(robot: RobotModel, q) -> np.ndarray:
    """(n, 4, 4) world tcp poses (mm) for (n, 6) joint angles (rad); a (6,) q gives (1, 4, 4)."""
    q = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=float)))
    if q.ndim != 2 or q.shape[1] != 6:
        raise ConfigError(f"joint array of shape {q.shape}: want (n, 6)")
    solver, ee = _solver(robot)
    flange = solver.batch_forward(q).as_matrix().reshape(-1, 4, 4)
    return base_to_world(robot, flange @ ee)


@dataclass(frozen=True)
class IKBranches:
    """All eight IK branches of n poses.

    joints: (n, 8, 6) rad, each joint in (-pi, pi], NaN where the branch does not exist (no whole-turn
    shift applied, limits not applied). extension_mm: (n,) distance of the wrist centre inside the
    reachable annulus of the shoulder (negative: out of reach by that much).
    """

    joints: np.ndarray
    extension_mm: np.ndarray


def inverse_kinematics(robot: RobotModel, poses_world) -> IKBranches:
    """All eight IK branches of (n, 4, 4) world tcp poses (mm)."""
    solver, ee = _solver(robot)
    flange = world_to_base(robot, poses_world) @ np.linalg.inv(ee)
    reach = solver.reach(RigidTransform.from_matrix(flange))
    return IKBranches(joints=np.asarray(reach.joints), extension_mm=np.asarray(reach.extension))


def _shift_into_limits(robot: RobotModel, q: np.ndarray, q_near: np.ndarray | None) -> np.ndarray | None:
    """`q` (6,) moved by whole turns per joint into the limits, nearest `q_near`; None if impossible."""
    out = np.empty(6)
    for j in range(6):
        cands = q[j] + TWO_PI * _TURN_SHIFTS
        ok = (cands >= robot.lower_rad[j]) & (cands <= robot.upper_rad[j])
        if not ok.any():
            return None
        cands = cands[ok]
        ref = q_near[j] if q_near is not None else 0.5 * (robot.lower_rad[j] + robot.upper_rad[j])
        out[j] = cands[np.argmin(np.abs(cands - ref))]
    return out


def solve_pose(robot: RobotModel, pose_world, q_near=None, branch: int | None = None) -> np.ndarray:
    """Joint angles (6,) rad reaching one world tcp pose (4, 4) mm inside the limits.

    With `branch`, only that OPW slot; otherwise the solution nearest `q_near` (6,) (the home pose when
    None). Raises KinematicsError when the pose cannot be reached within the limits.
    """
    q_near = robot.home_q_rad if q_near is None else np.asarray(q_near, dtype=float)
    ik = inverse_kinematics(robot, np.asarray(pose_world, dtype=float).reshape(1, 4, 4))
    slots = range(N_BRANCHES) if branch is None else [int(branch)]
    best, best_d = None, math.inf
    for b in slots:
        q = ik.joints[0, b]
        if np.isnan(q).any():
            continue
        q = _shift_into_limits(robot, q, q_near)
        if q is None:
            continue
        d = float(np.linalg.norm(q - q_near))
        if d < best_d:
            best, best_d = q, d
    if best is None:
        pos = np.asarray(pose_world)[:3, 3]
        raise KinematicsError(
            f"pose at ({pos[0]:.1f}, {pos[1]:.1f}, {pos[2]:.1f}) mm unreachable: "
            f"{_no_branch_reason(robot, ik, 0)}")
    return best


def _no_branch_reason(robot: RobotModel, ik: IKBranches, i: int) -> str:
    """Why original sample i of an IK result has no in-limit solution ('' if it has one)."""
    q = ik.joints[i]
    exists = ~np.isnan(q).any(axis=1)
    if not exists.any():
        ext = float(ik.extension_mm[i])
        if ext < 0:
            return f"pose unreachable (wrist centre {-ext:.0f} mm beyond the arm's reach)"
        return "pose unreachable (no IK solution)"
    worst_excess, text = math.inf, ""
    for b in np.flatnonzero(exists):
        excess, where = 0.0, ""
        for j in range(6):
            cands = q[b, j] + TWO_PI * _TURN_SHIFTS
            over = np.maximum(robot.lower_rad[j] - cands, cands - robot.upper_rad[j])
            k = int(np.argmin(over))
            if over[k] > excess:
                lim = robot.lower_rad[j] if cands[k] < robot.lower_rad[j] else robot.upper_rad[j]
                excess, where = over[k], (f"j{j + 1} = {math.degrees(cands[k]):.1f} deg, "
                                          f"limit {math.degrees(lim):.1f} deg")
        if excess <= 0:
            return ""
        if excess < worst_excess:
            worst_excess, text = excess, where
    return f"outside the joint limits (best branch needs {text})"
