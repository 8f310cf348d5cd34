import numpy as np
import pytest
import trimesh

from opl.errors import ConfigError, GeometryError
from opl.gun.models import GUN_PRESETS
from opl.geometry.samples import max_edge_for_gun, sample_surface

from .helpers import plane_mesh

GUN = GUN_PRESETS["gasparetto2010"]


def test_default_edge_is_about_10_mm():
    assert max_edge_for_gun(GUN) == pytest.approx(0.2 * 46.57)
    assert 8.0 < max_edge_for_gun(GUN) < 11.0


def test_panel_samples_cover_the_area_with_short_edges():
    samples = sample_surface(plane_mesh(0, 1000, 0, 600), 10.0)
    tri = samples.vertices_mm[samples.faces]
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
    assert edges.max() <= 10.0
    assert samples.total_area_mm2 == pytest.approx(600_000.0, rel=1e-12)
    np.testing.assert_allclose(samples.normals, np.tile([0.0, 0.0, 1.0], (samples.count, 1)), atol=1e-12)
    np.testing.assert_allclose(samples.points_mm, tri.mean(axis=1))
    assert set(np.unique(samples.source_face)) == {0, 1}


def test_sphere_maps_back_to_source_faces_and_vertices():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=150.0)
    samples = sample_surface(mesh, 12.0)
    # areas per original face add up to the original face's area
    per_face = np.bincount(samples.source_face, weights=samples.areas_mm2, minlength=len(mesh.faces))
    np.testing.assert_allclose(per_face, mesh.area_faces, rtol=1e-9)
    # normals point outward and match the parent face's normal
    np.testing.assert_allclose(samples.normals, mesh.face_normals[samples.source_face], atol=1e-9)
    # per-vertex colours: a constant maps to the constant, a linear field stays within its range
    ones = np.ones(samples.count)
    np.testing.assert_allclose(samples.vertex_values(ones), 1.0)
    np.testing.assert_allclose(samples.source_vertex_values(ones), 1.0)
    np.testing.assert_allclose(samples.source_face_values(ones), 1.0)
    z = samples.points_mm[:, 2]
    vz = samples.vertex_values(z)
    assert np.abs(vz - samples.vertices_mm[:, 2]).max() < 12.0
    face_z = samples.source_face_values(z)
    np.testing.assert_allclose(face_z, mesh.triangles_center[:, 2], atol=1e-6)
    mask = samples.mask_from_source_faces(np.array([0, 3]))
    assert set(np.unique(samples.source_face[mask])) == {0, 3}


def test_bad_input_is_reported():
    with pytest.raises(ConfigError):
        sample_surface(plane_mesh(0, 1, 0, 1), -1.0)
    with pytest.raises(GeometryError):
        sample_surface((np.zeros((3, 3)), np.zeros((0, 3), dtype=int)), 10.0)
    with pytest.raises(GeometryError):
        sample_surface((np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), np.array([[0, 1, 2]])), 10.0)
    with pytest.raises(GeometryError):
        sample_surface((np.zeros((3, 3)), np.array([[0, 1, 5]])), 10.0)
    samples = sample_surface(plane_mesh(0, 10, 0, 10), 5.0)
    with pytest.raises(GeometryError):
        samples.vertex_values(np.ones(3))
