"""Simulated execution in PyBullet follows the commanded trajectory; the log is complete."""

import numpy as np
import pytest
import trimesh

from opl.errors import ConfigError
from opl.robot.execution import execute
from opl.robot.kinematics import forward_kinematics
from opl.robot.trajectory import canonical_quaternions


@pytest.fixture(scope="module")
def executed(robot, panel_trajectory):
    part = trimesh.creation.box(extents=(20.0, 1400.0, 1000.0))
    part.apply_translation((1100.0 + 200.0 + 10.0, 0.0, 1200.0))
    return execute(robot, panel_trajectory, part_mesh=part)


def test_log_shapes_and_commanded_fields(executed, panel_trajectory):
    log, tr = executed, panel_trajectory
    n = len(tr)
    assert len(log) == n
    assert log.q.shape == log.qd.shape == (n, 6)
    assert log.tcp_position_mm.shape == (n, 3) and log.tcp_quaternion_xyzw.shape == (n, 4)
    assert log.tcp_rotation.shape == (n, 3, 3)
    np.testing.assert_array_equal(log.gun_on, tr.gun_on)
    np.testing.assert_array_equal(log.patch, tr.patch)
    np.testing.assert_array_equal(log.time_s, tr.time_s)
    assert log.physics_rate_hz >= 240.0


def test_actual_pose_is_the_forward_kinematics_of_actual_joints(robot, executed):
    log = executed
    poses = forward_kinematics(robot, log.q)
    np.testing.assert_allclose(log.tcp_position_mm, poses[:, :3, 3], atol=1e-3)
    np.testing.assert_allclose(log.tcp_rotation, poses[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(log.tcp_quaternion_xyzw, canonical_quaternions(log.tcp_rotation), atol=1e-12)


def test_tracking_error_is_small(executed, panel_trajectory):
    log = executed
    assert log.max_tracking_error_mm < 1.0
    assert log.rms_tracking_error_mm <= log.max_tracking_error_mm
    assert log.max_tracking_error_gun_on_mm < 0.5
    np.testing.assert_allclose(log.q, panel_trajectory.q, atol=1e-3)
    assert log.real_time_factor > 1.0


def test_tracking_error_is_measured_not_assumed(robot, panel_trajectory):
    # Weak motors (1 % of the effort) cannot hold the arm up: the error must show it.
    from dataclasses import replace

    weak = replace(robot, effort_nm=robot.effort_nm * 0.01)
    short = slice(0, 250)
    from opl.robot.trajectory import JointTrajectory

    tr = panel_trajectory
    part = JointTrajectory(tr.time_s[short], tr.q[short], tr.qd[short], tr.qdd[short], tr.gun_on[short],
                           tr.patch[short], tr.tcp_position_mm[short], tr.tcp_rotation[short])
    log = execute(weak, part)
    assert log.max_tracking_error_mm > 10.0


def test_physics_rate_is_checked(robot, panel_trajectory):
    with pytest.raises(ConfigError, match="physics_rate_hz"):
        execute(robot, panel_trajectory, physics_rate_hz=100.0)


def test_checkpoint_gets_the_first_samples_of_the_same_log(robot, panel_trajectory, executed):
    """The log handed over mid-run is the full log's first k + 1 samples, bit for bit."""
    got = []
    k = len(panel_trajectory) // 3
    full = execute(robot, panel_trajectory, checkpoint=(k, got.append))
    assert len(got) == 1 and len(got[0]) == k + 1
    for name in ("time_s", "q", "qd", "tcp_position_mm", "tcp_quaternion_xyzw", "gun_on", "commanded_tcp_mm"):
        np.testing.assert_array_equal(getattr(got[0], name), getattr(full, name)[: k + 1], err_msg=name)
        np.testing.assert_array_equal(getattr(full, name), getattr(executed, name), err_msg=name)
    first = []
    execute(robot, panel_trajectory, checkpoint=(0, first.append))
    assert len(first[0]) == 1
    with pytest.raises(ConfigError, match="checkpoint sample"):
        execute(robot, panel_trajectory, checkpoint=(len(panel_trajectory), got.append))
