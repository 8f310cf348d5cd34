"""The film engine against independent truth: flux conservation, the closed-form stroke profile, a
brute-force per-pose loop, an analytic segment-box occlusion test, and step halving."""

import math
import tracemalloc

import numpy as np
import pytest
import trimesh

import opl.coating.engine as coating
from opl.coating.engine import simulate_coating
from opl.coating.film import CoatingMap, film_statistics
from opl.coating.occluders import unoccludable_faces
from opl.coating.quadrature import spray_quadrature
from opl.coating.record import SprayRecord
from opl.gun.deposition import deposition_rate, gun_frame
from opl.errors import ConfigError, GeometryError
from opl.gun.models import GUN_PRESETS
from opl.geometry.samples import max_edge_for_gun, sample_surface

from .helpers import line_record, plane_mesh, raster_record

BETA = GUN_PRESETS["gasparetto2010"]
PARABOLIC = GUN_PRESETS["paper_corner"]
GUNS = [BETA, PARABOLIC]
DOWN = gun_frame(np.array([0.0, 0.0, -1.0]))  # long axis world x, short axis (motion) world -y


def brute_force(gun, samples, record, visible=None):
    """Straightforward loop: every quadrature pose, deposition_rate on every sample, no culling."""
    quad = spray_quadrature(gun, record)
    film = np.zeros(samples.count)
    for j in range(quad.count):
        rate = deposition_rate(gun, quad.apex_mm[j], quad.frames[j], samples.points_mm, samples.normals)
        if visible is not None:
            rate = rate * visible(quad.apex_mm[j], samples.points_mm)
        film += rate * quad.weights_s[j]
    return film


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_plane_catching_the_whole_cone_receives_the_sprayed_volume(gun, tilt_deg):
    tilt = math.radians(tilt_deg)
    axis = np.array([0.0, math.sin(tilt), -math.cos(tilt)])
    frame = gun_frame(axis)
    samples = sample_surface(plane_mesh(-700, 700, -700, 700), max_edge_for_gun(gun))
    record = line_record([0, -100, 200], [0, 100, 200], 100.0, frame)
    coating = simulate_coating(gun, samples, record)
    assert coating.sprayed_mm3 == pytest.approx(gun.flux_mm3_s() * 2.0, rel=1e-12)
    assert coating.deposited_mm3 == pytest.approx(coating.sprayed_mm3, rel=0.01)
    assert coating.transfer_efficiency == pytest.approx(1.0, abs=0.01)
    assert coating.overspray_mm3 == pytest.approx(coating.sprayed_mm3 - coating.deposited_mm3)


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
def test_straight_stroke_gives_the_closed_form_stroke_profile(gun):
    speed = 100.0
    samples = sample_surface(plane_mesh(-200, 200, -100, 100), max_edge_for_gun(gun))
    record = line_record([0, -400, 200], [0, 400, 200], speed, DOWN)
    film = simulate_coating(gun, samples, record).thickness_mm
    x = samples.points_mm[:, 0]
    truth = gun.stroke_profile(x, speed)
    peak = truth.max()
    assert np.abs(film - truth).max() <= 0.01 * peak
    big = truth > 0.1 * peak
    assert np.abs(film[big] / truth[big] - 1).max() <= 0.01


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
@pytest.mark.parametrize("dense", [False, True], ids=["50Hz", "250Hz-tilted"])
def test_halving_the_step_changes_no_sample_by_more_than_one_percent(gun, dense):
    spacing = 110.0 if gun is BETA else 60.0
    samples = sample_surface(plane_mesh(0, 500, 0, 400), max_edge_for_gun(gun))
    if dense:  # gun on through the turns, tilted, a dense record (sub-steps merged)
        record = raster_record(400, 500, spacing, 120.0, rate_hz=250, turn_gun_on=True, tilt_rad=0.3, overrun_mm=0)
    else:
        record = raster_record(400, 500, spacing, 120.0, rate_hz=50)
    base = simulate_coating(gun, samples, record, occlusion=None)
    fraction = 0.1 if gun is BETA else 0.05
    assert spray_quadrature(gun, record).step_mm == pytest.approx(fraction * gun.half_length_mm)
    half = simulate_coating(gun, samples, record, occlusion=None, step_fraction=fraction / 2)
    a, b = base.thickness_mm, half.thickness_mm
    peak = b.max()
    assert np.abs(a - b).max() <= 0.01 * peak
    big = b > 0.1 * peak
    assert np.abs(a[big] / b[big] - 1).max() <= 0.01


