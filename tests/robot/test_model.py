"""The model constants agree with the URDF they mirror, and the URDF is complete."""

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.robot import model
from opl.robot.model import RobotModel, irb52


def _urdf():
    return ET.parse(model.URDF_PATH).getroot()


def _joints():
    return {j.get("name"): j for j in _urdf().findall("joint")}


def _origin(el):
    o = el.find("origin")
    xyz = np.array([float(v) for v in o.get("xyz").split()])
    rpy = np.array([float(v) for v in o.get("rpy").split()])
    return xyz, rpy


def _rpy_matrix(rpy):
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_joint_limits_velocity_effort_match_the_urdf():
    joints = _joints()
    for j, name in enumerate(model.JOINT_NAMES):
        lim = joints[name].find("limit")
        assert float(lim.get("lower")) == pytest.approx(model.JOINT_LOWER_RAD[j], abs=1e-12)
        assert float(lim.get("upper")) == pytest.approx(model.JOINT_UPPER_RAD[j], abs=1e-12)
        assert float(lim.get("velocity")) == pytest.approx(model.JOINT_VELOCITY_RAD_S[j], abs=1e-12)
        assert float(lim.get("effort")) == pytest.approx(model.JOINT_EFFORT_NM[j])


def test_published_limits_in_degrees():
    np.testing.assert_allclose(np.degrees(model.JOINT_LOWER_RAD), [-180, -90, -245, -200, -115, -400])
    np.testing.assert_allclose(np.degrees(model.JOINT_UPPER_RAD), [180, 120, 65, 200, 115, 400])
    np.testing.assert_allclose(np.degrees(model.JOINT_VELOCITY_RAD_S), 180.0)


def test_joint_origins_and_axes_match_the_opw_parameters():
    joints = _joints()
    p = model.OPW_PARAMETERS_MM
    want = {"joint_1": ((0, 0, p["c1"]), (0, 0, 1)), "joint_2": ((p["a1"], 0, 0), (0, 1, 0)),
            "joint_3": ((0, 0, p["c2"]), (0, 1, 0)), "joint_4": ((0, 0, 0), (1, 0, 0)),
            "joint_5": ((p["c3"], 0, 0), (0, 1, 0)), "joint_6": ((p["c4"], 0, 0), (1, 0, 0))}
    for name, (xyz_mm, axis) in want.items():
        xyz, rpy = _origin(joints[name])
        np.testing.assert_allclose(xyz * 1000.0, xyz_mm, atol=1e-9)
        np.testing.assert_allclose(rpy, 0.0)
        np.testing.assert_allclose([float(v) for v in joints[name].find("axis").get("xyz").split()], axis)


def test_flange_to_tcp_is_the_urdf_gun_chain():
    joints = _joints()
    t = np.eye(4)
    for name in ("gun_mount", "gun_head_joint", "tcp_joint"):
        xyz, rpy = _origin(joints[name])
        step = np.eye(4)
        step[:3, :3] = _rpy_matrix(rpy)
        step[:3, 3] = xyz * 1000.0
        t = t @ step
    np.testing.assert_allclose(t, model.FLANGE_TO_TCP, atol=1e-9)
    assert joints["tcp_joint"].find("child").get("link") == "tcp"


def test_every_link_has_mass_inertia_and_geometry():
    for link in _urdf().findall("link"):
        inertial = link.find("inertial")
        assert inertial is not None, link.get("name")
        assert float(inertial.find("mass").get("value")) > 0
        inertia = inertial.find("inertia")
        assert all(float(inertia.get(k)) > 0 for k in ("ixx", "iyy", "izz"))
        if link.get("name") != "tcp":
            assert link.find("visual") is not None and link.find("collision") is not None, link.get("name")


def test_readme_documents_the_chosen_acceleration_and_jerk():
    text = (Path(model.URDF_PATH).parents[1] / "README.md").read_text()
    for deg in np.degrees(np.unique(model.JOINT_ACCELERATION_RAD_S2)):
        assert re.search(rf"\b{deg:.0f} deg/s²", text), deg
    for deg in np.degrees(np.unique(model.JOINT_JERK_RAD_S3)):
        assert re.search(rf"\b{deg:.0f} deg/s³", text), deg
    assert "242.426, 0, 42.426" in text


def test_limits_are_plausible_multiples():
    ratio = model.JOINT_ACCELERATION_RAD_S2 / model.JOINT_VELOCITY_RAD_S
    assert np.all((ratio >= 2.0) & (ratio <= 4.0))
    np.testing.assert_allclose(model.JOINT_JERK_RAD_S3 / model.JOINT_ACCELERATION_RAD_S2, 10.0)


def test_model_validation_names_the_field():
    good = irb52()
    with pytest.raises(ConfigError, match="base_position_mm"):
        good.with_base((0.0, float("nan"), 0.0))
    from dataclasses import replace
    with pytest.raises(ConfigError, match="velocity_rad_s"):
        replace(good, velocity_rad_s=np.zeros(6))
    assert isinstance(good.with_base((1.0, 2.0, 3.0)), RobotModel)
    assert good.within_limits(good.home_q_rad)[0]
