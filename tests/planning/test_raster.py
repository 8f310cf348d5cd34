"""Strokes within a patch: layout rules, surface mapping, gun frames, and the film they lay (checked with
the 3D deposition law of opl.gun.deposition, independent of the raster code)."""

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest
import trimesh

from opl.gun.models import GUN_PRESETS
from opl.planning.raster import effective_half_width_mm, plan_patch
from opl.planning.strokes import RasterOptions
from opl.planning.segmentation import make_patch, segment
from opl.gun.spacing import optimise_spacing

from .helpers import box_mesh, cylinder_mesh, film_mm, panel_mesh, part_of

GUN = GUN_PRESETS["gasparetto2010"]
SPACING = optimise_spacing(GUN, 0.9, tolerance=0.05)
W, V = SPACING.w_mm, SPACING.v_mm_s


def plan_single(part, options=RasterOptions()):
    patch = segment(part, "none", 1)[0]
    labels = np.where(part.paint_mask, 0, -1)
    return plan_patch(part, patch, labels, GUN, SPACING, options)


@lru_cache(maxsize=None)
def small_panel():
    part = part_of(panel_mesh(400.0, 300.0))
    return part, plan_single(part)


def along_world(c, axis):
    """Candidates whose strokes run along a world axis."""
    d = c.strokes[0].rotations[0][:, 1]
    return abs(abs(d[axis]) - 1.0) < 1e-6


def test_candidates_span_directions_patterns_and_carry_scores():
    part, r = small_panel()
    assert {c.pattern for c in r.candidates} == {"zigzag", "one-way"}
    assert len({round(c.direction_rad, 6) for c in r.candidates}) >= 12
    assert r.scores.columns.sum(axis=0) == pytest.approx([1, 1, 1])
    assert len(r.table()) == len(r.candidates) and sum(row["chosen"] for row in r.table()) == 1
    best = r.best
    fastest = min(c.time_s for c in r.candidates)
    assert best.time_s <= 1.05 * fastest + 1e-9  # the selection rule
    assert best.pattern == "zigzag"


def test_layout_counts_extension_and_gun_frames():
    part, r = small_panel()
    c = next(c for c in r.candidates if along_world(c, 1) and c.pattern == "zigzag")  # strokes along y
    a_eff = effective_half_width_mm(GUN, W, 0.05)
    n = 1 + math.ceil((300.0 + 2 * (a_eff - W)) / W - 0.1)
    assert len(c.strokes) == n
    for s in c.strokes:
        ys = s.surface_mm[:, 1]
        assert ys.min() == pytest.approx(-200 - GUN.half_length_mm, abs=0.5)  # free edges: +b past them
        assert ys.max() == pytest.approx(200 + GUN.half_length_mm, abs=0.5)
        assert np.allclose(s.positions_mm[:, 0], 1100 - 200)  # standoff along the normal
        r_ = s.rotations
        assert np.allclose(np.einsum("nij,nik->njk", r_, r_), np.eye(3), atol=1e-9)
        assert np.allclose(np.linalg.det(r_), 1.0)
        assert np.allclose(r_[:, :, 2], [1, 0, 0], atol=1e-9)  # sprays at the panel (+x)
        travel = np.diff(s.positions_mm, axis=0)
        assert np.allclose(travel / np.linalg.norm(travel, axis=1)[:, None], r_[:-1, :, 1], atol=1e-9)
        assert np.linalg.norm(travel, axis=1).max() <= 8.0 + 1e-9
        assert s.speed_mm_s == pytest.approx(V)
    # zig-zag: every other stroke flies back; the raster's lines are w apart
    dirs = [s.rotations[0][1, 1] for s in c.strokes]
    assert all(a * b < 0 for a, b in zip(dirs[:-1], dirs[1:]))
    z = sorted(s.positions_mm[0, 2] for s in c.strokes)
    assert np.allclose(np.diff(z), W)
    assert c.figures.dc == n - 1 and c.figures.ps == 2 * (n - 1)


def test_film_on_a_panel_is_within_tolerance_to_the_edges():
    part, r = small_panel()
    film = film_mm(GUN, r.best.strokes, part.face_centers_mm, part.face_normals) / 0.9
    assert film.min() >= 0.95 - 0.005 and film.max() <= 1.05 + 0.005


def test_without_the_edge_extension_the_edges_starve():
    part = part_of(panel_mesh(400.0, 300.0))
    r = plan_single(part, RasterOptions(edge_overspray_along_mm=0.0, direction_step_rad=math.pi / 2))
    film = film_mm(GUN, r.best.strokes, part.face_centers_mm, part.face_normals) / 0.9
    assert film.min() < 0.7  # corners and edges get about half the film


