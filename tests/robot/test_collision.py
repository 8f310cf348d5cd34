"""Clearance to the part (static concave mesh) and the floor, reported per sample and link."""

import numpy as np
import pytest
import trimesh

from opl.errors import ConfigError, GeometryError
from opl.robot.collision import check_collisions
from opl.robot.kinematics import forward_kinematics


def _slab(front_x_mm, centre_yz=(0.0, 1200.0), size_yz=(1400.0, 1000.0), thickness_mm=20.0):
    box = trimesh.creation.box(extents=(thickness_mm, *size_yz))
    box.apply_translation((front_x_mm + thickness_mm / 2, *centre_yz))
    return box


def test_panel_at_standoff_is_clear(robot, panel_trajectory):
    tr = panel_trajectory
    part = _slab(1100.0 + 200.0)  # the painted surface 200 mm ahead of the nozzle
    report = check_collisions(robot, tr.time_s, tr.q, part_mesh=part, floor=True, stride=5)
    assert report.ok, report.summary()
    assert report.checked_samples[-1] == len(tr) - 1
    assert report.min_distance_mm == float("inf")


def test_part_touching_the_nozzle_is_reported_with_link_and_distance(robot, panel_trajectory):
    tr = panel_trajectory
    part = _slab(1100.0 + 4.0)  # the surface 4 mm ahead of the nozzle tip during the strokes
    report = check_collisions(robot, tr.time_s, tr.q, part_mesh=part, floor=False, margin_mm=10.0, stride=5)
    assert not report.ok
    links = {c.link for c in report.contacts}
    assert "gun_head" in links
    hits = [c for c in report.contacts if c.link == "gun_head"]
    assert all(c.obstacle == "part" and c.distance_mm < 10.0 for c in hits)
    # Every checked painting sample has the nozzle within the margin; the closest point is near it.
    painting = {int(i) for i in report.checked_samples if tr.gun_on[i]}
    assert painting <= {c.sample for c in hits}
    c = min(hits, key=lambda c: c.distance_mm)
    assert np.linalg.norm(c.point_mm - tr.tcp_position_mm[c.sample]) < 40.0
    assert c.time_s == tr.time_s[c.sample]
    assert "gun_head" in report.summary()[0] or any("gun_head" in s for s in report.summary())
    assert "within the part" in c.message or "penetrates the part" in c.message


def test_floor_contact_below_the_gun(robot, rng, random_q):
    q = random_q(robot, rng, 400)
    z = forward_kinematics(robot, q)[:, 2, 3]
    low = q[z < -100.0][:3]  # nozzle well below the floor
    high = q[z > 900.0][:3]
    assert len(low) and len(high)
    report = check_collisions(robot, np.arange(len(low), dtype=float), low, floor=True, self_collision=False)
    assert set(report.samples.tolist()) == set(range(len(low)))
    assert all(c.obstacle == "floor" for c in report.contacts)
    assert any(c.distance_mm < 0 for c in report.contacts)
    assert "base_link" not in {c.link for c in report.contacts}  # the base stands on the floor
    up = check_collisions(robot, np.arange(len(high), dtype=float), high, floor=True, self_collision=False)
    assert all(c.link not in ("gun_head", "gun_body", "tcp") for c in up.contacts)


def test_bad_inputs(robot):
    with pytest.raises(ConfigError, match="margin_mm"):
        check_collisions(robot, [0.0], np.zeros((1, 6)), margin_mm=0.0)
    with pytest.raises(ConfigError, match=r"\(n, 6\)"):
        check_collisions(robot, [0.0], np.zeros((1, 5)))
    bad = trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), dtype=int), process=False)
    with pytest.raises(GeometryError, match="part mesh"):
        check_collisions(robot, [0.0], np.zeros((1, 6)), part_mesh=bad)


def test_part_is_concave_not_its_convex_hull(robot):
    # Two slabs with a gap; the nozzle sits in the gap. Their convex hull would swallow the gun.
    from opl.robot.kinematics import solve_pose

    a = trimesh.creation.box(extents=(200.0, 400.0, 600.0))
    a.apply_translation((1100.0, -450.0, 1200.0))
    b = a.copy()
    b.apply_translation((0.0, 900.0, 0.0))
    part = trimesh.util.concatenate([a, b])
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[0, 0, -1], [0, 1, 0], [1, 0, 0]])
    pose[:3, 3] = (1100.0, 0.0, 1200.0)
    q = solve_pose(robot, pose)[None]
    assert check_collisions(robot, [0.0], q, part_mesh=part, floor=False).ok
    hull = check_collisions(robot, [0.0], q, part_mesh=part.convex_hull, floor=False)
    assert not hull.ok and {c.link for c in hull.contacts} <= {"gun_body", "gun_head", "link_6", "link_5", "tcp"}


