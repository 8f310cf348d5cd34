"""Loading parts: placement, face groups, paint masks, and the geometry checks."""

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from opl.errors import ConfigError, GeometryError
from opl.geometry.part import RawMesh, build_part, load_part, read_mesh
from opl.scene import PaintSpec, PartSpec, load_scene

from .helpers import SCENES, box_mesh


def spec(**kw) -> PartSpec:
    return PartSpec(mesh_path=Path("x.obj"), **kw)


def raw_of(mesh, groups=None, names=("mesh",)) -> RawMesh:
    g = np.zeros(len(mesh.faces), dtype=np.int64) if groups is None else np.asarray(groups)
    return RawMesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces), g, names)


def test_panel_is_upright_and_faces_the_robot():
    part = load_part(load_scene(SCENES / "panel.toml"))
    lo, hi = part.mesh.bounds
    assert np.allclose(lo, [1100, -500, 500]) and np.allclose(hi, [1100, 500, 1100])
    assert np.allclose(part.face_normals, [-1, 0, 0], atol=1e-9)
    assert part.paint_mask.all() and part.painted_area_mm2 == pytest.approx(1000 * 600)


def test_seat_paints_the_top_only():
    part = load_part(load_scene(SCENES / "seat.toml"))
    assert part.mesh.is_watertight
    lo, hi = part.mesh.bounds
    assert np.allclose(hi[:2] - lo[:2], [500, 400]) and 900 <= (lo[0] + hi[0]) / 2 <= 1400
    top = part.face_normals[part.paint_mask]
    assert part.paint_mask.sum() == 40 * 50 * 2  # the 10 mm grid of the 400 x 500 top
    assert (top[:, 2] > 0.5).all()
    # the painted area is the rational surface's area (> the flat 0.2 m^2)
    assert 0.2e6 < part.painted_area_mm2 < 0.21e6


def test_chair_groups_and_what_the_robot_sees():
    part = load_part(load_scene(SCENES / "chair.toml"))
    assert set(part.group_names) == {"cushion", "backrest", "leg_front_left", "leg_front_right", "leg_back_left",
                                     "leg_back_right"}
    n = part.face_normals
    m = part.paint_mask
    assert not m[n[:, 2] < -0.5].any()  # nothing facing down
    assert not m[n[:, 0] > 0.5].any()  # nothing facing away from the robot
    painted_groups = {part.group_names[g] for g in np.unique(part.face_group[m])}
    assert {"cushion", "backrest", "leg_front_left", "leg_front_right"} <= painted_groups
    # the backrest's front below the cushion top is hidden inside the cushion: not painted
    back = part.face_group == part.group_names.index("backrest")
    lo, hi = part.mesh.bounds  # on a 135 mm stand, 0.79-1.29 m in front of the robot
    hidden = back & (n[:, 0] < -0.9) & (part.face_centers_mm[:, 2] < lo[2] + 470)
    assert hidden.any() and not m[hidden].any()
    assert 750 <= lo[0] and hi[0] <= 1300 and lo[2] == pytest.approx(135.0) and hi[2] <= 1050


def test_placement_order_units_scale_rotate_translate():
    m = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0]], [[0, 1, 2]], process=False)
    s = spec(units="m", scale=2.0, rotation_rad=(0.0, 0.0, math.pi / 2), position_mm=(1000.0, 0.0, 500.0))
    p = build_part(raw_of(m), s, "t.obj")
    assert np.allclose(p.mesh.vertices, [[1000, 0, 500], [1000, 200, 500], [600, 0, 500]])


def test_empty_mesh():
    with pytest.raises(GeometryError, match="t.obj: the mesh is empty"):
        build_part(RawMesh(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros(0, int), ()), spec(), "t.obj")


def test_non_finite_vertex():
    m = box_mesh()
    v = np.asarray(m.vertices).copy()
    v[3, 1] = np.nan
    with pytest.raises(GeometryError, match=r"t.obj: 1 vertices are not finite \(first: vertex 3"):
        build_part(RawMesh(v, np.asarray(m.faces), np.zeros(len(m.faces), int), ("m",)), spec(), "t.obj")


