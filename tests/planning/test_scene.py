"""Scene files: defaults, validation messages naming file/table/key, gun at another standoff."""

import math
import tomllib

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.gun.models import GUN_PRESETS, EllipticalBetaGun, ParabolicGun
from opl.scene import gun_at_standoff, load_scene, parse_scene

from .helpers import SCENES


def minimal(**tables):
    data = {"name": "t", "part": {"mesh": "x.obj"}}
    for k, v in tables.items():
        data[k] = v
    return data


@pytest.mark.parametrize("name", ["panel", "seat", "chair", "corner"])
def test_shipped_scenes_load_with_defaults(name):
    s = load_scene(SCENES / f"{name}.toml")
    assert s.name == name and s.source == f"{name}.toml"
    assert s.part.mesh_path.is_file() and s.part.mesh_path.is_absolute()
    assert s.robot.urdf is not None and s.robot.urdf.is_file()
    assert s.gun.name == "gasparetto2010" and s.standoff_mm == 200.0
    assert s.coating.target_mm == 0.9 and s.planning.sequencing == "aco"
    assert s.planning.patterns == ("zigzag", "one-way")


def test_defaults_filled_in():
    s = parse_scene(minimal(), "m.toml", "/tmp")
    assert s.part.units == "mm" and s.part.scale == 1.0 and s.part.paint.groups is None
    assert s.gun is GUN_PRESETS["gasparetto2010"]
    assert s.planning.segmentation == "planar" and s.planning.patches == "auto"
    assert math.isinf(s.planning.v_max_mm_s)
    assert s.planning.edge_overspray_along_mm is None  # "auto"
    assert str(s.part.mesh_path) == "/tmp/x.obj"


@pytest.mark.parametrize(
    "data, message",
    [
        (minimal(planning={"patchs": 5}), "seat.toml: [planning] patchs: unknown key"),
        (minimal(gun={"standoff_mm": -5}), "seat.toml: [gun] standoff_mm = -5 must be > 0"),
        (minimal(gun={"standoff_mm": "far"}), "seat.toml: [gun] standoff_mm = 'far' must be a number"),
        (minimal(planning={"patches": 0}), 'seat.toml: [planning] patches = 0 must be an integer >= 1 or "auto"'),
        (minimal(planning={"segmentation": "watershed"}), "[planning] segmentation = 'watershed' is not one of"),
        (minimal(planning={"sequencing": "tabu"}), "[planning] sequencing = 'tabu' is not one of aco, exact, greedy"),
        (minimal(planning={"patterns": ["spiral"]}), "[planning] patterns = ['spiral'] has 'spiral'"),
        (minimal(planning={"seed": 1.5}), "[planning] seed = 1.5 must be an integer"),
        (minimal(planning={"edge_overspray_along_mm": "wide"}), 'must be a number or "auto"'),
        (minimal(coating={"tolerance": 1.5}), "[coating] tolerance = 1.5 must be <= 0.99"),
        (minimal(robot={"base_position_mm": [0, 0]}), "[robot] base_position_mm = [0, 0] must be a list of 3"),
        (minimal(extra={"a": 1}), "seat.toml: extra: unknown key"),
        ({"part": {"mesh": "x.obj"}}, "seat.toml: name: required key is missing"),
        ({"name": "t"}, "seat.toml: [part] table is missing"),
        (minimal(part={"mesh": "x.dxf"}), "[part] mesh = 'x.dxf' has an unsupported format"),
        (minimal(part={"mesh": "x.obj", "units": "inch"}), "[part] units = 'inch' is not one of mm, m"),
        (minimal(part={"mesh": "x.obj", "paint": {"facing": [0, 0, 1], "view_point_mm": [0, 0, 1]}}),
         "give either facing or view_point_mm"),
        (minimal(part={"mesh": "x.obj", "paint": {"visible_only": True}}), "visible_only = true needs view_point_mm"),
        (minimal(part={"mesh": "x.obj", "paint": {"facing": [0, 0, 0]}}), "must be a non-zero direction"),
        (minimal(part={"mesh": "x.obj", "paint": {"colour": "red"}}), "[part.paint] colour: unknown key"),
        (minimal(gun={"preset": "nope"}), "[gun] preset = 'nope' is not one of"),
        (minimal(gun={"model": "parabolic", "preset": "gasparetto2010"}), "does not match preset"),
        (minimal(gun={"model": "elliptical_beta", "standoff_mm": 200}), "[gun] qu_mm_s: required key is missing"),
        (minimal(gun={"preset": "gasparetto2010", "b1": 0.5}), "[gun] b1 = 0.5 must be >= 1"),
        (minimal(planning={"edge_strokes": "yes"}), "seat.toml: [planning] edge_strokes = 'yes' must be true or false"),
        (minimal(planning={"edge_dihedral_max_deg": 170}), "seat.toml: [planning] edge_dihedral_max_deg = 170 must be <= 150"),
        (minimal(planning={"edge_dihedral_max_deg": 45.5}), "seat.toml: [planning] edge_dihedral_max_deg = 45.5 must be >= 60"),
        (minimal(planning={"edge_dihedral_max_deg": "sharp"}), "[planning] edge_dihedral_max_deg = 'sharp' must be a number"),
        (minimal(planning={"edge_min_length_mm": 0}), "seat.toml: [planning] edge_min_length_mm = 0 must be > 0"),
        (minimal(planning={"edge_min_length_mm": float("inf")}), "[planning] edge_min_length_mm = inf must be finite"),
        (minimal(planning={"tilt_search_lines": -1}), "seat.toml: [planning] tilt_search_lines = -1 must be >= 0"),
        (minimal(planning={"tilt_search_lines": 1.5}), "seat.toml: [planning] tilt_search_lines = 1.5"),
    ],
)
def test_errors_name_file_table_key(data, message):
    with pytest.raises(ConfigError) as exc:
        parse_scene(data, "seat.toml", "/tmp")
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_edge_keys_defaults_and_values():
    d = parse_scene(minimal(), "m.toml", "/tmp").planning
    assert d.edge_strokes is False and d.edge_dihedral_max_rad == pytest.approx(math.radians(150.0))
    assert d.edge_min_length_mm == 100.0
    s = parse_scene(minimal(planning={"edge_strokes": True, "edge_dihedral_max_deg": 60, "edge_min_length_mm": 50.5}),
                    "m.toml", "/tmp").planning
    assert s.edge_strokes is True and s.edge_dihedral_max_rad == pytest.approx(math.pi / 3)
    assert s.edge_min_length_mm == 50.5
    assert load_scene(SCENES / "corner.toml").planning.edge_strokes is True
    base = parse_scene(minimal(), "m.toml", "/tmp")
    with pytest.raises(ConfigError, match=r"m.toml: \[planning\] edge_dihedral_max_deg = 170 must be in \[60, 150\]"):
        base.with_planning(edge_dihedral_max_rad=math.radians(170.0))
    with pytest.raises(ConfigError, match=r"edge_min_length_mm = -1 must be > 0"):
        base.with_planning(edge_min_length_mm=-1.0)


