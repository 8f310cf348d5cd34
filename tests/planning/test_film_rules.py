"""The planner's film rules: spacing tolerance apart from the coating tolerance, lattices fitted to a band,
stroke speeds fitted to the film (checked against the independent film integral of the helpers and closed
forms), blending at a shared border, concave corners, clearance of gun-off moves, smooth segmentation."""

import math
from functools import lru_cache

import numpy as np
import pytest
import trimesh

from opl.gun.models import GUN_PRESETS
from opl.planning.assemble import Clearance
from opl.planning.planner import plan
from opl.planning.corners import concave_edges, corner_stroke
from opl.planning.film_model import fit_speeds, stroke_influence
from opl.planning.patch_geometry import surface_tree
from opl.planning.raster import LatticeFit, plan_patch
from opl.planning.strokes import RasterOptions
from opl.scene import load_scene, parse_scene
from opl.planning.segmentation import make_patch, segment
from opl.gun.spacing import optimise_spacing

from .helpers import SCENES, film_mm, panel_mesh, part_of

GUN = GUN_PRESETS["gasparetto2010"]


def panel_scene(**planning):
    s = load_scene(SCENES / "panel.toml")
    return s.with_planning(segmentation="none", sequencing="greedy", **planning)


# ------------------------------------------------------------------------------------ spacing tolerance


def test_spacing_tolerance_defaults_to_half_the_coating_tolerance():
    data = {"name": "t", "part": {"mesh": "x.obj"}, "coating": {"tolerance": 0.1}}
    s = parse_scene(data, "t.toml", "/tmp")
    assert s.planning.spacing_tolerance is None and s.spacing_tolerance == pytest.approx(0.05)
    data["planning"] = {"spacing_tolerance": 0.03}
    assert parse_scene(data, "t.toml", "/tmp").spacing_tolerance == pytest.approx(0.03)
    for bad in (0.0, 1.5):
        data["planning"] = {"spacing_tolerance": bad}
        with pytest.raises(Exception, match="spacing_tolerance"):
            parse_scene(data, "t.toml", "/tmp")


def test_the_raster_keeps_the_spacing_ripple_and_leaves_the_rest_to_the_edges():
    """The panel's +-5 %: the periodic raster's ripple is +-2.5 %, so a film within +-5 % is left for
    its edges; the whole panel, edges included, stays within +-5 % (3D deposition, every 6th face)."""
    part = part_of(panel_mesh(400.0, 300.0))
    pl = plan(panel_scene(speed_fit=False), part)
    assert pl.spacing.max_rel_dev == pytest.approx(0.025, abs=1e-6)
    idx = np.arange(0, part.n_faces, 6)
    film = film_mm(GUN, pl.toolpath.strokes, part.face_centers_mm[idx], part.face_normals[idx], 4.0) / 0.9
    assert film.min() >= 0.95 and film.max() <= 1.05, (film.min(), film.max())
    # at the coating tolerance itself (the old rule) the raster's ripple already uses the whole band
    wide = optimise_spacing(GUN, 0.9, tolerance=0.05)
    assert wide.max_rel_dev == pytest.approx(0.05, abs=1e-6) and wide.w_mm > pl.spacing.w_mm


# ------------------------------------------------------------------------------------------- lattices


def one_d_film(centres, x):
    return GUN.stroke_profile(np.asarray(x)[:, None] - np.asarray(centres)[None, :], 1.0).sum(axis=1)


