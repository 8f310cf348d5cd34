"""The 3D deposition law: flux conservation on tilted planes, reduction to the footprint, culling."""

import numpy as np
import pytest

from opl.gun.deposition import deposition_rate, gun_frame
from opl.gun.models import GUN_PRESETS

GUN = GUN_PRESETS["gasparetto2010"]


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def plane_integral(gun, standoff, tilt_deg, tilt_axis, step=1.0):
    """Integrate the rate over a plane at `standoff` along the spray axis, tilted about `tilt_axis`
    (a gun-frame axis), with a midpoint rule on a square grid in the plane. Gun at the origin, axis +z."""
    tilt = np.radians(tilt_deg)
    r = rotation(tilt_axis, tilt)
    normal = r @ np.array([0.0, 0.0, -1.0])  # faces the gun
    u, v = r @ np.array([1.0, 0.0, 0.0]), r @ np.array([0.0, 1.0, 0.0])
    centre = np.array([0.0, 0.0, standoff])
    # plane extent: along the tilt, the cone ray of half angle beta hits at H sin(beta) / cos(beta + tilt)
    along_x = tilt_axis[1] != 0  # tilting about y stretches the footprint along x
    beta = np.arctan((gun.half_width_mm if along_x else gun.half_length_mm) / gun.standoff_mm)
    other = np.arctan((gun.half_length_mm if along_x else gun.half_width_mm) / gun.standoff_mm)
    far = standoff * np.sin(beta) / np.cos(beta + tilt) * 1.05 + 5.0
    cross = np.tan(other) * (standoff + far) * 1.1 + 5.0
    s_along = np.arange(-far, far, step) + step / 2
    s_cross = np.arange(-cross, cross, step) + step / 2
    su, sv = (s_along, s_cross) if along_x else (s_cross, s_along)
    total = 0.0
    for chunk in np.array_split(su, max(1, len(su) // 100)):
        uu, vv = np.meshgrid(chunk, sv, indexing="ij")
        pts = centre + uu.reshape(-1, 1) * u + vv.reshape(-1, 1) * v
        rate = deposition_rate(gun, np.zeros(3), np.eye(3), pts, np.broadcast_to(normal, pts.shape))
        total += rate.sum() * step * step
    return total


@pytest.mark.parametrize("standoff", [150.0, 200.0, 250.0])
@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 60.0])
def test_flux_conserved_on_tilted_plane_about_long_axis(standoff, tilt_deg):
    # tilting about the long axis x spreads the short axis: the cone's 13 deg half angle + 60 stays < 90
    got = plane_integral(GUN, standoff, tilt_deg, [1.0, 0.0, 0.0], step=1.0 if tilt_deg < 45 else 1.5)
    assert got == pytest.approx(GUN.flux_mm3_s(), rel=0.01)


@pytest.mark.parametrize("tilt_deg", [20.0, 45.0])
def test_flux_conserved_on_plane_tilted_about_short_axis(tilt_deg):
    got = plane_integral(GUN, 200.0, tilt_deg, [0.0, 1.0, 0.0], step=1.5)
    assert got == pytest.approx(GUN.flux_mm3_s(), rel=0.01)


def test_reference_plane_reproduces_footprint():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-130, 130, (400, 2))
    pts = np.column_stack([xy, np.full(400, GUN.standoff_mm)])
    normals = np.tile([0.0, 0.0, -1.0], (400, 1))
    got = deposition_rate(GUN, np.zeros(3), np.eye(3), pts, normals)
    np.testing.assert_allclose(got, GUN.rate_plane(xy[:, 0], xy[:, 1]), rtol=1e-12)


def test_pose_invariance_and_batching():
    """Moving gun and points together by a rigid motion changes nothing; batched = one by one."""
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-100, 100, (300, 2)), rng.uniform(150, 260, 300)])
    normals = np.tile([0.0, 0.2, -1.0], (300, 1))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    base = deposition_rate(GUN, np.zeros(3), np.eye(3), pts, normals)
    r = rotation([0.3, -1.0, 0.5], 1.1)
    t = np.array([500.0, -20.0, 900.0])
    moved = deposition_rate(GUN, t, r, pts @ r.T + t, normals @ r.T)
    np.testing.assert_allclose(moved, base, rtol=1e-9, atol=1e-12)
    apexes = np.array([[0.0, 0.0, 0.0], t])
    frames = np.stack([np.eye(3), r])
    batch = deposition_rate(GUN, apexes, frames, pts, normals)
    np.testing.assert_allclose(batch[0], base, rtol=1e-12)
    assert batch.shape == (2, 300)


def test_zero_behind_facing_away_and_outside_cone():
    pts = np.array([[0.0, 0.0, -200.0], [0.0, 0.0, 200.0], [0.0, 0.0, 200.0], [150.0, 0.0, 200.0]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    got = deposition_rate(GUN, np.zeros(3), np.eye(3), pts, normals)
    assert got[0] == 0.0  # behind the gun
    assert got[1] == 0.0  # facing away
    assert got[2] == pytest.approx(GUN.qu_mm_s)
    assert got[3] == 0.0  # outside the footprint (a = 122 mm)


def test_standoff_scaling_follows_inverse_square():
    pts = np.array([[0.0, 0.0, 250.0]])
    got = deposition_rate(GUN, np.zeros(3), np.eye(3), pts, np.array([[0.0, 0.0, -1.0]]))
    assert got[0] == pytest.approx(GUN.qu_mm_s * (200.0 / 250.0) ** 2)


def test_gun_frame_is_right_handed_and_rolls():
    f = gun_frame([0.0, 0.0, -1.0])
    np.testing.assert_allclose(f.T @ f, np.eye(3), atol=1e-12)
    assert np.linalg.det(f) == pytest.approx(1.0)
    np.testing.assert_allclose(f[:, 2], [0, 0, -1])
    g = gun_frame([0.0, 0.0, -1.0], roll_rad=np.pi / 2)
    np.testing.assert_allclose(g[:, 0], f[:, 1], atol=1e-12)
