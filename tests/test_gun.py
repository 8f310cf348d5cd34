"""Gun models against independent truth: quadrature of the footprint, symmetry, zero outside."""

import math

import numpy as np
import pytest
from scipy.integrate import dblquad, quad

from opl.errors import ConfigError
from opl.gun.models import GUN_PRESETS, BetaGun, EllipticalBetaGun, GaussianGun, ParabolicGun, gun_preset

GUNS = [GUN_PRESETS["gasparetto2010"], GUN_PRESETS["paper_corner"],
        EllipticalBetaGun(qu_mm_s=1.0, a_mm=80.0, b_mm=60.0, b1=1.0, b2=1.5, standoff_mm=150.0),
        GaussianGun(qu_mm_s=0.8, sigma_x_mm=45.0, sigma_y_mm=20.0, standoff_mm=200.0, name="gauss")]


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name + str(g.half_width_mm))
def test_stroke_profile_matches_quadrature(gun):
    v = 123.0
    for x in np.linspace(-0.98, 0.98, 9) * gun.half_width_mm:
        num, _ = quad(lambda y: float(gun.rate_plane(x, y)), -gun.half_length_mm, gun.half_length_mm,
                      epsabs=1e-12, epsrel=1e-10, limit=200)
        closed = float(gun.stroke_profile(x, v))
        assert closed == pytest.approx(num / v, rel=1e-3, abs=1e-12)


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name + str(g.half_width_mm))
def test_flux_matches_double_integral(gun):
    a, b = gun.half_width_mm, gun.half_length_mm
    num, _ = dblquad(lambda y, x: float(gun.rate_plane(x, y)), -a, a, -b, b, epsabs=1e-9, epsrel=1e-8)
    assert gun.flux_mm3_s() == pytest.approx(num, rel=1e-3)


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name + str(g.half_width_mm))
def test_symmetric_and_zero_outside(gun):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-200, 200, (2, 500))
    q = gun.rate_plane(x, y)
    for qq in (gun.rate_plane(-x, y), gun.rate_plane(x, -y), gun.rate_plane(-x, -y)):
        np.testing.assert_allclose(qq, q, rtol=1e-12, atol=0)
    a, b = gun.half_width_mm, gun.half_length_mm
    outside = (x / a) ** 2 + (y / b) ** 2 >= 1.0
    assert outside.any() and np.all(q[outside] == 0.0)
    assert np.all(q[~outside] > 0.0)
    assert np.all(gun.stroke_profile(np.array([a * 1.001, -a * 1.5]), 100.0) == 0.0)


def test_paper_preset_values():
    g = gun_preset("gasparetto2010")
    assert (g.qu_mm_s, g.a_mm, g.b_mm, g.b1, g.b2, g.standoff_mm) == (2.232, 121.99, 46.57, 2.47, 4.72, 200.0)
    assert g.rate_plane(0.0, 0.0) == pytest.approx(2.232)
    c = gun_preset("paper_corner")
    assert c.radius_mm == pytest.approx(200 * math.tan(math.radians(14)))


@pytest.mark.parametrize(
    "kwargs",
    [dict(qu_mm_s=-1), dict(a_mm=0), dict(b_mm=float("nan")), dict(b1=0.5), dict(b2=0.99), dict(standoff_mm=0)],
)
def test_invalid_parameters_rejected(kwargs):
    base = dict(qu_mm_s=1.0, a_mm=100.0, b_mm=50.0, b1=2.0, b2=3.0, standoff_mm=200.0)
    base.update(kwargs)
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        EllipticalBetaGun(**base)


def test_invalid_parabolic_and_unknown_preset():
    with pytest.raises(ConfigError, match="cone_angle_rad"):
        ParabolicGun(A_mm_s_per_mm2=1e-4, standoff_mm=200.0, cone_angle_rad=4.0)
    with pytest.raises(ConfigError, match="unknown gun preset 'nope'"):
        gun_preset("nope")


def test_beta_flux_is_pi_qu_r2_over_beta_and_transfer_efficiency_charges_the_spray():
    """The round beta: its rate is qu (1 - r^2/R^2)^(beta - 1) (it computes it as the double beta with
    a = b, b1 = b2, whose quadrature tests above cover), its flux pi qu R^2 / beta."""
    g = BetaGun(qu_mm_s=1.3, radius_mm=90.0, beta=2.2, standoff_mm=200.0, transfer_efficiency=0.5)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-100, 100, (2, 400))
    r2 = x**2 + y**2
    want = np.where(r2 < 90.0**2, 1.3 * np.clip(1 - r2 / 90.0**2, 0, None) ** 1.2, 0.0)
    np.testing.assert_allclose(g.rate_plane(x, y), want, rtol=1e-12, atol=0)
    assert g.flux_mm3_s() == pytest.approx(math.pi * 1.3 * 90.0**2 / 2.2, rel=1e-12)
    assert g.sprayed_mm3_s() == pytest.approx(2 * g.flux_mm3_s(), rel=1e-12)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="transfer_efficiency"):
            GaussianGun(qu_mm_s=1.0, sigma_x_mm=40.0, sigma_y_mm=20.0, standoff_mm=200.0, transfer_efficiency=bad)
