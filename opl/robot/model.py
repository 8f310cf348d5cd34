"""The robot model: every limit and geometric constant of the IRB 52 + spray gun, in one place.

The numbers mirror `robots/irb52/irb52.urdf` (a test parses the URDF and checks they agree); the
acceleration and jerk limits are not in the URDF and live only here (documented in robots/README.md).
Units as in the rest of OPL: mm, s, rad. The URDF (and PyBullet) use metres; conversion happens once,
in the modules that talk to PyBullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from opl.errors import ConfigError

URDF_PATH = Path(__file__).resolve().parents[2] / "robots" / "irb52" / "irb52.urdf"

JOINT_NAMES = ("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")
ARM_LINK_NAMES = ("link_1", "link_2", "link_3", "link_4", "link_5", "link_6")
GUN_LINK_NAMES = ("gun_body", "gun_head")
FLANGE_LINK = "link_6"
TCP_LINK = "tcp"

_DEG = math.pi / 180.0

# Joint limits (rad), published: j1 +-180, j2 -90..120, j3 -245..65, j4 +-200, j5 +-115, j6 +-400 deg.
JOINT_LOWER_RAD = np.array([-180.0, -90.0, -245.0, -200.0, -115.0, -400.0]) * _DEG
JOINT_UPPER_RAD = np.array([180.0, 120.0, 65.0, 200.0, 115.0, 400.0]) * _DEG
# 180 deg/s on every joint (published).
JOINT_VELOCITY_RAD_S = np.full(6, 180.0 * _DEG)
# Not published; chosen (robots/README.md): main axes 2.5x, wrist 4x their velocity per second.
JOINT_ACCELERATION_RAD_S2 = np.array([450.0, 450.0, 450.0, 720.0, 720.0, 720.0]) * _DEG
# Not published; chosen: 10x the acceleration per second.
JOINT_JERK_RAD_S3 = 10.0 * JOINT_ACCELERATION_RAD_S2
# Motor effort (N m) written in the URDF; used as the motor force limit in simulation.
JOINT_EFFORT_NM = np.array([2000.0, 2000.0, 1000.0, 300.0, 300.0, 150.0])

# OPW parameters (mm) of the arm, and joint offsets (rad) from OPW zero to URDF zero.
OPW_PARAMETERS_MM = {"a1": 150.0, "a2": 0.0, "b": 0.0, "c1": 486.5, "c2": 700.0, "c3": 600.0, "c4": 65.0}
OPW_OFFSETS_RAD = (0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0)
OPW_FLIP_AXES = (False, False, False, False, False, False)


def _rot_y(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pose_matrix(rotation: np.ndarray, translation_mm) -> np.ndarray:
    """(4, 4) homogeneous pose from a (3, 3) rotation and a translation (mm)."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation_mm
    return t


# OPW's flange frame has z out of the flange; URDF link_6 has x out of the flange:
# T_base_link6 = T_base_opwflange @ OPW_FLANGE_TO_LINK6 (checked against PyBullet in the tests).
OPW_FLANGE_TO_LINK6 = pose_matrix(_rot_y(-math.pi / 2), (0.0, 0.0, 0.0))

# Spray gun (URDF joints gun_mount, gun_head_joint, tcp_joint): a 200 mm straight body along the
# flange axis, then a 60 mm head tilted 45 deg towards flange +z; the tcp is at the head's tip.
GUN_BODY_LENGTH_MM = 200.0
GUN_HEAD_LENGTH_MM = 60.0
GUN_HEAD_TILT_RAD = math.pi / 4
FLANGE_TO_TCP = pose_matrix(_rot_y(GUN_HEAD_TILT_RAD), (0.0, 0.0, 0.0))
FLANGE_TO_TCP[:3, 3] = np.array([GUN_BODY_LENGTH_MM, 0.0, 0.0]) + _rot_y(GUN_HEAD_TILT_RAD) @ [
    0.0, 0.0, GUN_HEAD_LENGTH_MM]

# Home: upper arm vertical, forearm horizontal, wrist bent so the gun sprays horizontally forward.
HOME_Q_RAD = np.array([0.0, 0.0, 0.0, 0.0, 45.0 * _DEG, 0.0])

# Path planning preferences (rad): a branch is "comfortable" this far from every limit and j5 = 0.
COMFORT_MARGIN_RAD = 20.0 * _DEG
# A joint step larger than this between neighbouring samples of a stroke is a branch discontinuity.
MAX_JOINT_STEP_RAD = 25.0 * _DEG
# Timing uses this fraction of the velocity and acceleration limits, so that the resampled trajectory
# (evaluated between toppra's grid points) stays inside the true limits.
TIMING_LIMIT_FRACTION = 0.95
# A robot link closer than this to the part or the floor is a contact (collision checks, re-planning).
CLEARANCE_MARGIN_MM = 10.0
# The run plans with this clearance (the IK's branch choice, the strokes' and moves' checks): the timed
# trajectory passes between the configurations checked, and the report counts contacts at
# CLEARANCE_MARGIN_MM on its own samples.
PLANNED_CLEARANCE_MM = CLEARANCE_MARGIN_MM + 2.0