def test_degenerate_faces_dropped_by_default_or_rejected():
    m = box_mesh()
    # a repeated corner and three corners on one line: both zero area, as exports carry them
    f = np.vstack([m.faces[:5], [[0, 0, 1]], m.faces[5:], [[0, 1, 1]]])
    raw = RawMesh(np.asarray(m.vertices), f, np.arange(len(f)) % 2, ("a", "b"))
    p = build_part(raw, spec(), "t.obj")
    assert p.n_faces == len(m.faces) and p.degenerate_faces_dropped == 2 and p.flipped_faces == 0
    assert np.array_equal(p.mesh.faces, m.faces)  # the rest as read, in file order
    assert np.array_equal(p.face_group, np.delete(np.arange(len(f)) % 2, [5, len(f) - 1]))
    assert build_part(raw_of(m), spec(), "t.obj").degenerate_faces_dropped == 0
    with pytest.raises(GeometryError, match=r"^t.obj: 2 degenerate faces \(zero area; first: face 5\); .*"
                                            r"drop_degenerate_faces = true \(the default\)"):
        build_part(raw, spec(drop_degenerate_faces=False), "t.obj")


@pytest.mark.parametrize("units, scale, hint", [("mm", 0.001, 'units = "m"'), ("m", 1.0, 'units = "mm"')])
def test_implausible_size_for_units(units, scale, hint):
    m = box_mesh()  # ~ 300 mm across
    with pytest.raises(GeometryError) as exc:
        build_part(raw_of(m), spec(units=units, scale=scale), "chair.obj")
    msg = str(exc.value)
    assert msg.startswith("chair.obj: largest extent") and "implausible" in msg and hint in msg


def test_paint_filters():
    m = box_mesh(center=(1100, 0, 800))
    n = m.face_normals
    p = build_part(raw_of(m), spec(paint=PaintSpec(facing=(-1.0, 0.0, 0.0), max_angle_rad=math.radians(10))), "b")
    assert p.paint_mask.sum() == (n[:, 0] < -0.99).sum() > 0
    # a view point straight in front and above sees the front and the top
    p = build_part(raw_of(m), spec(paint=PaintSpec(view_point_mm=(0.0, 0.0, 2000.0),
                                                   max_angle_rad=math.radians(80))), "b")
    got = {tuple(np.round(x)) for x in n[p.paint_mask]}
    assert got == {(-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)}


def test_visibility_drops_hidden_faces():
    near = box_mesh(extents=(50, 400, 400), center=(900, 0, 800))  # a screen in front
    far = box_mesh(extents=(50, 200, 200), center=(1200, 0, 800))  # behind it
    both = trimesh.util.concatenate([near, far])
    groups = np.r_[np.zeros(len(near.faces), int), np.ones(len(far.faces), int)]
    paint = PaintSpec(view_point_mm=(0.0, 0.0, 800.0), max_angle_rad=math.radians(80), visible_only=True)
    p = build_part(raw_of(both, groups, ("near", "far")), spec(paint=paint), "b")
    assert p.paint_mask[groups == 0].any() and not p.paint_mask[groups == 1].any()
    p = build_part(raw_of(both, groups, ("near", "far")), spec(paint=PaintSpec(groups=("far",))), "b")
    assert p.paint_mask.sum() == len(far.faces)
    with pytest.raises(ConfigError, match=r"\[part.paint\] groups: no face group 'middle' in the mesh \(groups: near, far\)"):
        build_part(raw_of(both, groups, ("near", "far")), spec(paint=PaintSpec(groups=("middle",))), "b")


def test_nothing_to_paint():
    m = box_mesh()
    with pytest.raises(GeometryError, match="no face passes the \\[part.paint\\] filters"):
        build_part(raw_of(m), spec(paint=PaintSpec(exclude_groups=("mesh",))), "b")


def test_read_mesh_groups_and_formats(tmp_path):
    a, b = box_mesh(center=(0, 0, 0)), box_mesh(center=(400, 0, 0))
    obj = tmp_path / "two.obj"
    lines = ["o first"] + [f"v {x} {y} {z}" for x, y, z in a.vertices] + [f"f {i+1} {j+1} {k+1}" for i, j, k in a.faces]
    off = len(a.vertices)
    lines += ["o second"] + [f"v {x} {y} {z}" for x, y, z in b.vertices]
    lines += [f"f {i+1+off} {j+1+off} {k+1+off}" for i, j, k in b.faces]
    obj.write_text("\n".join(lines) + "\n")
    raw = read_mesh(obj)
    assert set(raw.group_names) == {"first", "second"}
    assert np.bincount(raw.face_group).tolist() == [len(a.faces), len(b.faces)] or \
        np.bincount(raw.face_group).tolist() == [len(b.faces), len(a.faces)]
    for ext in ("stl", "ply"):
        path = tmp_path / f"single.{ext}"
        a.export(path)
        raw = read_mesh(path)
        assert raw.group_names == ("single",) and len(raw.faces) == len(a.faces)
    with pytest.raises(GeometryError, match="nothing.obj: mesh file not found"):
        read_mesh(tmp_path / "nothing.obj")
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(GeometryError, match="junk.ply: cannot read the mesh"):
        read_mesh(junk)
