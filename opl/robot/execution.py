"""Simulated execution: PyBullet (DIRECT) drives the robot along a JointTrajectory.

The robot has a fixed base, the part is a static concave mesh, gravity is on, and each joint runs in
POSITION_CONTROL at the physics rate (default 250 Hz: one step per sample of a 250 Hz trajectory) with the URDF effort as its force limit. Between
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
from typing import Callable

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from opl.errors import ConfigError
from opl.robot.bullet import MM, BulletWorld
from opl.robot.model import RobotModel
from opl.robot.trajectory import JointTrajectory, canonical_quaternions

DEFAULT_PHYSICS_RATE_HZ = 250.0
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


def _setpoints(trajectory: JointTrajectory, dt_max: float):
    """Per trajectory interval k: (physics step s, set points, feed-forward velocities), the last two
    as lists of substeps x 6 floats: the Hermite curve at the start of each substep and its mean
    velocity across it. Intervals of one length are computed together."""
    t, q, qd = trajectory.time_s, trajectory.q, trajectory.qd
    h = np.diff(t)
    if len(h) and np.allclose(h, h[0], rtol=1e-9, atol=0.0):
        hk = float(h[0])
        substeps = max(1, int(math.ceil(hk / dt_max - 1e-9)))
        step = hk / substeps
        ends = np.stack([q[:-1], qd[:-1] * hk, q[1:], qd[1:] * hk], axis=1)  # (n - 1, 4, 6)
        curve = np.einsum("sb,kbj->ksj", _hermite_basis(substeps), ends)  # (n - 1, substeps + 1, 6)
        targets = curve[:, :-1].tolist()
        velocities = (np.diff(curve, axis=1) / step).tolist()
        for k in range(len(h)):
            yield step, targets[k], velocities[k]
        return
    for k, hk in enumerate(h):
        substeps = max(1, int(math.ceil(hk / dt_max - 1e-9)))
        step = hk / substeps
        ends = np.stack([q[k], qd[k] * hk, q[k + 1], qd[k + 1] * hk])
        curve = _hermite_basis(substeps) @ ends  # (substeps + 1, 6) positions at the physics step boundaries
        yield step, curve[:-1].tolist(), (np.diff(curve, axis=0) / step).tolist()


def _log(trajectory: JointTrajectory, states: list, links: list, dt_max: float, wall_s: float) -> ExecutionLog:
    """The ExecutionLog of the first len(states) trajectory samples from PyBullet's raw states."""
    k = len(states)
    joint = np.array([[s[:2] for s in st] for st in states])  # (k, 6, 2): position, velocity
    position_mm = np.array([p for p, _ in links]) / MM
    rotation = Rotation.from_quat(np.array([o for _, o in links])).as_matrix()
    return ExecutionLog(
        time_s=trajectory.time_s[:k].copy(), q=joint[:, :, 0], qd=joint[:, :, 1], tcp_position_mm=position_mm,
        tcp_quaternion_xyzw=canonical_quaternions(rotation), tcp_rotation=rotation,
        gun_on=trajectory.gun_on[:k].copy(), patch=trajectory.patch[:k].copy(),
        commanded_tcp_mm=trajectory.tcp_position_mm[:k].copy(), physics_rate_hz=1.0 / dt_max, wall_time_s=wall_s,
    )


def execute(robot: RobotModel, trajectory: JointTrajectory, part_mesh=None,
            physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ, gravity: bool = True,
            position_gain: float = POSITION_GAIN, velocity_gain: float = VELOCITY_GAIN,
            checkpoint: tuple[int, Callable[[ExecutionLog], None]] | None = None) -> ExecutionLog:
    """Simulate `trajectory` (commanded joints) in PyBullet and log what the robot did.

    part_mesh: trimesh-like mesh in world mm (static, concave) or None. physics_rate_hz >= 240.
    checkpoint: (k, fn): fn gets the log of samples 0..k as soon as the simulation has reached sample k
    (to start work on the first part of the motion while the rest is simulated); the returned log is the
    same either way.
    """
    if not (physics_rate_hz >= 240.0 and math.isfinite(physics_rate_hz)):
        raise ConfigError(f"physics_rate_hz = {physics_rate_hz} must be >= 240")
    n = len(trajectory)
    if n == 0:
        raise ConfigError("execute: the trajectory is empty")
    stop, then = (-1, None) if checkpoint is None else checkpoint
    if checkpoint is not None and not (0 <= stop < n):
        raise ConfigError(f"execute: checkpoint sample {stop} is not in 0..{n - 1}")
    dt_max = 1.0 / physics_rate_hz
    started = time.perf_counter()
    with BulletWorld(robot, part_mesh=part_mesh, floor=False, gravity=gravity, time_step_s=dt_max) as world:
        c, body, joints, tcp = world.client, world.robot_id, world.joint_indices, world.tcp_index
        forces = robot.effort_nm.tolist()
        kp, kd = [position_gain] * 6, [velocity_gain] * 6
        world.set_q(trajectory.q[0], trajectory.qd[0])
        current_step = dt_max
        # Raw PyBullet states per sample (converted to arrays once, after the loop).
        states = [pb.getJointStates(body, joints, physicsClientId=c)]
        links = [pb.getLinkState(body, tcp, computeForwardKinematics=1, physicsClientId=c)[4:6]]
        if stop == 0:
            then(_log(trajectory, states, links, dt_max, time.perf_counter() - started))
        for step, targets, velocities in _setpoints(trajectory, dt_max):
            if abs(step - current_step) > 1e-12:
                pb.setTimeStep(step, physicsClientId=c)
                current_step = step
            for target, velocity in zip(targets, velocities):
                pb.setJointMotorControlArray(body, joints, pb.POSITION_CONTROL, targetPositions=target,
                                             targetVelocities=velocity, forces=forces, positionGains=kp,
                                             velocityGains=kd, physicsClientId=c)
                pb.stepSimulation(physicsClientId=c)
            states.append(pb.getJointStates(body, joints, physicsClientId=c))
            links.append(pb.getLinkState(body, tcp, computeForwardKinematics=1, physicsClientId=c)[4:6])
            if len(states) == stop + 1:
                then(_log(trajectory, states, links, dt_max, time.perf_counter() - started))
    return _log(trajectory, states, links, dt_max, time.perf_counter() - started)
