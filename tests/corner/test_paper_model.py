"""The paper's corner model against independent truths: the vertical parabolic gun, numerical quadrature,
the law of sines, the general 3D deposition law, and the paper's own mutually consistent figures."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from opl.studies.corner2d import (
    PAPER_CONSISTENT_A,
    PAPER_HEIGHTS_MM,
    PAPER_PRINTED_A,
    PaperCornerCase,
    footprint_semi_axes,
    paper_deviation,
    paper_film_mm,
    piece_film,
    solve_paper_corner,
    tilted_rate,
)
from opl.gun.deposition import deposition_rate
from opl.errors import ConfigError
from opl.gun.models import ParabolicGun
from opl.gun.spacing import seed_best_speed, seed_spacing

CASE = PaperCornerCase()
GUN = CASE.gun  # R = 50 mm at H0 = 200 mm


def test_zero_tilt_is_the_vertical_parabolic_gun():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-60, 60, (2, 500))
    for h in (150.0, 200.0, 250.0):  # the paper's law keeps R fixed: a vertical gun does not see H
        f = tilted_rate(x, y, h, 0.0, CASE.A_mm_s_per_mm2, CASE.radius_mm)
        np.testing.assert_allclose(f, GUN.rate_plane(x, y), rtol=1e-12, atol=1e-18)


def test_zero_tilt_sweep_is_the_closed_form_stroke_profile():
    y = np.linspace(-55, 55, 23)
    film = piece_film(0.0, y, -300.0, 300.0, 200.0, 0.0, CASE.A_mm_s_per_mm2, CASE.radius_mm, 323.2)
    # (4 A / 3 v) (R^2 - y^2)^(3/2), written out here rather than taken from the gun
    truth = 4 * CASE.A_mm_s_per_mm2 * np.clip(50.0**2 - y**2, 0, None) ** 1.5 / (3 * 323.2)
    np.testing.assert_allclose(film, truth, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(film, GUN.stroke_profile(y, 323.2), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("tilt", [0.2, math.pi / 4, -math.pi / 4])
@pytest.mark.parametrize("y", [0.0, 25.0, 49.0, 56.0])
@pytest.mark.parametrize("z", [(-300.0, 300.0), (-10.0, 35.0), (20.0, 90.0)])
def test_closed_form_piece_matches_quadrature(tilt, y, z):
    h, a, r, v = 170.0, CASE.A_mm_s_per_mm2, CASE.radius_mm, 300.0
    x = 12.0
    num = quad(lambda zz: float(tilted_rate(x - zz, y, h, tilt, a, r)), *z, limit=200, epsabs=1e-14)[0] / v
    got = float(piece_film(x, y, z[0], z[1], h, tilt, a, r, v))
    assert got == pytest.approx(num, rel=1e-7, abs=1e-13)


def test_semi_axes_are_the_law_of_sines_and_the_papers_figures():
    for h, a, t in [(200.0, math.pi / 4, math.tan(math.radians(14))), (160.0, 0.3, 0.3)]:
        psi = math.atan(t)
        a1, a2 = footprint_semi_axes(h, a, t)
        assert a1 == pytest.approx(h * math.sin(psi) / math.cos(a + psi), rel=1e-12)
        assert a2 == pytest.approx(h * math.sin(psi) / math.cos(a - psi), rel=1e-12)
    # the paper's a1max = 117.9 mm, a2max = 70.7 mm: H = 250 mm (H_max) with tan(phi/2) = 0.25 (R = 50 mm)
    a1, a2 = footprint_semi_axes(250.0, math.pi / 4, 0.25)
    assert round(a1, 1) == 117.9 and round(a2, 1) == 70.7


def test_cone_model_is_the_3d_law_with_cos_alpha_for_cos_eta_over_cos_theta():
    """For a cone (R_j = R H_j/H0, A_j = A (H0/H_j)^4) the paper's f times cos(eta)/(cos(theta) cos(alpha))
    is exactly opl.gun.deposition's law on the tilted plane: this checks r_s and H_s."""
    cone = PaperCornerCase(standoff_model="cone")
    gun = ParabolicGun(cone.A_mm_s_per_mm2, cone.reference_standoff_mm, 2 * math.atan(0.25))
    rng = np.random.default_rng(2)
    for h, alpha in [(200.0, 0.0), (170.0, math.pi / 4), (240.0, -0.5)]:
        big_a, r = cone.gun_constants(np.array(h))
        x, y = rng.uniform(-120, 120, (2, 400))
        pts = np.column_stack([x, y, np.zeros_like(x)])
        nrm = np.tile([0.0, 0.0, 1.0], (len(x), 1))
        axis = np.array([math.sin(alpha), 0.0, -math.cos(alpha)])  # H_s = H + X sin(alpha)
        apex = -h * axis
        frame = np.column_stack([np.cross([0.0, 1.0, 0.0], axis), [0.0, 1.0, 0.0], axis])
        exact = deposition_rate(gun, apex, frame, pts, nrm)
        ray = pts - apex
        dist = np.linalg.norm(ray, axis=1)
        cos_eta, cos_theta = (-ray @ nrm[0]) / dist, (ray @ axis) / dist
        paper = tilted_rate(x, y, h, alpha, big_a, r) * cos_eta / (cos_theta * math.cos(alpha))
        np.testing.assert_allclose(paper, exact, rtol=1e-9, atol=1e-15)
        # and at the aim point the two laws agree outright
        at_o = tilted_rate(0.0, 0.0, h, alpha, big_a, r)
        assert at_o == pytest.approx(float(deposition_rate(gun, apex, frame, np.zeros((1, 3)), nrm[:1])[0]), rel=1e-12)