def test_film_is_zero_outside_the_cone_behind_the_gun_and_facing_away():
    gun = BETA
    tilt = math.radians(20.0)
    frame = gun_frame(np.array([math.sin(tilt), 0.0, -math.cos(tilt)]), roll_rad=0.4)
    apex = np.array([10.0, -20.0, 200.0])
    record = SprayRecord(np.array([0.0, 1.0]), np.array([apex, apex]), np.array([frame, frame]), np.array([True, False]))
    front = plane_mesh(-500, 500, -500, 500)
    behind = plane_mesh(-500, 500, -500, 500, z=400.0, up=False)  # faces the gun's back
    away = plane_mesh(-500, 500, -500, 500, z=-50.0, up=False)  # inside the cone, but facing away
    mesh = trimesh.util.concatenate([front, behind, away])
    samples = sample_surface(mesh, 15.0)
    film = simulate_coating(gun, samples, record, occlusion=None).thickness_mm
    local = (samples.points_mm - apex) @ frame
    scale = gun.standoff_mm / local[:, 2]
    ellipse = (local[:, 0] * scale / gun.a_mm) ** 2 + (local[:, 1] * scale / gun.b_mm) ** 2
    on_front = samples.source_face < 2
    assert (film[on_front & (ellipse >= 1.0)] == 0).all()
    assert (film[on_front & (ellipse < 0.98)] > 0).all()
    assert (film[~on_front] == 0).all()
    assert (on_front & (ellipse < 0.98)).sum() > 100


def _box_blocks(lo, hi):
    """Analytic segment-box test (slab method): visible(apex, points) -> (n,) 0/1."""

    def visible(apex, points):
        d = points - apex
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (lo - apex) / d
            t1 = (hi - apex) / d
        near = np.nanmax(np.where(d != 0, np.minimum(t0, t1), -np.inf), axis=1)
        far = np.nanmin(np.where(d != 0, np.maximum(t0, t1), np.inf), axis=1)
        inside_slabs = np.all((d != 0) | ((apex >= lo) & (apex <= hi)), axis=1)
        blocked = inside_slabs & (near <= far) & (far > 0) & (near < 1)
        return (~blocked).astype(float)

    return visible


@pytest.fixture(scope="module")
def plate_scene():
    plane = plane_mesh(-301.3, 298.7, -299.1, 300.9)
    lo, hi = np.array([-40.3, -41.7, 99.0]), np.array([40.9, 39.1, 101.0])
    plate = trimesh.creation.box(bounds=[lo, hi])
    mesh = trimesh.util.concatenate([plane, plate])
    samples = sample_surface(mesh, max_edge_for_gun(BETA))
    record = line_record([0.7, 60.0, 200.0], [0.7, -60.0, 200.0], 100.0, DOWN)
    truth = brute_force(BETA, samples, record, _box_blocks(lo, hi))
    return samples, record, truth


@pytest.mark.parametrize("backend", ["embree", "trimesh", "pybullet"])
def test_occluder_plate_casts_a_shadow(plate_scene, backend):
    samples, record, truth = plate_scene
    coating = simulate_coating(BETA, samples, record, occlusion=backend)
    film = coating.thickness_mm
    on_plane = samples.source_face < 2
    p = samples.points_mm
    # in the shadow from every apex on the stroke: |x| < 80, -23.8 < y < 18.6 (by similar triangles)
    core = on_plane & (np.abs(p[:, 0]) < 75) & (p[:, 1] > -20) & (p[:, 1] < 15)
    assert core.sum() > 50 and (film[core] == 0).all()
    assert (film[on_plane & ~core] > 0).sum() > 1000  # the rest of the cone is painted
    # exact on the plane; the plate's thin sides see the gun at grazing angles, where a ray passing
    # microns from an edge is a toss-up for float32 ray casters
    assert np.abs(film - truth)[on_plane].max() <= 1e-9 * truth.max()
    assert np.dot(film, samples.areas_mm2) == pytest.approx(np.dot(truth, samples.areas_mm2), rel=1e-3)
    assert coating.rays_cast > 0


