"""Placing a part in front of the robot (`position_mm = "auto"`), checking a given placement, and
`opl scene new`, which writes a scene that runs as it is."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from opl.cli import main
from opl.errors import GeometryError, KinematicsError
from opl.planning import placement
from opl.robot.kinematics import solve_pose
from opl.robot.model import irb52
from opl.scene import PaintSpec, load_scene


@pytest.fixture(scope="module")
def robot():
    return irb52()


def test_reachable_agrees_with_the_pose_solver(robot):
    rng = np.random.default_rng(7)
    centres = np.column_stack([rng.uniform(300, 2000, 60), rng.uniform(-900, 900, 60), rng.uniform(0, 1800, 60)])
    normals = rng.normal(size=(60, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    got = placement.reachable(robot, centres, normals, 200.0)
    for c, n, ok in zip(centres, normals, got):
        z = -n
        x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        pose[:3, 3] = c + 200.0 * n
        try:
            solve_pose(robot, pose)
            expected = pose[2, 3] >= placement.NOZZLE_FLOOR_MM  # and room for the gun above the floor
        except KinematicsError:
            expected = False
        assert ok == expected
    assert 0 < got.sum() < len(got)  # both kinds among the draws


def test_a_panel_facing_the_robot_goes_where_the_arm_reaches_all_of_it(robot):
    panel = trimesh.creation.box(extents=(10.0, 600.0, 400.0))  # thin in x: its -x face looks at the robot
    paint = PaintSpec(facing=(-1.0, 0.0, 0.0), max_angle_rad=np.radians(30.0))
    found = placement.choose_position(robot, panel, paint, 200.0)
    assert found.reachable_fraction == pytest.approx(1.0)
    x, y, z = found.position_mm
    assert y == pytest.approx(0.0) and placement.NEAR_MM[0] - 50 <= x - 5.0 <= placement.NEAR_MM[1] + 50
    assert z - 200.0 >= placement.BOTTOM_MM[0] - 1e-9
    assert placement.choose_position(robot, panel, paint, 200.0) == found  # deterministic


def test_nothing_in_reach_is_an_error(robot, monkeypatch):
    monkeypatch.setattr(placement, "NEAR_MM", (5000.0, 5200.0, 100.0))
    panel = trimesh.creation.box(extents=(10.0, 600.0, 400.0))
    with pytest.raises(GeometryError, match="nothing of the faces to paint can be reached"):
        placement.choose_position(robot, panel, PaintSpec(facing=(-1.0, 0.0, 0.0)), 200.0)


def _write_box_scene(tmp_path, position: str | None):
    mesh = trimesh.creation.box(extents=(0.01, 0.6, 0.4))  # metres
    mesh.export(tmp_path / "plate.stl")
    assert main(["scene", "new", str(tmp_path / "plate.stl")]) == 0
    text = (tmp_path / "plate.toml").read_text()
    if position is not None:
        text = text.replace('position_mm = "auto"', f"position_mm = {position}")
    (tmp_path / "plate.toml").write_text(text)
    return tmp_path / "plate.toml"


def test_scene_new_writes_a_scene_that_parses_with_its_guesses(tmp_path, capsys):
    path = _write_box_scene(tmp_path, None)
    out = capsys.readouterr().out
    assert "wrote" in out and "units guessed" in out and "as metres is 600 mm" in out
    scene = load_scene(path)
    assert scene.part.units == "m" and scene.part.position_mm is None and scene.part.auto_position
    assert scene.coating.tolerance == pytest.approx(0.10) and scene.robot.urdf is not None
    assert main(["scene", "new", str(tmp_path / "plate.stl")]) == 2  # no overwrite without --force
    assert "exists" in capsys.readouterr().err
    assert main(["scene", "new", str(tmp_path / "plate.stl"), "--force"]) == 0


def test_a_mesh_or_a_binary_file_given_as_a_scene_is_a_one_line_error(tmp_path, capsys):
    trimesh.creation.box(extents=(10.0, 10.0, 10.0)).export(tmp_path / "part.stl")
    assert main(["run", str(tmp_path / "part.stl")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "a mesh, not a scene file" in err and "opl scene new" in err
    (tmp_path / "blob.toml").write_bytes(bytes(range(256)))
    assert main(["run", str(tmp_path / "blob.toml")]) == 2
    assert "not a scene file" in capsys.readouterr().err


def test_a_given_placement_inside_the_robot_is_a_one_line_error(tmp_path, capsys):
    path = _write_box_scene(tmp_path, "[0.0, 0.0, 400.0]")  # on the robot's base
    assert main(["plan", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "intersects the robot at its home pose" in err


@pytest.mark.slow
def test_the_new_scene_runs_as_it_is_and_reports_where_the_part_went(tmp_path, capsys):
    import json

    path = _write_box_scene(tmp_path, None)
    capsys.readouterr()
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-progress", "--no-recording"]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    p = report["placement"]
    assert p["auto"] is True and p["reachable_area_fraction"] > 0.9 and p["rotation_deg"] == [0.0, 0.0, 0.0]
    assert report["unreachable_strokes"] == []
    assert report["thickness"]["within_tolerance_area_fraction"] > 0.5
    assert "part placed" in capsys.readouterr().out


def test_scene_new_leaves_out_zero_area_faces_and_says_so(tmp_path):
    box = trimesh.creation.box(extents=(0.01, 0.6, 0.4))
    faces = np.vstack([box.faces, [[0, 0, 1]]])  # one zero-area face, as exports often carry
    (tmp_path / "plate.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in box.vertices)
                                        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    assert main(["scene", "new", str(tmp_path / "plate.obj")]) == 0
    text = (tmp_path / "plate.toml").read_text()
    assert "drop_degenerate_faces = true   # the default: the mesh's 1 zero-area face(s) are left out" in text
    assert load_scene(tmp_path / "plate.toml").part.drop_degenerate_faces


def test_a_mesh_with_flipped_faces_is_placed_where_the_original_is(tmp_path, robot):
    # the search scores the faces as loading will orient them, not as the file winds them
    import shutil

    from opl.planning.placement import place_part
    from opl.scene import load_scene as load

    mesh = trimesh.load("scenes/corner.obj", process=False, force="mesh")
    flipped = trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False)
    flipped.export(tmp_path / "corner.obj")
    text = open("scenes/corner.toml").read().replace("position_mm = [1000.0, 0.0, 520.0]", 'position_mm = "auto"')
    (tmp_path / "corner.toml").write_text(text)
    shutil.copy("scenes/corner.obj", tmp_path / "original.obj")
    (tmp_path / "original.toml").write_text(text.replace('"corner.obj"', '"original.obj"'))
    placed = {name: place_part(load(tmp_path / f"{name}.toml"), robot)[1] for name in ("corner", "original")}
    assert placed["corner"].position_mm == pytest.approx(placed["original"].position_mm)
    assert placed["corner"].reachable_fraction == pytest.approx(placed["original"].reachable_fraction)
