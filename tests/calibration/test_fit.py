"""The fit against a known gun: five synthetic stripes (helpers.FIVE) with 3 % gauge noise, several seeds."""

import math

import numpy as np
import pytest
from scipy.special import beta as beta_fn

from opl.calibration.fit import compare_models, fit_stripes, reference_standoff
from opl.calibration.profile import film_across_stroke
from opl.errors import ConfigError
from opl.gun.models import BetaGun, EllipticalBetaGun, GaussianGun

from .helpers import HELD_OUT, TRUE_GUN, five_stripes, rate_map_rms_error, stripe

SEEDS = (0, 1, 2, 3, 4)


@pytest.fixture(scope="module")
def fits():
    return {seed: fit_stripes(five_stripes(seed), "elliptical_beta") for seed in SEEDS}


@pytest.mark.parametrize("seed", SEEDS)
def test_peak_rate_and_long_semi_axis_within_5_percent(fits, seed):
    f = fits[seed]
    assert f.identified and f.standoff_mm == TRUE_GUN.standoff_mm == reference_standoff(five_stripes(seed))
    assert f.params["qu_mm_s"] == pytest.approx(TRUE_GUN.qu_mm_s, rel=0.05)
    assert f.params["a_mm"] == pytest.approx(TRUE_GUN.a_mm, rel=0.05)
    assert f.params["b1"] == pytest.approx(TRUE_GUN.b1, rel=0.10)
    # the errors are honest: the truth lies within 4 standard errors
    for key in ("qu_mm_s", "a_mm", "b1"):
        assert abs(f.params[key] - getattr(TRUE_GUN, key)) < 4 * f.stderr[key], key


@pytest.mark.parametrize("seed", SEEDS)
def test_b_and_b2_trade_off_but_the_rate_map_is_right(fits, seed):
    f = fits[seed]
    assert ("b_mm", "b2") in {(p, q) for p, q, _ in f.trade_offs}  # said, not hidden
    assert rate_map_rms_error(f.gun) < 0.02
    # the product the rotation-0 stripes see is tight even where b and b2 are not
    combo = f.params["qu_mm_s"] * f.params["b_mm"] * beta_fn(0.5, f.params["b2"])
    assert combo == pytest.approx(TRUE_GUN.qu_mm_s * TRUE_GUN.b_mm * beta_fn(0.5, TRUE_GUN.b2), rel=0.02)


def test_a_wrong_gun_fails_the_rate_map_check():
    """The map check can fail: the paper's gun with b and b2 changed the way they do not trade off."""
    wrong = EllipticalBetaGun(qu_mm_s=TRUE_GUN.qu_mm_s, a_mm=TRUE_GUN.a_mm, b_mm=TRUE_GUN.b_mm * 1.15, b1=TRUE_GUN.b1,
                              b2=TRUE_GUN.b2 / 1.3, standoff_mm=TRUE_GUN.standoff_mm)
    assert rate_map_rms_error(wrong) > 0.02


@pytest.mark.parametrize("seed", SEEDS)
def test_held_out_stripe_predicted_within_5_percent_of_its_peak(fits, seed):
    rng = np.random.default_rng(100 + seed)
    for name, speed, standoff, rot in (HELD_OUT, ("held_out_along", 250.0, 230.0, 90.0)):
        measured = stripe(TRUE_GUN, name, speed, standoff, rot, rng=rng)
        exact = stripe(TRUE_GUN, name, speed, standoff, rot)
        pred = film_across_stroke(fits[seed].gun, measured.x_mm, speed, standoff, math.radians(rot))
        assert np.sqrt(np.mean((pred - measured.thickness_mm) ** 2)) < 0.05 * measured.peak_mm
        assert np.sqrt(np.mean((pred - exact.thickness_mm) ** 2)) < 0.01 * exact.peak_mm


def test_film_scales_as_one_over_speed_in_the_data_and_the_fit(fits):
    """The slow and fast stripes (200, 400 mm/s) are fitted equally well by one gun: the fitted film at each
    is within the noise of its readings, and the measured areas halve with doubled speed."""
    f = fits[0]
    by = {s.stripe.name: s for s in f.stripes}
    slow, fast = by["slow"], by["fast"]
    for s in (slow, fast):
        assert s.rmse_mm < 0.035 * s.stripe.peak_mm and s.r2 > 0.99
    area = lambda s: np.trapezoid(s.stripe.thickness_mm, s.stripe.x_mm)  # noqa: E731
    assert area(fast) / area(slow) == pytest.approx(0.5, rel=0.02)
    np.testing.assert_allclose(fast.film_mm * 2, slow.film_mm, rtol=1e-12)


