"""Simulated execution: PyBullet (DIRECT) drives the robot along a JointTrajectory.

The robot has a fixed base, the part is a static concave mesh, gravity is on, and each joint runs in
POSITION_CONTROL at the physics rate (default 1000 Hz) with the URDF effort as its force limit. Between
two trajectory samples the set point follows the cubic Hermite curve through their positions and
velocities. PyBullet's position motor compares its target with the joint position at the start of the
step and integrates the target velocity over it, so each physics step is commanded with the set point at
its start and the mean set-point velocity across it (feed-forward; the position gain corrects drift).
The log holds the actual state at the trajectory's sample times.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from opl.errors import ConfigError
from opl.robot.bullet import BulletWorld
from opl.robot.model import RobotModel
from opl.robot.timing import JointTrajectory, canonical_quaternions

DEFAULT_PHYSICS_RATE_HZ = 1000.0
# POSITION_CONTROL gains (PyBullet's normalised position and velocity gains).
POSITION_GAIN = 0.5
VELOCITY_GAIN = 1.0


@dataclass(frozen=True)
class ExecutionLog:
    """What the simulated robot did, at the trajectory's sample times.

    q, qd (n, 6) actual joint positions (rad) and velocities (rad/s); tcp_position_mm (n, 3),
    tcp_quaternion_xyzw (n, 4) (w >= 0) and tcp_rotation (n, 3, 3): the actual tcp pose in the world
    (mm); gun_on (n,), patch (n,) as commanded; commanded_tcp_mm (n, 3) the trajectory's tcp positions.
    physics_rate_hz: simulation rate; wall_time_s: how long the simulation took.
    """

    time_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tcp_position_mm: np.ndarray
    tcp_quaternion_xyzw: np.ndarray
    tcp_rotation: np.ndarray
    gun_on: np.ndarray
    patch: np.ndarray
    commanded_tcp_mm: np.ndarray
    physics_rate_hz: float
    wall_time_s: float

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def tracking_error_mm(self) -> np.ndarray:
        """(n,) distance between the commanded and the actual tcp position (mm)."""
        return np.linalg.norm(self.tcp_position_mm - self.commanded_tcp_mm, axis=1)

    @property
    def max_tracking_error_mm(self) -> float:
        return float(self.tracking_error_mm.max()) if len(self) else 0.0

    @property
    def rms_tracking_error_mm(self) -> float:
        return float(np.sqrt(np.mean(self.tracking_error_mm ** 2))) if len(self) else 0.0

    @property
    def max_tracking_error_gun_on_mm(self) -> float:
        e = self.tracking_error_mm[self.gun_on]
        return float(e.max()) if e.size else 0.0

    @property
    def rms_tracking_error_gun_on_mm(self) -> float:
        e = self.tracking_error_mm[self.gun_on]
        return float(np.sqrt(np.mean(e ** 2))) if e.size else 0.0

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        duration = float(self.time_s[-1] - self.time_s[0]) if len(self) else 0.0
        return duration / self.wall_time_s if self.wall_time_s > 0 else math.inf


@functools.lru_cache(maxsize=64)
def _hermite_basis(substeps: int) -> np.ndarray:
    """(substeps + 1, 4) cubic Hermite weights of (q0, h v0, q1, h v1) at s = j / substeps."""
    sv = np.arange(substeps + 1) / substeps
    return np.column_stack([2 * sv**3 - 3 * sv**2 + 1, sv**3 - 2 * sv**2 + sv, -2 * sv**3 + 3 * sv**2, sv**3 - sv**2])


def execute(robot: RobotModel, trajectory: JointTrajectory, part_mesh=None,
            physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ, gravity: bool = True,
            position_gain: float = POSITION_GAIN, velocity_gain: float = VELOCITY_GAIN) -> ExecutionLog:
    """Simulate `trajectory` (commanded joints) in PyBullet and log what the robot did.

    part_mesh: trimesh-like mesh in world mm (static, concave) or None. physics_rate_hz >= 240.
    """
    if not (physics_rate_hz >= 240.0 and math.isfinite(physics_rate_hz)):
        raise ConfigError(f"physics_rate_hz = {physics_rate_hz} must be >= 240")
    n = len(trajectory)
    if n == 0:
        raise ConfigError("execute: the trajectory is empty")
    t = trajectory.time_s
    dt_max = 1.0 / physics_rate_hz
    q_log, qd_log = np.empty((n, 6)), np.empty((n, 6))
    poses = np.empty((n, 4, 4))
    started = time.perf_counter()
    with BulletWorld(robot, part_mesh=part_mesh, floor=False, gravity=gravity, time_step_s=dt_max) as world:
        c, body, joints = world.client, world.robot_id, world.joint_indices
        forces = robot.effort_nm.tolist()
        kp, kd = [position_gain] * 6, [velocity_gain] * 6
        world.set_q(trajectory.q[0], trajectory.qd[0])
        current_step = dt_max
        q_log[0], qd_log[0] = world.joint_state()
        poses[0] = world.tcp_pose()
        for k in range(n - 1):
            h = t[k + 1] - t[k]
            substeps = max(1, int(math.ceil(h / dt_max - 1e-9)))
            step = h / substeps
            if abs(step - current_step) > 1e-12:
                pb.setTimeStep(step, physicsClientId=c)
                current_step = step
            basis = _hermite_basis(substeps)
            ends = np.stack([trajectory.q[k], trajectory.qd[k] * h, trajectory.q[k + 1], trajectory.qd[k + 1] * h])
            setpoints = basis @ ends  # (substeps + 1, 6) positions at the physics step boundaries
            for j in range(substeps):
                pb.setJointMotorControlArray(body, joints, pb.POSITION_CONTROL,
                                             targetPositions=setpoints[j].tolist(),
                                             targetVelocities=((setpoints[j + 1] - setpoints[j]) / step).tolist(),
                                             forces=forces, positionGains=kp, velocityGains=kd,
                                             physicsClientId=c)
                pb.stepSimulation(physicsClientId=c)
            q_log[k + 1], qd_log[k + 1] = world.joint_state()
            poses[k + 1] = world.tcp_pose()
    wall = time.perf_counter() - started
    return ExecutionLog(
        time_s=t.copy(), q=q_log, qd=qd_log, tcp_position_mm=poses[:, :3, 3],
        tcp_quaternion_xyzw=canonical_quaternions(poses[:, :3, :3]), tcp_rotation=poses[:, :3, :3],
        gun_on=trajectory.gun_on.copy(), patch=trajectory.patch.copy(),
        commanded_tcp_mm=trajectory.tcp_position_mm.copy(), physics_rate_hz=1.0 / dt_max, wall_time_s=wall,
    )