@pytest.mark.parametrize("band", [40.0, 300.0, 600.0])
def test_a_band_free_at_both_sides_gets_the_fewest_lines_within_the_ripple(band):
    sp = optimise_spacing(GUN, 0.9, tolerance=0.025)
    fit = LatticeFit(GUN, sp.w_mm, sp.v_mm_s, 0.025)
    centres, scale, dev = fit.fit(0.0, band)
    x = np.linspace(0.0, band, 301)
    f = one_d_film(centres, x)
    assert (f.max() - f.min()) / (f.max() + f.min()) == pytest.approx(dev, abs=1e-3)
    assert dev <= 0.025 + 1e-9
    assert np.allclose(np.mean(centres), band / 2)  # centred
    if len(centres) > 1:  # one line fewer cannot do it at any spacing
        fewer = [one_d_film(band / 2 + (np.arange(len(centres) - 1) - (len(centres) - 2) / 2) * w, x)
                 for w in np.arange(40.0, 2 * GUN.half_width_mm, 1.0)]
        assert min((g.max() - g.min()) / (g.max() + g.min()) for g in fewer) > 0.025
    else:
        assert band <= 2 * 0.25 * GUN.half_width_mm  # a strip narrower than the footprint: one stroke
    # the speed scale keeps the band's film level at the periodic raster's
    assert 0.5 * (f.max() + f.min()) / scale == pytest.approx(sp.v_mm_s * 0.9, rel=1e-3)


def test_a_narrow_strip_is_one_stroke_at_the_speed_that_centres_its_film():
    """A 40 mm wide strip (a chair leg): one stroke down its middle, the film across the strip within
    +-3 % of the target (the footprint's own curvature over +-20 mm: the band from the strip's middle to
    its edges is centred on the target)."""
    part = part_of(panel_mesh(40.0, 400.0))
    pl = plan(panel_scene(speed_fit=False), part)
    strokes = pl.toolpath.strokes
    assert len(strokes) == 1
    film = film_mm(GUN, strokes, part.face_centers_mm, part.face_normals, 3.0) / 0.9
    mid = np.abs(part.face_centers_mm[:, 2] - 800.0) < 120  # away from the stroke's ends
    assert film[mid].min() >= 0.97 and film[mid].max() <= 1.03
    assert abs(np.mean(film[mid]) - 1.0) < 0.015
    assert np.allclose(strokes[0].positions_mm[:, 1], 0.0, atol=1e-6)  # down the strip's middle


# ---------------------------------------------------------------------------------------- speed fit


def test_fit_speeds_closed_form_and_bounds():
    area = np.ones(50)
    infl = np.full((50, 1), 45.0)  # 45 mm of film at 1 mm/s everywhere: 0.9 mm at 50 mm/s
    v = fit_speeds(infl, area, 0.9, np.array([40.0]), 0.05)
    assert v[0] == pytest.approx(50.0, rel=0.025)
    v = fit_speeds(infl, area, 0.9, np.array([120.0]), 0.3)  # at most 2x slower than the raster's speed
    assert v[0] == pytest.approx(60.0)
    v = fit_speeds(infl, area, 0.9, np.array([200.0]), 0.05)  # nothing within the band beats the raster's
    assert v[0] == pytest.approx(200.0)


def test_fit_speeds_drops_a_stroke_that_only_overpaints():
    """Stroke 0 paints every point to target by itself; stroke 1 only adds to half of them, more than the
    band allows even at its fastest: it is dropped."""
    area = np.ones(40)
    a = np.full(40, 90.0)
    b = np.r_[np.full(20, 300.0), np.zeros(20)]
    infl = np.column_stack([a, b])
    v = fit_speeds(infl, area, 0.9, np.array([100.0, 100.0]), 0.05, drop=True)
    assert v[0] == pytest.approx(100.0, rel=0.03) and math.isinf(v[1])


def test_stroke_influence_is_the_film_integral():
    part = part_of(panel_mesh(400.0, 300.0))
    pl = plan(panel_scene(speed_fit=False), part)
    strokes = [s for r in pl.rasters for s in r.best.strokes]
    idx = np.arange(0, part.n_faces, 9)
    infl = stroke_influence(GUN, strokes, part.face_centers_mm[idx], part.face_normals[idx], part.mesh, step_mm=3.0)
    film = infl @ np.array([1.0 / s.speed_mm_s for s in strokes])
    ref = film_mm(GUN, strokes, part.face_centers_mm[idx], part.face_normals[idx], 3.0)
    assert np.allclose(film, ref, atol=2e-3 * ref.max())


