"""Sharp external edges (opl.planning.edges) and the planner's edge strokes, against geometry known by construction."""

import math
from functools import lru_cache

import numpy as np
import pytest
import trimesh

import opl.planning.edges as edges_module
from opl.planning.edges import _section_layout, edge_stroke_set, faces_near_edges, sharp_edges
from opl.planning.planner import plan
from opl.planning.patch_geometry import surface_tree
from opl.planning.surface_map import stroke_clear
from opl.scene import load_scene

from .helpers import SCENES, box_mesh, panel_mesh, part_of

BOX = (400.0, 300.0, 250.0)
CENTRE = np.array([1100.0, 0.0, 800.0])


def box_edges_truth(extents, centre):
    """The 12 edges of an axis-aligned box: (sorted end points, the two face normals) per edge."""
    half = np.asarray(extents) / 2.0
    out = []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        for sa in (-1, 1):
            for sb in (-1, 1):
                p = np.zeros(3)
                p[a], p[b] = sa * half[a], sb * half[b]
                lo, hi = p.copy(), p.copy()
                lo[axis], hi[axis] = -half[axis], half[axis]
                na, nb = np.zeros(3), np.zeros(3)
                na[a], nb[b] = sa, sb
                out.append((np.sort(np.stack([lo + centre, hi + centre]), axis=0), {tuple(na), tuple(nb)}))
    return out


def test_box_edges_are_found_with_their_dihedral_length_and_normals():
    part = part_of(box_mesh(BOX, tuple(CENTRE), step_mm=25.0))
    edges = sharp_edges(part)
    assert len(edges) == 12
    assert sorted(round(e.length_mm, 6) for e in edges) == sorted([400.0] * 4 + [300.0] * 4 + [250.0] * 4)
    truth = box_edges_truth(BOX, CENTRE)
    matched = set()
    for e in edges:
        assert math.degrees(e.dihedral_rad) == pytest.approx(90.0, abs=1e-6)
        ends = np.sort(np.stack([e.start_mm, e.end_mm]), axis=0)
        normals = {tuple(np.round(e.normal_1, 9) + 0.0), tuple(np.round(e.normal_2, 9) + 0.0)}
        hits = [i for i, (t, n) in enumerate(truth) if np.allclose(ends, t, atol=1e-6) and n == normals]
        assert len(hits) == 1, (e.as_dict(), normals)
        matched.add(hits[0])
        # the in-face directions point from the edge into each face
        for face, n in ((1, e.normal_1), (2, e.normal_2)):
            t = e.in_face(face)
            assert abs(t @ n) < 1e-9 and abs(t @ e.direction) < 1e-9
            assert np.allclose(t, -(e.normal_2 if face == 1 else e.normal_1))
    assert len(matched) == 12


def test_only_edges_between_painted_faces_and_the_threshold_and_length_apply():
    mesh = box_mesh(BOX, tuple(CENTRE), step_mm=25.0)
    n = mesh.face_normals
    top_front = (n[:, 2] > 0.9) | (n[:, 0] < -0.9)
    edges = sharp_edges(part_of(mesh, top_front))
    assert len(edges) == 1
    e = edges[0]
    assert e.length_mm == pytest.approx(BOX[1]) and abs(e.direction[1]) == pytest.approx(1.0)
    assert np.allclose([e.start_mm[0], e.start_mm[2]], [CENTRE[0] - BOX[0] / 2, CENTRE[2] + BOX[2] / 2])
    part = part_of(mesh)
    assert sharp_edges(part, dihedral_max_rad=math.radians(85.0)) == ()  # a box's 90 deg edges are not sharper
    assert len(sharp_edges(part, min_length_mm=260.0)) == 8  # the four 250 mm edges are too short


def test_hexagonal_prism_has_120_and_90_degree_edges():
    r, h = 150.0, 400.0
    mesh = trimesh.creation.cylinder(radius=r, height=h, sections=6)
    mesh.apply_translation(CENTRE)
    edges = sharp_edges(part_of(mesh))
    dih = sorted(round(math.degrees(e.dihedral_rad), 6) for e in edges)
    assert dih == [90.0] * 12 + [120.0] * 6
    for e in edges:
        assert e.length_mm == pytest.approx(h if math.degrees(e.dihedral_rad) > 100 else r)
    assert len(sharp_edges(part_of(mesh), dihedral_max_rad=math.radians(100.0))) == 12