def test_coarse_occlusion_equals_casting_at_every_pose(plate_scene, monkeypatch):
    samples, record, _ = plate_scene
    coarse = simulate_coating(BETA, samples, record)
    exact = simulate_coating(BETA, samples, record, occlusion_step_mm=0.0)
    # the same terms; the pairs the certificates leave to rays are added at the end of a chunk, and which
    # pairs those are depends on the key poses, so the sums may differ in the last bits
    np.testing.assert_allclose(coarse.thickness_mm, exact.thickness_mm, rtol=1e-13, atol=1e-15)
    assert (coarse.thickness_mm == 0).sum() == (exact.thickness_mm == 0).sum()
    # the key poses' saving, with rays only (no certificates)
    monkeypatch.setattr(coating, "build_occluders", lambda vertices, faces: None)
    coarse_rays = simulate_coating(BETA, samples, record)
    exact_rays = simulate_coating(BETA, samples, record, occlusion_step_mm=0.0)
    np.testing.assert_allclose(coarse_rays.thickness_mm, exact.thickness_mm, rtol=1e-13, atol=1e-15)
    assert coarse_rays.rays_cast < 0.75 * exact_rays.rays_cast
    assert coarse.rays_cast < coarse_rays.rays_cast  # certificates decide part of it


def _tumbling_record(radius=360.0, k=120):
    """The gun circling a part centred at the origin, aimed near the centre, rolling and wobbling."""
    t = np.linspace(0.0, 12.0, k)
    ang = 2 * np.pi * t / 12.0
    apex = np.stack([radius * np.cos(ang), radius * np.sin(ang), 120 * np.sin(3 * ang)], axis=1)
    aim = np.stack([30 * np.sin(5 * ang), 20 * np.cos(4 * ang), np.zeros(k)], axis=1)
    frames = np.array([gun_frame(a - p, roll_rad=0.7 * math.sin(2 * g)) for a, p, g in zip(aim, apex, ang)])
    on = (np.arange(k) % 40) < 30  # three sprayed runs
    return SprayRecord(t, apex, frames, on)


@pytest.mark.parametrize("gun", GUNS, ids=lambda g: g.name)
def test_culling_loses_nothing_against_brute_force_on_a_closed_part(gun):
    mesh = trimesh.util.concatenate(
        [trimesh.creation.icosphere(subdivisions=3, radius=120.0), trimesh.creation.box([60, 400, 60])]
    )
    samples = sample_surface(mesh, 15.0)
    record = _tumbling_record()
    film = simulate_coating(gun, samples, record, occlusion=None, max_floats=200_000).thickness_mm
    truth = brute_force(gun, samples, record)
    assert truth.max() > 0 and (truth > 0).sum() > 0.3 * samples.count
    assert np.abs(film - truth).max() <= 1e-12 * truth.max()


def test_convex_part_casts_no_rays_and_matches_no_occlusion():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=120.0)
    samples = sample_surface(mesh, 15.0)
    assert unoccludable_faces(mesh.vertices, mesh.faces, mesh.vertices).all()
    record = _tumbling_record()
    with_rays = simulate_coating(BETA, samples, record)
    without = simulate_coating(BETA, samples, record, occlusion=None)
    assert with_rays.rays_cast == 0
    np.testing.assert_array_equal(with_rays.thickness_mm, without.thickness_mm)


def test_concave_part_is_occluded_against_analytic_truth():
    # an L-shaped corner: floor and wall; the wall shadows the floor behind it
    floor = plane_mesh(-300, 300, -300, 300)
    wall_v = np.array([[-300, 0, 0], [300, 0, 0], [300, 0, 60], [-300, 0, 60.0]])
    wall = trimesh.Trimesh(wall_v, [[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]], process=False)
    mesh = trimesh.util.concatenate([floor, wall])
    samples = sample_surface(mesh, 12.0)
    unocc = unoccludable_faces(mesh.vertices, mesh.faces, mesh.vertices)
    assert not unocc[:2].any()  # floor triangles: the wall rises in front of their plane
    frame = gun_frame(np.array([0.0, -0.6, -1.0]))
    record = line_record([-150, 100, 250], [150, 100, 250], 100.0, frame)

    def visible(apex, points):  # the wall is the plane y = 0, 0 <= z <= 60 (|x| <= 300)
        d = points - apex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -apex[1] / d[:, 1]
        z = apex[2] + t * d[:, 2]
        x = apex[0] + t * d[:, 0]
        crosses = (t > 0) & (t < 1 - 1e-9) & (z >= 0) & (z <= 60) & (np.abs(x) <= 300)
        return (~crosses).astype(float)

    truth = brute_force(BETA, samples, record, visible)
    film = simulate_coating(BETA, samples, record).thickness_mm
    behind = (samples.points_mm[:, 1] < -1) & (samples.points_mm[:, 2] < 1e-9)
    assert (truth[behind] > 0).sum() > 100  # the floor far behind the wall is in reach
    assert (truth[behind] == 0).sum() > 100  # near the wall it is in the shadow (y > -31.6 mm)
    assert np.abs(film - truth).max() <= 1e-9 * truth.max()


