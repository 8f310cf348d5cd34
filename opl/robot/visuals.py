"""The robot's link visuals for review: primitive shapes read from the URDF and link poses over time.

The URDF's `<visual>` elements (box and cylinder geometry with their `<origin>` in the link frame) are
parsed directly; link frames in the world come from PyBullet (`getLinkState` [4]/[5], the URDF link
frame, not the centre of mass) at the requested joint samples.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from opl.errors import ConfigError
from opl.robot.bullet import BulletWorld
from opl.robot.model import RobotModel

M_TO_MM = 1000.0


@dataclass(frozen=True)
class LinkVisual:
    """One visual of a link: kind "box" (size_mm = full extents (3,)) or "cylinder" (radius_mm,
    length_mm, axis along the visual frame's z); origin_mm (3,) and quat_xyzw (4,) of the visual frame
    in the link frame; rgba (4,) uint8."""

    link: str
    kind: str
    size_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_mm: float = 0.0
    length_mm: float = 0.0
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    rgba: tuple[int, int, int, int] = (200, 200, 210, 255)


def _floats(text: str | None, n: int, default: float = 0.0) -> tuple[float, ...]:
    if text is None:
        return (default,) * n
    values = tuple(float(v) for v in text.split())
    if len(values) != n:
        raise ConfigError(f"URDF: {text!r} should have {n} numbers")
    return values


def link_visuals(urdf_path: str | Path) -> tuple[LinkVisual, ...]:
    """Box and cylinder visuals of every link in the URDF (other geometry is skipped)."""
    root = ET.parse(urdf_path).getroot()
    materials = {}
    for m in root.findall("material"):
        c = m.find("color")
        if c is not None:
            materials[m.get("name")] = tuple(int(round(255 * v)) for v in _floats(c.get("rgba"), 4, 1.0))
    out = []
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            origin = vis.find("origin")
            xyz = _floats(None if origin is None else origin.get("xyz"), 3)
            rpy = _floats(None if origin is None else origin.get("rpy"), 3)
            quat = tuple(Rotation.from_euler("xyz", rpy).as_quat().tolist())  # URDF rpy: fixed-axis x, y, z
            rgba = (200, 200, 210, 255)
            mat = vis.find("material")
            if mat is not None:
                c = mat.find("color")
                rgba = (tuple(int(round(255 * v)) for v in _floats(c.get("rgba"), 4, 1.0)) if c is not None
                        else materials.get(mat.get("name"), rgba))
            geom = vis.find("geometry")
            common = dict(link=link.get("name"), origin_mm=tuple(M_TO_MM * v for v in xyz), quat_xyzw=quat,
                          rgba=rgba)
            if geom is None:
                continue
            if (box := geom.find("box")) is not None:
                out.append(LinkVisual(kind="box", size_mm=tuple(M_TO_MM * v for v in _floats(box.get("size"), 3)),
                                      **common))
            elif (cyl := geom.find("cylinder")) is not None:
                out.append(LinkVisual(kind="cylinder", radius_mm=M_TO_MM * float(cyl.get("radius")),
                                      length_mm=M_TO_MM * float(cyl.get("length")), **common))
    return tuple(out)


def link_poses(robot: RobotModel, q: np.ndarray, links: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World poses of the named links for joint samples q (k, 6): {link: (positions_mm (k, 3),
    quaternions_xyzw (k, 4))}."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    out = {name: (np.zeros((len(q), 3)), np.zeros((len(q), 4))) for name in links}
    with BulletWorld(robot, gravity=False) as world:
        for i, qi in enumerate(q):
            world.set_q(qi)
            for name in links:
                idx = world.link_index[name]
                if idx == -1:  # the fixed base: its link frame is the robot base (PyBullet reports its COM)
                    pos, quat = robot.base_position_mm / M_TO_MM, (0.0, 0.0, 0.0, 1.0)
                else:
                    state = pb.getLinkState(world.robot_id, idx, computeForwardKinematics=1,
                                            physicsClientId=world.client)
                    pos, quat = state[4], state[5]
                out[name][0][i] = np.asarray(pos) * M_TO_MM
                out[name][1][i] = quat
    return out