def test_the_speed_fit_does_not_spoil_a_good_raster_and_reports_itself():
    part = part_of(panel_mesh(400.0, 300.0))
    pl = plan(panel_scene(), part)
    fit = pl.speed_fit
    assert fit is not None and fit.after["within_tolerance_area_fraction"] >= fit.before["within_tolerance_area_fraction"]
    assert pl.summary()["speed_fit"]["strokes"] == pl.n_strokes


# --------------------------------------------------------------------------------------- shared border


@lru_cache(maxsize=None)
def split_panel():
    """A 600 x 300 panel in two coplanar patches split down the middle (y = 0): a shared border."""
    part = part_of(panel_mesh(600.0, 300.0))
    left = part.face_centers_mm[:, 1] < 0
    return part, left


def test_two_coplanar_patches_blend_into_an_even_film_at_their_border():
    """Both patches' rasters along y (across the border): each stroke stops with the gun's axis on the
    border, so the two half-ramps add up; the film over the whole panel, the border strip included, stays
    within +-5 % (3D deposition law)."""
    part, left = split_panel()
    patches = [make_patch(part, np.flatnonzero(left), 0), make_patch(part, np.flatnonzero(~left), 1)]
    labels = np.where(left, 0, 1)
    sp = optimise_spacing(GUN, 0.9, tolerance=0.025)
    opts = RasterOptions(direction_step_rad=math.pi / 2, preferred_axis=(0.0, 1.0, 0.0), film_select=False)
    strokes = []
    for p in patches:
        r = plan_patch(part, p, labels, GUN, sp, opts)
        assert all(abs(s.rotations[0][1, 1]) > 0.99 for s in r.best.strokes)  # along y, across the border
        strokes += list(r.best.strokes)
    c = part.face_centers_mm
    border = np.flatnonzero(np.abs(c[:, 1]) < 60)
    film = film_mm(GUN, strokes, c[border], part.face_normals[border], 0.5) / 0.9  # fine steps at stroke ends
    assert 0.95 <= film.min() and film.max() <= 1.05, (film.min(), film.max())
    rest = np.flatnonzero(np.abs(c[:, 1]) >= 60)[::5]  # (a coarse step overcounts where two strokes end)
    film = film_mm(GUN, strokes, c[rest], part.face_normals[rest], 4.0) / 0.9
    assert 0.95 <= film.min() and film.max() <= 1.05, (film.min(), film.max())


# --------------------------------------------------------------------------------------------- corners


@lru_cache(maxsize=None)
def floor_and_wall():
    """A 400 x 400 floor (normal +z, painted) at z = 600 meeting a wall (normal -x) at x = 1300."""
    n = 40
    y, x = np.meshgrid(np.linspace(-200, 200, n + 1), np.linspace(900, 1300, n + 1), indexing="ij")
    fv = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 600.0)])
    wy, wz = np.meshgrid(np.linspace(-200, 200, n + 1), np.linspace(600, 1000, n + 1), indexing="ij")
    wv = np.column_stack([np.full(wy.size, 1300.0), wy.ravel(), wz.ravel()])
    from .helpers import grid_faces

    f = grid_faces(n, n)
    floor = trimesh.Trimesh(fv, f, process=False)
    if floor.face_normals[0, 2] < 0:
        floor = trimesh.Trimesh(fv, f[:, ::-1], process=False)
    wall = trimesh.Trimesh(wv, f, process=False)
    if wall.face_normals[0, 0] > 0:
        wall = trimesh.Trimesh(wv, f[:, ::-1], process=False)
    mesh = trimesh.util.concatenate([floor, wall])
    mask = np.r_[np.ones(len(floor.faces), bool), np.zeros(len(wall.faces), bool)]
    return part_of(mesh, mask)


