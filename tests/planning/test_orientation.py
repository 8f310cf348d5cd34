"""Loading orients the faces (opl.geometry.orientation): meshes with flipped faces come back as the
consistent original, closed bodies outward, open sheets toward the view; consistent meshes untouched."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from opl.geometry.orientation import orient_faces
from opl.geometry.part import RawMesh, build_part, read_mesh
from opl.scene import PaintSpec, PartSpec, load_scene, parse_scene

from .helpers import SCENES, box_mesh, panel_mesh


def flipped(faces: np.ndarray, which: np.ndarray) -> np.ndarray:
    return np.where(which[:, None], faces[:, ::-1], faces)


def raw_with(raw: RawMesh, faces: np.ndarray) -> RawMesh:
    return RawMesh(raw.vertices, faces, raw.face_group, raw.group_names)


@pytest.fixture(scope="module")
def panel():
    scene = load_scene(SCENES / "panel.toml")
    return scene.part, read_mesh(scene.part.mesh_path)


@pytest.mark.parametrize("share", [1.0, 0.5, 0.03])
def test_the_shipped_panel_with_flipped_faces_loads_as_the_original(panel, share):
    spec, raw = panel
    original = build_part(raw, spec, "panel.obj")
    which = np.random.default_rng(7).random(len(raw.faces)) < share
    part = build_part(raw_with(raw, flipped(np.asarray(raw.faces), which)), spec, "panel.obj")
    assert np.array_equal(part.mesh.faces, original.mesh.faces)
    assert np.array_equal(part.face_normals, original.face_normals)
    assert np.allclose(part.face_normals, [-1.0, 0.0, 0.0], atol=1e-12)  # toward the robot
    assert part.flipped_faces == which.sum() > 0 and original.flipped_faces == 0
    assert np.array_equal(part.paint_mask, original.paint_mask)


def test_shipped_meshes_are_already_consistent_and_come_back_byte_identical():
    for name in ("panel", "seat", "chair", "corner"):
        spec = load_scene(SCENES / f"{name}.toml").part
        raw = read_mesh(spec.mesh_path)
        part = build_part(raw, spec, name)
        kept = build_part(raw, PartSpec(**{**spec.__dict__, "orient_faces": False}), name)
        assert part.flipped_faces == 0 and part.degenerate_faces_dropped == 0, name
        assert part.mesh.faces.tobytes() == kept.mesh.faces.tobytes(), name
        assert part.mesh is not kept.mesh and part.face_normals.tobytes() == kept.face_normals.tobytes(), name


def outward_ok(mesh: trimesh.Trimesh) -> bool:
    """Every face normal of a convex closed mesh points away from its centroid."""
    away = np.asarray(mesh.triangles_center) - mesh.vertices.mean(axis=0)
    return bool((np.einsum("ij,ij->i", mesh.face_normals, away) > 0).all())


def box_raw(mesh: trimesh.Trimesh, faces: np.ndarray) -> RawMesh:
    return RawMesh(np.asarray(mesh.vertices), faces, np.zeros(len(faces), np.int64), ("box",))


@pytest.mark.parametrize("share", [1.0, 0.4])
def test_a_closed_box_with_flipped_faces_comes_out_outward(share):
    box = box_mesh()
    faces = np.asarray(box.faces)
    assert box.volume > 0 and outward_ok(box)
    which = np.random.default_rng(3).random(len(faces)) < share
    # the view point behind the box: a closed body is turned outward whatever the view
    spec = PartSpec(mesh_path=Path("box.obj"), paint=PaintSpec(view_point_mm=(3000.0, 0.0, 800.0)))
    part = build_part(box_raw(box, flipped(faces, which)), spec, "box.obj")
    signed = np.einsum("ij,ij->i", part.mesh.triangles[:, 0], np.cross(part.mesh.triangles[:, 1],
                                                                        part.mesh.triangles[:, 2])).sum() / 6
    assert signed == pytest.approx(300.0 * 200.0 * 150.0, rel=1e-9)
    assert outward_ok(part.mesh) and part.mesh.is_winding_consistent
    assert np.array_equal(part.mesh.faces, faces) and part.flipped_faces == which.sum()


def test_an_open_sheet_is_turned_toward_the_view_point_or_facing():
    sheet = panel_mesh()  # at x = 1100, normals -x (toward the robot at the origin)
    faces = np.asarray(sheet.faces)
    raw = box_raw(sheet, faces[:, ::-1])
    cases = [(PaintSpec(), -1.0), (PaintSpec(view_point_mm=(0.0, 0.0, 2000.0)), -1.0),
             (PaintSpec(view_point_mm=(2500.0, 0.0, 800.0)), 1.0), (PaintSpec(facing=(1.0, 0.0, 0.0)), 1.0)]
    for paint, nx in cases:
        part = build_part(raw, PartSpec(mesh_path=Path("s.obj"), paint=paint), "s.obj")
        assert np.allclose(part.face_normals[:, 0], nx), paint
        assert part.flipped_faces == (len(faces) if nx < 0 else 0)
    kept = build_part(raw, PartSpec(mesh_path=Path("s.obj"), orient_faces=False), "s.obj")
    assert kept.flipped_faces == 0 and np.allclose(kept.face_normals[:, 0], 1.0)  # as read


def test_an_open_tray_is_turned_to_the_side_the_view_point_sees():
    """A box without its face toward the robot: its inside is what the robot sees (area-weighted, the
    outside of the walls seen edge-on would tie it)."""
    box = box_mesh(center=(1100.0, 0.0, 800.0))
    keep = box.triangles_center[:, 0] > 1100.0 - 150.0 + 1e-6  # drop the face at x = 950
    faces = np.asarray(box.faces)[keep]
    part = build_part(box_raw(box, faces), PartSpec(mesh_path=Path("t.obj")), "t.obj")
    back = part.face_centers_mm[:, 0] > 1249.0
    assert np.allclose(part.face_normals[back], [-1.0, 0.0, 0.0])  # the bottom of the tray faces the robot
    assert part.flipped_faces == len(faces)


def test_two_bodies_are_oriented_each_by_its_own_rule():
    box, sheet = box_mesh(center=(1100.0, 0.0, 400.0)), panel_mesh(x_mm=1300.0, z0_mm=1200.0)
    both = trimesh.util.concatenate([box, sheet])
    faces = np.asarray(both.faces)
    which = np.random.default_rng(5).random(len(faces)) < 0.5
    part = build_part(box_raw(both, flipped(faces, which)), PartSpec(mesh_path=Path("b.obj")), "b.obj")
    assert np.array_equal(part.mesh.faces, faces) and part.flipped_faces == which.sum()


def test_boxes_stacked_on_a_shared_face_come_out_outward():
    """Two closed boxes touching along a face (non-manifold edges, coincident faces back to back), the
    upper one inverted in the file."""
    lower = trimesh.creation.box(extents=(200.0, 200.0, 100.0))
    lower.apply_translation((1100.0, 0.0, 550.0))
    upper = lower.copy()
    upper.apply_translation((0.0, 0.0, 100.0))
    stack = trimesh.util.concatenate([lower, upper])
    faces = np.asarray(stack.faces)
    which = np.r_[np.zeros(len(lower.faces), bool), np.ones(len(upper.faces), bool)]
    part = build_part(box_raw(stack, flipped(faces, which)), PartSpec(mesh_path=Path("s.obj")), "s.obj")
    assert part.flipped_faces == len(upper.faces)
    assert np.array_equal(part.mesh.faces, trimesh.Trimesh(stack.vertices, faces, process=True).faces)


def test_a_moebius_strip_is_left_as_read():
    t, w = np.linspace(0, 2 * np.pi, 41)[:-1], (-50.0, 50.0)
    ring = [[(300 + s * np.cos(a / 2)) * np.cos(a), (300 + s * np.cos(a / 2)) * np.sin(a), s * np.sin(a / 2)]
            for a in t for s in w]
    v = np.asarray(ring) + (1100.0, 0.0, 800.0)
    n = len(t)
    f = []
    for i in range(n):
        a, b = 2 * i, 2 * i + 1
        c, d = (2 * (i + 1), 2 * (i + 1) + 1) if i < n - 1 else (1, 0)  # the half twist closes the band
        f += [(a, c, b), (b, c, d)]
    f = np.asarray(f)
    o = orient_faces(trimesh.Trimesh(v, f, process=False))
    assert o.flipped_count == 0 and np.array_equal(o.faces, f)


def test_orient_faces_key_is_read_and_checked(tmp_path):
    base = {"name": "p", "part": {"mesh": "p.obj"}}
    assert parse_scene(base, "p.toml", tmp_path).part.orient_faces is True
    assert parse_scene(base, "p.toml", tmp_path).part.drop_degenerate_faces is True
    off = {"name": "p", "part": {"mesh": "p.obj", "orient_faces": False, "drop_degenerate_faces": False}}
    spec = parse_scene(off, "p.toml", tmp_path).part
    assert spec.orient_faces is False and spec.drop_degenerate_faces is False
    from opl.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^p.toml: \[part\] orient_faces"):
        parse_scene({"name": "p", "part": {"mesh": "p.obj", "orient_faces": "yes"}}, "p.toml", tmp_path)


def test_a_flipped_panel_plans_the_same_strokes(tmp_path):
    """End to end through the planner: the panel's file with every face flipped plans the original's
    strokes (before, its nozzle went behind the panel)."""
    from opl.planning.planner import plan

    u, v = np.meshgrid(np.linspace(0.0, 400.0, 21), np.linspace(0.0, 300.0, 16), indexing="ij")
    verts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    i, j = np.meshgrid(np.arange(20), np.arange(15), indexing="ij")
    a = (i * 16 + j).ravel()
    faces = np.concatenate([np.column_stack([a, a + 16, a + 17]), np.column_stack([a, a + 17, a + 1])])
    plans = []
    for name, f in (("orig", faces), ("flip", faces[:, ::-1])):
        trimesh.Trimesh(verts, f, process=False).export(tmp_path / f"{name}.obj")
        data = {"name": name, "part": {"mesh": f"{name}.obj", "position_mm": [1100.0, -200.0, 1000.0],
                                       "rotation_deg": [0.0, -90.0, 0.0]},
                "planning": {"speed_fit": False, "segmentation": "none", "patches": 1},
                "robot": {"urdf": str(SCENES.parent / "robots" / "irb52" / "irb52.urdf")}}
        plans.append(plan(parse_scene(data, f"{name}.toml", tmp_path)))
    orig, flip = plans
    assert flip.part.flipped_faces == len(faces) and orig.part.flipped_faces == 0
    assert len(flip.toolpath.strokes) == len(orig.toolpath.strokes) > 0
    for s, t in zip(orig.toolpath.strokes, flip.toolpath.strokes):
        assert np.array_equal(s.positions_mm, t.positions_mm)
        assert (s.positions_mm[:, 0] < 1100.0).all()  # the nozzle on the robot's side
