"""A part partly out of reach still runs: unreachable strokes are skipped, listed in the report, drawn in
the recording, and the film shows the gap."""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from opl.cli import main

from .conftest import write_small_scene


def test_partly_out_of_reach(tmp_path):
    scene = write_small_scene(tmp_path / "scene", **{"position_mm = [1150.0, 0.0, 1150.0]":
                                                     "position_mm = [1450.0, 0.0, 1650.0]"})
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--no-progress"]) == 0
    report = json.loads((out / "report.json").read_text())
    lost = report["unreachable_strokes"]
    assert 1 <= len(lost) < sum(p["strokes"] for p in report["patches"])
    assert all("unreachable" in u["reason"] and "stroke" in u["reason"] for u in lost)
    # the bare area is put down to the strokes out of reach, and the parts add up
    bare = report["unpainted"]
    assert bare["unreachable_mm2"] > 0.0
    assert bare["area_mm2"] == pytest.approx(bare["unreachable_mm2"] + bare["dropped_mm2"] + bare["hidden_mm2"])
    below = report["thickness"]["below_tolerance_area_fraction"] * report["thickness"]["area_mm2"]
    assert bare["area_mm2"] <= below * (1 + 1e-9)

    from rerun.chunk import RrdReader

    paths = {str(c.entity_path) for c in RrdReader(str(out / "recording.rrd")).stream()}
    assert "/world/unreachable" in paths

    # the film: samples facing the lost strokes' aim points are thin, those of the kept stroke are not
    from opl.run.pipeline import run_scene  # noqa: F401  (the same plan the CLI made)
    from opl.planning.planner import plan
    from opl.scene import load_scene

    planned = plan(load_scene(scene))
    coating = np.loadtxt(out / "coating.csv", delimiter=",", skiprows=1)
    tree = cKDTree(coating[:, :3])
    target = report["thickness"]["target_mm"]
    lost_ids = {(u["patch"], u["stroke"]) for u in lost}
    checked = {True: 0, False: 0}
    for s in planned.toolpath.strokes:
        aim = s.positions_mm + 200.0 * s.rotations[:, :, 2]  # the surface point under the nozzle
        middle = aim[len(aim) // 4: 3 * len(aim) // 4]
        near = np.unique(np.concatenate(tree.query_ball_point(middle, 15.0)))
        film = np.median(coating[near, 7])
        checked[(s.patch, s.stroke) in lost_ids] += 1
        if (s.patch, s.stroke) in lost_ids:
            assert film < 0.7 * target, film
        else:
            assert film > 0.8 * target, film
    assert checked[True] == len(lost) and checked[False] >= 1
