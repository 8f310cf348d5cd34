"""Visibility certificates (opl.geometry.visibility) against exact double-precision segment tests: terrain pieces of
small meshes, (key pose, leaf) verdicts on shadowing geometry (a plate over a floor, a wall beside a
curved sheet, the scenes' seat), and the engine's film with and without certificates."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

import opl.coating.engine as coating
from opl.coating.culling import _SampleTree
from opl.coating.engine import simulate_coating
from opl.coating.occluders import RAY_END_MARGIN_MM
from opl.gun.deposition import gun_frame
from opl.gun.models import GUN_PRESETS
from opl.geometry.samples import max_edge_for_gun, sample_surface
from opl.geometry.terrain import build_occluders
from opl.geometry.visibility import HIDDEN, UNCERTAIN, VISIBLE, certify, leaves_on_pieces

from .helpers import line_record, plane_mesh, raster_record

BETA = GUN_PRESETS["gasparetto2010"]
SCENES = Path(__file__).resolve().parents[2] / "scenes"


def exact_blocked(vertices, faces, origins, targets, chunk=256):
    """(r,) bool: the segment origin -> target meets a triangle more than RAY_END_MARGIN_MM before the
    target (Moller-Trumbore in float64, every triangle)."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.zeros(len(origins), dtype=bool)
    for a in range(0, len(origins), chunk):
        o = origins[a:a + chunk, None, :]
        d = targets[a:a + chunk, None, :] - o
        length = np.linalg.norm(d, axis=2)
        p = np.cross(d, e2[None])
        det = np.einsum("rfj,fj->rf", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - v0[None]
            u = np.einsum("rfj,rfj->rf", s, p) * inv
            q = np.cross(s, e1[None])
            v = np.einsum("rfj,rfj->rf", d, q) * inv
            t = np.einsum("fj,rfj->rf", e2, q) * inv
        hit = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t * length < length - RAY_END_MARGIN_MM)
        out[a:a + chunk] = hit.any(axis=1)
    return out


def leaves_of(mesh, samples):
    """The engine's culling-tree leaves of the samples, on the pieces of the mesh (the occluder)."""
    tree = _SampleTree(samples, 16, 8)
    lv = tree.levels[-1]
    occ = build_occluders(mesh.vertices, mesh.faces)
    leaves = leaves_on_pieces(occ, lv.center.T, lv.radius, lv.normal.T, lv.cos_spread, samples.source_face,
                              tree.sample_id, samples.points_mm)
    return occ, leaves, tree