def test_one_rotation_reports_what_it_cannot_separate():
    across = [s for s in five_stripes(0) if s.rotation_rad == 0.0]
    f = fit_stripes(across, "elliptical_beta")
    assert not f.identified and f.gun is None and f.rotations == "across"
    assert {k for k, v in f.params.items() if v is None} == {"qu_mm_s", "b_mm", "b2"}
    assert f.stderr["qu_mm_s"] is None and f.stderr["a_mm"] > 0
    (u,) = f.unseparated
    assert u["combination"] == "qu_mm_s * b_mm * B(1/2, b2)"
    assert u["value"] == pytest.approx(TRUE_GUN.qu_mm_s * TRUE_GUN.b_mm * beta_fn(0.5, TRUE_GUN.b2), rel=0.02)
    assert f.params["a_mm"] == pytest.approx(TRUE_GUN.a_mm, rel=0.05)
    # fixing b and b2 separates qu; fixing only one of them does not
    g = fit_stripes(across, "elliptical_beta", fixed={"b_mm": TRUE_GUN.b_mm, "b2": TRUE_GUN.b2})
    assert g.identified and g.params["qu_mm_s"] == pytest.approx(TRUE_GUN.qu_mm_s, rel=0.03)
    assert g.stderr["b_mm"] is None and g.fixed == {"b_mm": TRUE_GUN.b_mm, "b2": TRUE_GUN.b2}
    h = fit_stripes(across, "elliptical_beta", fixed={"b2": TRUE_GUN.b2})
    assert not h.identified and h.unseparated[0]["params"] == ["qu_mm_s", "b_mm"]


def test_along_only_leaves_peak_and_long_axis_as_one_product():
    along = [s for s in five_stripes(1) if s.rotation_rad != 0.0]
    f = fit_stripes(along, "elliptical_beta", standoff_mm=200.0)  # by readings it would be 250 mm
    assert f.rotations == "along" and f.params["qu_mm_s"] is None and f.params["a_mm"] is None
    want = TRUE_GUN.qu_mm_s * TRUE_GUN.a_mm * beta_fn(0.5, TRUE_GUN.b1)
    assert f.unseparated[0]["value"] == pytest.approx(want, rel=0.03)
    assert f.params["b_mm"] == pytest.approx(TRUE_GUN.b_mm, rel=0.10)


def test_gaussian_one_rotation_and_round_beta_any_rotation():
    g = GaussianGun(qu_mm_s=1.5, sigma_x_mm=50.0, sigma_y_mm=20.0, standoff_mm=200.0)
    across = [s for s in five_stripes(2, gun=g) if s.rotation_rad == 0.0]
    f = fit_stripes(across, "gaussian")
    assert f.params["qu_mm_s"] is None and f.params["sigma_y_mm"] is None
    assert f.unseparated[0]["value"] == pytest.approx(1.5 * 20.0, rel=0.03)
    b = BetaGun(qu_mm_s=1.5, radius_mm=100.0, beta=3.0, standoff_mm=200.0)
    fb = fit_stripes([s for s in five_stripes(2, gun=b) if s.rotation_rad == 0.0], "beta")
    assert fb.identified and fb.unseparated == ()  # a round footprint shows all of itself at any rotation
    assert fb.params["qu_mm_s"] == pytest.approx(1.5, rel=0.05)
    assert fb.params["radius_mm"] == pytest.approx(100.0, rel=0.05)


@pytest.mark.parametrize("truth, params", [
    (GaussianGun(qu_mm_s=1.5, sigma_x_mm=50.0, sigma_y_mm=20.0, standoff_mm=200.0),
     {"qu_mm_s": 1.5, "sigma_x_mm": 50.0, "sigma_y_mm": 20.0}),
    (BetaGun(qu_mm_s=1.2, radius_mm=110.0, beta=2.5, standoff_mm=200.0),
     {"qu_mm_s": 1.2, "radius_mm": 110.0, "beta": 2.5}),
], ids=["gaussian", "beta"])
def test_other_models_recover_their_own_truth(truth, params):
    kind = "gaussian" if isinstance(truth, GaussianGun) else "beta"
    f = fit_stripes(five_stripes(3, gun=truth), kind)
    for key, value in params.items():
        assert f.params[key] == pytest.approx(value, rel=0.05), key
    assert rate_map_rms_error(f.gun, truth) < 0.02


def test_auto_prefers_the_true_model_by_bic():
    c = compare_models(five_stripes(0))
    assert [f.model for f in c.fits] == ["elliptical_beta", "beta", "gaussian"]
    assert c.chosen.model == "elliptical_beta"
    rows = {r["model"]: r for r in c.as_dict()}
    assert rows["elliptical_beta"]["delta_bic"] == 0.0 < rows["gaussian"]["delta_bic"] < rows["beta"]["delta_bic"]
    round_gun = BetaGun(qu_mm_s=1.2, radius_mm=110.0, beta=2.5, standoff_mm=200.0)
    assert compare_models(five_stripes(1, gun=round_gun)).chosen.model == "beta"  # fewer parameters, same fit


