"""`opl run` and `opl play` end to end on a small panel: files, paint balance, determinism, round trip."""

import csv
import json

import numpy as np
import pytest

from opl.cli import main

TRAJ_HEADER = "time_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,x_mm,y_mm,z_mm,qx,qy,qz,qw,gun_on,patch"


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_run_writes_every_output(small_run):
    names = sorted(p.name for p in small_run.iterdir())
    assert names == sorted(["trajectory.csv", "executed.csv", "coating.csv", "report.json", "recording.rrd",
                            "film.png", "thickness_histogram.png", "program.json"])
    for name in ("trajectory.csv", "executed.csv"):
        assert (small_run / name).read_text().splitlines()[0] == TRAJ_HEADER
    assert read_rows(small_run / "coating.csv")[0] == [
        "x_mm", "y_mm", "z_mm", "nx", "ny", "nz", "area_mm2", "thickness_mm"]


def test_report_has_the_promised_fields_and_balances_paint(small_run):
    r = json.loads((small_run / "report.json").read_text())
    for key in ("cycle_time_s", "gun_on_time_s", "path_length_mm", "patches", "sequence", "sequencing",
                "tracking_error", "joints", "unreachable_strokes", "collisions", "timing_s"):
        assert key in r
    for key in ("sprayed_mm3", "deposited_mm3", "transfer_efficiency"):
        assert key in r["paint"]
    for key in ("target_mm", "tolerance", "mean_mm", "std_mm", "min_mm", "max_mm", "within_tolerance_area_fraction"):
        assert key in r["thickness"]
    assert "transition_length_mm" in r["sequencing"]
    assert r["mesh"] == {"degenerate_faces_dropped": 0, "flipped_faces": 0}  # the panel is clean as written
    p = r["paint"]
    assert 0 < p["deposited_mm3"] <= p["sprayed_mm3"]
    assert p["transfer_efficiency"] == pytest.approx(p["deposited_mm3"] / p["sprayed_mm3"])
    # deposited = sum of film x area over coating.csv
    rows = np.array(read_rows(small_run / "coating.csv")[1:], dtype=float)
    assert np.dot(rows[:, 6], rows[:, 7]) == pytest.approx(p["deposited_mm3"], rel=1e-9)
    # sprayed = flux x gun-on time, and the gun-on time is what the trajectory says
    traj = np.array(read_rows(small_run / "trajectory.csv")[1:], dtype=float)
    on_time = np.diff(traj[:, 0])[traj[:-1, 14] == 1].sum()
    assert r["gun_on_time_s"] == pytest.approx(on_time, rel=1e-6)
    assert p["sprayed_mm3"] == pytest.approx(11392.008 * on_time, rel=1e-4)
    # a flat panel in reach: everything reached, nothing hit, the film close to target
    assert r["unreachable_strokes"] == [] and r["collisions"]["count"] == 0
    assert r["collisions"]["samples_with_contact"] == 0 and r["collisions"]["self_count"] == 0
    assert r["thickness"]["within_tolerance_area_fraction"] > 0.9
    assert r["joints"]["max_velocity_fraction"] <= 1.0 and r["joints"]["max_acceleration_fraction"] <= 1.0
    assert r["cycle_time_s"] > r["gun_on_time_s"] > 0
    assert r["skipped_strokes"] == []
    # the unpainted area, independently: coating.csv's samples of the (all painted) panel under 10 % of target
    bare = rows[:, 7] < 0.1 * r["thickness"]["target_mm"]
    assert r["unpainted"]["area_mm2"] == pytest.approx(rows[bare, 6].sum(), abs=1e-6)
    assert r["unpainted"]["unreachable_mm2"] == r["unpainted"]["dropped_mm2"] == 0.0


