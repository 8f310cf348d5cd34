"""Timing: limits respected on every sample, constant tool speed on strokes, shortfalls reported."""

import math

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.robot.gun_off import transition_time_s
from opl.robot.joint_path import solve_toolpath
from opl.robot.kinematics import forward_kinematics
from opl.robot.synthetic import raster_toolpath
from opl.robot.timing import DEFAULT_SAMPLE_RATE_HZ, time_joint_path
from opl.robot.trajectory import JointTrajectory

TOL = 1e-6


def test_fixed_step_and_consistent_shapes(panel_trajectory, robot):
    tr = panel_trajectory
    assert isinstance(tr, JointTrajectory)
    n = len(tr)
    assert tr.sample_rate_hz == DEFAULT_SAMPLE_RATE_HZ
    np.testing.assert_allclose(np.diff(tr.time_s), 1.0 / DEFAULT_SAMPLE_RATE_HZ, rtol=1e-9)
    assert tr.q.shape == tr.qd.shape == tr.qdd.shape == (n, 6)
    assert tr.tcp_position_mm.shape == (n, 3) and tr.tcp_rotation.shape == (n, 3, 3)
    assert tr.gun_on.dtype == bool and tr.patch.dtype.kind == "i"
    assert np.all(tr.patch[~tr.gun_on] == -1) and np.all(tr.patch[tr.gun_on] == 0)
    np.testing.assert_allclose(tr.q[0], robot.home_q_rad, atol=1e-12)  # starts and ends at home, at rest
    np.testing.assert_allclose(tr.q[-1], robot.home_q_rad, atol=1e-9)
    assert np.abs(tr.qd[[0, -1]]).max() < 1e-9
    poses = forward_kinematics(robot, tr.q)
    np.testing.assert_allclose(poses[:, :3, 3], tr.tcp_position_mm, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(tr.tcp_quaternion_xyzw, axis=1), 1.0, atol=1e-12)
    assert np.all(tr.tcp_quaternion_xyzw[:, 3] >= 0)


def test_no_sample_exceeds_position_velocity_or_acceleration_limits(panel_trajectory, robot):
    tr = panel_trajectory
    assert np.all(tr.q >= robot.lower_rad - TOL) and np.all(tr.q <= robot.upper_rad + TOL)
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))
    # Independent check: finite differences of the sampled positions.
    dt = np.diff(tr.time_s)[:, None]
    v = np.diff(tr.q, axis=0) / dt
    assert np.all(np.abs(v) <= robot.velocity_rad_s * (1 + 1e-3))
    a = np.diff(v, axis=0) / dt[1:]
    assert np.all(np.abs(a) <= robot.acceleration_rad_s2 * (1 + 1e-2))
    # ... and the velocities and accelerations stored agree with them.
    np.testing.assert_allclose(0.5 * (tr.qd[1:] + tr.qd[:-1]), v, atol=2e-3)


def test_strokes_run_at_constant_tool_speed(panel_trajectory, panel_toolpath, robot):
    tr = panel_trajectory
    assert not tr.shortfalls
    speed = panel_toolpath.strokes[0].speed_mm_s
    on = tr.gun_on[1:] & tr.gun_on[:-1]
    # Tool speed by finite differences of forward kinematics along the timed strokes.
    p = forward_kinematics(robot, tr.q)[:, :3, 3]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(tr.time_s)
    assert np.abs(v[on] / speed - 1.0).max() < 2e-3
    # The gun is on for as long as the strokes take at that speed.
    painted_mm = sum(s.length_mm for s in panel_toolpath.strokes)
    assert tr.gun_on.sum() / tr.sample_rate_hz == pytest.approx(painted_mm / speed, abs=len(panel_toolpath.strokes) * 0.0041)


def test_gun_is_off_during_moves_and_the_stroke_poses_are_the_planned_ones(panel_trajectory, panel_joint_path):
    tr = panel_trajectory
    on = np.flatnonzero(tr.gun_on)
    starts = on[np.concatenate([[True], np.diff(on) > 1])]
    assert len(starts) == len(panel_joint_path.strokes)
    for s, k in zip(panel_joint_path.strokes, starts):
        # The first gun-on sample lies on the stroke line (within 1 sample of travel of its start).
        d = np.linalg.norm(tr.tcp_position_mm[k] - s.positions_mm[0])
        assert d <= s.speed_mm_s / tr.sample_rate_hz + 1e-6


