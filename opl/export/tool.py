"""The spray gun as a controller tool: its tcp frame and load relative to the robot's flange, read from
the robot's URDF (the links fixed to the flange link and their inertials).

The flange frame is the controller's (ABB tool0: z out of the flange), OPW's flange frame; the URDF's
link_6 has x out of the flange (`OPW_FLANGE_TO_LINK6`).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from opl.errors import ConfigError
from opl.robot.model import FLANGE_LINK, OPW_FLANGE_TO_LINK6, TCP_LINK, RobotModel, pose_matrix


@dataclass(frozen=True)
class GunTool:
    """tcp_mm (3,) and tcp_quaternion_wxyz (4,): the tcp in the flange frame; mass_kg and cog_mm (3,): the
    gun's mass and centre of gravity (flange frame), from the links fixed beyond the flange."""

    tcp_mm: np.ndarray
    tcp_quaternion_wxyz: np.ndarray
    mass_kg: float
    cog_mm: np.ndarray


def _origin(element) -> np.ndarray:
    """(4, 4) transform (mm) of a URDF <origin> (absent: identity)."""
    o = element.find("origin") if element is not None else None
    if o is None:
        return np.eye(4)
    xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()]) * 1000.0
    rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
    return pose_matrix(Rotation.from_euler("xyz", rpy).as_matrix(), xyz)


def gun_tool(robot: RobotModel) -> GunTool:
    """The gun of `robot` as a tool (from its URDF); raises ConfigError naming the URDF if the tcp link is
    not fixed to the flange."""
    path = Path(robot.urdf_path)
    root = ET.parse(path).getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    fixed = [j for j in root.findall("joint") if j.get("type") == "fixed"]
    frames = {FLANGE_LINK: np.eye(4)}  # link frames relative to the flange link, walked down the fixed joints
    grew = True
    while grew:
        grew = False
        for j in fixed:
            parent, child = j.find("parent").get("link"), j.find("child").get("link")
            if parent in frames and child not in frames:
                frames[child] = frames[parent] @ _origin(j)
                grew = True
    if TCP_LINK not in frames:
        raise ConfigError(f"{path}: link {TCP_LINK!r} is not fixed to the flange link {FLANGE_LINK!r}")
    mass, moment = 0.0, np.zeros(3)
    for name, frame in frames.items():
        inertial = links[name].find("inertial") if name != FLANGE_LINK and name in links else None
        if inertial is None or inertial.find("mass") is None:
            continue
        m = float(inertial.find("mass").get("value"))
        centre = (frame @ _origin(inertial))[:3, 3]
        mass += m
        moment += m * (OPW_FLANGE_TO_LINK6 @ np.append(centre, 1.0))[:3]
    tcp = OPW_FLANGE_TO_LINK6 @ frames[TCP_LINK]
    quat = Rotation.from_matrix(tcp[:3, :3]).as_quat(scalar_first=True)
    quat = -quat if quat[0] < 0 else quat
    return GunTool(tcp_mm=tcp[:3, 3], tcp_quaternion_wxyz=quat, mass_kg=mass,
                   cog_mm=moment / mass if mass > 0 else np.zeros(3))