def test_trajectory_csv_keeps_every_limit_at_every_sample(small_run):
    """Independent of the timing's own figures: finite differences of the written 4 ms samples, within
    each joint's velocity and acceleration limit x (1 + 1e-6), and the report's `sampled` figures agree."""
    from opl.robot.model import irb52

    robot = irb52()
    traj = np.array(read_rows(small_run / "trajectory.csv")[1:], dtype=float)
    t, q = traj[:, 0], traj[:, 1:7]
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    a = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / (np.diff(t)[1:, None] ** 2)  # uniform 4 ms steps
    np.testing.assert_allclose(np.diff(t), 0.004, atol=1e-9)
    assert np.all(np.abs(v) <= robot.velocity_rad_s * (1 + 1e-6))
    assert np.all(np.abs(a) <= robot.acceleration_rad_s2 * (1 + 1e-6))
    sampled = json.loads((small_run / "report.json").read_text())["joints"]["sampled"]
    assert sampled["samples_over_velocity_limit"] == sampled["samples_over_acceleration_limit"] == 0
    assert sampled["samples_over_position_limit"] == 0
    assert np.all((q >= robot.lower_rad - 1e-9) & (q <= robot.upper_rad + 1e-9))
    assert sampled["max_acceleration_fraction"] == pytest.approx((np.abs(a) / robot.acceleration_rad_s2).max(),
                                                                 rel=1e-6)


def test_recording_has_entities_and_frames(small_run):
    from rerun.chunk import RrdReader

    paths = set()
    for chunk in RrdReader(str(small_run / "recording.rrd")).stream():
        paths.add(str(chunk.entity_path))
    for want in ("/world/part", "/world/robot/gun", "/world/path/planned"):
        assert any(p.startswith(want) for p in paths), (want, sorted(paths)[:20])
    assert any(p.startswith("/world/robot/links/") for p in paths)
    assert any(p.startswith("/plots/") for p in paths)


def test_same_scene_and_seed_give_identical_outputs(small_scene, small_run, tmp_path):
    out = tmp_path / "again"
    assert main(["run", str(small_scene), "--out", str(out), "--no-progress", "--no-recording"]) == 0
    for name in ("trajectory.csv", "executed.csv", "coating.csv", "program.json"):
        assert (out / name).read_bytes() == (small_run / name).read_bytes(), name
    a = json.loads((out / "report.json").read_text())
    b = json.loads((small_run / "report.json").read_text())
    for r in (a, b):
        r.pop("timing_s")
        r.pop("outputs")
    assert a == b


def test_play_reproduces_the_run(small_scene, small_run, tmp_path):
    out = tmp_path / "play"
    code = main(["play", str(small_run / "trajectory.csv"), "--scene", str(small_scene), "--out", str(out),
                 "--no-progress", "--no-recording"])
    assert code == 0
    a = np.array(read_rows(out / "coating.csv")[1:], dtype=float)
    b = np.array(read_rows(small_run / "coating.csv")[1:], dtype=float)
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    r = json.loads((out / "report.json").read_text())
    assert r["cycle_time_s"] == pytest.approx(json.loads((small_run / "report.json").read_text())["cycle_time_s"])


def test_sequencing_by_robot_time(tmp_path):
    """sequencing_cost = "time": the order is solved on ruckig transition times, and its cost is the sum
    of the matrix entries along the chosen tour."""
    from opl.robot.model import robot_for
    from opl.run.pipeline import run_scene, time_cost_matrix
    from opl.scene import load_scene

    from .conftest import write_small_scene

    scene = load_scene(write_small_scene(tmp_path, **{"patches = 1": 'patches = 2\nsegmentation = "kmeans"',
                                                     'segmentation = "planar"\n': "",
                                                     "seed = 3": 'seed = 3\nsequencing_cost = "time"'}))
    result = run_scene(scene, show_progress=False, film_frames=2)
    order = result.plan.sequence
    assert result.plan.cost_kind == "time" and len(order.order) == 2
    cost = time_cost_matrix(robot_for(scene), result.plan)
    assert np.all(cost[cost > 0] < 10.0)  # every pose reachable, moves of seconds
    index = {r.patch.index: i for i, r in enumerate(result.plan.rasters)}
    nodes = [2 * len(index)]
    for pid, rev in zip(order.order, order.reversed):
        i = index[int(pid)]
        nodes += [2 * i + 1, 2 * i] if rev else [2 * i, 2 * i + 1]
    nodes.append(2 * len(index))
    total = sum(cost[nodes[k], nodes[k + 1]] for k in range(0, len(nodes) - 1, 2))  # home, between, home
    assert order.total_cost == pytest.approx(total, rel=1e-9)