def test_in_contact_agrees_with_the_contact_list(robot, panel_trajectory, rng, random_q):
    from opl.robot.collision import ClearanceChecker

    tr = panel_trajectory
    part = _slab(1100.0 + 4.0)  # the nozzle within the margin while painting, clear while lifted
    qs = np.vstack([tr.q[::7], random_q(robot, rng, 60)])  # runs of hits and misses, and jumps
    with ClearanceChecker(robot, part_mesh=part, floor=True) as checker:
        got = [checker.in_contact(q) for q in qs]
        want = [bool(checker.contacts(q)) for q in qs]
    assert got == want
    assert 0 < sum(got) < len(got)


def test_a_mesh_too_big_for_one_shape_is_split_and_checked_the_same(robot, panel_trajectory, monkeypatch):
    """A part over MAX_SHAPE_FACES becomes several static bodies (PyBullet refuses one large shape): the
    contacts are those of the one-body part, each link counted once per obstacle."""
    import opl.robot.bullet as bullet
    from opl.robot.bullet import BulletWorld

    tr = panel_trajectory
    part = trimesh.creation.box(extents=(20.0, 900.0, 700.0))
    part = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(part.vertices, part.faces, 40.0))
    part.apply_translation([1100.0 + 4.0 + 10.0, 0.0, 1200.0])
    whole = check_collisions(robot, tr.time_s, tr.q, part_mesh=part, floor=False, margin_mm=10.0, stride=25)
    monkeypatch.setattr(bullet, "MAX_SHAPE_FACES", len(part.faces) // 3 + 1)
    with BulletWorld(robot, part_mesh=part) as world:
        assert len(world.part_ids) == 3
    split = check_collisions(robot, tr.time_s, tr.q, part_mesh=part, floor=False, margin_mm=10.0, stride=25)
    assert not whole.ok
    key = lambda c: (c.sample, c.link, c.obstacle)  # noqa: E731
    assert sorted(map(key, split.contacts)) == sorted(map(key, whole.contacts))
    for a, b in zip(sorted(split.contacts, key=key), sorted(whole.contacts, key=key)):
        assert a.distance_mm == pytest.approx(b.distance_mm, abs=1e-6)


def test_the_reach_test_tells_a_stroke_through_the_part_from_one_out_of_reach(robot):
    """`StrokeReach.check`: "" for a stroke clear of the part, "contact" where the arm or gun meets the
    part along it (the IK reaching it all the same), "unreachable" past the arm's reach."""
    from opl.planning.reach import StrokeReach
    from opl.planning.strokes import Stroke
    from opl.robot.synthetic import panel_raster

    seg = next(s for s in panel_raster((1100.0, 0.0, 1200.0), 400.0, 100.0) if s.kind == "stroke")

    def stroke(shift_x: float = 0.0) -> Stroke:
        return Stroke(positions_mm=seg.positions_mm + [shift_x, 0.0, 0.0], rotations=seg.rotations,
                      surface_mm=seg.positions_mm + [shift_x + 200.0, 0.0, 0.0], speed_mm_s=500.0, patch=0, line=0)

    gun_box = trimesh.creation.box(extents=(80.0, 700.0, 300.0))  # around the gun body, behind the nozzle
    gun_box.apply_translation([1100.0 - 120.0, 0.0, 1200.0])
    far_wall = trimesh.creation.box(extents=(10.0, 700.0, 300.0))
    far_wall.apply_translation([1100.0 + 200.0, 0.0, 1200.0])  # the surface the stroke paints
    assert StrokeReach(robot, far_wall).check(stroke()) == ""
    assert StrokeReach(robot, gun_box).check(stroke()) == "contact"
    assert StrokeReach(robot, None).check(stroke()) == ""
    assert StrokeReach(robot, far_wall).check(stroke(shift_x=2500.0)) == "unreachable"
