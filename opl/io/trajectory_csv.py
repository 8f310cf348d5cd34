"""trajectory.csv (commanded) and executed.csv (simulated): one row per sample.

Columns (exactly, in this order): time_s, q1_rad..q6_rad, x_mm, y_mm, z_mm, qx, qy, qz, qw, gun_on,
patch. The tcp pose is in the robot base frame (world minus `base_position_mm`), the quaternion is
(x, y, z, w) with w >= 0, gun_on is 0/1 and patch is -1 where the gun is off. Floats are written in
Python's shortest round-trip form, so reading a written file gives back the same numbers bit for bit.

The reader validates a possibly hand-edited file and raises a one-line ConfigError naming the file, the
line, the column and the value. Joints are what a replay executes: the returned trajectory's tcp pose
is recomputed from them (optionally checked against the file's pose columns), and its velocities and
accelerations are finite differences of the joints over time.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from opl.io.atomic import atomic_open
from opl.errors import ConfigError
from opl.robot.kinematics import forward_kinematics
from opl.robot.model import RobotModel
from opl.robot.trajectory import JointTrajectory

JOINT_COLUMNS = ("q1_rad", "q2_rad", "q3_rad", "q4_rad", "q5_rad", "q6_rad")
POSITION_COLUMNS = ("x_mm", "y_mm", "z_mm")
QUATERNION_COLUMNS = ("qx", "qy", "qz", "qw")
COLUMNS = ("time_s", *JOINT_COLUMNS, *POSITION_COLUMNS, *QUATERNION_COLUMNS, "gun_on", "patch")
HEADER = ",".join(COLUMNS)
# Velocity check on read: finite-difference joint speed may exceed the limit by this fraction.
VELOCITY_TOLERANCE = 0.05


def _write(path, time_s, q, position_base_mm, quat_xyzw, gun_on, patch) -> Path:
    path = Path(path)
    data = np.column_stack([time_s, q, position_base_mm, quat_xyzw]).tolist()
    gun = np.asarray(gun_on, dtype=bool).tolist()
    pid = np.asarray(patch, dtype=int).tolist()
    with atomic_open(path, "w", newline="") as fh:
        fh.write(HEADER + "\n")
        fh.writelines(",".join(map(repr, row)) + f",{int(g)},{p}\n" for row, g, p in zip(data, gun, pid))
    return path


def write_trajectory_csv(path: str | os.PathLike, robot: RobotModel, trajectory: JointTrajectory) -> Path:
    """Write the commanded trajectory (atomically) to `path`; returns the path."""
    return _write(path, trajectory.time_s, trajectory.q, trajectory.tcp_position_mm - robot.base_position_mm,
                  trajectory.tcp_quaternion_xyzw, trajectory.gun_on, trajectory.patch)


def write_execution_csv(path: str | os.PathLike, robot: RobotModel, log) -> Path:
    """Write a simulated ExecutionLog (atomically) to `path`, same columns as trajectory.csv."""
    return _write(path, log.time_s, log.q, log.tcp_position_mm - robot.base_position_mm,
                  log.tcp_quaternion_xyzw, log.gun_on, log.patch)


def _number(path: Path, line: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{path}: line {line}, column {column}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{path}: line {line}, column {column}: {text!r} is not finite")
    return value


def read_trajectory_csv(path: str | os.PathLike, robot: RobotModel, pose_tolerance_mm: float | None = None,
                        check_velocity: bool = True) -> JointTrajectory:
    """Read and validate a trajectory/executed CSV into a JointTrajectory that `execute` can replay.

    Checks: the header has every column (extra or unknown columns are refused), every row has every
    field, values are finite numbers, time strictly increases, joints are inside the limits, gun_on is
    0 or 1, patch is an integer >= -1, and (check_velocity) no joint moves faster than its limit
    (+5 %) between rows. With pose_tolerance_mm, the pose columns must agree with the joints' forward
    kinematics to that distance.
    """
    path = Path(path)
    try:
        fh = open(path, newline="")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    with fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise ConfigError(f"{path}: the file is empty (want the header {HEADER})")
        header = [h.strip() for h in header]
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            raise ConfigError(f"{path}: line 1: missing column(s) {', '.join(missing)} (want the header {HEADER})")
        unknown = [h for h in header if h not in COLUMNS]
        if unknown:
            raise ConfigError(f"{path}: line 1: unknown column(s) {', '.join(unknown)} (want the header {HEADER})")
        dup = sorted({h for h in header if header.count(h) > 1})
        if dup:
            raise ConfigError(f"{path}: line 1: repeated column(s) {', '.join(dup)}")
        where = {c: header.index(c) for c in COLUMNS}
        rows = []
        for row in reader:
            line = reader.line_num
            if not row or all(not f.strip() for f in row):
                continue
            if len(row) != len(header):
                raise ConfigError(f"{path}: line {line}: {len(row)} fields, the header has {len(header)}")
            texts = [row[where[c]].strip() for c in COLUMNS]
            rows.append((line, [_number(path, line, c, x) for c, x in zip(COLUMNS, texts)], texts))
    if not rows:
        raise ConfigError(f"{path}: no data rows after the header")
    lines = np.array([r[0] for r in rows])
    data = np.array([r[1] for r in rows])
    text = {c: [r[2][i] for r in rows] for i, c in enumerate(COLUMNS)}  # as written, for messages
    col = {c: data[:, i] for i, c in enumerate(COLUMNS)}
    t = col["time_s"]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ConfigError(f"{path}: line {lines[i]}, column time_s: {text['time_s'][i]} is not after the previous "
                          f"row's {text['time_s'][i - 1]}")
    q = np.column_stack([col[c] for c in JOINT_COLUMNS])
    for j, c in enumerate(JOINT_COLUMNS):
        lo, hi = robot.lower_rad[j], robot.upper_rad[j]
        out = np.flatnonzero((q[:, j] < lo - 1e-9) | (q[:, j] > hi + 1e-9))
        if out.size:
            i = out[0]
            raise ConfigError(f"{path}: line {lines[i]}, column {c}: {text[c][i]} rad ({math.degrees(q[i, j]):.1f} "
                              f"deg) is beyond the {robot.joint_names[j]} limits [{math.degrees(lo):.1f}, "
                              f"{math.degrees(hi):.1f}] deg")
    for name, ok in (("gun_on", np.isin(col["gun_on"], (0.0, 1.0))),
                     ("patch", (col["patch"] == np.round(col["patch"])) & (col["patch"] >= -1))):
        if not ok.all():
            i = np.flatnonzero(~ok)[0]
            want = "0 or 1" if name == "gun_on" else "an integer >= -1"
            raise ConfigError(f"{path}: line {lines[i]}, column {name}: {text[name][i]} must be {want}")
    quat = np.column_stack([col[c] for c in QUATERNION_COLUMNS])
    norm = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-6)
    if bad.size:
        i = bad[0]
        raise ConfigError(f"{path}: line {lines[i]}, columns qx..qw: quaternion norm {norm[i]:.6g} is not 1")
    if check_velocity and len(t) > 1:
        speed = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
        over = speed > robot.velocity_rad_s * (1.0 + VELOCITY_TOLERANCE)
        if over.any():
            i, j = np.argwhere(over)[0]
            raise ConfigError(f"{path}: line {lines[i + 1]}, column {JOINT_COLUMNS[j]}: the joint moves at "
                              f"{speed[i, j]:.3g} rad/s from the previous row, above the {robot.joint_names[j]} "
                              f"limit {robot.velocity_rad_s[j]:.3g} rad/s")
    poses = forward_kinematics(robot, q)
    if pose_tolerance_mm is not None:
        dist = np.linalg.norm(poses[:, :3, 3] - robot.base_position_mm - np.column_stack([col[c] for c in POSITION_COLUMNS]), axis=1)
        bad = np.flatnonzero(dist > pose_tolerance_mm)
        if bad.size:
            i = bad[0]
            raise ConfigError(f"{path}: line {lines[i]}, columns x_mm..z_mm: the pose is {dist[i]:.3g} mm from the "
                              f"tcp of the row's joints (tolerance {pose_tolerance_mm} mm)")
    if len(t) > 1:
        qd = np.gradient(q, t, axis=0)
        qdd = np.gradient(qd, t, axis=0)
    else:
        qd, qdd = np.zeros_like(q), np.zeros_like(q)
    dt = np.diff(t)
    uniform = len(dt) > 0 and np.allclose(dt, dt[0], rtol=1e-6, atol=0.0)
    return JointTrajectory(time_s=t, q=q, qd=qd, qdd=qdd, gun_on=col["gun_on"].astype(bool),
                           patch=col["patch"].astype(int), tcp_position_mm=poses[:, :3, 3],
                           tcp_rotation=poses[:, :3, :3], sample_rate_hz=1.0 / dt[0] if uniform else math.nan)


__all__ = ["COLUMNS", "HEADER", "read_trajectory_csv", "write_execution_csv", "write_trajectory_csv"]