def test_too_fast_stroke_is_slowed_only_where_needed_and_reported(robot, panel):
    # 2.5 m/s over a short panel: the wrist cannot keep up everywhere.
    tp = raster_toolpath([dict(panel, height_mm=100.0, speed_mm_s=2500.0)])
    tr = time_joint_path(robot, solve_toolpath(robot, tp))
    assert tr.shortfalls
    sf = tr.shortfalls[0]
    assert sf.min_speed_mm_s < sf.commanded_mm_s * 0.99
    assert sf.start_mm <= sf.end_mm <= sf.length_mm
    assert sf.limiting.split()[0] in {f"j{j}" for j in range(1, 7)}
    assert sf.limiting.split()[1] in ("velocity", "acceleration")
    assert sf.message.startswith(f"stroke {sf.stroke} of patch {sf.patch}: tool speed drops to")
    # Limits still hold.
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))
    # Never faster than commanded.
    on = tr.gun_on[1:] & tr.gun_on[:-1]
    v = np.linalg.norm(np.diff(tr.tcp_position_mm, axis=0), axis=1) * tr.sample_rate_hz
    assert v[on].max() <= 2500.0 * 1.002


def test_start_configuration_and_no_return_home(robot, panel_joint_path):
    q0 = robot.home_q_rad + np.array([0.3, -0.1, 0.1, 0.0, 0.2, 0.5])
    tr = time_joint_path(robot, panel_joint_path, q_start=q0, end_at_home=False, sample_rate_hz=100.0)
    np.testing.assert_allclose(tr.q[0], q0, atol=1e-12)
    assert np.abs(tr.qd[-1]).max() < 1e-9
    assert not np.allclose(tr.q[-1], robot.home_q_rad, atol=1e-3)
    with pytest.raises(ConfigError, match="sample_rate_hz"):
        time_joint_path(robot, panel_joint_path, sample_rate_hz=0.0)
    with pytest.raises(ConfigError, match="q_start"):
        time_joint_path(robot, panel_joint_path, q_start=np.full(6, 10.0))


def test_transition_time_between_tool_poses(robot):
    a = forward_kinematics(robot, robot.home_q_rad)[0]
    b = a.copy()
    b[:3, 3] += (0.0, 300.0, 100.0)
    t_ab = transition_time_s(robot, a, b)
    assert 0.2 < t_ab < 3.0
    assert transition_time_s(robot, a, a) == 0.0
    c = a.copy()
    c[:3, 3] += (0.0, 900.0, 100.0)
    assert transition_time_s(robot, a, c) > t_ab
    # j1 alone through 90 deg from rest to rest takes at least the bang-bang time at the acceleration limit.
    q = robot.home_q_rad.copy()
    q[0] = math.pi / 2
    d = forward_kinematics(robot, q)[0]
    t_min = 2.0 * math.sqrt((math.pi / 2) / robot.acceleration_rad_s2[0])
    assert transition_time_s(robot, a, d) >= t_min


def test_two_patches_with_a_transition(robot, panel):
    seat = dict(centre_mm=(1000.0, 300.0, 1000.0), width_mm=400.0, height_mm=200.0, spacing_mm=100.0,
                speed_mm_s=400.0)
    tp = raster_toolpath([dict(panel, height_mm=200.0), seat])
    assert any(s.kind == "transition" for s in tp.segments)
    jp = solve_toolpath(robot, tp)
    assert not jp.unreachable and set(jp.patch_branches) == {0, 1}
    tr = time_joint_path(robot, jp)
    assert set(np.unique(tr.patch[tr.gun_on])) == {0, 1}
    assert np.all(tr.patch[~tr.gun_on] == -1)
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))
    assert np.all(tr.q >= robot.lower_rad - TOL) and np.all(tr.q <= robot.upper_rad + TOL)
