"""The gun-axis cone (`[planning] max_gun_tilt_deg`): the leans that clear the arm of the part keep to it
and to the aim points."""

import math

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.planning.reach import cone_leans
from opl.planning.strokes import RasterOptions, Stroke, leaned, tilted



def _angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def _stroke(k=12):
    s = np.linspace(0.0, 300.0, k)
    surface = np.column_stack([np.full(k, 1000.0), s, np.full(k, 800.0)])
    rot = np.tile(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]).T, (k, 1, 1))
    # columns x (long axis) = +z, y (travel) = +y, z (spray) = -x: a right-handed frame
    assert np.allclose(np.linalg.det(rot), 1.0)
    return Stroke(surface - 200.0 * rot[:, :, 2], rot, surface, 300.0, 0, 0)


@pytest.mark.parametrize("angle_deg, azimuth_deg", [(10, 0), (20, 90), (20, 135), (15, 270)])
def test_lean_keeps_the_aim_points_the_standoff_and_a_proper_frame(angle_deg, azimuth_deg):
    s = _stroke()
    out = leaned(s, math.radians(angle_deg), math.radians(azimuth_deg), 200.0)
    z = out.rotations[:, :, 2]
    assert np.allclose(_angles_deg(z, s.rotations[:, :, 2]), angle_deg)
    assert np.allclose(out.positions_mm + 200.0 * z, s.surface_mm)
    assert np.allclose(np.einsum("nij,nik->njk", out.rotations, out.rotations), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(out.rotations), 1.0)
    # the lean goes toward the asked direction of the old frame
    toward = (math.cos(math.radians(azimuth_deg)) * s.rotations[:, :, 0]
              + math.sin(math.radians(azimuth_deg)) * s.rotations[:, :, 1])
    assert np.all(np.einsum("ij,ij->i", z - s.rotations[:, :, 2], toward) > 0)


def test_lean_toward_the_long_axis_is_the_tilt_about_the_travel():
    s = _stroke()
    a = leaned(s, math.radians(15.0), 0.0, 200.0)
    b = tilted(s, math.radians(15.0), 200.0)
    assert np.allclose(a.rotations, b.rotations)
    assert np.allclose(a.positions_mm, b.positions_mm)


def test_cone_leans_stay_in_the_cone_least_first():
    leans = cone_leans(math.radians(20.0))
    angles = [a for a, _ in leans]
    assert max(angles) == pytest.approx(math.radians(20.0))
    assert angles == sorted(angles)
    assert len({round(az, 6) for _, az in leans}) == 8  # every direction round the normal
    assert cone_leans(0.0) == []


def test_max_gun_tilt_key(tmp_path):
    from opl.scene import parse_scene

    from .test_scene import minimal

    scene = parse_scene(minimal(planning={"max_gun_tilt_deg": 12.5}), "t.toml", tmp_path)
    assert scene.planning.max_gun_tilt_rad == pytest.approx(math.radians(12.5))
    assert RasterOptions.from_planning(scene.planning).max_gun_tilt_rad == pytest.approx(math.radians(12.5))
    assert parse_scene(minimal(), "t.toml", tmp_path).planning.max_gun_tilt_rad == pytest.approx(math.radians(20.0))
    with pytest.raises(ConfigError, match=r"t.toml: \[planning\] max_gun_tilt_deg"):
        parse_scene(minimal(planning={"max_gun_tilt_deg": 75.0}), "t.toml", tmp_path)
