"""CAD parts: STEP (and IGES) files tessellated through cascadio, in mm from the file's own unit, within
the [part] tessellation keys; held to the closed forms of tests/data/box_boss.step (tests/planning/step_box.py)."""

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from opl.cli import main
from opl.errors import ConfigError, GeometryError
from opl.geometry.part import build_part, read_mesh, read_part_mesh
from opl.scene import PartSpec, load_scene, parse_scene

from .step_box import BOSS_CENTRE, BOSS_HEIGHT, BOSS_RADIUS, BOX, DATA, box_boss_step, closed_forms

FLOAT32 = 2e-7  # a GLB holds its vertices as float32 metres: relative rounding of the coordinates


def side_sag_mm(mesh: trimesh.Trimesh, scale: float = 1.0) -> float:
    """Largest distance (mm) between the boss's side triangles and its cylinder, at edge midpoints."""
    centre = np.array(BOSS_CENTRE) * scale
    tri = np.asarray(mesh.triangles)
    side = (np.abs(mesh.face_normals[:, 2]) < 1e-6) & (np.linalg.norm(tri.mean(axis=1)[:, :2] - centre, axis=1)
                                                       < BOSS_RADIUS * scale * 1.01)
    mids = (tri[side] + np.roll(tri[side], -1, axis=1)) / 2
    return float((BOSS_RADIUS * scale - np.linalg.norm(mids[..., :2] - centre, axis=-1)).max())


def loaded(path: Path, **tolerances) -> trimesh.Trimesh:
    raw = read_mesh(path, **tolerances)
    return trimesh.Trimesh(raw.vertices, raw.faces, process=True)


def test_the_committed_step_file_is_the_generators():
    assert DATA.read_text() == box_boss_step("mm")
    assert DATA.stat().st_size < 50_000


def test_step_box_with_boss_loads_to_its_closed_forms():
    exact = closed_forms()
    raw = read_mesh(DATA)
    assert raw.group_names == ("box_boss",)
    mesh = trimesh.Trimesh(raw.vertices, raw.faces, process=True)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert np.allclose(mesh.bounds, [[0, 0, 0], exact["extents"]], rtol=0, atol=100 * FLOAT32)
    # the rim is a polygon inscribed in the circle: the side loses at most 2 pi h d / 3 for a chord sag d
    # (arc minus chord = sag x length / 3r), and the boss's foot and top cancel out of the sum
    sag = side_sag_mm(mesh)
    assert 0 < sag <= 0.1 + 1e-6
    loss = 2 * math.pi * BOSS_HEIGHT * sag / 3
    assert exact["area"] - 1.01 * loss - 1e-3 <= mesh.area <= exact["area"] + 1e-3
    assert 0 < exact["volume"] - mesh.volume <= 2 * math.pi * BOSS_RADIUS * BOSS_HEIGHT * sag  # inscribed


def test_the_unit_comes_from_the_file(tmp_path):
    inch = tmp_path / "box_boss_inch.step"
    inch.write_text(box_boss_step("inch"))  # the same numbers, in inches
    mesh = loaded(inch)
    assert np.allclose(mesh.extents, np.array(closed_forms()["extents"]) * 25.4, rtol=0, atol=3000 * FLOAT32)
    assert mesh.is_watertight
    # the tessellation tolerance stays in mm: at 381 mm radius the rim sags under 0.1 mm, not 0.1 inch
    assert 0.02 < side_sag_mm(mesh, 25.4) <= 0.1 + 1e-6
    with pytest.raises(ConfigError, match=r"^p.toml: \[part\] units = 'mm' is for mesh files: a STEP file carries"):
        parse_scene({"name": "p", "part": {"mesh": "p.step", "units": "mm"}}, "p.toml", tmp_path)


def test_the_tessellation_keys_set_the_mesh():
    fine = loaded(DATA, step_linear_tolerance_mm=0.01)
    coarse = loaded(DATA, step_linear_tolerance_mm=2.0, step_angular_tolerance_rad=math.radians(60))
    default = loaded(DATA)
    assert len(coarse.faces) < len(default.faces) < len(fine.faces)
    assert side_sag_mm(fine) <= 0.01 + 1e-6 and side_sag_mm(coarse) <= 2.0 + 1e-6
    assert abs(fine.area - closed_forms()["area"]) < abs(default.area - closed_forms()["area"])
    # the angle alone: 10 deg between neighbours' normals means at least 36 sides on the rim
    angular = loaded(DATA, step_linear_tolerance_mm=5.0, step_angular_tolerance_rad=math.radians(10))
    rim = angular.vertices[np.isclose(angular.vertices[:, 2], BOX[2] + BOSS_HEIGHT)]
    assert len(rim) >= 36


