"""Speed profiles along strokes: the node influences add up to the stroke's film and integrate a varying
speed right (checked against short constant-speed pieces), the fit gains where one speed per stroke
cannot, and the tool path keeps the profile through toolpath.csv."""

import numpy as np
import pytest

from opl.gun.models import GUN_PRESETS
from opl.planning.film_model import fit_speeds, film_figures, hat_weights, profile_influence, stroke_influence
from opl.planning.speed_fit import profile_nodes
from opl.planning.strokes import Stroke

from .helpers import panel_mesh, part_of

GUN = GUN_PRESETS["gasparetto2010"]


def _line(z0, y0, z1, y1, k=41):
    """A straight stroke over the test panel (the plane x = 1100, sprayed along +x), aimed from (y0, z0)
    to (y1, z1) mm."""
    t = np.linspace(0.0, 1.0, k)
    surf = np.column_stack([np.full(k, 1100.0), y0 + (y1 - y0) * t, z0 + (z1 - z0) * t])
    travel = surf[-1] - surf[0]
    travel /= np.linalg.norm(travel)
    zaxis = np.array([1.0, 0.0, 0.0])
    xaxis = np.cross(travel, zaxis)
    rot = np.tile(np.column_stack([xaxis, travel, zaxis]), (k, 1, 1))
    return Stroke(surf - 200.0 * zaxis, rot, surf, 100.0, 0, 0)


@pytest.fixture(scope="module")
def panel():
    part = part_of(panel_mesh(600.0, 400.0))
    idx = np.arange(0, part.n_faces, 3)
    return part, part.face_centers_mm[idx], part.face_normals[idx], part.face_areas_mm2[idx]


def test_hat_weights_interpolate_linearly_and_sum_to_one():
    nodes = np.array([0.0, 40.0, 100.0, 130.0])
    arc = np.linspace(0.0, 130.0, 57)
    w = hat_weights(arc, nodes)
    assert np.allclose(w.sum(axis=1), 1.0)
    assert np.allclose(w @ (3.0 * nodes + 2.0), 3.0 * arc + 2.0)  # exact on a linear function
    assert np.allclose(hat_weights(nodes, nodes), np.eye(4))


def test_node_columns_add_up_to_the_strokes_film(panel):
    part, pts, nrm, _ = panel
    s = _line(900.0, -150.0, 1100.0, 150.0)
    nodes = profile_nodes(s, 45.0)
    assert nodes[0] == 0.0 and nodes[-1] == pytest.approx(s.arc_mm[-1]) and np.diff(nodes).max() <= 45.0 + 1e-9
    cols = profile_influence(GUN, s, nodes, pts, nrm, part.mesh, step_mm=4.0)
    whole = stroke_influence(GUN, [s], pts, nrm, part.mesh, step_mm=4.0)[:, 0]
    assert cols.shape == (len(pts), len(nodes))
    assert np.allclose(cols.sum(axis=1), whole, rtol=1e-9, atol=1e-12)


def test_a_varying_speed_lays_the_film_of_short_constant_speed_pieces(panel):
    part, pts, nrm, _ = panel
    s = _line(1000.0, -200.0, 1000.0, 200.0, k=401)
    nodes = profile_nodes(s, 50.0)
    speeds = np.linspace(240.0, 80.0, len(nodes))  # fast to slow along the stroke
    cols = profile_influence(GUN, s, nodes, pts, nrm, None, step_mm=1.0)
    film = cols @ (1.0 / speeds)
    # independent: 1 mm pieces, each flown at the speed its middle has (1 / speed linear in arc)
    arc = s.arc_mm
    pieces, inv = [], []
    for a in range(0, len(arc) - 1):
        pieces.append(Stroke(s.positions_mm[a:a + 2], s.rotations[a:a + 2], s.surface_mm[a:a + 2], 1.0, 0, 0))
        inv.append(np.interp(0.5 * (arc[a] + arc[a + 1]), nodes, 1.0 / speeds))
    ref = stroke_influence(GUN, pieces, pts, nrm, None, step_mm=1.0) @ np.array(inv)
    assert np.abs(film - ref).max() <= 0.01 * ref.max()
    # a real difference from one speed throughout: the slow end gets more film
    slow_end = pts[:, 1] > 120.0
    fast_end = pts[:, 1] < -120.0
    assert film[slow_end].max() > 1.5 * film[fast_end].max()