def test_flat_and_smooth_parts_have_no_sharp_edges():
    assert sharp_edges(part_of(panel_mesh())) == ()
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=300.0)
    assert sharp_edges(part_of(sphere)) == ()  # neighbouring faces meet at a few degrees


# ------------------------------------------------------------------------------------------ planner


@lru_cache(maxsize=None)
def box_plan(edge_strokes=True):
    """A 500 x 500 x 200 mm box, top and front painted: one 90 deg edge, 500 mm long, and a top deep
    enough to keep raster strokes past the edge's band."""
    mesh = box_mesh((500.0, 500.0, 200.0), (1150.0, 0.0, 600.0), step_mm=25.0)
    n = mesh.face_normals
    part = part_of(mesh, (n[:, 2] > 0.9) | (n[:, 0] < -0.9))
    scene = load_scene(SCENES / "corner.toml").with_planning(
        segmentation="smooth", edge_strokes=edge_strokes, reach_tilt=False, speed_fit=False, direction_step_rad=math.pi / 2)
    from dataclasses import replace

    scene = replace(scene, robot=replace(scene.robot, urdf=None))
    return plan(scene, part)


def test_raster_strokes_keep_out_of_the_band_and_edge_strokes_reach_the_toolpath():
    pl = box_plan()
    assert "edges" in pl.timings_s and len(pl.edges) == 1
    ep = pl.edges[0]
    assert ep.strokes >= 3 and ep.patch >= 0 and not ep.skipped
    w = pl.spacing.w_mm
    es = edge_stroke_set(ep.edge, pl.scene.gun, pl.scene.standoff_mm, pl.scene.coating.target_mm, w, pl.spacing.v_mm_s)
    assert es.raster_start_mm == pytest.approx(ep.raster_start_mm)
    strokes = [s for r in pl.rasters for s in r.best.strokes]
    raster = [s for s in strokes if s.kind == "raster"]
    edge = [s for s in strokes if s.kind == "edge"]
    assert raster and len(edge) == ep.strokes
    for s in raster:  # independent of in_band: distance of every aim point from the edge's line
        rel = s.surface_mm - ep.edge.start_mm
        along = rel @ ep.edge.direction
        dist = np.linalg.norm(rel - np.outer(along, ep.edge.direction), axis=1)
        beside = (along >= -es.extend_mm) & (along <= ep.edge.length_mm + es.extend_mm)
        assert (dist[beside] >= ep.raster_start_mm - 0.5 * w - 1e-6).all()
    # the top keeps raster strokes past the band (it is 500 mm deep), parallel to the edge
    assert any(abs(s.direction @ ep.edge.direction) > 0.99 for s in raster)
    # edge strokes: along the edge, past both ends, each aimed from its own standoff, clear of the part
    tree = surface_tree(pl.part)[0]
    for s in edge:
        assert abs(s.direction @ ep.edge.direction) > 0.999
        assert s.length_mm == pytest.approx(ep.edge.length_mm + 2 * es.extend_mm, abs=1e-6)
        standoff = float(np.linalg.norm(s.surface_mm[0] - s.positions_mm[0]))
        assert 0.75 * pl.scene.standoff_mm - 1e-6 <= standoff <= 1.25 * pl.scene.standoff_mm + 1e-6
        assert stroke_clear(pl.part, tree, s, standoff)
    # ... one of them on the bisector, aimed at the edge
    bis = ep.edge.normal_1 + ep.edge.normal_2
    bis /= np.linalg.norm(bis)
    assert any(np.allclose(-s.rotations[0][:, 2], bis, atol=1e-9) for s in edge)
    # every edge stroke is flown, gun on, in the tool path
    flown = [seg for seg in pl.toolpath.segments if seg.kind == "stroke"]
    for s in edge:
        assert sum(np.allclose(seg.positions_mm, s.positions_mm) or np.allclose(seg.positions_mm, s.positions_mm[::-1])
                   for seg in flown if seg.positions_mm.shape == s.positions_mm.shape) == 1
    assert len(flown) == len(strokes)