def test_deterministic_and_chunking_invariant_with_bounded_memory():
    samples = sample_surface(plane_mesh(0, 1000, 0, 700), 5.0)
    assert samples.count > 100_000
    record = raster_record(700, 1000, 240.0, 140.0, rate_hz=25, overrun_mm=0)
    calls = []
    tracemalloc.start()
    small = simulate_coating(BETA, samples, record, max_floats=500_000, progress=calls.append)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # arrays held per sample (samples are given; the tree and film take about 30 floats a sample)
    assert peak <= 8 * (40 * samples.count + 4 * 500_000)
    assert calls == sorted(calls) and calls[-1] == 1.0 and len(calls) >= 1
    big = simulate_coating(BETA, samples, record)
    again = simulate_coating(BETA, samples, record)
    np.testing.assert_array_equal(big.thickness_mm, again.thickness_mm)
    np.testing.assert_allclose(small.thickness_mm, big.thickness_mm, rtol=1e-12, atol=1e-15)
    assert big.deposited_mm3 == pytest.approx(small.deposited_mm3, rel=1e-12)


def test_quadrature_weights_and_merging():
    gun = BETA
    sparse = line_record([0, 0, 200], [0, 600, 200], 100.0, DOWN, rate_hz=2)
    dense = line_record([0, 0, 200], [0, 600, 200], 100.0, DOWN, rate_hz=500)
    qs, qd = spray_quadrature(gun, sparse), spray_quadrature(gun, dense)
    for q, rec in ((qs, sparse), (qd, dense)):
        assert q.weights_s.sum() == pytest.approx(rec.gun_on_time_s, rel=1e-12)
        steps = np.linalg.norm(np.diff(q.apex_mm, axis=0), axis=1)
        assert steps.max() <= q.step_mm * (1 + 1e-9)
    expected = 600.0 / qs.step_mm
    assert expected <= qs.count <= expected + 7
    assert expected <= qd.count <= 1.2 * expected + 2
    # a pure rotation about the nozzle is sub-stepped too, with slerped frames
    frames = np.array([gun_frame([0, 0, -1.0]), gun_frame([math.sin(0.5), 0, -math.cos(0.5)])])
    spin = SprayRecord(np.array([0.0, 1.0]), np.zeros((2, 3)), frames, np.array([True, True]))
    q = spray_quadrature(gun, spin)
    assert q.count == math.ceil(0.5 * math.hypot(200.0, gun.a_mm) / q.step_mm)
    angles = np.arctan2(q.frames[:, 0, 2], -q.frames[:, 2, 2])
    np.testing.assert_allclose(angles, 0.5 * (np.arange(q.count) + 0.5) / q.count, atol=1e-12)
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", q.frames, q.frames), np.broadcast_to(np.eye(3), q.frames.shape), atol=1e-12)


def test_nothing_sprayed_gives_zero_film_and_nan_efficiency():
    samples = sample_surface(plane_mesh(0, 100, 0, 100), 20.0)
    record = line_record([0, 0, 200], [0, 100, 200], 100.0, DOWN, gun_on=False)
    calls = []
    coating = simulate_coating(BETA, samples, record, progress=calls.append)
    assert (coating.thickness_mm == 0).all() and coating.sprayed_mm3 == 0.0
    assert math.isnan(coating.transfer_efficiency)
    assert calls == [1.0]


def test_record_validation():
    t = np.array([0.0, 1.0])
    p = np.zeros((2, 3))
    r = np.array([np.eye(3), np.eye(3)])
    with pytest.raises(GeometryError, match="decrease"):
        SprayRecord(t[::-1], p, r, np.array([True, True]))
    with pytest.raises(GeometryError, match="rotation"):
        SprayRecord(t, p, np.array([np.eye(3), np.diag([1.0, 1.0, -1.0])]), np.array([True, True]))
    with pytest.raises(GeometryError, match="shapes"):
        SprayRecord(t, p[:1], r, np.array([True, True]))
    with pytest.raises(GeometryError, match="finite"):
        SprayRecord(t, np.array([[0, 0, 0], [np.nan, 0, 0]]), r, np.array([True, True]))
    samples = sample_surface(plane_mesh(0, 100, 0, 100), 20.0)
    record = SprayRecord(t, p, r, np.array([1, 0]))
    assert record.gun_on.dtype == bool and record.gun_on_time_s == 1.0
    with pytest.raises(ConfigError):
        simulate_coating(BETA, samples, record, occlusion="raytracer")
    with pytest.raises(ConfigError):
        simulate_coating(BETA, samples, record, step_fraction=0.0)