def test_a_concave_corner_is_found_and_sprayed_along_its_bisector():
    part = floor_and_wall()
    patch = segment(part, "none", 1)[0]
    mid, n, wall = concave_edges(part, patch)
    assert len(mid) >= 35 and np.allclose(mid[:, 0], 1300.0)  # the floor's edge at the wall, not its others
    assert np.allclose(wall, [-1.0, 0.0, 0.0], atol=1e-6)
    tree = surface_tree(part)[0]
    s = corner_stroke(part, patch, GUN, 100.0, 8.0, 9, tree)
    assert s is not None and s.kind == "corner"
    assert np.allclose(s.rotations[:, :, 2], [0.5 ** 0.5, 0.0, -(0.5 ** 0.5)], atol=1e-6)  # the bisector
    assert np.allclose(np.linalg.norm(s.positions_mm - s.surface_mm, axis=1), GUN.standoff_mm)
    assert s.surface_mm[:, 1].min() < -200 and s.surface_mm[:, 1].max() > 200  # on past the corner's ends


# ---------------------------------------------------------------------------------------- gun-off moves


def test_gun_off_moves_detour_round_the_part():
    part = part_of(trimesh.creation.box(extents=(200, 200, 200)).apply_translation([1000, 0, 800]))
    tree, pts, normals = surface_tree(part)
    c = Clearance(tree, pts, normals, 100.0, min_z_mm=300.0)
    a, b = np.array([700.0, 0.0, 800.0]), np.array([1300.0, 0.0, 800.0])  # straight through the box
    path = c.path([a, b])
    assert np.allclose(path[0], a) and np.allclose(path[-1], b) and len(path) > 2
    for p, q in zip(path[:-1], path[1:]):
        t = np.linspace(0.0, 1.0, 60)[:, None]
        d, _ = tree.query(p + t * (q - p))
        assert d.min() >= 0.7 * 100.0  # the sampled legs keep most of the clearance
    low = c.path([np.array([700.0, 300.0, 320.0]), np.array([1300.0, 300.0, 320.0])])
    assert all(p[2] >= 300.0 - 1e-9 for p in low)


# --------------------------------------------------------------------------------------- segmentation


def test_smooth_segmentation_cuts_at_creases_only():
    seat = load_scene(SCENES / "seat.toml")
    from opl.geometry.part import load_part

    assert len(segment(load_part(seat), "smooth", 1)) == 1  # the rolled cushion top is one sheet
    chair = load_scene(SCENES / "chair.toml")
    part = load_part(chair)
    patches = segment(part, "smooth", 1)
    sharp = chair.planning.sharp_edge_rad
    labels = np.full(part.n_faces, -1)
    for p in patches:
        labels[p.faces] = p.index
    adj = np.asarray(part.mesh.face_adjacency)
    a, b = adj[:, 0], adj[:, 1]
    both = (labels[a] >= 0) & (labels[b] >= 0)
    cos = np.einsum("ij,ij->i", part.face_normals[a], part.face_normals[b])
    across = both & (labels[a] != labels[b])
    assert (cos[across] < math.cos(sharp)).all()  # patches meet only at creases
    assert len(patches) == 6  # cushion top, cushion front, backrest front and top, two front legs


# ------------------------------------------------------------------------------- tilts, limits, choices


def test_a_tilt_keeps_the_aim_the_standoff_and_a_right_handed_frame():
    from opl.planning.strokes import tilted

    part = part_of(panel_mesh(400.0, 300.0))
    pl = plan(panel_scene(speed_fit=False), part)
    s = pl.rasters[0].best.strokes[0]
    t = tilted(s, math.radians(30.0), GUN.standoff_mm)
    assert np.allclose(t.surface_mm, s.surface_mm)
    assert np.allclose(np.linalg.norm(t.surface_mm - t.positions_mm, axis=1), GUN.standoff_mm)
    assert np.allclose((t.surface_mm - t.positions_mm) / GUN.standoff_mm, t.rotations[:, :, 2])  # sprays at the aim
    assert np.allclose(np.einsum("nij,nik->njk", t.rotations, t.rotations), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(t.rotations), 1.0)
    assert np.allclose(t.rotations[:, :, 1], s.rotations[:, :, 1])  # about the travel axis
    cos = np.einsum("ij,ij->i", t.rotations[:, :, 2], s.rotations[:, :, 2])
    assert np.allclose(cos, math.cos(math.radians(30.0)))


