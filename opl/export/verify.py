"""Proof, offline, that a parsed RAPID program (`opl.export.rapid_parse`) is the run it came from.

Every stroke robtarget is solved by our IK on the configuration its confdata names and compared with the
trajectory.csv row at that waypoint (program.json says which row): joints, tcp position and orientation,
and the joint quadrants. The gun-on stretches must be the run's strokes, in order. The program's own time
is taken from the parsed program alone: MoveL legs at their speeddata's tcp speed (or their \\V), MoveAbsJ
moves at their \\T or, if longer, the time the slowest joint needs at its velocity limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from opl.errors import ConfigError
from opl.export.confdata import confdata, solve_confdata, solve_confdata_many
from opl.export.rapid_parse import GunSwitch, Move, RapidModule
from opl.robot.kinematics import forward_kinematics


@dataclass(frozen=True)
class Proof:
    """What the check found. targets: robtargets checked; *_error: the largest over them (the stroke
    starts' joint targets included); quadrants_ok: every cf1/cf4/cf6 names the trajectory's quadrant;
    strokes: gun-on stretches (= the run's strokes); program_time_s from the parsed program,
    trajectory_time_s from trajectory.csv; time_error: their relative difference; moves_over_limit:
    MoveAbsJ moves whose \\T is shorter than their slowest joint needs at its velocity limit."""

    targets: int
    max_position_error_mm: float
    max_angle_error_deg: float
    max_joint_error_deg: float
    quadrants_ok: bool
    strokes: int
    program_time_s: float
    trajectory_time_s: float
    moves_over_limit: int

    @property
    def time_error(self) -> float:
        return abs(self.program_time_s - self.trajectory_time_s) / self.trajectory_time_s


def _pose(target: list) -> tuple[np.ndarray, list[int]]:
    (p, q, conf, _eax) = target
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat(np.asarray(q, dtype=float), scalar_first=True).as_matrix()
    t[:3, 3] = p
    return t, [int(c) for c in conf]


def prove(module: RapidModule, program, robot) -> Proof:
    """Check `module` against the run it was exported from (`opl.export.program.RunProgram`)."""
    traj, data = program.trajectory, program.data
    strokes = data["strokes"]
    order = module.run_order()
    gun, stretches, current = False, [], None
    for item in order:
        if isinstance(item, GunSwitch):
            on = item.value > 0
            if on and not gun:
                current = []
                stretches.append(current)
            gun = on
        elif gun:
            current.append(item)
    if len(stretches) != len(strokes):
        raise ConfigError(f"{len(stretches)} gun-on stretches in the program, {len(strokes)} strokes in the run")
    worst = dict(p=0.0, a=0.0, j=0.0)
    quadrants_ok, n = True, 0
    base = robot.base_position_mm

    def compare(q: np.ndarray, rows) -> None:  # q (n, 6) against trajectory rows (n,)
        q = np.atleast_2d(q)
        rows = np.atleast_1d(rows)
        fk = forward_kinematics(robot, q)
        worst["p"] = max(worst["p"], float(np.linalg.norm(fk[:, :3, 3] - traj.tcp_position_mm[rows], axis=1).max()))
        rel = Rotation.from_matrix(np.einsum("nji,njk->nik", fk[:, :3, :3], traj.tcp_rotation[rows])).magnitude()
        worst["a"] = max(worst["a"], math.degrees(float(rel.max())))
        worst["j"] = max(worst["j"], math.degrees(float(np.abs(q - traj.q[rows]).max())))

    for k, (stretch, s) in enumerate(zip(stretches, strokes)):
        wps = s["waypoints"][1:]
        if len(stretch) != len(wps) or any(m.kind not in ("MoveL", "PaintL") for m in stretch):
            raise ConfigError(f"stroke {k + 1}: {len(stretch)} gun-on moves, {len(wps)} waypoints after its start")
        if not wps:
            continue
        parsed = [_pose(move.target) for move in stretch]
        poses = np.array([p for p, _ in parsed])
        poses[:, :3, 3] += base
        confs = np.array([c for _, c in parsed])
        rows = [w["row"] for w in wps]
        compare(solve_confdata_many(robot, poses, confs), rows)
        quadrants_ok &= bool(np.array_equal(confdata(robot, traj.q[rows])[:, :3], confs[:, :3]))
        n += len(rows)
    # the stroke starts: the joint target each stroke's gun switch follows
    starts = [i for i, item in enumerate(order) if isinstance(item, GunSwitch) and item.value > 0]
    for i, s in zip(starts, strokes):
        before = [m for m in order[:i] if isinstance(m, Move)]
        if not before or before[-1].kind != "MoveAbsJ":
            raise ConfigError(f"line {order[i].line}: the gun switches on after no joint target")
        compare(np.radians(np.asarray(before[-1].target[0], dtype=float)), s["waypoints"][0]["row"])
    total_s, over = program_time(module, robot)
    return Proof(targets=n, max_position_error_mm=worst["p"], max_angle_error_deg=worst["a"],
                 max_joint_error_deg=worst["j"], quadrants_ok=bool(quadrants_ok), strokes=len(stretches),
                 program_time_s=total_s, trajectory_time_s=float(traj.time_s[-1]), moves_over_limit=over)


def program_time(module: RapidModule, robot) -> tuple[float, int]:
    """The program's time from its text alone: each MoveL/PaintL leg's length over its speeddata's tcp
    speed (or its \\V); each MoveAbsJ at its \\T or the slowest joint's time at its velocity limit, the longer (from a
    stroke's end: the joints our IK gives its last robtarget on its confdata). The first move (from wherever
    the robot stands) is not counted. Returns (time in s, MoveAbsJ moves whose \\T is the shorter)."""
    total, q, p, last, over = 0.0, None, None, None, 0
    for m in (x for x in module.run_order() if isinstance(x, Move)):
        if m.kind == "MoveAbsJ":
            q_new = np.radians(np.asarray(m.target[0], dtype=float))
            if last is not None:  # after a stroke: the joints of its last robtarget, on its confdata
                pose, conf = _pose(last.target)
                pose[:3, 3] += robot.base_position_mm
                q, last = solve_confdata(robot, pose, conf), None
            if q is not None:
                at_limit = float(np.max(np.abs(q_new - q) / robot.velocity_rad_s))
                total += max(m.time_s or 0.0, at_limit)
                over += int(m.time_s is not None and m.time_s < at_limit - 1e-4)  # \T is printed to 0.1 ms
            q = q_new
            p = forward_kinematics(robot, q)[0][:3, 3] - robot.base_position_mm
        else:
            if m.speed not in module.speeds:
                raise ConfigError(f"line {m.line}: speeddata {m.speed!r} is not declared")
            target = np.asarray(m.target[0], dtype=float)
            if p is not None:
                v = m.speed_mm_s if m.speed_mm_s is not None else float(module.speeds[m.speed][0])
                total += float(np.linalg.norm(target - p)) / v
            p, last = target, m
    return total, over