def test_a_profile_fits_where_one_speed_per_stroke_cannot(panel):
    """A stroke along the panel crosses a second one across it: one speed each over-paints the crossing
    or starves the rest; profiles slow down and speed up along the strokes."""
    part, pts, nrm, area = panel
    strokes = [_line(1000.0, -250.0, 1000.0, 250.0), _line(850.0, 0.0, 1150.0, 0.0)]
    whole = stroke_influence(GUN, strokes, pts, nrm, part.mesh, step_mm=4.0)
    near = np.abs(pts[:, 2] - 1000.0) < 60.0  # the first stroke's band, where both matter
    v0 = np.array([100.0, 100.0])
    v = fit_speeds(whole[near], area[near], 0.9, v0, 0.1)
    one = film_figures(whole[near] @ (1.0 / v), area[near], 0.9, 0.1)["within_tolerance_area_fraction"]
    blocks = [profile_influence(GUN, s, profile_nodes(s, 47.0), pts, nrm, part.mesh, step_mm=4.0) for s in strokes]
    owner = np.concatenate([np.full(b.shape[1], k) for k, b in enumerate(blocks)])
    cols = np.hstack(blocks)[near]
    vp = fit_speeds(cols, area[near], 0.9, v0[owner], 0.1, thorough=False, near_mm_s=v[owner])
    prof = film_figures(cols @ (1.0 / vp), area[near], 0.9, 0.1)["within_tolerance_area_fraction"]
    assert prof > one + 0.05
    assert np.ptp(vp[owner == 0]) > 0.2 * vp[owner == 0].mean()  # the first stroke's speed does vary


def test_a_profile_survives_toolpath_csv(tmp_path):
    from opl.commands.plan import read_toolpath_csv, write_toolpath_csv
    from opl.toolpath import Segment, ToolPath

    s = _line(1000.0, -200.0, 1000.0, 200.0, k=9)
    prof = np.linspace(150.0, 90.0, 9)
    seg = Segment("stroke", s.positions_mm, s.rotations, float(prof.max()), True, 0, 0, prof)
    flat = Segment("stroke", s.positions_mm, s.rotations, 120.0, True, 0, 1)
    back = read_toolpath_csv(write_toolpath_csv(tmp_path / "toolpath.csv", ToolPath((seg, flat))))
    assert np.allclose(back.segments[0].profile_mm_s, prof) and back.segments[0].speed_mm_s == pytest.approx(150.0)
    assert back.segments[1].profile_mm_s is None and back.segments[1].speed_mm_s == pytest.approx(120.0)
    rev = s.__class__(s.positions_mm, s.rotations, s.surface_mm, 150.0, 0, 0, profile_mm_s=prof).reversed()
    assert np.allclose(rev.profile_mm_s, prof[::-1])
    assert rev.duration_s == pytest.approx(float(np.trapezoid(1.0 / prof, s.arc_mm)))


def test_the_planned_profiles_lay_the_film_the_fit_predicted():
    """A floor and a wall both painted, meeting at a concave corner: the plan's strokes vary their speed
    along them, predict more film within tolerance than one speed each, and flown as planned (an
    independent film integral, along the profiles) lay the film the fit predicted."""
    from opl.planning.planner import plan
    from opl.planning.speed_fit import fit_points

    from .helpers import film_mm
    from opl.scene import load_scene

    from .helpers import SCENES
    from .test_film_rules import floor_and_wall

    part = part_of(floor_and_wall().mesh)
    scene = load_scene(SCENES / "panel.toml").with_planning(segmentation="planar", sequencing="greedy")
    with_profiles = plan(scene, part)
    without = plan(scene.with_planning(speed_profiles=False), part)
    fit = with_profiles.speed_fit
    assert fit.profiled > 0 and without.speed_fit.profiled == 0
    assert fit.after["within_tolerance_area_fraction"] > without.speed_fit.after["within_tolerance_area_fraction"]
    strokes = [s for r in with_profiles.rasters for s in r.best.strokes]
    assert any(s.profile_mm_s is not None and np.ptp(s.profile_mm_s) > 0.1 * s.speed_mm_s for s in strokes)
    assert all(s.profile_mm_s is None or s.speed_mm_s == pytest.approx(s.profile_mm_s.max()) for s in strokes)
    pts, nrm, _ = fit_points(part, scene.gun)
    flown = film_mm(scene.gun, strokes, pts, nrm, 2.0)
    assert np.abs(flown - fit.predicted_mm).max() <= 0.03 * scene.coating.target_mm