def test_unknown_key_lists_known_keys():
    with pytest.raises(ConfigError, match=r"known: .*patches"):
        parse_scene(minimal(planning={"patchs": 5}), "seat.toml")


def test_degrees_become_radians():
    s = parse_scene(minimal(part={"mesh": "x.obj", "rotation_deg": [0, -90, 30], "paint": {"facing": [0, 0, 2],
                                                                                          "max_angle_deg": 60}},
                            planning={"direction_step_deg": 30, "sharp_edge_deg": 45}), "s.toml")
    assert s.part.rotation_rad == pytest.approx((0.0, -math.pi / 2, math.pi / 6))
    assert s.part.paint.facing == (0.0, 0.0, 1.0)
    assert s.part.paint.max_angle_rad == pytest.approx(math.pi / 3)
    assert s.planning.direction_step_rad == pytest.approx(math.pi / 6)
    assert s.planning.sharp_edge_rad == pytest.approx(math.pi / 4)


def test_preset_at_another_standoff_keeps_flux_and_scales_footprint():
    base = GUN_PRESETS["gasparetto2010"]
    s = parse_scene(minimal(gun={"preset": "gasparetto2010", "standoff_mm": 250}), "s.toml")
    g = s.gun
    assert isinstance(g, EllipticalBetaGun) and g.standoff_mm == 250
    assert g.a_mm == pytest.approx(base.a_mm * 1.25) and g.b_mm == pytest.approx(base.b_mm * 1.25)
    assert g.flux_mm3_s() == pytest.approx(base.flux_mm3_s(), rel=1e-12)
    p = GUN_PRESETS["paper_corner"]
    q = gun_at_standoff(p, 150.0)
    assert isinstance(q, ParabolicGun) and q.radius_mm == pytest.approx(p.radius_mm * 0.75)
    assert q.flux_mm3_s() == pytest.approx(p.flux_mm3_s(), rel=1e-12)


def test_explicit_gun_parameters():
    s = parse_scene(minimal(gun={"model": "parabolic", "A_mm_s_per_mm2": 2e-4, "cone_angle_deg": 30,
                                 "standoff_mm": 180}), "s.toml")
    assert isinstance(s.gun, ParabolicGun)
    assert s.gun.cone_angle_rad == pytest.approx(math.radians(30)) and s.gun.standoff_mm == 180


def test_with_planning_validates():
    s = load_scene(SCENES / "panel.toml")
    t = s.with_planning(segmentation="kmeans", patches=3)
    assert t.planning.segmentation == "kmeans" and t.planning.patches == 3 and s.planning.patches == "auto"
    with pytest.raises(ConfigError, match="patches"):
        s.with_planning(patches=0)


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_scene(bad)
    with pytest.raises(ConfigError, match="scene file not found"):
        load_scene(tmp_path / "none.toml")


def test_every_planning_key_is_documented():
    """The README lists every key the reader accepts."""
    text = (SCENES.parent / "README.md").read_text()
    from opl.scene import _Table

    seen = {}

    class Spy(_Table):
        def close(self):
            seen.setdefault(self.name, set()).update(self.known)

    import opl.scene as sc

    orig = sc._Table
    sc._Table = Spy
    try:
        with open(SCENES / "chair.toml", "rb") as fh:
            sc.parse_scene(tomllib.load(fh), "chair.toml", SCENES)
    finally:
        sc._Table = orig
    tables = set(seen)
    missing = sorted(f"[{t}] {k}" for t, keys in seen.items() for k in keys
                     if f"`{k}`" not in text and (f"{t}.{k}" if t else k) not in tables)
    assert not missing, missing
    assert np.all([f"[{t}]" in text for t in seen if t])


def test_tilt_search_lines_default_and_value():
    assert parse_scene(minimal(), "m.toml", "/tmp").planning.tilt_search_lines == 1
    assert parse_scene(minimal(planning={"tilt_search_lines": 2}), "m.toml", "/tmp").planning.tilt_search_lines == 2