def check_against_exact(mesh, samples, apexes, aims, cap=(0.9, 0.6), max_segments=3000, rho=0.0):
    """Certify every (apex, leaf) pair, with the gun at each apex pointing at its aim point; every
    certified pair must agree with the exact test on the leaf's samples (max_segments of them, half
    visible, half hidden, drawn at random), each from a random point of the apex ball of radius rho.
    Returns the verdicts and whether each leaf's centre is in the gun's spray cone and faces it."""
    occ, leaves, tree = leaves_of(mesh, samples)
    frames = np.array([gun_frame(aim - a) for a, aim in zip(apexes, aims)])
    n_leaves = len(leaves.radius)
    key = np.repeat(np.arange(len(apexes)), n_leaves)
    leaf = np.tile(np.arange(n_leaves), len(apexes))
    caps = np.tile(np.asarray(cap, dtype=float), (len(apexes), 1))
    state = certify(occ, leaves, apexes, np.full(len(apexes), rho), frames, caps, key, leaf)
    sure = np.flatnonzero(state != UNCERTAIN)
    ids = tree.sample_id[leaf[sure]]  # (m, L), padding n
    pair = np.repeat(sure, ids.shape[1])
    sid = ids.reshape(-1)
    real = sid < samples.count
    pair, sid = pair[real], sid[real]
    facing = np.einsum("ij,ij->i", apexes[key[pair]] - samples.points_mm[sid], samples.normals[sid]) > rho
    pair, sid = pair[facing], sid[facing]  # the engine asks only about painted (facing) samples
    pick = []
    for verdict in (VISIBLE, HIDDEN):  # up to max_segments / 2 of each verdict (the exact test is slow)
        at = np.flatnonzero(state[pair] == verdict)
        pick.append(at if len(at) <= max_segments // 2 else np.random.default_rng(0).choice(at, max_segments // 2, replace=False))
    pick = np.concatenate(pick)
    pair, sid = pair[pick], sid[pick]
    rng = np.random.default_rng(1)
    offset = rng.normal(size=(len(pair), 3))
    offset *= (rho * rng.uniform(0, 1, len(pair)) ** (1 / 3) / np.linalg.norm(offset, axis=1))[:, None]
    blocked = exact_blocked(mesh.vertices, mesh.faces, apexes[key[pair]] + offset, samples.points_mm[sid])
    wrong = (state[pair] == VISIBLE) & blocked | (state[pair] == HIDDEN) & ~blocked
    assert not wrong.any(), f"{wrong.sum()} of {len(pair)} certified segments contradict the exact test"
    g = np.einsum("ni,nij->nj", leaves.center[leaf] - apexes[key], frames[key])
    in_cone = (g[:, 2] > 0) & ((g[:, 0] / (BETA.half_width_mm * g[:, 2])) ** 2
                               + (g[:, 1] / (BETA.half_length_mm * g[:, 2])) ** 2 <= BETA.standoff_mm ** -2)
    in_cone &= np.einsum("ij,ij->i", apexes[key] - leaves.center[leaf], leaves.normal[leaf]) > 0  # facing
    return state, in_cone


def test_terrain_pieces_of_simple_meshes():
    plane = plane_mesh(-100, 100, -50, 50)
    occ = build_occluders(plane.vertices, plane.faces)
    assert len(occ.pieces) == 1 and (occ.face_piece == 0).all()
    piece = occ.own[0]
    assert piece.shrink_mm == 0.0 and piece.hi - piece.lo == pytest.approx(0.0, abs=1e-9)
    box = trimesh.creation.box(extents=[80, 60, 2])
    occ = build_occluders(box.vertices, box.faces)
    assert len(occ.pieces) == 6 and (occ.face_piece >= 0).all()
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=120.0)
    occ = build_occluders(sphere.vertices, sphere.faces)
    assert len(occ.pieces) >= 6 and (occ.face_piece >= 0).mean() > 0.9
    for piece in occ.pieces:  # each a graph: its faces' normals on the axis side
        assert (sphere.face_normals[piece.faces] @ piece.axis > 0).all()


def test_sheets_that_overlap_themselves_or_have_holes_are_not_terrains():
    # a ramp winding twice around an axis (every face faces up, the projection covers itself twice)
    ang = np.linspace(0.0, 4 * np.pi, 97)
    rad = np.array([50.0, 100.0])
    pts = np.array([[r * np.cos(a), r * np.sin(a), 12.0 * a] for a in ang for r in rad])
    i = np.arange(len(ang) - 1) * 2
    faces = np.concatenate([np.stack([i, i + 1, i + 3], 1), np.stack([i, i + 3, i + 2], 1)])
    ramp = trimesh.Trimesh(pts, faces, process=False)
    if ramp.face_normals[:, 2].mean() < 0:
        ramp = trimesh.Trimesh(pts, faces[:, ::-1], process=False)
    occ = build_occluders(ramp.vertices, ramp.faces)
    for piece in occ.pieces:  # the pieces found (if any) turn by less than a full circle
        centre = ramp.triangles_center[piece.faces]
        turn = np.ptp(np.unwrap(np.sort(np.arctan2(centre[:, 1], centre[:, 0]))))
        assert turn < 2 * np.pi
    assert (occ.face_piece < 0).any() or len(occ.pieces) > 1
    # an annulus: one connected sheet with two boundary loops
    annulus = trimesh.creation.annulus(r_min=40.0, r_max=80.0, height=1.0, sections=32)
    top = annulus.faces[annulus.face_normals[:, 2] > 0.9]
    sheet = trimesh.Trimesh(annulus.vertices, top, process=True)
    occ = build_occluders(sheet.vertices, sheet.faces)
    assert len(occ.pieces) == 0 or all(len(p.faces) < len(sheet.faces) for p in occ.pieces)


def _plate_over_floor():
    floor = plane_mesh(-301.3, 298.7, -299.1, 300.9)
    plate = trimesh.creation.box(bounds=[[-40.3, -41.7, 99.0], [40.9, 39.1, 101.0]])
    return trimesh.util.concatenate([floor, plate])