@dataclass(frozen=True, eq=False)
class RobotModel:
    """The robot as the rest of OPL sees it.

    Arrays are (6,) per joint, in rad, rad/s, rad/s^2, rad/s^3, N m. `flange_to_tcp` is the (4, 4)
    transform (mm) from the URDF flange frame (link_6) to the tcp. `base_position_mm` (3,) places the
    robot base in the world (no rotation: the base frame axes are the world axes).
    """

    name: str
    urdf_path: Path
    joint_names: tuple[str, ...]
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray
    effort_nm: np.ndarray
    opw_parameters_mm: dict
    opw_offsets_rad: tuple[float, ...]
    opw_flip_axes: tuple[bool, ...]
    flange_to_tcp: np.ndarray
    home_q_rad: np.ndarray
    base_position_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("lower_rad", "upper_rad", "velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3",
                     "effort_nm", "home_q_rad"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (6,) or not np.all(np.isfinite(value)):
                raise ConfigError(f"robot {self.name}: {name} = {value!r} must be 6 finite numbers")
            object.__setattr__(self, name, value)
        base = np.asarray(self.base_position_mm, dtype=float)
        if base.shape != (3,) or not np.all(np.isfinite(base)):
            raise ConfigError(f"robot {self.name}: base_position_mm = {base!r} must be 3 finite numbers")
        object.__setattr__(self, "base_position_mm", base)
        object.__setattr__(self, "flange_to_tcp", np.asarray(self.flange_to_tcp, dtype=float))
        for name in ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3", "effort_nm"):
            value = getattr(self, name)
            if np.any(value <= 0):
                raise ConfigError(f"robot {self.name}: {name} = {value!r} must all be > 0")
        if np.any(self.lower_rad >= self.upper_rad):
            raise ConfigError(f"robot {self.name}: lower_rad {self.lower_rad!r} not below upper_rad")

    def with_base(self, base_position_mm) -> "RobotModel":
        """The same robot with its base at `base_position_mm` (3,) in the world."""
        from dataclasses import replace

        return replace(self, base_position_mm=np.asarray(base_position_mm, dtype=float))

    def within_limits(self, q: np.ndarray, tol_rad: float = 1e-9) -> np.ndarray:
        """(n,) True where every joint of (n, 6) `q` is inside [lower, upper] (+- tol)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return np.all((q >= self.lower_rad - tol_rad) & (q <= self.upper_rad + tol_rad), axis=1)


def irb52(base_position_mm=(0.0, 0.0, 0.0)) -> RobotModel:
    """The ABB IRB 52 (1.45 m) with the OPL spray gun, base at `base_position_mm` (3,) in the world."""
    return RobotModel(
        name="abb_irb52_145_gun",
        urdf_path=URDF_PATH,
        joint_names=JOINT_NAMES,
        lower_rad=JOINT_LOWER_RAD.copy(),
        upper_rad=JOINT_UPPER_RAD.copy(),
        velocity_rad_s=JOINT_VELOCITY_RAD_S.copy(),
        acceleration_rad_s2=JOINT_ACCELERATION_RAD_S2.copy(),
        jerk_rad_s3=JOINT_JERK_RAD_S3.copy(),
        effort_nm=JOINT_EFFORT_NM.copy(),
        opw_parameters_mm=dict(OPW_PARAMETERS_MM),
        opw_offsets_rad=OPW_OFFSETS_RAD,
        opw_flip_axes=OPW_FLIP_AXES,
        flange_to_tcp=FLANGE_TO_TCP.copy(),
        home_q_rad=HOME_Q_RAD.copy(),
        base_position_mm=np.asarray(base_position_mm, dtype=float),
    )


def robot_for(scene) -> RobotModel:
    """The robot model of an `opl.scene.Scene`. Only the shipped IRB 52 model is supported."""
    urdf = scene.robot.urdf
    if urdf is not None:
        if not Path(urdf).is_file():
            raise ConfigError(f"{scene.source}: [robot] urdf = {str(urdf)!r}: file not found")
        if Path(urdf).resolve() != URDF_PATH:
            raise ConfigError(
                f"{scene.source}: [robot] urdf = {str(urdf)!r}: only the shipped robots/irb52/irb52.urdf is "
                "supported (its limits and kinematics live in opl/robot/model.py)"
            )
    return irb52(scene.robot.base_position_mm)
