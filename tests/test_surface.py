"""Surface description: the rational fit, analytic curvature, discrete curvature on meshes."""

import numpy as np
import pytest
import trimesh

from opl.errors import GeometryError
from opl.geometry.curvature import (
    PAPER_CUSHION_PARAMS,
    fit_rational_surface,
    graph_curvature,
    mesh_curvature,
    rational_surface,
    rational_surface_curvature,
    rational_surface_derivatives,
)


def test_fit_recovers_cushion_with_rmse_near_noise():
    rng = np.random.default_rng(0)
    n, sigma = 3000, 0.05
    x, y = rng.uniform(5, 45, n), rng.uniform(5, 55, n)
    z = rational_surface(PAPER_CUSHION_PARAMS, x, y) + rng.normal(0, sigma, n)
    fit = fit_rational_surface(np.column_stack([x, y, z]))
    assert fit.converged
    assert fit.rmse == pytest.approx(sigma, rel=0.1)
    assert fit.sse == pytest.approx(fit.rmse**2 * n)
    assert 0.99 < fit.r2 <= 1.0 and fit.r2 == pytest.approx(fit.r**2)
    assert fit.dc == pytest.approx(1 - fit.sse / np.sum((z - z.mean()) ** 2))
    gx, gy = np.meshgrid(np.linspace(5, 45, 30), np.linspace(5, 55, 30))
    truth = rational_surface(PAPER_CUSHION_PARAMS, gx, gy)
    assert np.max(np.abs(fit(gx, gy) - truth)) < 4 * sigma


def test_fit_rejects_bad_clouds():
    with pytest.raises(GeometryError):
        fit_rational_surface(np.zeros((5, 3)))
    bad = np.ones((20, 3))
    bad[3, 2] = np.nan
    with pytest.raises(GeometryError, match="non-finite"):
        fit_rational_surface(bad)


def test_rational_derivatives_match_finite_differences():
    p = PAPER_CUSHION_PARAMS
    x, y, h = np.array([7.0, 25.0, 44.0]), np.array([9.0, 30.0, 52.0]), 1e-3
    f, fx, fy, fxx, fxy, fyy = rational_surface_derivatives(p, x, y)
    z = lambda a, b: rational_surface(p, a, b)  # noqa: E731
    np.testing.assert_allclose(fx, (z(x + h, y) - z(x - h, y)) / (2 * h), rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(fy, (z(x, y + h) - z(x, y - h)) / (2 * h), rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(fxx, (z(x + h, y) - 2 * f + z(x - h, y)) / h**2, rtol=1e-3, atol=1e-8)
    np.testing.assert_allclose(fyy, (z(x, y + h) - 2 * f + z(x, y - h)) / h**2, rtol=1e-3, atol=1e-8)
    fxy_fd = (z(x + h, y + h) - z(x + h, y - h) - z(x - h, y + h) + z(x - h, y - h)) / (4 * h * h)
    np.testing.assert_allclose(fxy, fxy_fd, rtol=1e-3, atol=1e-8)
    k, hm = rational_surface_curvature(p, x, y)
    assert np.all(np.isfinite(k)) and np.all(np.isfinite(hm))


def test_graph_curvature_of_a_sphere_cap():
    r = 50.0
    x, y = np.array([0.0, 10.0, -20.0]), np.array([0.0, 5.0, 15.0])
    w = np.sqrt(r**2 - x**2 - y**2)
    fx, fy = -x / w, -y / w
    fxx = -(r**2 - y**2) / w**3
    fyy = -(r**2 - x**2) / w**3
    fxy = -x * y / w**3
    k, h = graph_curvature(fx, fy, fxx, fxy, fyy)
    np.testing.assert_allclose(k, 1 / r**2, rtol=1e-12)
    np.testing.assert_allclose(h, -1 / r, rtol=1e-12)  # a dome seen from above bends away from its normal


@pytest.mark.parametrize("radius", [25.0, 100.0])
def test_mesh_curvature_on_a_sphere(radius):
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    for ball in (0.0, radius / 5):
        k, h = mesh_curvature(mesh, ball)
        assert np.median(k) == pytest.approx(1 / radius**2, rel=0.01)
        assert np.median(h) == pytest.approx(1 / radius, rel=0.01)
        assert np.percentile(np.abs(k * radius**2 - 1), 95) < 0.05


def test_mesh_curvature_flat_and_cylinder():
    plane = trimesh.creation.box(extents=[300, 300, 300]).subdivide().subdivide()
    k, h = mesh_curvature(plane)
    interior = np.all(np.abs(plane.vertices) < 149, axis=1) | (np.sum(np.abs(plane.vertices) > 149, axis=1) == 1)
    np.testing.assert_allclose(k[interior], 0, atol=1e-9)
    np.testing.assert_allclose(h[interior], 0, atol=1e-9)
    r, n_around, n_rings = 40.0, 96, 60
    t, z = np.meshgrid(np.linspace(0, 2 * np.pi, n_around, endpoint=False), np.linspace(-200, 200, n_rings))
    verts = np.column_stack([r * np.cos(t).ravel(), r * np.sin(t).ravel(), z.ravel()])
    i, j = np.meshgrid(np.arange(n_rings - 1), np.arange(n_around), indexing="ij")
    a = (i * n_around + j).ravel()
    b = (i * n_around + (j + 1) % n_around).ravel()
    c, d = a + n_around, b + n_around
    cyl = trimesh.Trimesh(verts, np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])]))
    k, h = mesh_curvature(cyl, 12.0)
    side = np.abs(cyl.vertices[:, 2]) < 150
    assert np.median(np.abs(k[side])) < 1e-5
    assert np.median(h[side]) == pytest.approx(1 / 80.0, rel=0.03)  # H = 1/(2 r)