def test_shared_border_blends_two_patches():
    """A 600 x 300 panel split down the middle: both patches' films add up across the border."""
    part = part_of(panel_mesh(600.0, 300.0))
    left = part.face_centers_mm[:, 1] < 0
    patches = [make_patch(part, np.flatnonzero(left), 0), make_patch(part, np.flatnonzero(~left), 1)]
    labels = np.where(left, 0, 1)
    strokes = []
    for opts in (RasterOptions(), RasterOptions(direction_step_rad=math.pi / 2)):
        for p in patches:
            strokes += list(plan_patch(part, p, labels, GUN, SPACING, opts).best.strokes)
        film = film_mm(GUN, strokes, part.face_centers_mm, part.face_normals) / 0.9
        near = np.abs(part.face_centers_mm[:, 1]) < 60
        assert 0.9 <= film[near].min() and film[near].max() <= 1.1, (film[near].min(), film[near].max())
        # strokes stop on the border (gun axis on it) rather than running on past it
        for s in strokes:
            ys = s.surface_mm[:, 1]
            assert not (ys.min() < -1 and ys.max() > 1)
        strokes = []


def test_curved_patch_gun_follows_the_surface_normal_at_standoff():
    part = part_of(cylinder_mesh())
    r = plan_single(part)
    axis_c = np.array([1400.0, 0.0, 800.0])  # the cylinder's axis (radius 300) at y = 0
    for s in r.best.strokes:
        inside = np.abs(s.surface_mm[:, 1]) < 150
        radial = s.surface_mm - axis_c
        radial[:, 1] = 0
        n_true = radial / np.linalg.norm(radial, axis=1)[:, None]  # outward (toward the gun side)
        on = inside & (np.abs(np.arcsin(np.clip((s.surface_mm[:, 2] - 800) / 300, -1, 1))) < 0.35)
        cosang = np.einsum("ij,ij->i", -s.rotations[:, :, 2], n_true)
        assert np.all(cosang[on] > math.cos(math.radians(3)))
        assert np.allclose(np.linalg.norm(s.positions_mm - s.surface_mm, axis=1), 200.0)
        z = s.rotations[:, :, 2]
        turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", z[1:], z[:-1]), -1, 1)))
        assert turn.max() < 1.0  # no jitter along a stroke


def test_noisy_mesh_does_not_make_the_gun_jitter():
    m = panel_mesh(400.0, 300.0)
    rng = np.random.default_rng(0)
    v = np.asarray(m.vertices).copy()
    v[:, 0] += rng.uniform(-1.5, 1.5, len(v))
    noisy = trimesh.Trimesh(v, m.faces, process=False)
    face_dev = np.degrees(np.arccos(np.clip(-noisy.face_normals[:, 0], -1, 1)))
    assert face_dev.max() > 10  # the faces themselves tilt by over 10 degrees
    part = part_of(noisy)
    r = plan_single(part)
    for s in r.best.strokes:
        z = s.rotations[:, :, 2]
        assert np.degrees(np.arccos(np.clip(z[:, 0], -1, 1))).max() < 1.0
        turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", z[1:], z[:-1]), -1, 1)))
        assert turn.max() < 0.2


def test_nozzle_never_inside_or_right_behind_an_obstacle():
    panel = panel_mesh(400.0, 300.0)
    post = box_mesh(extents=(60, 240, 400), center=(960.0, 0.0, 800.0), step_mm=30)  # stands in front
    both = trimesh.util.concatenate([panel, post])
    mask = np.r_[np.ones(len(panel.faces), bool), np.zeros(len(post.faces), bool)]
    part = part_of(both, mask)
    r = plan_single(part)
    for c in r.candidates:
        for s in c.strokes:
            p = s.positions_mm
            inside = (np.abs(p[:, 0] - 960) < 30) & (np.abs(p[:, 1]) < 120) & (np.abs(p[:, 2] - 800) < 200)
            assert not inside.any()
            # the spray axis does not run into the post within 0.8 x standoff
            hit, ri, _ = part.mesh.ray.intersects_location(p, s.rotations[:, :, 2], multiple_hits=False)
            assert (np.linalg.norm(hit - p[ri], axis=1) >= 0.8 * 200 - 1e-6).all()
    assert min(c.coverage for c in r.candidates) < 1.0


def test_coordinate_plane_projection():
    part = part_of(cylinder_mesh())
    r = plan_single(part, RasterOptions(projection="both"))
    kinds = {c.projection for c in r.candidates}
    assert kinds == {"best-fit", "coordinate"}
    coord = next(c for c in r.candidates if c.projection == "coordinate")
    assert np.allclose(np.abs(coord.plane.normal), [1, 0, 0])  # YOZ has the largest projected area


def test_reversed_stroke_is_the_same_pass_backwards():
    part, r = small_panel()
    s = r.best.strokes[0]
    b = s.reversed()
    assert np.array_equal(b.positions_mm, s.positions_mm[::-1])
    assert np.allclose(np.linalg.det(b.rotations), 1.0)
    assert np.allclose(b.rotations[:, :, 2], s.rotations[::-1, :, 2])
    assert np.allclose(b.rotations[:, :, 1], -s.rotations[::-1, :, 1])
    assert replace(s, line=3).line == 3
