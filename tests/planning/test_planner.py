"""The planner end to end: tool-path structure, sequencing and injected costs, the shipped scenes."""

import math
from functools import lru_cache

import numpy as np
import pytest
import trimesh

from opl.errors import ConfigError
from opl.planning.planner import plan
from opl.scene import load_scene

from .helpers import SCENES, box_mesh, film_mm, panel_mesh, part_of


@lru_cache(maxsize=None)
def three_panels():
    """Three 300 x 200 panels side by side, each its own component (so three patches)."""
    meshes = [panel_mesh(300.0, 200.0, 20.0, x_mm=1100.0, z0_mm=z) for z in (500.0, 800.0, 1100.0)]
    for m, dy in zip(meshes, (-400.0, 0.0, 400.0)):
        m.apply_translation([0, dy, 0])
    return part_of(trimesh.util.concatenate(meshes))


def scene_for(**planning):
    s = load_scene(SCENES / "panel.toml")
    return s.with_planning(segmentation="none", **planning)


@lru_cache(maxsize=None)
def three_panel_plan():
    return plan(scene_for(), three_panels())


def test_toolpath_structure():
    pl = three_panel_plan()
    segs = pl.toolpath.segments
    kinds = [s.kind for s in segs]
    assert kinds[0] == "approach" and kinds[-1] == "retreat"
    assert kinds.count("transition") == len(pl.patches) - 1 == 2
    assert np.allclose(segs[0].positions_mm[0], pl.scene.planning.home_mm)
    assert np.allclose(segs[-1].positions_mm[-1], pl.scene.planning.home_mm)
    # consecutive segments join up, gun on exactly on strokes, turns stay inside one patch
    for a, b in zip(segs[:-1], segs[1:]):
        assert np.allclose(a.positions_mm[-1], b.positions_mm[0])
    for s in segs:
        assert s.gun_on == (s.kind == "stroke")
        assert np.allclose(np.einsum("nij,nik->njk", s.rotations, s.rotations), np.eye(3), atol=1e-9)
        if s.kind == "stroke":
            assert s.speed_mm_s == pytest.approx(pl.spacing.v_mm_s) and s.patch >= 0 and s.stroke >= 0
        else:
            assert math.isnan(s.speed_mm_s) and s.stroke == -1
        if s.kind == "turn":
            assert s.patch >= 0 and 2 <= len(s.positions_mm) <= 3
        if s.kind in ("transition", "approach", "retreat"):
            assert s.patch == -1 and len(s.positions_mm) <= 4
    # every patch's strokes appear once, contiguous, in the sequence's order
    order = [s.patch for s in segs if s.kind == "stroke"]
    runs = [p for i, p in enumerate(order) if i == 0 or order[i - 1] != p]
    assert runs == pl.sequence.order.tolist() and sorted(runs) == [0, 1, 2]
    assert pl.n_strokes == sum(len(r.best.strokes) for r in pl.rasters)
    # a reversed patch is sprayed from its chosen raster's end to its start
    for pid, rev in zip(pl.sequence.order, pl.sequence.reversed):
        first = next(s for s in segs if s.kind == "stroke" and s.patch == pid)
        best = pl.rasters[pid].best
        assert np.allclose(first.positions_mm[0], best.end_mm if rev else best.start_mm)


def test_transitions_lift_off_along_the_spray_axis():
    pl = three_panel_plan()
    for s in pl.toolpath.segments:
        if s.kind == "transition":
            lift = s.positions_mm[1] - s.positions_mm[0]
            assert np.linalg.norm(lift) == pytest.approx(pl.scene.planning.approach_mm)
            assert np.allclose(lift / np.linalg.norm(lift), -s.rotations[0][:, 2])


def test_sequencing_methods_agree_on_a_small_case_and_cost_can_be_injected():
    part = three_panels()
    exact = plan(scene_for(sequencing="exact"), part)
    aco = plan(scene_for(sequencing="aco"), part)
    assert aco.sequence.total_cost == pytest.approx(exact.sequence.total_cost)
    assert exact.cost_kind == "distance"
    calls = []

    def cost(exit_point, entry_point):  # e.g. the robot's transition time; here: z moves cost 10x
        calls.append(1)
        d = np.asarray(entry_point) - np.asarray(exit_point)
        return float(np.hypot(d[0], d[1]) + 10 * abs(d[2]))

    timed = plan(scene_for(sequencing="exact", sequencing_cost="time"), part, transition_cost=cost)
    assert calls and timed.cost_kind == "injected"
    legs = [(p, r) for p, r in zip(timed.sequence.order, timed.sequence.reversed)]
    assert len(legs) == 3
    with pytest.raises(ConfigError, match='sequencing_cost = "time" needs the robot'):
        plan(scene_for(sequencing_cost="time"), part)


