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
    cf1, cf4, cf6, cfx = (int(c) for c in conf)
    ik = inverse_kinematics(robot, np.asarray(pose_world, dtype=float).reshape(1, 4, 4))
    found = []
    for b in range(N_BRANCHES):
        q0 = ik.joints[0, b]
        if np.isnan(q0).any():
            continue
        q = np.empty(6)
        ok = True
        for j in range(6):
            cands = q0[j] + TWO_PI * np.arange(-2, 3)
            keep = (cands >= robot.lower_rad[j] - EDGE_RAD) & (cands <= robot.upper_rad[j] + EDGE_RAD)
            if j in (0, 3, 5):
                keep &= _in_quadrant(cands, (cf1, cf4, cf6)[(0, 3, 5).index(j)])
            if not keep.any():
                ok = False
                break
            q[j] = cands[keep][0]
        if ok and int(confdata(robot, q)[0, 3]) == cfx:
            found.append(q)
    pos = np.asarray(pose_world)[:3, 3]
    where = f"pose at ({pos[0]:.1f}, {pos[1]:.1f}, {pos[2]:.1f}) mm with confdata [{cf1},{cf4},{cf6},{cfx}]"
    if not found:
        raise KinematicsError(f"{where}: no IK solution on that configuration inside the joint limits")
    if len(found) > 1 and max(np.abs(f - found[0]).max() for f in found) > 1e-6:
        raise KinematicsError(f"{where}: {len(found)} IK solutions fit it (a singular pose)")
    return found[0]
