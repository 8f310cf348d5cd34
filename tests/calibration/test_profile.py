"""The forward model against independent truth: quadrature of the footprint along the stroke, the
1/v law, and the standoff law's flux conservation."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from opl.calibration.profile import film_across_stroke
from opl.gun.models import GUN_PRESETS, BetaGun, EllipticalBetaGun, GaussianGun

GUNS = [GUN_PRESETS["gasparetto2010"],
        EllipticalBetaGun(qu_mm_s=1.0, a_mm=90.0, b_mm=40.0, b1=1.2, b2=1.1, standoff_mm=180.0, name="flat"),
        BetaGun(qu_mm_s=1.4, radius_mm=80.0, beta=2.0, standoff_mm=200.0, name="beta"),
        GaussianGun(qu_mm_s=1.1, sigma_x_mm=45.0, sigma_y_mm=18.0, standoff_mm=200.0, name="gauss")]


def brute_force(gun, x, v, rotation_rad):
    """(1/v) int q dy along the stroke by adaptive quadrature of the plane rate (gun at its standoff)."""
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    reach = 1.01 * max(gun.half_width_mm, gun.half_length_mm)
    val, _ = quad(lambda y: float(gun.rate_plane(x * c + y * s, -x * s + y * c)), -reach, reach,
                  epsabs=1e-12, epsrel=1e-9, limit=200)
    return val / v


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
@pytest.mark.parametrize("rotation_deg", [0.0, 90.0, 30.0, 180.0 + 65.0])
def test_film_matches_quadrature_along_the_stroke(gun, rotation_deg):
    rot = math.radians(rotation_deg)
    v = 250.0
    xs = np.linspace(-1.05, 1.05, 8) * gun.half_width_mm
    got = film_across_stroke(gun, xs, v, gun.standoff_mm, rot)
    want = np.array([brute_force(gun, x, v, rot) for x in xs])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * want.max())


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
def test_film_scales_as_one_over_speed(gun):
    x = np.linspace(-150, 150, 61)
    for rot in (0.0, math.pi / 2):
        slow = film_across_stroke(gun, x, 100.0, 230.0, rot)
        fast = film_across_stroke(gun, x, 300.0, 230.0, rot)
        assert slow.max() > 0
        np.testing.assert_allclose(fast * 3.0, slow, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
def test_film_volume_is_the_flux_at_every_standoff_and_rotation(gun):
    """int T dx * v is the paint landing per second on a plate that catches the whole footprint: the
    model's flux, whatever the standoff (the standoff law keeps it) and the gun's rotation."""
    for standoff in (150.0, gun.standoff_mm, 320.0):
        reach = 1.01 * max(gun.half_width_mm, gun.half_length_mm) * standoff / gun.standoff_mm
        x = np.linspace(-reach, reach, 4001)
        for rot in (0.0, math.pi / 2, 0.7):
            t = film_across_stroke(gun, x, 200.0, standoff, rot)
            assert np.trapezoid(t, x) * 200.0 == pytest.approx(gun.flux_mm3_s(), rel=2e-4)


def test_far_standoff_widens_the_profile_and_lowers_it():
    gun = GUN_PRESETS["gasparetto2010"]
    near = film_across_stroke(gun, np.array([0.0, 130.0]), 200.0, 200.0)
    far = film_across_stroke(gun, np.array([0.0, 130.0]), 200.0, 250.0)
    assert near[1] == 0.0 < far[1]  # 130 mm lies beyond a = 122 mm at 200 mm, inside 152 mm at 250 mm
    assert far[0] == pytest.approx(near[0] * 200.0 / 250.0, rel=1e-12)  # (1/v)(H0/H) P(x H0/H) at x = 0