def test_edge_strokes_off_leaves_the_rasters_alone():
    on, off = box_plan(True), box_plan(False)
    assert off.edges == () and "edges" not in off.timings_s
    assert not any(s.kind == "edge" for r in off.rasters for s in r.best.strokes)
    near = faces_near_edges(on.part, [on.edges[0].edge], 150.0)
    assert near.any() and not near[~on.part.paint_mask].any()


def test_edge_strokes_are_deterministic():
    a = box_plan()
    edges_module._LAYOUTS.clear()  # optimise the corner again
    b = plan(a.scene, a.part)
    assert len(a.toolpath.segments) == len(b.toolpath.segments)
    for x, y in zip(a.toolpath.segments, b.toolpath.segments):
        assert x.kind == y.kind and np.array_equal(x.positions_mm, y.positions_mm)
        assert np.array_equal(x.rotations, y.rotations)
        assert x.speed_mm_s == y.speed_mm_s or (math.isnan(x.speed_mm_s) and math.isnan(y.speed_mm_s))


def test_a_helper_shares_out_the_swarm_and_changes_nothing():
    """The section layout's particle swarm with each generation split between two processes gives the
    layout of one process, bit for bit."""
    from opl.gun.models import GUN_PRESETS
    from opl.workers import Helper

    gun = GUN_PRESETS["gasparetto2010"]
    args = (95.0, gun, float(gun.standoff_mm), 0.1, 120.0, 300.0, 0)
    edges_module._LAYOUTS.clear()
    alone = _section_layout(*args)
    edges_module._LAYOUTS.clear()
    helper = Helper._fork()  # pytest's own threads make Helper.start() refuse; the swarm casts no rays
    try:
        shared = _section_layout(*args, helper.map)
        # the swarm's bound problem crossed once, for all its generations
        assert sum(k.startswith("map.callable.") for k in helper._local) == 1
    finally:
        helper.close()
    assert shared[1] == alone[1] and shared[0] == alone[0]
    assert _section_layout(*args) is edges_module._LAYOUTS[args]  # kept for the same arguments


def test_narrow_strips_are_left_to_the_rasters():
    """A 400 x 60 x 300 mm slab: its 60 mm top is narrower than a spacing, so its edges get no edge strokes."""
    mesh = box_mesh((60.0, 400.0, 300.0), (1100.0, 0.0, 800.0), step_mm=20.0)
    n = mesh.face_normals
    part = part_of(mesh, (n[:, 2] > 0.9) | (n[:, 0] < -0.9))
    from dataclasses import replace

    scene = load_scene(SCENES / "corner.toml").with_planning(edge_strokes=True, reach_tilt=False, speed_fit=False,
                                                              direction_step_rad=math.pi / 2)
    pl = plan(replace(scene, robot=replace(scene.robot, urdf=None)), part)
    assert len(pl.edges) == 1 and pl.edges[0].strokes == 0 and "left to the rasters" in pl.edges[0].skipped
    assert not any(s.kind == "edge" for r in pl.rasters for s in r.best.strokes)


def test_corner_scene_uses_edge_strokes_within_reach_and_on_target():
    pl = plan(load_scene(SCENES / "corner.toml"))
    assert len(pl.edges) == 1 and pl.edges[0].strokes >= 3
    assert math.degrees(pl.edges[0].edge.dihedral_rad) == pytest.approx(90.0, abs=1e-6)
    assert pl.edges[0].edge.length_mm == pytest.approx(400.0)
    assert any(s.kind == "edge" for r in pl.rasters for s in r.best.strokes)
    from opl.robot.model import robot_for
    from opl.robot.joint_path import solve_toolpath

    assert not solve_toolpath(robot_for(pl.scene), pl.toolpath).unreachable_strokes
    assert pl.speed_fit.after["within_tolerance_area_fraction"] >= 0.9
    assert pl.summary()["edges"][0]["strokes"] == pl.edges[0].strokes
