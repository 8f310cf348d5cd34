"""The 3D corner: the closed-form long-stroke film against direct integration of the 3D law, flux
conservation on the two faces, symmetry, the strategies' findings, and the planner-facing stroke set."""

import math

import numpy as np
import pytest

from opl.studies.corner3d import (
    EDGE,
    CornerStroke,
    ExternalCorner,
    _swap_faces,
    check_dihedral_deg,
    landed_fraction,
    make_study,
    stroke_film_sampled,
    stroke_films,
)
from opl.studies.corner_strategies import run_strategies
from opl.studies.edge_strokes import edge_strokes
from opl.gun.deposition import deposition_rate
from opl.errors import ConfigError, GeometryError
from opl.gun.models import GUN_PRESETS

BETA = GUN_PRESETS["gasparetto2010"]
PARABOLIC = GUN_PRESETS["paper_corner"]


def faces_grid(corner, u):
    p1, n1 = corner.points(u, 1)
    p2, n2 = corner.points(u, 2)
    return np.vstack([p1, p2]), np.vstack([n1, n2])


def one_film(gun, corner, stroke, pts, nrm):
    apex, frame = stroke.pose(corner)
    return stroke_films(gun, apex[None], frame[None], np.array([stroke.speed_mm_s]), pts, nrm)[0]


@pytest.mark.parametrize("gun", [BETA, PARABOLIC], ids=["beta", "parabolic"])
@pytest.mark.parametrize("deg", [60.0, 90.0, 150.0])
def test_closed_form_matches_direct_integration_of_the_3d_law(gun, deg):
    corner = ExternalCorner(math.radians(deg))
    pts, nrm = faces_grid(corner, np.r_[0.5:400:23.0])
    for stroke in [CornerStroke(1, 40.0, 0.0, 200.0, 500.0), CornerStroke(2, 90.0, 0.6 * corner.tilt_max_rad, 170.0, 400.0),
                   CornerStroke(EDGE, 0.0, corner.tilt_max_rad, 230.0, 300.0)]:
        closed = one_film(gun, corner, stroke, pts, nrm)
        sampled = stroke_film_sampled(gun, corner, stroke, pts, nrm, half_length_mm=900.0, step_mm=0.5)
        assert closed.max() > 0
        # the parabolic law has a kink at its rim, which the sampled trapezoid rule resolves to ~1e-4
        rtol = 1e-6 if gun is BETA else 2e-4
        np.testing.assert_allclose(closed, sampled, rtol=rtol, atol=1e-9 * closed.max())


