"""Stroke spacing: closed-form speed, golden section vs brute force, the periodic raster vs a direct sum."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from opl.errors import ConfigError
from opl.gun.models import GUN_PRESETS
from opl.gun.spacing import (
    optimise_spacing,
    periodic_spacing,
    raster_profile,
    ripple,
    seed_best_speed,
    seed_spacing,
    seed_sse,
)

GUN = GUN_PRESETS["gasparetto2010"]


@pytest.mark.parametrize("w", [130.0, 150.0, 200.0, 255.0])
def test_seed_speed_closed_form_is_the_minimum(w):
    v = seed_best_speed(GUN, 0.9, w)
    num = minimize_scalar(lambda s: seed_sse(GUN, 0.9, w, s), bounds=(v / 3, v * 3), method="bounded",
                          options={"xatol": 1e-8})
    assert v == pytest.approx(num.x, rel=1e-4)


def test_seed_golden_section_finds_the_grid_minimum():
    res = seed_spacing(GUN, 0.9)
    grid = np.arange(130.0, 260.0, 0.01)
    sse = [seed_sse(GUN, 0.9, w, seed_best_speed(GUN, 0.9, w)) for w in grid]
    assert res.w_mm == pytest.approx(grid[int(np.argmin(sse))], abs=0.02)
    assert res.sse_mm2 <= min(sse) + 1e-9
    assert 130.0 <= res.w_mm <= 260.0


def test_raster_profile_equals_direct_sum_and_balances_mass():
    w, v = 97.3, 150.0
    x = np.linspace(-500, 500, 777)
    direct = sum(GUN.stroke_profile(x - k * w, 1.0) for k in range(-30, 31))
    np.testing.assert_allclose(raster_profile(GUN, w, x), direct, rtol=1e-10, atol=1e-12)
    period = np.linspace(0, w, 20001)[:-1]
    mean_film = raster_profile(GUN, w, period).mean() / v
    assert mean_film * v * w == pytest.approx(GUN.flux_mm3_s(), rel=1e-6)


@pytest.mark.parametrize("tol", [0.02, 0.05, 0.10])
def test_periodic_picks_the_largest_feasible_spacing(tol):
    res = periodic_spacing(GUN, 0.9, tol)
    assert res.max_rel_dev <= tol + 1e-9
    assert res.band_rel[0] == pytest.approx(-res.band_rel[1], abs=1e-9)  # the speed centres the band
    finer = np.arange(res.w_mm + 0.05, 2 * GUN.a_mm, 0.05)
    assert not any(ripple(GUN, w) <= tol for w in finer)
    assert res.strokes_per_m == pytest.approx(1000.0 / res.w_mm)
    # w v is nearly constant (mass balance): v = flux / (w target) up to the ripple
    assert res.v_mm_s * res.w_mm * res.target_mm == pytest.approx(GUN.flux_mm3_s(), rel=tol)


def test_tighter_tolerance_never_widens_spacing():
    ws = [periodic_spacing(GUN, 0.9, t).w_mm for t in (0.01, 0.03, 0.06, 0.12)]
    assert ws == sorted(ws)


def test_v_max_error_names_the_smallest_that_works():
    free = periodic_spacing(GUN, 0.9, 0.05)
    with pytest.raises(ConfigError, match=f"smallest v_max that works is {free.v_mm_s:.1f} mm/s"):
        periodic_spacing(GUN, 0.9, 0.05, v_max_mm_s=free.v_mm_s * 0.9)
    ok = periodic_spacing(GUN, 0.9, 0.05, v_max_mm_s=free.v_mm_s * 1.001)
    assert ok.w_mm == pytest.approx(free.w_mm)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(target_mm=0.0), "target_mm"),
        (dict(target_mm=-1.0), "target_mm"),
        (dict(tolerance=0.0), "tolerance"),
        (dict(tolerance=1.0), "tolerance"),
        (dict(method="best"), "unknown spacing method 'best'"),
    ],
)
def test_nonsense_rejected(kwargs, match):
    args = dict(target_mm=0.9, method="periodic", tolerance=0.05)
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        optimise_spacing(GUN, **args)


def test_film_scales_with_target():
    a, b = seed_spacing(GUN, 0.9), seed_spacing(GUN, 0.45)
    assert a.w_mm == pytest.approx(b.w_mm, rel=1e-9)
    assert b.v_mm_s == pytest.approx(2 * a.v_mm_s, rel=1e-9)