def test_film_statistics_are_area_weighted():
    film = np.array([1.0, 1.0, 3.0, 10.0])
    area = np.array([1.0, 1.0, 2.0, 0.0])
    s = film_statistics(film, area, target_mm=1.5, tolerance_mm=0.6)
    assert s.mean_mm == pytest.approx(2.0)
    assert s.std_mm == pytest.approx(1.0)
    assert (s.min_mm, s.max_mm, s.area_mm2) == (1.0, 10.0, 4.0)
    assert s.within_fraction == pytest.approx(0.5)
    assert s.above_fraction == pytest.approx(0.5) and s.below_fraction == 0.0
    s = film_statistics(film, area, np.array([False, False, True, True]))
    assert s.mean_mm == pytest.approx(3.0) and math.isnan(s.within_fraction)
    with pytest.raises(GeometryError):
        film_statistics(film, area, np.zeros(4, dtype=bool))


def test_coating_map_statistics_over_a_face_mask():
    samples = sample_surface(plane_mesh(-300, 300, -300, 300), max_edge_for_gun(BETA))
    record = line_record([0, -300, 200], [0, 300, 200], 100.0, DOWN)
    coating = simulate_coating(BETA, samples, record)
    assert isinstance(coating, CoatingMap)
    whole = coating.statistics()
    one = coating.statistics(np.array([True, False]))
    assert whole.area_mm2 == pytest.approx(360_000.0)
    assert one.area_mm2 == pytest.approx(180_000.0)
    peak = BETA.stroke_profile(0.0, 100.0)
    assert whole.max_mm == pytest.approx(peak, rel=0.01)
    s = coating.statistics(target_mm=peak, tolerance_mm=0.1 * peak)
    assert 0 < s.within_fraction < 0.2
    colours = samples.source_vertex_values(coating.thickness_mm)
    assert colours.shape == (4,) and np.isfinite(colours).all()


def test_a_separate_occluder_mesh_blocks_paint_on_the_part():
    samples = sample_surface(plane_mesh(-30, 30, -30, 30), 10.0)
    record = SprayRecord(np.array([0.0, 1.0]), np.array([[0, 0, 200.0]] * 2), np.array([DOWN, DOWN]), np.array([True, False]))
    open_air = simulate_coating(BETA, samples, record)
    assert open_air.rays_cast == 0 and (open_air.thickness_mm > 0).all()
    fixture = trimesh.creation.box(bounds=[[-200, -200, 99], [200, 200, 101]])  # a shield over the part
    shielded = simulate_coating(BETA, samples, record, occluder_mesh=fixture)
    assert (shielded.thickness_mm == 0).all()  # certified hidden (opl.geometry.visibility): the shield's top crosses every segment
    assert shielded.transfer_efficiency == 0.0


def test_visibility_cache_gives_the_film_of_per_batch_key_casts(plate_scene, monkeypatch):
    # one chunk of groups (default) against chunks of a few groups (max_floats too small for more: the
    # tables start afresh each chunk, keeping the key poses' rays they share) and a ray at every pose
    samples, record, _ = plate_scene
    cached = simulate_coating(BETA, samples, record)
    uncached = simulate_coating(BETA, samples, record, max_floats=4 * (samples.count + 1))
    every = simulate_coating(BETA, samples, record, occlusion_step_mm=0.0)
    np.testing.assert_allclose(cached.thickness_mm, uncached.thickness_mm, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cached.thickness_mm, every.thickness_mm, rtol=1e-12, atol=1e-15)
    assert 0 < cached.rays_cast <= uncached.rays_cast
    again = simulate_coating(BETA, samples, record)
    np.testing.assert_array_equal(cached.thickness_mm, again.thickness_mm)
    assert again.rays_cast == cached.rays_cast
    monkeypatch.setattr(coating, "build_occluders", lambda vertices, faces: None)  # rays only
    rays = simulate_coating(BETA, samples, record)
    rays_every = simulate_coating(BETA, samples, record, occlusion_step_mm=0.0)
    assert cached.rays_cast < rays.rays_cast < rays_every.rays_cast