def test_fixed_k_and_summary():
    s = load_scene(SCENES / "seat.toml").with_planning(patches=3, segmentation="kmeans")
    pl = plan(s)
    assert len(pl.patches) >= 3 and pl.patch_count is None
    summary = pl.summary()
    assert summary["strokes"] == pl.n_strokes and len(summary["patches"]) == len(pl.patches)
    for row in summary["patches"]:
        assert sum(c["chosen"] for c in row["candidates"]) == 1
        g = [c["g"] for c in row["candidates"]]
        assert row["chosen"]["g"] == pytest.approx(max(c["g"] for c in row["candidates"] if c["chosen"]))
        assert len(g) >= 24
    assert set(pl.timings_s) == {"part", "segmentation", "surface", "spacing", "rasters", "corners", "reach", "speeds",
                                 "sequence", "toolpath"}


def test_stage_errors_name_the_stage():
    s = load_scene(SCENES / "panel.toml").with_planning(v_max_mm_s=10.0)
    with pytest.raises(ConfigError, match=r"^spacing: v_max_mm_s = 10 is too low"):
        plan(s, part_of(panel_mesh()))


def test_a_patch_the_nozzle_cannot_reach_is_skipped_and_reported():
    panel = panel_mesh(300.0, 200.0)
    wall = box_mesh(extents=(100, 800, 800), center=(1000.0, 0.0, 800.0), step_mm=100)  # fills the gun's space
    other = panel_mesh(300.0, 200.0, x_mm=1100.0, z0_mm=1500.0)
    both = trimesh.util.concatenate([panel, wall, other])
    mask = np.r_[np.ones(len(panel.faces), bool), np.zeros(len(wall.faces), bool), np.ones(len(other.faces), bool)]
    pl = plan(scene_for(), part_of(both, mask))
    assert len(pl.skipped) == 1 and "inside or right behind the part" in pl.skipped[0][1]
    assert len(pl.rasters) == 1 and pl.sequence.order.tolist() == [pl.rasters[0].patch.index]


@pytest.mark.slow
@pytest.mark.parametrize("name, patches", [("panel", (1, 1)), ("seat", (1, 1)), ("chair", (6, 6))])
def test_shipped_scenes(name, patches):  # speed is the planning bench's business (tools/bench_planning.py)
    pl = plan(load_scene(SCENES / f"{name}.toml"))
    assert patches[0] <= len(pl.patches) <= patches[1]
    assert not pl.skipped
    for r in pl.rasters:
        assert r.best.coverage > 0.99
    kinds = {s.kind for s in pl.toolpath.segments}
    assert {"approach", "stroke", "retreat"} <= kinds
    # every stroke within the robot's reach: nozzle <= 1.35 m from J2 (the chair's backrest top, on its
    # stand 1.04 m out, is the farthest at 1.32 m), and the IK reaches it
    from opl.robot.model import robot_for
    from opl.robot.joint_path import solve_toolpath

    j2 = np.array([150.0, 0.0, 486.5])
    assert max(np.linalg.norm(s.positions_mm - j2, axis=1).max() for s in pl.toolpath.strokes) <= 1350.0
    assert not solve_toolpath(robot_for(pl.scene), pl.toolpath).unreachable_strokes
    assert pl.speed_fit.after["within_tolerance_area_fraction"] >= {"panel": 0.99, "seat": 0.95, "chair": 0.9}[name]


@pytest.mark.slow
def test_panel_scene_film_within_tolerance():
    """The whole 1000 x 600 panel, corners included, gets 0.9 mm +-5 % (3D deposition law, every 4th face)."""
    pl = plan(load_scene(SCENES / "panel.toml"))
    part = pl.part
    idx = np.arange(0, part.n_faces, 4)
    film = film_mm(pl.scene.gun, pl.toolpath.strokes, part.face_centers_mm[idx], part.face_normals[idx], 4.0)
    rel = film / pl.scene.coating.target_mm
    assert rel.min() >= 0.945 and rel.max() <= 1.055
