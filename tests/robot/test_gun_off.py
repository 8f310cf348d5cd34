"""Gun-off moves: the tool path's lifted waypoints are solved and visited, limits hold, and a move that
would hit the part is re-planned over it."""

import numpy as np
import pytest
import trimesh

from opl.robot.collision import check_collisions
from opl.robot.gun_off import RETRY_ROUTES
from opl.robot.joint_path import solve_toolpath
from opl.robot.kinematics import forward_kinematics
from opl.robot.synthetic import lifted_toolpath, straight_stroke
from opl.robot.timing import time_joint_path
from opl.toolpath import Segment, ToolPath

TOL = 1e-6
DOWN = (0.0, 0.0, -1.0)
HOME_MM = (800.0, 0.0, 1100.0)


def _two_strokes(approach_mm=100.0):
    """Two strokes spraying down at z = 700 mm, either side of y = 0, joined as the planner joins patches."""
    a = straight_stroke((1100.0, -550.0, 700.0), (1100.0, -250.0, 700.0), DOWN, patch=0)
    b = straight_stroke((1100.0, 250.0, 700.0), (1100.0, 550.0, 700.0), DOWN, patch=1)
    return lifted_toolpath([a, b], HOME_MM, approach_mm)


def _table_with_box(box_top_mm=820.0):
    """A table top at z = 500 mm under both strokes and a 300 mm box between them up to box_top_mm."""
    table = trimesh.creation.box(extents=(600.0, 1400.0, 20.0))
    table.apply_translation((1100.0, 0.0, 490.0))
    box = trimesh.creation.box(extents=(300.0, 300.0, box_top_mm - 500.0))
    box.apply_translation((1100.0, 0.0, 500.0 + (box_top_mm - 500.0) / 2))
    return trimesh.util.concatenate([table, box])


@pytest.fixture(scope="module")
def lifted(robot):
    tp = _two_strokes()
    jp = solve_toolpath(robot, tp)
    return tp, jp, time_joint_path(robot, jp)


def _polyline_distance(points, p):
    """Distance (mm) from p (3,) to the polyline through points (n, 3)."""
    a, b = points[:-1], points[1:]
    ab = b - a
    w = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + w[:, None] * ab - p, axis=1).min())


def test_lifted_waypoints_are_solved_on_the_strokes_branch(robot, lifted):
    tp, jp, _ = lifted
    assert not jp.unreachable
    kinds = [s.kind for s in jp.segments]
    assert kinds == ["approach", "stroke", "transition", "stroke", "retreat"]
    approach, a, transition, b, retreat = jp.segments
    # approach: home point and the first start lifted; transition: both lifted ends; retreat: lifted end, home.
    assert approach.source_index.tolist() == [0.0, 1.0]
    assert transition.source_index.tolist() == [1.0, 2.0]
    assert retreat.source_index.tolist() == [1.0, 2.0]
    np.testing.assert_allclose(transition.positions_mm, [[1100.0, -250.0, 800.0], [1100.0, 250.0, 800.0]])
    for seg in (approach, transition, retreat):
        np.testing.assert_allclose(forward_kinematics(robot, seg.q)[:, :3, 3], seg.positions_mm, atol=1e-6)
        assert robot.within_limits(seg.q).all()
    assert transition.branch == a.branch == b.branch
    # The lifted exit is the configuration next to the stroke's end, not a far-away branch.
    assert np.abs(transition.q[0] - a.q[-1]).max() < 0.5
    assert np.abs(transition.q[1] - b.q[0]).max() < 0.5


def test_the_tcp_passes_through_every_lifted_waypoint(robot, lifted):
    _, jp, tr = lifted
    for seg in jp.segments:
        if seg.kind == "stroke":
            continue
        for p in seg.positions_mm:
            assert _polyline_distance(tr.tcp_position_mm, p) < 2.0, (seg.kind, p)
    # ... and the gun really lifts: the gun-off tcp rises to the lifted height between the strokes.
    mid = np.abs(tr.tcp_position_mm[:, 1]) < 100.0
    assert tr.tcp_position_mm[mid, 2].min() > 700.0 + 50.0


