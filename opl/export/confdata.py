"""ABB configuration data (confdata) of a joint configuration, and the IK solution a robtarget names.

cf1, cf4, cf6 are the quadrants `floor(angle / 90 deg)` of joints 1, 4 and 6; cfx numbers the arm's
configuration as ABB defines it for six-axis arms: 4 x (wrist centre behind axis 1) + 2 x (wrist centre
behind the lower arm) + (axis 5 negative). The wrist centre and the lower arm are taken from the IRB 52's
geometry (OPW parameters: j2 tips the lower arm forward, j3 the forearm down, as ABB counts them).
"""

from __future__ import annotations

import math

import numpy as np

from opl.errors import KinematicsError
from opl.robot.kinematics import N_BRANCHES, TWO_PI, inverse_kinematics
from opl.robot.model import RobotModel

QUARTER = math.pi / 2
# A joint within this of a quadrant's edge (rad) counts in the quadrant the confdata names: the printed
# angles round there, and the controller resolves such a target on either side alike.
EDGE_RAD = 1e-5


def _quadrant(angle_rad: np.ndarray) -> np.ndarray:
    return np.floor(np.asarray(angle_rad) / QUARTER + 1e-12).astype(int)


def arm_flags(robot: RobotModel, q) -> np.ndarray:
    """(n, 3) int for (n, 6) q: wrist centre behind axis 1, wrist centre behind the lower arm, j5 < 0."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    p = robot.opw_parameters_mm
    a1, c1, c2, c3, a2 = (float(p[k]) for k in ("a1", "c1", "c2", "c3", "a2"))
    q2, q23 = q[:, 1], q[:, 1] + q[:, 2]
    # In the arm's plane (x along the arm after j1, z up): shoulder, lower-arm direction, wrist centre.
    ux, uz = np.sin(q2), np.cos(q2)
    cx = a1 + c2 * ux + c3 * np.cos(q23) + a2 * np.sin(q23)
    cz = c1 + c2 * uz - c3 * np.sin(q23) + a2 * np.cos(q23)
    wx, wz = cx - a1, cz - c1
    behind_axis1 = cx < 0.0
    behind_lower_arm = (uz * wx - ux * wz) < 0.0
    return np.column_stack([behind_axis1, behind_lower_arm, q[:, 4] < 0.0]).astype(int)


def confdata(robot: RobotModel, q) -> np.ndarray:
    """(n, 4) int [cf1, cf4, cf6, cfx] of (n, 6) joint configurations (rad)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    f = arm_flags(robot, q)
    cfx = 4 * f[:, 0] + 2 * f[:, 1] + f[:, 2]
    return np.column_stack([_quadrant(q[:, 0]), _quadrant(q[:, 3]), _quadrant(q[:, 5]), cfx])


def _in_quadrant(angles: np.ndarray, quadrant: int) -> np.ndarray:
    lo, hi = quadrant * QUARTER - EDGE_RAD, (quadrant + 1) * QUARTER + EDGE_RAD
    return (angles >= lo) & (angles < hi)


def solve_confdata(robot: RobotModel, pose_world: np.ndarray, conf) -> np.ndarray:
    """The joint configuration (6,) rad that reaches a world tcp pose (4, 4) mm on the configuration
    `conf` = [cf1, cf4, cf6, cfx] names, inside the limits (what a controller does with a robtarget under
    ConfL \\On). Raises KinematicsError naming the pose and the confdata where none or several fit."""
    return solve_confdata_many(robot, np.asarray(pose_world, dtype=float).reshape(1, 4, 4),
                               np.asarray(conf).reshape(1, 4))[0]


def solve_confdata_many(robot: RobotModel, poses_world, confs) -> np.ndarray:
    """`solve_confdata` for (n, 4, 4) poses and (n, 4) confdata at once: (n, 6) rad. The error names the
    first pose that fails."""
    poses = np.asarray(poses_world, dtype=float).reshape(-1, 4, 4)
    confs = np.asarray(confs, dtype=int).reshape(-1, 4)
    n = len(poses)
    joints = inverse_kinematics(robot, poses).joints  # (n, 8, 6), each joint in (-pi, pi]
    cands = joints[..., None] + TWO_PI * np.arange(-2, 3)  # (n, 8, 6, 5) whole-turn copies
    lo, hi = robot.lower_rad[:, None] - EDGE_RAD, robot.upper_rad[:, None] + EDGE_RAD
    with np.errstate(invalid="ignore"):
        keep = (cands >= lo) & (cands <= hi)
        for j, c in ((0, 0), (3, 1), (5, 2)):
            keep[:, :, j, :] &= _in_quadrant(cands[:, :, j, :], confs[:, c][:, None, None])
    valid = keep.any(axis=-1).all(axis=-1)  # (n, 8): every joint has a copy in its limits and quadrant
    q = np.take_along_axis(cands, np.argmax(keep, axis=-1)[..., None], axis=-1)[..., 0]  # (n, 8, 6)
    cfx = confdata(robot, np.nan_to_num(q).reshape(-1, 6))[:, 3].reshape(n, N_BRANCHES)
    match = valid & (cfx == confs[:, 3][:, None])
    count = match.sum(axis=1)
    pick = np.argmax(match, axis=1)
    out = q[np.arange(n), pick]
    spread = np.where(match[..., None], np.abs(q - out[:, None, :]), 0.0).max(axis=(1, 2)) if n else np.zeros(0)
    bad = np.flatnonzero((count == 0) | (spread > 1e-6))
    if bad.size:
        i = int(bad[0])
        pos = poses[i, :3, 3]
        where = (f"pose at ({pos[0]:.1f}, {pos[1]:.1f}, {pos[2]:.1f}) mm with confdata "
                 f"[{','.join(str(int(c)) for c in confs[i])}]")
        if count[i] == 0:
            raise KinematicsError(f"{where}: no IK solution on that configuration inside the joint limits")
        raise KinematicsError(f"{where}: {int(count[i])} IK solutions fit it (a singular pose)")
    return out