def test_far_vertical_stroke_is_the_planar_stroke_profile():
    corner = ExternalCorner(math.radians(90))
    u = np.linspace(500, 900, 81)
    pts, nrm = corner.points(u, 1)
    film = one_film(BETA, corner, CornerStroke(1, 700.0, 0.0, 200.0, 800.0), pts, nrm)
    np.testing.assert_allclose(film, BETA.stroke_profile(u - 700.0, 800.0), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("gun", [BETA, PARABOLIC], ids=["beta", "parabolic"])
def test_flux_is_conserved_when_the_two_faces_catch_the_whole_cone(gun):
    corner = ExternalCorner(math.radians(90))
    u = np.arange(0.05, 2500.0, 0.1)
    pts, nrm = faces_grid(corner, u)
    stroke = CornerStroke(EDGE, 0.0, corner.tilt_max_rad, 200.0, 700.0)
    film = one_film(gun, corner, stroke, pts, nrm)
    landed = film.sum() * 0.1 * stroke.speed_mm_s  # mm^3/s that reach the faces
    assert landed == pytest.approx(gun.flux_mm3_s(), rel=2e-4)
    assert landed_fraction(gun, corner, stroke) == 1.0
    assert film[: len(u)].sum() == pytest.approx(film[len(u):].sum(), rel=1e-9)  # half on each face


@pytest.mark.parametrize("deg", [60.0, 90.0, 120.0, 150.0])
def test_paint_past_the_edge_is_what_misses_both_faces(deg):
    """A vertical stroke near the edge loses paint past it; what lands (film integral) is the share of the
    flux whose rays hit a face (a 2D ray test)."""
    corner = ExternalCorner(math.radians(deg))
    u = np.arange(0.05, 4000.0, 0.1)
    pts, nrm = faces_grid(corner, u)
    stroke = CornerStroke(1, 30.0, 0.0, 200.0, 600.0)
    film = one_film(BETA, corner, stroke, pts, nrm)
    share = film.sum() * 0.1 * stroke.speed_mm_s / BETA.flux_mm3_s()
    expected = landed_fraction(BETA, corner, stroke, samples=20001)
    assert share == pytest.approx(expected, abs=2e-3)
    if deg <= 90:
        assert expected < 0.9  # at 90 degrees or sharper the other face never sees this gun
        assert film[len(u):].max() == 0.0
    else:
        assert film[len(u):].max() > 0.0  # an obtuse corner's other face catches some overspray


def test_mirrored_stroke_gives_the_swapped_film():
    corner = ExternalCorner(math.radians(110))
    pts, nrm = faces_grid(corner, np.arange(0.5, 300, 1.0))
    s1 = CornerStroke(1, 80.0, 0.3, 190.0, 700.0)
    s2 = CornerStroke(2, 80.0, 0.3, 190.0, 700.0)
    np.testing.assert_allclose(one_film(BETA, corner, s2, pts, nrm), _swap_faces(one_film(BETA, corner, s1, pts, nrm)),
                               rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("bad", [59.9, 150.1, float("nan"), 200])
def test_angle_outside_range_is_a_one_line_config_error(bad):
    with pytest.raises(ConfigError) as info:
        check_dihedral_deg(bad, "--angle-deg")
    msg = str(info.value)
    assert "--angle-deg" in msg and str(bad) in msg and "\n" not in msg
    with pytest.raises(ConfigError):
        make_study("gasparetto2010", bad)


# ---- the strategies' findings (each study optimised once per module) ----------------------------------


@pytest.fixture(scope="module")
def beta_90():
    return {r.name: r for r in run_strategies(make_study("gasparetto2010", 90.0))}


@pytest.fixture(scope="module")
def parabolic_90():
    return {r.name: r for r in run_strategies(make_study("paper_corner", 90.0))}


def test_variable_tilt_beats_vertical_and_bisector_at_90_deg_parabolic_gun(parabolic_90):
    best = parabolic_90["variable_tilt_opt"].metrics
    for other in ("vertical_patch", "vertical", "bisector"):
        m = parabolic_90[other].metrics
        assert best.within_fraction > m.within_fraction, other
        assert best.rel_std < m.rel_std, other
    assert best.within_fraction == 1.0
    # the paper's own zones (standoffs only) already beat both vertical versions on the +-10 % area
    assert parabolic_90["variable_tilt"].metrics.within_fraction > parabolic_90["vertical"].metrics.within_fraction


def test_double_beta_at_90_deg_vertical_ties_on_uniformity_but_wastes_paint(beta_90):
    """With the wide double-beta gun the tuned vertical raster (last stroke 15 mm from the edge) is as
    uniform as anything, by throwing paint past the edge; optimised variable tilt matches its +-10 % area,
    loses nothing, and beats the patch raster and the bisector stroke."""
    vt, vert = beta_90["variable_tilt_opt"].metrics, beta_90["vertical"].metrics
    assert vt.within_fraction == vert.within_fraction == 1.0
    assert vt.rel_std < 0.02 and vert.rel_std < 0.02
    assert vert.transfer_efficiency < 0.9 and vt.transfer_efficiency > 0.99
    for other in ("vertical_patch", "bisector"):
        assert vt.within_fraction > beta_90[other].metrics.within_fraction
        assert vt.rel_std < beta_90[other].metrics.rel_std
    # the paper's fixed zones with the raster speed smear this wide gun's paint: worse than the patch raster
    assert beta_90["variable_tilt"].metrics.within_fraction < beta_90["vertical_patch"].metrics.within_fraction


def test_strategies_share_the_band_accounting(beta_90):
    for r in beta_90.values():
        m = r.metrics
        assert m.sprayed_mm3_per_m == pytest.approx(m.deposited_mm3_per_m + m.lost_mm3_per_m)
        assert 0 < m.transfer_efficiency <= 1
        lo, hi = 150.0, 250.0
        assert all(lo - 1e-9 <= s.standoff_mm <= hi + 1e-9 for s in r.strokes)
        tilt_max = math.pi / 4
        assert all(0 <= s.tilt_rad <= tilt_max + 1e-12 for s in r.strokes)


# ---- the planner-facing stroke set ------------------------------------------------------------------


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_edge_strokes_in_the_world_reproduce_the_section_film():
    rng = np.random.default_rng(5)
    rot = random_rotation(rng)
    origin = np.array([100.0, -40.0, 300.0])
    # a box edge: top face normal +z, side face normal +x, edge along y; then rotate everything
    n1, n2, d = rot @ [0, 0, 1.0], rot @ [1.0, 0, 0], rot @ [0, 1.0, 0]
    length = 2000.0
    es = edge_strokes(origin, origin + length * d, n1, n2, BETA, 200.0, step_mm=2.0)
    assert math.degrees(es.dihedral_rad) == pytest.approx(90.0)
    bisector = (n1 + n2) / np.linalg.norm(n1 + n2)
    for seg, st in zip(es.segments, es.strokes):
        r = seg.rotations[0]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        step = seg.positions_mm[1] - seg.positions_mm[0]
        np.testing.assert_allclose(step / np.linalg.norm(step), r[:, 1], atol=1e-12)  # moves along +y
        assert abs(np.dot(step, d)) == pytest.approx(np.linalg.norm(step))
        if st.face == EDGE:
            np.testing.assert_allclose(r[:, 2], -bisector, atol=1e-12)
            # the aim point is on the edge, standoff away along the axis
            aim = seg.positions_mm[0] + st.standoff_mm * r[:, 2]
            off = aim - origin
            np.testing.assert_allclose(off - np.dot(off, d) * d, 0.0, atol=1e-9)
    # film at the middle of the edge on both faces: world poses through opl.gun.deposition vs the section model
    mid = origin + 0.5 * length * d
    u = np.array([10.0, 120.0, 250.0])
    t1, t2 = rot @ [-1.0, 0, 0], rot @ [0, 0, -1.0]
    pts = np.vstack([mid + u[:, None] * t1, mid + u[:, None] * t2])
    nrm = np.vstack([np.tile(n1, (3, 1)), np.tile(n2, (3, 1))])
    world = sum(np.trapezoid(deposition_rate(BETA, s.positions_mm, s.rotations, pts, nrm), dx=2.0, axis=0)
                / s.speed_mm_s for s in es.segments)
    corner = ExternalCorner(es.dihedral_rad)
    spts, snrm = faces_grid(corner, u)
    section = sum(one_film(BETA, corner, s, spts, snrm) for s in es.strokes)
    np.testing.assert_allclose(world, section, rtol=1e-6)
    assert es.raster_start_mm > max(s.offset_mm for s in es.strokes)


def test_edge_strokes_reject_bad_geometry():
    with pytest.raises(GeometryError, match="dihedral"):
        edge_strokes([0, 0, 0], [0, 100, 0], [0, 0, 1], [math.sin(0.2), 0, math.cos(0.2)], BETA, 200.0)
    with pytest.raises(GeometryError, match="normal to the edge"):
        edge_strokes([0, 0, 0], [0, 100, 0], [0, 0.5, 1], [1, 0, 0], BETA, 200.0)
    with pytest.raises(GeometryError, match="zero length"):
        edge_strokes([0, 0, 0], [0, 0, 0], [0, 0, 1], [1, 0, 0], BETA, 200.0)


def test_optimised_edge_strokes_are_the_optimised_strategy(beta_90):
    es = edge_strokes([0, 0, 0], [0, 1000, 0], [0, 0, 1], [1, 0, 0], BETA, 200.0, optimise=True, seed=0)
    study = make_study("gasparetto2010", 90.0)
    res = beta_90["variable_tilt_opt"]
    corner = [s for s in res.strokes if s.offset_mm < es.raster_start_mm - 1e-6]
    assert sorted((s.face, round(s.offset_mm, 6), round(s.speed_mm_s, 3)) for s in corner) == \
        sorted((s.face, round(s.offset_mm, 6), round(s.speed_mm_s, 3)) for s in es.strokes)
    lo, hi = study.speed_mm_s / 3, study.speed_mm_s * 3
    assert all(lo - 1e-6 <= seg.speed_mm_s <= hi + 1e-6 for seg in es.segments)


def test_study_rejects_bad_fields_and_replace_keeps_samples_fresh():
    study = make_study("gasparetto2010", 90.0)
    with pytest.raises(ConfigError, match="band_mm"):
        make_study("gasparetto2010", 90.0, band_mm=-1.0)
    with pytest.raises(ConfigError, match="tolerance"):
        make_study("gasparetto2010", 90.0, tolerance=1.5)
    assert len(study.samples()[0]) == 600
    from dataclasses import replace

    assert len(replace(study, band_mm=100.0).samples()[0]) == 200