def test_tessellation_keys_are_read_checked_and_only_for_cad(tmp_path):
    part = {"mesh": "p.step", "step_linear_tolerance_mm": 0.05, "step_angular_tolerance_deg": 5.0}
    spec = parse_scene({"name": "p", "part": part}, "p.toml", tmp_path).part
    assert spec.step_linear_tolerance_mm == 0.05 and spec.step_angular_tolerance_rad == pytest.approx(math.radians(5))
    assert spec.units == "mm"
    default = parse_scene({"name": "p", "part": {"mesh": "p.igs"}}, "p.toml", tmp_path).part
    assert default.step_linear_tolerance_mm == 0.1 and default.step_angular_tolerance_rad == pytest.approx(
        math.radians(10))
    bad = [({"step_linear_tolerance_mm": 0.0}, r"step_linear_tolerance_mm = 0.0 must be > 0"),
           ({"step_linear_tolerance_mm": "fine"}, r"step_linear_tolerance_mm = 'fine'"),
           ({"step_angular_tolerance_deg": 120.0}, r"step_angular_tolerance_deg = 120.0 must be"),
           ({"step_angular_tolerance_deg": -1.0}, r"step_angular_tolerance_deg = -1.0 must be")]
    for keys, message in bad:
        with pytest.raises(ConfigError, match=r"^p.toml: \[part\] " + message):
            parse_scene({"name": "p", "part": {"mesh": "p.step", **keys}}, "p.toml", tmp_path)
    with pytest.raises(ConfigError, match=r"step_linear_tolerance_mm = 0.1 applies to CAD parts only .* p.obj"):
        parse_scene({"name": "p", "part": {"mesh": "p.obj", "step_linear_tolerance_mm": 0.1}}, "p.toml", tmp_path)


def test_a_scene_with_a_step_part_loads_it(tmp_path):
    (tmp_path / "box.step").write_text(DATA.read_text())
    (tmp_path / "box.toml").write_text('name = "box"\n[part]\nmesh = "box.step"\nposition_mm = [1000.0, 0.0, 500.0]\n'
                                       "step_linear_tolerance_mm = 0.05\n")
    scene = load_scene(tmp_path / "box.toml")
    part = build_part(read_part_mesh(scene.part), scene.part, "box.step")
    lo, hi = part.mesh.bounds
    assert np.allclose(lo, [1000, 0, 500], atol=1e-3) and np.allclose(hi, [1100, 60, 535], atol=1e-3)
    assert part.mesh.is_watertight and part.flipped_faces == 0 and side_sag_mm(
        trimesh.Trimesh(part.mesh.vertices - [1000, 0, 500], part.mesh.faces)) <= 0.05 + 1e-6


@pytest.mark.parametrize("suffix, kind", [(".step", "STEP"), (".igs", "IGES")])
def test_a_broken_cad_file_is_one_clear_error(tmp_path, capsys, suffix, kind):
    bad = tmp_path / f"broken{suffix}"
    bad.write_text("ISO-10303-21;\nthis is no CAD file\n")
    with pytest.raises(GeometryError, match=rf"^broken{suffix}: cannot read the {kind} file"):
        read_mesh(bad)
    spec = PartSpec(mesh_path=bad)
    assert spec.units == "mm"
    capsys.readouterr()
    assert main(["scene", "new", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and f"broken{suffix}: cannot read" in err


def test_scene_new_writes_a_step_scene_without_units(tmp_path, capsys):
    (tmp_path / "box.step").write_text(DATA.read_text())
    assert main(["scene", "new", str(tmp_path / "box.step")]) == 0
    assert "units from the STEP file itself: 100 mm largest extent" in capsys.readouterr().out
    text = (tmp_path / "box.toml").read_text()
    assert "\nunits" not in text and "# step_linear_tolerance_mm = 0.1" in text
    scene = load_scene(tmp_path / "box.toml")
    assert scene.part.mesh_path == (tmp_path / "box.step").resolve() and scene.part.auto_position
