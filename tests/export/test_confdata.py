"""confdata against the arm's own geometry: the wrist centre of the closed form is FK's, the eight IK
branches of a pose carry eight different cfx, and a pose with its confdata re-solves to its joints."""

import math

import numpy as np
import pytest

from opl.errors import KinematicsError
from opl.export.confdata import arm_flags, confdata, solve_confdata
from opl.robot.kinematics import N_BRANCHES, _solver, forward_kinematics, inverse_kinematics
from opl.robot.model import irb52


def _random_q(robot, n, seed=0):
    return np.random.default_rng(seed).uniform(robot.lower_rad, robot.upper_rad, size=(n, 6))


def _wrist_centre_from_fk(robot, q):
    _, ee = _solver(robot)
    flange = forward_kinematics(robot, q) @ np.linalg.inv(ee)  # OPW flange: z out of the flange
    return flange[:, :3, 3] - robot.opw_parameters_mm["c4"] * flange[:, :3, 2]


def test_front_and_back_of_axis_1_follow_the_wrist_centre_from_fk():
    robot = irb52()
    q = _random_q(robot, 400)
    c = _wrist_centre_from_fk(robot, q)
    along_arm = c[:, 0] * np.cos(q[:, 0]) + c[:, 1] * np.sin(q[:, 0])
    keep = np.abs(along_arm) > 1.0
    assert keep.sum() > 300
    assert np.array_equal(arm_flags(robot, q)[keep, 0], (along_arm < 0)[keep].astype(int))


def test_front_and_back_of_the_lower_arm_follow_the_urdf_links_in_pybullet():
    from opl.robot.visuals import link_poses

    robot = irb52()
    q = _random_q(robot, 60, seed=4)
    poses = link_poses(robot, q, ["link_2", "link_3"])  # frames at the j2 and j3 axes
    shoulder, elbow = poses["link_2"][0], poses["link_3"][0]
    c = _wrist_centre_from_fk(robot, q)
    normal = np.column_stack([-np.sin(q[:, 0]), np.cos(q[:, 0]), np.zeros(len(q))])  # j2's axis (y after j1)
    # in front of the lower arm as at home (lower arm up, wrist centre forward): (elbow - shoulder) x
    # (centre - shoulder) along +y after j1; behind: the other side
    side = np.einsum("ij,ij->i", np.cross(elbow - shoulder, c - shoulder), normal)
    keep = np.abs(side) > 1e3
    assert keep.sum() > 40
    assert np.array_equal(arm_flags(robot, q)[keep, 1], (side < 0)[keep].astype(int))
    assert arm_flags(robot, robot.home_q_rad).tolist() == [[0, 0, 0]]  # ABB's cfx 0 at home


def test_cf_quadrants_are_floor_of_quarter_turns():
    robot = irb52()
    q = np.radians([[-135.0, 0, 0, 200.0 - 1e-6, 10, -400.0 + 1e-6], [10.0, 0, 0, -1.0, -10, 91.0]])
    assert confdata(robot, q)[:, :3].tolist() == [[-2, 2, -5], [0, -1, 1]]
    assert confdata(robot, q)[:, 3].tolist()[1] % 2 == 1  # j5 < 0


def test_the_eight_branches_of_a_pose_have_eight_configurations():
    robot = irb52()
    poses = forward_kinematics(robot, _random_q(robot, 50, seed=1))
    ik = inverse_kinematics(robot, poses)
    seen = 0
    for i in range(len(poses)):
        q = ik.joints[i]
        ok = ~np.isnan(q).any(axis=1)
        if ok.sum() < N_BRANCHES:
            continue
        assert len(set(confdata(robot, q)[:, 3].tolist())) == N_BRANCHES
        seen += 1
    assert seen > 10


def test_a_pose_and_its_confdata_re_solve_to_its_joints():
    robot = irb52((100.0, -50.0, 0.0))
    q = _random_q(robot, 200, seed=2)
    q = q[np.abs(q[:, 4]) > math.radians(1.0)]  # away from the wrist singularity
    poses = forward_kinematics(robot, q)
    conf = confdata(robot, q)
    for i in range(len(q)):
        assert np.abs(solve_confdata(robot, poses[i], conf[i]) - q[i]).max() < 1e-6


def test_a_confdata_no_solution_has_is_one_error_naming_it():
    robot = irb52()
    q = np.radians([20.0, 10.0, 20.0, 30.0, 40.0, 50.0])
    conf = confdata(robot, q)[0]
    conf[0] += 2  # j1 a half turn away: not that pose
    with pytest.raises(KinematicsError, match=r"confdata \[2,0,0,0\]|no IK solution"):
        solve_confdata(robot, forward_kinematics(robot, q)[0], conf)