def _wall_beside_a_sheet():
    x, y = np.meshgrid(np.linspace(-200, 200, 21), np.linspace(-200, 150, 18), indexing="ij")
    z = 30.0 * np.exp(-((x / 120.0) ** 2 + (y / 150.0) ** 2))  # a bump
    pts = np.stack([x, y, z], -1).reshape(-1, 3)
    idx = np.arange(21 * 18).reshape(21, 18)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    sheet = trimesh.Trimesh(pts, faces, process=False)
    if sheet.face_normals[:, 2].mean() < 0:
        sheet = trimesh.Trimesh(pts, faces[:, ::-1], process=False)
    wall = trimesh.creation.box(bounds=[[-220, 160, -10], [220, 175, 220]])
    return trimesh.util.concatenate([sheet, wall])


def _apexes_around(mesh, rng, count):
    """Apexes above and beside the mesh (some behind the wall or under the plate), aimed at points on it."""
    lo, hi = mesh.bounds
    centre = 0.5 * (lo + hi)
    apex = centre + rng.uniform(-1, 1, (count, 3)) * (0.6 * (hi - lo) + [0, 0, 150]) + [0, 0, 120]
    aim = mesh.triangles_center[rng.integers(0, len(mesh.faces), count)]
    return apex, aim


@pytest.mark.parametrize("rho", [0.0, 15.0], ids=["point", "ball"])
@pytest.mark.parametrize("build", [_plate_over_floor, _wall_beside_a_sheet], ids=["plate", "wall"])
def test_certificates_agree_with_exact_segments(build, rho):
    mesh = build()
    samples = sample_surface(mesh, 12.0)
    apex, aim = _apexes_around(mesh, np.random.default_rng(7), 40)
    state, in_cone = check_against_exact(mesh, samples, apex, aim, rho=rho)
    counts = np.bincount(state[in_cone], minlength=4)
    assert counts[VISIBLE] > 0.3 * in_cone.sum() and counts[HIDDEN] > 0.01 * in_cone.sum(), counts


def test_certificates_on_the_scenes_seat_agree_with_exact_segments():
    mesh = trimesh.load(SCENES / "seat.obj", force="mesh", process=False)
    samples = sample_surface(mesh, 15.0)
    rng = np.random.default_rng(3)
    top = samples.normals[:, 2] > 0.5
    aim = samples.points_mm[rng.choice(np.flatnonzero(top), 12)]
    apex = aim + 200.0 * samples.normals[rng.choice(np.flatnonzero(top), 12)] + rng.normal(0, 40, (12, 3))
    state, in_cone = check_against_exact(mesh, samples, apex, aim)
    assert (state[in_cone] == VISIBLE).mean() > 0.5


def _rays_only(monkeypatch):
    monkeypatch.setattr(coating, "build_occluders", lambda vertices, faces: None)


@pytest.mark.parametrize("build", [_plate_over_floor, _wall_beside_a_sheet], ids=["plate", "wall"])
def test_film_with_certificates_equals_film_with_rays(build, monkeypatch):
    mesh = build()
    samples = sample_surface(mesh, max_edge_for_gun(BETA))
    record = raster_record(400, 500, 110.0, 120.0, standoff_mm=200.0, rate_hz=25, tilt_rad=0.3)
    record = type(record)(record.times_s, record.apex_mm - [250.0, 200.0, -110.0], record.frames, record.gun_on)
    certified = simulate_coating(BETA, samples, record)
    _rays_only(monkeypatch)
    rays = simulate_coating(BETA, samples, record)
    peak = rays.thickness_mm.max()
    assert peak > 0 and certified.rays_cast < 0.5 * rays.rays_cast
    assert np.abs(certified.thickness_mm - rays.thickness_mm).max() <= 1e-9 * peak


def test_a_stroke_behind_a_wall_is_certified_hidden(monkeypatch):
    mesh = _wall_beside_a_sheet()
    samples = sample_surface(mesh, max_edge_for_gun(BETA))
    frame = gun_frame(np.array([0.0, -0.8, -0.6]))
    record = line_record([-150, 330, 180], [150, 330, 180], 100.0, frame)  # behind the wall, aiming over it
    certified = simulate_coating(BETA, samples, record)
    _rays_only(monkeypatch)
    rays = simulate_coating(BETA, samples, record)
    assert certified.rays_cast < rays.rays_cast
    np.testing.assert_allclose(certified.thickness_mm, rays.thickness_mm, rtol=0, atol=1e-12 * max(rays.thickness_mm.max(), 1e-30))