def test_min_nozzle_z_cuts_strokes_below_it():
    part = part_of(panel_mesh(400.0, 300.0, z0_mm=300.0))  # a panel from z = 150 to 450
    free = plan(panel_scene(speed_fit=False, corner_strokes=False), part)
    assert min(s.positions_mm[:, 2].min() for s in free.toolpath.strokes) < 200.0
    cut = plan(panel_scene(speed_fit=False, corner_strokes=False, min_nozzle_z_mm=200.0), part)
    assert min(s.positions_mm[:, 2].min() for s in cut.toolpath.strokes) >= 200.0 - 1e-9
    for seg in cut.toolpath.segments:
        if seg.kind in ("transition", "approach", "retreat"):
            assert seg.positions_mm[1:-1, 2].min(initial=np.inf) >= 200.0 - 1e-9


def test_select_prefers_the_preferred_plans_within_the_time_slack_only():
    from opl.planning.score import select

    g = np.array([0.9, 0.1, 0.5])
    t = np.array([10.0, 10.4, 20.0])
    assert select(g, t) == 0
    assert select(g, t, preferred=np.array([False, True, True])) == 1  # within 5 % of the fastest
    assert select(g, t, preferred=np.array([False, False, True])) == 0  # too slow to be preferred
    assert select(g, t, quality=lambda idx: np.where(idx == 1, 0.99, 0.90)) == 1  # better film first


def test_the_tilt_search_tries_the_chosen_number_of_lines_on_each_side():
    """Patch 0: five raster lines and a corner stroke; patch 1: one stroke. Per side 0 lines: the corner
    and the single stroke only; 1: the outermost lines too; 2: the next ones in; 3: every line once."""
    from types import SimpleNamespace

    from opl.planning.speed_fit import tilt_search_strokes

    strokes = [SimpleNamespace(patch=0, line=k, kind="raster") for k in range(5)]
    strokes += [SimpleNamespace(patch=0, line=5, kind="corner"), SimpleNamespace(patch=1, line=0, kind="raster")]
    rasters = [SimpleNamespace(patch=SimpleNamespace(index=0), best=SimpleNamespace(strokes=strokes[:6])),
               SimpleNamespace(patch=SimpleNamespace(index=1), best=SimpleNamespace(strokes=strokes[6:]))]
    assert tilt_search_strokes(strokes, rasters, 0) == [5, 6]
    assert tilt_search_strokes(strokes, rasters, 1) == [0, 4, 5, 6]
    assert tilt_search_strokes(strokes, rasters, 2) == [0, 1, 3, 4, 5, 6]
    assert tilt_search_strokes(strokes, rasters, 3) == list(range(7))


def test_the_planners_film_samples_follow_the_surface_not_the_triangles():
    """`surface_points`: a square of two triangles and the same square in 800 triangles give samples of
    the same total area, spread over the square (not two centroids), so the film predicted on them agrees."""
    import trimesh

    from opl.geometry.part import part_from_mesh
    from opl.gun.models import gun_preset
    from opl.planning.film_model import surface_points

    gun = gun_preset("gasparetto2010")
    coarse = trimesh.Trimesh([[0, 0, 0], [400, 0, 0], [400, 400, 0], [0, 400, 0]], [[0, 1, 2], [0, 2, 3]])
    fine = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(coarse.vertices, coarse.faces, 20.0))
    for mesh in (coarse, fine):
        part = part_from_mesh(mesh)
        pts, nrm, area = surface_points(part, part.painted_faces, gun, 100_000)
        assert area.sum() == pytest.approx(160_000.0)
        assert len(pts) > 100  # sampled, not the two faces' centroids
        np.testing.assert_allclose(nrm, np.tile([0.0, 0.0, 1.0], (len(nrm), 1)), atol=1e-12)
        # evenly spread: the area-weighted centroid is the square's centre, its spread a uniform square's
        c = area @ pts / area.sum()
        np.testing.assert_allclose(c, [200.0, 200.0, 0.0], atol=1e-6)
        spread = np.sqrt(area @ ((pts[:, 0] - 200.0) ** 2) / area.sum())
        assert spread == pytest.approx(400.0 / math.sqrt(12.0), rel=0.02)
