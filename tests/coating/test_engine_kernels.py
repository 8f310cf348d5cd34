"""The coating engine's private kernels against the public deposition law and a brute-force loop."""

from __future__ import annotations

import numpy as np
import pytest

from opl.coating.engine import _Engine
from opl.coating.quadrature import _exp_rotation, _log_rotation, _nearest_rotation, spray_quadrature
from opl.gun.deposition import rate_in_gun_frame
from opl.gun.models import GUN_PRESETS, EllipticalBetaGun, GaussianGun, ParabolicGun
from opl.geometry.samples import sample_surface

from .helpers import line_record, plane_mesh

GUNS = [
    GUN_PRESETS["gasparetto2010"],
    GUN_PRESETS["paper_corner"],
    EllipticalBetaGun(qu_mm_s=1.0, a_mm=80.0, b_mm=30.0, b1=1.0, b2=1.0, standoff_mm=180.0, name="flat"),
    EllipticalBetaGun(qu_mm_s=1.5, a_mm=60.0, b_mm=60.0, b1=1.0, b2=2.5, standoff_mm=250.0, name="b1_1"),
    ParabolicGun(A_mm_s_per_mm2=1e-5, standoff_mm=150.0, cone_angle_rad=0.6, name="parab"),
    GaussianGun(qu_mm_s=1.2, sigma_x_mm=40.0, sigma_y_mm=15.0, standoff_mm=200.0, name="gauss"),
]


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
def test_engine_rate_equals_the_deposition_law(gun):
    rng = np.random.default_rng(3)
    k = 20000
    h = rng.uniform(1e-6, 3 * gun.standoff_mm, k)
    h[:10] = rng.uniform(0.0, 1e-9, 10)  # at the apex: the law gives zero, the engine never asks
    x = rng.uniform(-1.3, 1.3, k) * gun.half_width_mm * h / gun.standoff_mm
    y = rng.uniform(-1.3, 1.3, k) * gun.half_length_mm * h / gun.standoff_mm
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    g = -(x * n[:, 0] + y * n[:, 1] + h * n[:, 2])  # (apex - s) . n, apex at the origin
    want = rate_in_gun_frame(gun, x, y, h, n[:, 0], n[:, 1], n[:, 2])
    samples = sample_surface(plane_mesh(0, 10, 0, 10), 5.0)
    quad = spray_quadrature(gun, line_record([0, 0, 200], [0, 10, 200], 10.0, np.diag([1.0, -1.0, -1.0])))
    engine = _Engine(gun, samples, quad, None, None, 1, 1_000_000)
    ok = (h > 1e-9) & (g > 0)  # what the engine's exact cull passes on
    got = engine._rate(x[ok], y[ok], h[ok], g[ok])
    assert (want[~ok] == 0).all()
    assert (want[ok] > 0).sum() > 1000 and (want[ok] == 0).sum() > 1000
    np.testing.assert_allclose(got, want[ok], rtol=1e-13, atol=1e-15 * want.max())


def test_rotation_maps_match_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    axis = rng.normal(size=(500, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    v = axis * np.concatenate([rng.uniform(0, 1e-7, 100), rng.uniform(0, 2.9, 400)])[:, None]
    m = Rotation.from_rotvec(v).as_matrix()
    np.testing.assert_allclose(_exp_rotation(v), m, atol=1e-14)
    np.testing.assert_allclose(_log_rotation(m), v, atol=1e-12)
    wide = Rotation.from_rotvec(axis[:50] * 3.1).as_matrix()
    np.testing.assert_allclose(_log_rotation(wide), Rotation.from_matrix(wide).as_rotvec(), atol=1e-12)
    # polar factor of a weighted mean of nearby rotations, and of a noisy matrix
    means = m[:100] + 1e-3 * rng.normal(size=(100, 3, 3))
    u, _, vt = np.linalg.svd(means)
    np.testing.assert_allclose(_nearest_rotation(means), u @ vt, atol=1e-13)