def test_papers_vertical_figures_fix_A():
    """Td = 8 um, w = 60.8 mm and v = 323.2 mm/s agree (the seed two-stroke optimum) only for A = 1.6e-5."""
    assert seed_spacing(GUN, 8e-3, r_mm=GUN.radius_mm).w_mm == pytest.approx(60.8, abs=0.1)
    assert seed_best_speed(GUN, 8e-3, 60.8) == pytest.approx(323.2, rel=2e-3)
    printed = ParabolicGun(PAPER_PRINTED_A, 200.0, GUN.cone_angle_rad)
    assert seed_best_speed(printed, 8e-3, 60.8) == pytest.approx(323.2 * PAPER_PRINTED_A / PAPER_CONSISTENT_A, rel=2e-3)


def test_film_is_symmetric_between_the_two_strokes_and_vectorised():
    h = np.array(PAPER_HEIGHTS_MM)
    film = paper_film_mm(CASE, h)
    np.testing.assert_allclose(film, film[:, ::-1], rtol=1e-12)
    pop = np.vstack([h, np.full(12, 200.0), np.full(12, 160.0)])
    e = paper_deviation(CASE, pop)
    assert e[0] == pytest.approx(paper_deviation(CASE, h), rel=1e-12)
    assert e[1] == pytest.approx(paper_deviation(CASE, np.full(12, 200.0)), rel=1e-12)
    # away from the edge the film is near the target (A, v and w agree), within a few per cent of tilt effects
    x, _ = CASE.grid()
    level = paper_film_mm(CASE, np.full(12, 200.0))[(x > 20) & (x < 300)].mean(axis=1) / CASE.target_mm
    assert np.all(np.abs(level - 1) < 0.06)


def test_pso_beats_uniform_heights_and_is_deterministic():
    a = solve_paper_corner(CASE, "pso", seed=3, generations=12)
    b = solve_paper_corner(CASE, "pso", seed=3, generations=12)
    np.testing.assert_array_equal(a.heights_mm, b.heights_mm)
    assert a.deviation_um2mm2 == b.deviation_um2mm2
    assert a.deviation_um2mm2 < a.uniform_200_um2mm2
    lo, hi = CASE.standoff_bounds_mm
    assert np.all((a.heights_mm >= lo) & (a.heights_mm <= hi))


def test_case_rejects_bad_values():
    with pytest.raises(ConfigError, match="standoff_model"):
        PaperCornerCase(standoff_model="magic")
    with pytest.raises(ConfigError, match="tilt_rad"):
        PaperCornerCase(tilt_rad=1.5)
    with pytest.raises(ConfigError, match="grid_ny"):
        PaperCornerCase(grid_ny=10)