def test_a_run_on_two_processes_gives_the_outputs_of_one(small_scene, tmp_path):
    """`opl run` in a fresh process forks its helper (a test process has threads, so runs here are
    serial); plan, collisions, film and every CSV are the same either way."""
    import os
    import subprocess
    import sys

    outs = {}
    for helper in ("1", "0"):
        out = tmp_path / f"helper{helper}"
        env = dict(os.environ, OPL_HELPER=helper)
        subprocess.run([sys.executable, "-m", "opl", "run", str(small_scene), "--out", str(out), "--no-progress"],
                       check=True, env=env, capture_output=True)
        outs[helper] = out
    reports = {h: json.loads((o / "report.json").read_text()) for h, o in outs.items()}
    assert reports["1"]["timing_s"]["processes"] == 2
    assert reports["0"]["timing_s"]["processes"] == 1
    for name in ("trajectory.csv", "executed.csv", "coating.csv", "program.json"):
        assert (outs["1"] / name).read_bytes() == (outs["0"] / name).read_bytes(), name
    for r in reports.values():
        r.pop("timing_s")
        r.pop("outputs")
    assert reports["1"] == reports["0"]
    assert (outs["1"] / "film.png").stat().st_size > 0
    # the helper starts the recording once the motion is executed and adds the film at the end: the same
    # entities, rows and film colours as the recording written in one go
    from ..recording.readback import column, num_rows, read_chunks

    chunks = {h: read_chunks(o / "recording.rrd") for h, o in outs.items()}
    assert {k: num_rows(b) for k, b in chunks["1"].items()} == {k: num_rows(b) for k, b in chunks["0"].items()}
    colours = {h: np.array(column(c[("/world/part", False)], "Mesh3D:vertex_colors"), dtype=np.uint32)
               for h, c in chunks.items()}
    np.testing.assert_array_equal(colours["1"], colours["0"])
    from rerun.chunk import RrdReader

    assert len(RrdReader(outs["1"] / "recording.rrd").blueprints()) == 1, "the layout is stored when it starts"


def test_play_on_two_processes_gives_the_outputs_of_one(small_scene, small_run, tmp_path):
    """`opl play` shares out the collision check, the film and the outputs as `opl run` does."""
    import os
    import subprocess
    import sys

    outs = {}
    for helper in ("1", "0"):
        out = outs[helper] = tmp_path / f"play{helper}"
        subprocess.run([sys.executable, "-m", "opl", "play", str(small_run / "trajectory.csv"), "--scene",
                        str(small_scene), "--out", str(out), "--no-progress"],
                       check=True, env=dict(os.environ, OPL_HELPER=helper), capture_output=True)
    assert sorted(p.name for p in outs["1"].iterdir()) == sorted(
        ["executed.csv", "coating.csv", "report.json", "recording.rrd", "film.png", "thickness_histogram.png"])
    for name in ("executed.csv", "coating.csv"):
        assert (outs["1"] / name).read_bytes() == (outs["0"] / name).read_bytes(), name
    reports = {h: json.loads((o / "report.json").read_text()) for h, o in outs.items()}
    assert [r["timing_s"].pop("processes") for r in reports.values()] == [2, 1]
    assert {k: v for k, v in reports["1"].items() if k != "timing_s"} == \
        {k: v for k, v in reports["0"].items() if k != "timing_s"}
    from ..recording.readback import num_rows, read_chunks

    chunks = {h: read_chunks(o / "recording.rrd") for h, o in outs.items()}
    assert {k: num_rows(b) for k, b in chunks["1"].items()} == {k: num_rows(b) for k, b in chunks["0"].items()}
    assert not any(e.startswith("/world/path/planned") for e, _ in chunks["1"]), "a replay has no planned paths"


def test_a_run_that_fails_after_its_helper_started_the_recording_leaves_no_file(small_scene, tmp_path):
    """A fresh process runs with its helper; coating.csv (written last, by this process) fails: the started
    recording and the early CSVs are thrown away, the earlier run's file stays, and the error is one line."""
    import os

    from .conftest import run_patched

    out = tmp_path / "out"
    out.mkdir()
    (out / "recording.rrd").write_text("the earlier run's\n")
    done = run_patched(small_scene, out, (
        "import opl.run.outputs as o\n"
        "from opl.errors import GeometryError\n"
        "def boom(*a): raise GeometryError('coating.csv: simulated failure')\n"
        "o.write_coating_csv = boom"))
    assert done.returncode == 2, done.stderr
    assert "simulated failure" in done.stderr and "Traceback" not in done.stderr
    assert sorted(os.listdir(out)) == ["recording.rrd"]
    assert (out / "recording.rrd").read_text() == "the earlier run's\n"
