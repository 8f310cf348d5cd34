"""Segmentation: the contract every method keeps, and what each method is for."""

import math
from functools import lru_cache

import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from opl.errors import ConfigError
from opl.geometry.part import load_part
from opl.scene import load_scene
from opl.planning.segmentation import METHODS, SegmentationParams, choose_patch_count, flatness, segment

from .helpers import SCENES, box_mesh, panel_mesh, part_of


@lru_cache(maxsize=None)
def scene_part(name):
    return load_part(load_scene(SCENES / f"{name}.toml"))


@lru_cache(maxsize=None)
def two_boxes():
    a = box_mesh(extents=(200, 200, 100), center=(1000, -200, 800))
    b = box_mesh(extents=(200, 200, 100), center=(1000, 200, 800))
    return part_of(trimesh.util.concatenate([a, b]))


PARTS = {"seat": lambda: scene_part("seat"), "two_boxes": two_boxes, "chair": lambda: scene_part("chair")}


def connected(part, faces) -> bool:
    idx = -np.ones(part.n_faces, dtype=int)
    idx[faces] = np.arange(len(faces))
    adj = part.mesh.face_adjacency
    a, b = idx[adj[:, 0]], idx[adj[:, 1]]
    keep = (a >= 0) & (b >= 0)
    g = coo_matrix((np.ones(keep.sum()), (a[keep], b[keep])), shape=(len(faces), len(faces)))
    return connected_components(g, directed=False)[0] == 1


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", list(PARTS))
def test_contract_cover_once_connected_deterministic(method, name):
    part = PARTS[name]()
    patches = segment(part, method, 4, seed=3)
    faces = np.concatenate([p.faces for p in patches])
    assert np.array_equal(np.sort(faces), part.painted_faces)  # every painted face exactly once
    assert [p.index for p in patches] == list(range(len(patches)))
    for p in patches:
        assert connected(part, p.faces)
        assert p.area_mm2 == pytest.approx(part.face_areas_mm2[p.faces].sum())
        assert np.linalg.norm(p.normal) == pytest.approx(1.0)
    again = segment(part, method, 4, seed=3)
    assert len(again) == len(patches) and all(np.array_equal(a.faces, b.faces) for a, b in zip(again, patches))


def test_every_component_is_at_least_one_patch():
    part = scene_part("chair")
    n_comp = len(segment(part, "none", 1))
    assert n_comp >= 4  # cushion, backrest, the front legs
    for method in METHODS:
        assert len(segment(part, method, 1)) >= n_comp


def test_planar_finds_the_sides_of_a_box():
    part = part_of(box_mesh(extents=(300, 200, 150), step_mm=30))
    patches = segment(part, "planar", 6)
    assert len(patches) == 6 and flatness(patches) == pytest.approx(0.0, abs=1e-9)
    assert sorted(len(p.faces) for p in patches) == sorted(np.unique(np.round(part.face_normals), axis=0,
                                                                     return_counts=True)[1])


def test_auto_on_a_flat_panel_is_one_patch_and_stops_early():
    part = part_of(panel_mesh())
    for method in ("kmeans", "curvature-kmeans", "planar"):
        choice = choose_patch_count(part, method)
        assert choice.k == 1 and len(choice.patches) == 1 and choice.ks == (1,)


def test_auto_trades_flatness_against_patch_count():
    part = scene_part("seat")
    cheap = choose_patch_count(part, "planar", params=SegmentationParams(patch_cost_rad=math.radians(0.2)))
    dear = choose_patch_count(part, "planar", params=SegmentationParams(patch_cost_rad=math.radians(5)))
    assert len(cheap.patches) > len(dear.patches) >= 1
    for c in (cheap, dear):
        i = c.ks.index(c.k)
        assert c.score[i] == min(c.score)
        assert c.score[i] == pytest.approx(c.flatness_rad[i] + c.n_patches[i] * (
            math.radians(0.2) if c is cheap else math.radians(5)))


def test_curvature_aware_methods_are_flatter_than_kmeans_on_the_seat():
    part = scene_part("seat")
    for k in (4, 6, 8):
        plain = flatness(segment(part, "kmeans", k))
        curved = flatness(segment(part, "curvature-kmeans", k))
        planar = flatness(segment(part, "planar", k))
        assert curved < plain and planar < plain, (k, plain, curved, planar)


def test_curvature_kmeans_reduces_to_kmeans_without_its_terms():
    """With A = 0 and lambda = 0 the distance is the plain one over s^2 and Q = 1: same patches. With the
    curvature term on, the assignment changes (the paper's Q alone could not change it)."""
    part = scene_part("seat")
    plain = segment(part, "kmeans", 6, seed=1)
    off = segment(part, "curvature-kmeans", 6, seed=1, params=SegmentationParams(curvature_weight_mm=0, normal_weight=0))
    assert all(np.array_equal(a.faces, b.faces) for a, b in zip(plain, off))
    only_q = segment(part, "curvature-kmeans", 6, seed=1,
                     params=SegmentationParams(curvature_weight_mm=5000, normal_weight=0.2))
    q_flat = segment(part, "curvature-kmeans", 6, seed=1,
                     params=SegmentationParams(curvature_weight_mm=0, normal_weight=0.2))
    assert not all(np.array_equal(a.faces, b.faces) for a, b in zip(only_q, q_flat))


def test_bad_arguments():
    part = part_of(panel_mesh())
    with pytest.raises(ConfigError, match="segmentation method = 'watershed'"):
        segment(part, "watershed", 2)
    with pytest.raises(ConfigError, match="patches = 0"):
        segment(part, "kmeans", 0)