def test_limits_hold_and_strokes_keep_their_speed(robot, lifted):
    tp, _, tr = lifted
    assert np.all(tr.q >= robot.lower_rad - TOL) and np.all(tr.q <= robot.upper_rad + TOL)
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))
    dt = np.diff(tr.time_s)[:, None]
    v = np.diff(tr.q, axis=0) / dt
    assert np.all(np.abs(v) <= robot.velocity_rad_s * (1 + 1e-3))
    assert np.all(np.abs(np.diff(v, axis=0) / dt[1:]) <= robot.acceleration_rad_s2 * (1 + 1e-2))
    on = tr.gun_on[1:] & tr.gun_on[:-1]
    speed = np.linalg.norm(np.diff(tr.tcp_position_mm, axis=0), axis=1) / np.diff(tr.time_s)
    assert np.abs(speed[on] / 400.0 - 1.0).max() < 2e-3
    assert len(tr.moves) == 3 and all(m.route == "planned" and not m.checked for m in tr.moves)
    assert [m.segments for m in tr.moves] == [(0,), (2,), (4,)]
    assert tr.moves[1].after_stroke == (0, 0) and tr.moves[1].before_stroke == (1, 0)
    assert tr.moves[0].after_stroke is None and tr.moves[-1].before_stroke is None
    starts = [m.start_s for m in tr.moves]
    assert starts == sorted(starts) and starts[0] == 0.0
    assert abs(tr.moves[-1].start_s + tr.moves[-1].duration_s - tr.duration_s) < 1.0 / tr.sample_rate_hz


def test_transition_over_an_obstacle_box_has_no_contact(robot, lifted):
    _, jp, planned = lifted
    part = _table_with_box()
    # The planned 100 mm lift is not enough: the gun head dips into the box.
    before = check_collisions(robot, planned.time_s, planned.q, part_mesh=part)
    assert not before.ok
    tr = time_joint_path(robot, jp, part_mesh=part)
    after = check_collisions(robot, tr.time_s, tr.q, part_mesh=part)
    assert after.ok, after.summary()
    move = tr.moves[1]
    assert move.checked and move.route in {name for name, _, _ in RETRY_ROUTES}
    assert move.contact_samples == 0
    # The strokes are untouched: the same time spraying (within a sample per stroke), on the stroke lines.
    assert abs(int(tr.gun_on.sum()) - int(planned.gun_on.sum())) <= 2
    on = tr.tcp_position_mm[tr.gun_on]
    np.testing.assert_allclose(on[:, [0, 2]], np.tile([1100.0, 700.0], (len(on), 1)), atol=1e-6)
    assert np.all((np.abs(on[:, 1]) >= 250.0 - 1e-6) & (np.abs(on[:, 1]) <= 550.0 + 1e-6))
    between = tr.tcp_position_mm[np.abs(tr.tcp_position_mm[:, 1]) < 150.0]
    assert between[:, 2].min() > 820.0  # over the box


def test_a_pillar_no_lift_clears_is_passed_around_on_a_free_path(robot, lifted):
    _, jp, _ = lifted
    tall = _table_with_box(box_top_mm=1900.0)  # no lift and not the home pose clears a 1.4 m pillar
    tr = time_joint_path(robot, jp, part_mesh=tall)
    move = tr.moves[1]
    assert move.checked and move.route == "free path" and move.contact_samples == 0
    # (the home pose itself touches a pillar this tall: only the move between the strokes is checked)
    inside = (tr.time_s >= move.start_s) & (tr.time_s <= move.start_s + move.duration_s)
    report = check_collisions(robot, tr.time_s[inside], tr.q[inside], part_mesh=tall)
    assert report.ok, report.summary()
    between = tr.tcp_position_mm[np.abs(tr.tcp_position_mm[:, 1]) < 150.0]
    assert len(between) and between[:, 2].max() < 1900.0  # around the pillar, not over it
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))


def test_an_unavoidable_contact_is_reported(robot, lifted, monkeypatch):
    import opl.robot.free_path as free_path

    _, jp, _ = lifted
    monkeypatch.setattr(free_path, "MAX_NODES", 2)  # a search too short to get round the pillar
    tall = _table_with_box(box_top_mm=1900.0)
    tr = time_joint_path(robot, jp, part_mesh=tall)
    move = tr.moves[1]
    assert move.checked and move.contact_samples > 0 and move.route != "free path"
    assert "samples within the margin" in move.message
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))