def test_transfer_efficiency_from_the_flow():
    true_te = 0.6
    rng = np.random.default_rng(5)
    flow = TRUE_GUN.flux_mm3_s() / true_te
    st = [stripe(TRUE_GUN, n, v, h, r, rng=rng, flow=flow) for n, v, h, r in (("s", 200.0, 200.0, 0.0),
                                                                             ("t", 300.0, 200.0, 90.0))]
    f = fit_stripes(st, "elliptical_beta")
    assert f.transfer_efficiency == pytest.approx(true_te, rel=0.03)
    assert f.gun.transfer_efficiency == f.transfer_efficiency
    assert all(s.transfer_efficiency_fit == pytest.approx(true_te, rel=0.03) for s in f.stripes)
    with pytest.raises(ConfigError, match="transfer efficiency .* > 1"):
        fit_stripes([stripe(TRUE_GUN, "s", 200.0, 200.0, 0.0, flow=0.5 * TRUE_GUN.flux_mm3_s())], "beta")


def test_bad_fixed_parameters_are_refused():
    st = five_stripes(0)
    with pytest.raises(ConfigError, match="sigma_x_mm is not a parameter of model elliptical_beta"):
        fit_stripes(st, "elliptical_beta", fixed={"sigma_x_mm": 3.0})
    with pytest.raises(ConfigError, match="b2 = 0.5 must be in"):
        fit_stripes(st, "elliptical_beta", fixed={"b2": 0.5})
    with pytest.raises(ConfigError, match="model 'cone' unknown"):
        fit_stripes(st, "cone")


def test_stripes_not_read_out_to_their_edges_are_warned_about():
    st = five_stripes(0)
    assert fit_stripes(st, "elliptical_beta").warnings == ()
    cut = [type(s)(s.name, s.x_mm[abs(s.x_mm) < 60], s.thickness_mm[abs(s.x_mm) < 60], s.speed_mm_s, s.standoff_mm,
                   s.rotation_rad) for s in st]
    w = fit_stripes(cut, "elliptical_beta").warnings
    assert [line.split(":")[0] for line in w] == ["stripe slow", "stripe fast", "stripe far_across"]
    assert "low and high x_mm end" in w[0]


def test_expected_clipped_reading_matches_monte_carlo():
    from opl.calibration.fit import expected_reading

    rng = np.random.default_rng(7)
    film = np.array([0.0, 0.01, 0.03, 0.2])
    draws = np.clip(film[:, None] + rng.normal(0.0, 0.02, (4, 400_000)), 0.0, None).mean(axis=1)
    np.testing.assert_allclose(expected_reading(film, 0.02), draws, atol=1e-4)
    np.testing.assert_array_equal(expected_reading(film, 0.0), film)


def test_clipped_noise_is_found_only_where_the_gauge_clipped():
    from opl.calibration.fit import clipped_noise_mm

    clean = stripe(TRUE_GUN, "clean", 200.0, 200.0, 0.0)
    assert clipped_noise_mm(clean) == 0.0  # exact zeros beside the film: nothing to allow for
    noisy = stripe(TRUE_GUN, "noisy", 200.0, 200.0, 0.0, rng=np.random.default_rng(3))
    sigma = 0.03 * clean.peak_mm
    assert clipped_noise_mm(noisy) == pytest.approx(sigma, rel=0.3)
    inner = type(noisy)("inner", noisy.x_mm[abs(noisy.x_mm) < 100], noisy.thickness_mm[abs(noisy.x_mm) < 100],
                        200.0, 200.0, 0.0)
    assert clipped_noise_mm(inner) == 0.0  # film out to the ends: no zeros there


def test_auto_finds_a_gaussian_truth_despite_the_clipped_floor():
    """Clipped noise beside the stripes is a positive floor that the double beta's long tails could fit;
    fitted as the expected clipped reading, the true model wins."""
    g = GaussianGun(qu_mm_s=1.5, sigma_x_mm=50.0, sigma_y_mm=20.0, standoff_mm=200.0)
    c = compare_models(five_stripes(4, gun=g))
    assert c.chosen.model == "gaussian"


def test_auto_does_not_pass_a_round_footprint_off_as_measured():
    """At one rotation the round beta fits exactly as well as the double beta (its across profile is one
    of the double beta's), so its roundness is an assumption the stripes cannot check: auto keeps the
    general model, which says what it cannot separate, and an explicit beta fit says what it assumes."""
    across = [s for s in five_stripes(0) if s.rotation_rad == 0.0]
    c = compare_models(across)
    rows = {r["model"]: r for r in c.as_dict()}
    assert abs(rows["beta"]["delta_bic"] - rows["elliptical_beta"]["delta_bic"]) < 2
    assert c.chosen.model == "elliptical_beta" and not c.chosen.identified
    beta = next(f for f in c.fits if f.model == "beta")
    assert beta.identified and any("assumes a round footprint" in w for w in beta.warnings)
    assert not any("round" in w for w in fit_stripes(five_stripes(0), "beta").warnings)  # both rotations
