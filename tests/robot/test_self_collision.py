"""Self-collision: the arm against itself, checked pair by pair, and the IK's branch choice around it."""

import numpy as np
import pytest

from opl.robot.collision import SELF_COLLISION_IGNORED, ClearanceChecker, SelfClearance, check_collisions
from opl.robot.joint_path import _BranchFit, _choose
from opl.robot.visuals import link_poses

#: A configuration the chair's first program used for its front legs: the arm reaching back over itself
#: (q1 -125 deg, q3 -214 deg), which puts the wrist and the gun inside the pedestal.
BACK_FLIP_Q = np.array([-2.19, -1.0, -3.73, 1.737, 1.567, 1.59])


def test_pairs_leave_out_joined_rigid_and_ignored_links(robot):
    with ClearanceChecker(robot, floor=False, self_collision=True) as ch:
        names = {frozenset((ch.world.link_name[a], ch.world.link_name[b])) for a, b in ch.self_pairs}
    assert frozenset(("base_link", "gun_body")) in names and frozenset(("link_2", "gun_head")) in names
    for joined in (("base_link", "link_1"), ("link_3", "link_4"), ("link_6", "gun_body"), ("gun_body", "gun_head"),
                   ("link_5", "gun_body")):  # one joint apart, or rigidly attached (gun on the flange)
        assert frozenset(joined) not in names
    for pair in SELF_COLLISION_IGNORED:
        assert frozenset(pair) not in names


def test_zero_and_home_are_clear_and_the_back_flip_is_not(robot):
    with SelfClearance(robot) as arm:
        assert arm.clear(np.zeros(6))
        assert arm.clear(robot.home_q_rad)
        assert not arm.clear(BACK_FLIP_Q)
        assert not arm.clear(np.stack([np.zeros(6), BACK_FLIP_Q]))  # any sample of a stroke


def test_back_flip_contact_is_where_the_geometry_says(robot):
    # independent of PyBullet's contact query: points on the wrist housing (link_5's collision cylinder in
    # the URDF, radius 60 mm, length 140 mm about its y axis), placed by the URDF's own kinematics, lie
    # inside the pedestal's box (0.56 x 0.56 x 0.30 m about the base): the pair must be reported as
    # penetrating
    from scipy.spatial.transform import Rotation

    p, quat = link_poses(robot, BACK_FLIP_Q[None], ["link_5"])["link_5"]
    t, a = np.meshgrid(np.linspace(-70, 70, 15), np.linspace(0, 2 * np.pi, 24), indexing="ij")
    local = np.stack([60 * np.cos(a), t, 60 * np.sin(a)], -1).reshape(-1, 3)
    w = p[0] + local @ Rotation.from_quat(quat[0]).as_matrix().T - np.asarray(robot.base_position_mm, dtype=float)
    inside = (np.abs(w[:, 0]) < 280) & (np.abs(w[:, 1]) < 280) & (w[:, 2] > 0) & (w[:, 2] < 300)
    assert inside.any()
    report = check_collisions(robot, [0.0], BACK_FLIP_Q[None], part_mesh=None, floor=False)
    hits = {c.obstacle: c for c in report.contacts if c.link == "base_link"}
    assert "self:link_5" in hits and hits["self:link_5"].distance_mm < 0
    assert "self-collision" in hits["self:link_5"].message
    assert check_collisions(robot, [0.0], BACK_FLIP_Q[None], floor=False, self_collision=False).ok


def _fit(branch, q0):
    q = np.tile(np.asarray(q0, dtype=float), (3, 1))
    return _BranchFit(branch, q, "", margin_rad=1.0, wrist_rad=1.0)


def test_branch_choice_prefers_a_self_clear_branch():
    preferred, other = _fit(3, np.zeros(6)), _fit(0, np.full(6, 0.5))
    fits = [(False, preferred), (False, other)]
    assert _choose(fits, np.zeros(6), 3)[1] is preferred
    clear = lambda q: not np.allclose(q, 0.0)  # noqa: E731  the preferred branch collides
    assert _choose(fits, np.zeros(6), 3, clear)[1] is other
    assert _choose(fits, np.zeros(6), 3, lambda q: False)[1] is preferred  # none clear: the best all the same


@pytest.mark.parametrize("angle_deg", [15.0, -30.0])
def test_pitched_stroke_keeps_aim_standoff_and_frame(angle_deg):
    from opl.planning.strokes import Stroke, pitched

    n = 5
    # long axis x = world y, travel y = world z (up a wall), spray z = world x
    rot = np.tile(np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), (n, 1, 1))
    surface = np.column_stack([np.full(n, 700.0), np.zeros(n), np.linspace(100, 500, n)])
    s = Stroke(surface - 200.0 * rot[:, :, 2], rot, surface, 100.0, 0, 0)
    p = pitched(s, np.radians(angle_deg), 200.0)
    np.testing.assert_allclose(np.linalg.norm(p.positions_mm - surface, axis=1), 200.0)
    np.testing.assert_allclose(p.rotations[:, :, 0], rot[:, :, 0])  # the long axis stays
    for r in p.rotations:
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    lean = np.degrees(np.arcsin(p.rotations[0, :, 2] @ rot[0, :, 1]))
    assert lean == pytest.approx(angle_deg)


def test_box_prefilter_changes_no_verdict(robot):
    import pybullet as pb

    from opl.robot.bullet import MM

    q = np.random.default_rng(5).uniform(robot.lower_rad, robot.upper_rad, (120, 6))
    with SelfClearance(robot) as arm:
        ch = arm.checker
        w = ch.world
        fast = [arm.clear(qi) for qi in q]
        brute = []
        for qi in q:
            w.set_q(qi)
            brute.append(not any(pb.getClosestPoints(w.robot_id, w.robot_id, ch.margin_mm * MM, linkIndexA=a,
                                                     linkIndexB=b, physicsClientId=w.client)
                                 for a, b in ch.self_pairs))
    assert fast == brute
    assert 0 < sum(fast) < len(fast)  # both verdicts occur


def test_in_contact_sees_the_arm_itself(robot):
    """The gun-off move planner's question (`in_contact`) includes self-collision when asked for."""
    with ClearanceChecker(robot, floor=False, self_collision=True) as ch:
        assert ch.in_contact(BACK_FLIP_Q) and not ch.in_contact(robot.home_q_rad)
    with ClearanceChecker(robot, floor=False) as ch:
        assert not ch.in_contact(BACK_FLIP_Q)