def test_a_stroke_that_brings_the_gun_into_the_part_is_left_out(robot, lifted):
    _, jp, _ = lifted
    block = trimesh.creation.box(extents=(300.0, 340.0, 300.0))  # under stroke a, up past its nozzle
    block.apply_translation((1100.0, -400.0, 560.0))
    tr = time_joint_path(robot, jp, part_mesh=block)
    (skipped,) = tr.skipped
    assert (skipped.patch, skipped.stroke) == (0, 0)
    assert "would come within 10 mm of the part" in skipped.reason
    assert not np.any(tr.gun_on & (tr.patch == 0)) and np.any(tr.gun_on & (tr.patch == 1))
    report = check_collisions(robot, tr.time_s, tr.q, part_mesh=block)
    assert report.ok, report.summary()


def test_a_lifted_turn_passes_its_midpoint_and_a_flat_turn_does_not(robot):
    a = straight_stroke((1100.0, -300.0, 700.0), (1100.0, 300.0, 700.0), DOWN, patch=0, stroke=0)
    b = straight_stroke((1200.0, -300.0, 700.0), (1200.0, 300.0, 700.0), DOWN, patch=0, stroke=1)
    mid_up = np.array([1150.0, 300.0, 850.0])
    rot = a.rotations[-1]
    for points, lifted_turn in (([a.positions_mm[-1], mid_up, b.positions_mm[0]], True),
                                ([a.positions_mm[-1], [1150.0, 330.0, 700.0], b.positions_mm[0]], False)):
        turn = Segment("turn", np.array(points), np.repeat(rot[None], 3, axis=0), np.nan, False, patch=0)
        jp = solve_toolpath(robot, ToolPath((a, turn, b)))
        vias = [s for s in jp.segments if s.kind == "turn"]
        if not lifted_turn:
            assert not vias
            continue
        (via,) = vias
        np.testing.assert_allclose(via.positions_mm, [mid_up])
        tr = time_joint_path(robot, jp)
        assert _polyline_distance(tr.tcp_position_mm, mid_up) < 2.0
        assert tr.moves[1].waypoints == 1


def test_timing_is_deterministic(robot, lifted):
    _, jp, tr = lifted
    part = _table_with_box()
    one, two = (time_joint_path(robot, jp, part_mesh=part) for _ in range(2))
    for name in ("time_s", "q", "qd", "qdd", "gun_on", "patch"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)
    assert one.moves == two.moves


def test_a_still_state_keeps_the_free_route_on_its_straight_segments(robot):
    # a stroke joined at rest ends with toppra's last deceleration: from (q, 0, a) a phase-synchronised leg
    # bends off its segment; from the still state it keeps to it, which is what the path search checked
    from opl.robot.gun_off import _still
    from opl.robot.moves import chain_moves, rest

    q0 = np.array([0.2, -0.3, -1.0, 0.4, 0.8, 0.1])
    q1, q2 = q0 + np.array([0.5, 0.3, -0.2, 0.4, -0.3, 0.6]), q0 + np.array([0.9, 0.1, 0.2, -0.2, 0.2, 1.0])
    moving_off = (q0, np.zeros(6), np.array([1.1, -0.8, 0.6, 0.0, 0.9, 0.0]))
    assert _still(moving_off)[2].tolist() == [0.0] * 6
    assert _still((q0, np.full(6, 0.1), np.ones(6)))[2].tolist() == [1.0] * 6  # moving: left as it is

    def off_segment(chain):
        q, _, _ = chain.moves[0].evaluate(np.linspace(0.0, chain.moves[0].duration_s, 400))
        d = q1 - q0
        s = (q - q0) @ d / (d @ d)
        return float(np.abs(q - (q0 + s[:, None] * d)).max())

    bent = chain_moves(robot, moving_off, [q1], rest(q2), pass_through=False, straight=True)
    kept = chain_moves(robot, _still(moving_off), [q1], rest(q2), pass_through=False, straight=True)
    assert off_segment(bent) > 1e-4 and off_segment(kept) < 1e-9
