"""FK against PyBullet, IK round trips on every branch, tool-path IK on one branch per stroke."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from opl.errors import ConfigError, KinematicsError
from opl.robot.bullet import BulletWorld
from opl.robot.joint_path import FLIP_ABOUT_SPRAY, solve_toolpath
from opl.robot.kinematics import (
    N_BRANCHES,
    forward_kinematics,
    inverse_kinematics,
    poses_from,
    solve_pose,
)
from opl.robot.model import MAX_JOINT_STEP_RAD, irb52
from opl.robot.synthetic import panel_raster, raster_toolpath
from opl.toolpath import Segment, ToolPath


@pytest.mark.parametrize("base_mm", [(0.0, 0.0, 0.0), (250.0, -400.0, 300.0)])
def test_forward_kinematics_matches_pybullet_tcp(rng, random_q, base_mm):
    robot = irb52(base_mm)
    q = random_q(robot, rng, 200, margin_rad=0.0)
    ours = forward_kinematics(robot, q)
    with BulletWorld(robot, gravity=False) as world:
        theirs = np.empty_like(ours)
        for i, qi in enumerate(q):
            world.set_q(qi)
            theirs[i] = world.tcp_pose()
    assert np.abs(ours[:, :3, 3] - theirs[:, :3, 3]).max() < 1e-3  # mm: 1e-6 m
    assert np.abs(ours[:, :3, :3] - theirs[:, :3, :3]).max() < 1e-6


def test_home_sprays_forward_with_footprint_axis_down(robot):
    t = forward_kinematics(robot, robot.home_q_rad)[0]
    np.testing.assert_allclose(t[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(t[:3, 0], [0, 0, -1], atol=1e-12)


def test_every_ik_branch_reproduces_its_pose(robot, rng, random_q):
    q = random_q(robot, rng, 300)
    poses = forward_kinematics(robot, q)
    ik = inverse_kinematics(robot, poses)
    assert ik.joints.shape == (300, N_BRANCHES, 6)
    exists = ~np.isnan(ik.joints).any(axis=2)
    assert exists.sum() > 300 * 4  # most random poses have most branches
    back = forward_kinematics(robot, ik.joints[exists])
    target = np.repeat(poses[:, None], N_BRANCHES, axis=1)[exists]
    assert np.abs(back[:, :3, 3] - target[:, :3, 3]).max() < 1e-6
    assert np.abs(back[:, :3, :3] - target[:, :3, :3]).max() < 1e-9
    # The original configuration is one of the branches, modulo whole turns.
    d = np.angle(np.exp(1j * (ik.joints - q[:, None, :])))
    assert np.all(np.nanmin(np.abs(d).max(axis=2), axis=1) < 1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.02, 0.98), min_size=6, max_size=6))
def test_solve_pose_round_trip_inside_limits(fractions):
    robot = irb52()
    q = robot.lower_rad + np.array(fractions) * (robot.upper_rad - robot.lower_rad)
    # Away from the wrist singularity (j5 = 0) and the stretched elbow (j3 = -90 deg), where the
    # solution is not unique or lies on the reach boundary.
    assume(abs(q[4]) > 0.05 and abs(q[2] + math.pi / 2) > 0.05)
    pose = forward_kinematics(robot, q)[0]
    sol = solve_pose(robot, pose, q_near=q)
    assert robot.within_limits(sol)[0]
    np.testing.assert_allclose(forward_kinematics(robot, sol)[0], pose, atol=1e-6)
    # Nearest the configuration it came from: the very same one (incl. the +-2 pi copies of j4 and j6).
    np.testing.assert_allclose(sol, q, atol=1e-6)


def test_turn_copies_of_j4_and_j6_are_used(robot):
    q = np.array([0.2, 0.3, -0.2, math.radians(190.0), 0.6, math.radians(350.0)])
    pose = forward_kinematics(robot, q)[0]
    np.testing.assert_allclose(solve_pose(robot, pose, q_near=q), q, atol=1e-9)
    hint = q.copy()
    hint[3], hint[5] = 0.0, 0.0
    near_zero = solve_pose(robot, pose, q_near=hint)  # the copies nearest 0: j4 -170 deg, j6 -10 deg
    np.testing.assert_allclose(near_zero, q - [0, 0, 0, 2 * math.pi, 0, 2 * math.pi], atol=1e-9)
    assert robot.within_limits(near_zero)[0]


def test_solve_pose_out_of_reach_says_so(robot):
    pose = np.eye(4)
    pose[:3, 3] = (3000.0, 0.0, 1000.0)
    with pytest.raises(KinematicsError, match="beyond the arm's reach"):
        solve_pose(robot, pose)


def test_panel_strokes_stay_on_one_branch_and_reproduce_poses(robot, panel_toolpath, panel_joint_path):
    jp = panel_joint_path
    assert not jp.unreachable
    strokes = jp.strokes
    assert len(strokes) == len(panel_toolpath.strokes)
    for s in strokes:
        assert robot.within_limits(s.q).all()
        assert np.abs(np.diff(s.q, axis=0)).max() < MAX_JOINT_STEP_RAD / 2  # continuous, no flips
        back = forward_kinematics(robot, s.q)
        np.testing.assert_allclose(back[:, :3, 3], s.positions_mm, atol=1e-6)
        np.testing.assert_allclose(back[:, :3, :3], s.rotations, atol=1e-9)
        # Planned rotations, or the same turned half a turn about the spray axis.
        src = panel_toolpath.segments[s.segment_index]
        planned = src.rotations[np.round(s.source_index).astype(int)]
        want = planned @ FLIP_ABOUT_SPRAY if s.flipped else planned
        np.testing.assert_allclose(s.rotations[::5], want[::5], atol=0.1)  # slerped between samples
        np.testing.assert_allclose(s.rotations[:, :, 2], planned[:, :, 2], atol=1e-9)  # spray axis kept
        assert s.wrist_angle_rad > math.radians(10.0)
        assert s.limit_margin_rad > math.radians(10.0)
    assert len({s.branch for s in strokes}) == 1  # one branch for the whole patch


def test_densified_strokes_are_fine_enough(panel_joint_path):
    for s in panel_joint_path.strokes:
        assert np.diff(s.arc_mm).max() <= 10.0 + 1e-9
        assert s.source_index[0] == 0.0 and np.all(np.diff(s.source_index) > 0)


def test_without_symmetric_footprint_the_planned_rotation_is_kept(robot, panel):
    tp = raster_toolpath([dict(panel, height_mm=100.0)])
    jp = solve_toolpath(robot, tp, symmetric_footprint=False)
    for s in jp.segments:
        assert not s.flipped


def test_unreachable_stroke_is_reported_not_dropped(robot, panel):
    good = panel_raster(**panel)
    far = Segment("stroke", np.array([[2600.0, -100.0, 1000.0], [2600.0, 100.0, 1000.0]]),
                  good[1].rotations[:2], 500.0, True, patch=3, stroke=14)
    tp = ToolPath(tuple(good) + (far,))
    jp = solve_toolpath(robot, tp)
    assert len(jp.strokes) == len([s for s in good if s.kind == "stroke"])
    (u,) = jp.unreachable_strokes
    assert (u.patch, u.stroke, u.segment_index, u.samples) == (3, 14, len(good), (0, 1))
    assert u.message.startswith("stroke 14 of patch 3: pose unreachable (wrist centre")
    assert "samples 0-1" in u.message
    assert not u.sample_ok.any() and all(u.sample_reasons)


def test_partly_unreachable_stroke_names_its_samples(robot, panel):
    rot = panel_raster(**panel)[1].rotations[0]
    y = np.linspace(-100.0, 100.0, 5)
    p = np.column_stack([np.full(5, 1100.0), y, np.full(5, 1200.0)])
    p[3:, 0] = 2600.0
    seg = Segment("stroke", p, np.repeat(rot[None], 5, axis=0), 400.0, True, patch=0, stroke=2)
    ok = Segment("stroke", p[:3] * [1, 1, 1], np.repeat(rot[None], 3, axis=0), 400.0, True, patch=0, stroke=1)
    jp = solve_toolpath(robot, ToolPath((ok, seg)))
    (u,) = jp.unreachable
    assert u.samples == (3, 4)
    assert u.sample_ok.tolist() == [True, True, True, False, False]


def test_joint_limit_reason_names_the_joint(robot):
    # Spraying straight back at the robot's own base is outside j1..j6 limits or reach.
    rot = np.column_stack([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]).astype(float)
    p = np.array([[-300.0, 0.0, 300.0], [-300.0, 50.0, 300.0]])
    seg = Segment("stroke", p, np.repeat(rot[None], 2, axis=0), 300.0, True, patch=1, stroke=0)
    with pytest.raises(KinematicsError, match="out of reach.*stroke 0 of patch 1"):
        solve_toolpath(robot, ToolPath((seg,)))


def test_entirely_unreachable_part_raises(robot, panel):
    tp = raster_toolpath([dict(panel, centre_mm=(3000.0, 0.0, 1000.0))])
    with pytest.raises(KinematicsError, match="out of reach"):
        solve_toolpath(robot, tp)


def test_stroke_without_speed_is_a_config_error(robot, panel):
    seg = panel_raster(**panel)[1]
    bad = Segment("stroke", seg.positions_mm, seg.rotations, float("nan"), True, patch=0, stroke=0)
    with pytest.raises(ConfigError, match="stroke 0 of patch 0.*speed_mm_s = nan"):
        solve_toolpath(robot, ToolPath((bad,)))


def test_base_offset_moves_the_reachable_region(robot, panel):
    tp = raster_toolpath([dict(panel, centre_mm=(1100.0 + 2000.0, 500.0, 1200.0))])
    with pytest.raises(KinematicsError):
        solve_toolpath(robot, tp)
    jp = solve_toolpath(irb52((2000.0, 500.0, 0.0)), tp)
    assert not jp.unreachable_strokes
    s = jp.strokes[0]
    np.testing.assert_allclose(forward_kinematics(irb52((2000.0, 500.0, 0.0)), s.q)[:, :3, 3], s.positions_mm,
                               atol=1e-6)


def test_poses_from_shapes():
    t = poses_from(np.zeros((2, 3)), np.repeat(np.eye(3)[None], 2, axis=0))
    assert t.shape == (2, 4, 4) and np.all(t[:, 3, 3] == 1.0)


@pytest.mark.parametrize("name, centre, width, height", [
    ("panel 1000 x 600", (1100.0, 0.0, 1200.0), 1000.0, 600.0),
    ("seat 400 x 500", (1000.0, 0.0, 1100.0), 400.0, 500.0),
])
@pytest.mark.parametrize("vertical", [False, True])
def test_documented_placements_are_comfortable(robot, name, centre, width, height, vertical):
    """robots/README.md recommends these placements (gun plane, spraying +x): every stroke keeps at
    least 15 deg from every joint limit and from the wrist singularity."""
    kw = dict(centre_mm=centre, width_mm=width, height_mm=height, spacing_mm=50.0, speed_mm_s=500.0)
    if vertical:
        kw.update(width_mm=height, height_mm=width, across=(0.0, 0.0, 1.0))
    jp = solve_toolpath(robot, raster_toolpath([kw]))
    assert not jp.unreachable
    worst = min(min(s.limit_margin_rad, s.wrist_angle_rad) for s in jp.strokes)
    assert worst > math.radians(15.0), f"{name}: {math.degrees(worst):.1f} deg"
