"""opl.geometry.rays.first_hits against trimesh's own first-hit casts (the same Embree scene, so bitwise equal)."""

import gc

import numpy as np
import trimesh

from opl.geometry import rays


def _rays(rng, n, mesh):
    origins = rng.uniform(-2, 2, (n, 3)) * mesh.scale
    targets = mesh.sample(n, seed=1)
    return origins, targets - origins


def test_first_hits_equal_trimesh_intersects_location():
    rng = np.random.default_rng(3)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=150.0)
    mesh.apply_translation([400.0, -200.0, 900.0])
    origins, dirs = _rays(rng, 2000, mesh)
    dirs[::7] *= -1.0  # some rays point away and miss
    want = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    got = rays.first_hits(mesh, origins, dirs)
    assert len(want[1]) > 500 and len(want[1]) < 2000
    for w, g in zip(want, got):
        np.testing.assert_array_equal(w, g)


def test_cache_tells_meshes_apart_and_lets_them_go():
    rng = np.random.default_rng(4)
    a = trimesh.creation.box(extents=(100.0, 100.0, 100.0))
    b = trimesh.creation.box(extents=(300.0, 300.0, 300.0))
    origins = np.tile([[0.0, 0.0, 1000.0]], (5, 1)) + rng.normal(size=(5, 3))
    down = np.tile([[0.0, 0.0, -1.0]], (5, 1))
    za = rays.first_hits(a, origins, down)[0][:, 2]
    zb = rays.first_hits(b, origins, down)[0][:, 2]
    np.testing.assert_allclose(za, 50.0, atol=1e-3)
    np.testing.assert_allclose(zb, 150.0, atol=1e-3)
    key = id(a)
    del a
    gc.collect()
    assert rays._CASTERS[key][0]() is None  # the cache holds no mesh alive
