"""The RAPID module read back by our parser is the run: every robtarget re-solved by our IK on its
confdata lands on the trajectory.csv row it came from, the gun-on stretches are the strokes, the
program's own time is the trajectory's; a golden file holds a hand-made program's module."""

import json
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from opl.errors import ConfigError, KinematicsError
from opl.export.program import read_run
from opl.export.rapid import RapidOptions, module_name, rapid_module
from opl.export.rapid_parse import GunSwitch, Move, parse_rapid, read_rapid
from opl.export.tool import gun_tool
from opl.export.verify import prove
from opl.robot.model import OPW_FLANGE_TO_LINK6, irb52

from .conftest import hand_made_run

GOLDEN = Path(__file__).parent / "golden" / "tiny_panel.mod"


def test_every_robtarget_re_solves_onto_the_trajectory(small_export, small_program):
    proof = prove(read_rapid(small_export), small_program, small_program.robot)
    strokes = small_program.data["strokes"]
    assert proof.strokes == len(strokes) > 0
    assert proof.targets == sum(len(s["waypoints"]) - 1 for s in strokes)
    assert proof.max_position_error_mm <= 0.05
    assert proof.max_angle_error_deg <= 0.01
    assert proof.max_joint_error_deg <= 0.01
    assert proof.quadrants_ok


def test_program_time_from_the_text_is_the_trajectorys(small_export, small_program):
    proof = prove(read_rapid(small_export), small_program, small_program.robot)
    assert proof.time_error <= 0.02, (proof.program_time_s, proof.trajectory_time_s)
    assert proof.moves_over_limit == 0  # every timed joint move is one the joints can make


def test_gun_on_stretches_are_the_strokes_at_their_speeds(small_export, small_program):
    module = read_rapid(small_export)
    order = module.run_order()
    switches = [x.value for x in order if isinstance(x, GunSwitch)]
    strokes = small_program.data["strokes"]
    assert switches == [0] + [1, 0] * len(strokes)
    speeds = [m.speed for m in order if isinstance(m, Move) and m.kind == "MoveL"]
    for k, s in enumerate(strokes):
        assert module.speeds[f"vStroke{k + 1}"][0] == pytest.approx(s["speed_mm_s"], abs=0.005)
        assert f"vStroke{k + 1}" in speeds
    # strokes run z5 inside, fine at their ends; a stroke starts from a fine joint target
    moves = [x for x in order if isinstance(x, Move)]
    for i, m in enumerate(moves):
        if m.kind == "MoveL":
            last = i + 1 == len(moves) or moves[i + 1].kind != "MoveL"
            assert m.zone == ("fine" if last else "z5")
        elif i + 1 < len(moves) and moves[i + 1].kind == "MoveL":
            assert m.zone == "fine"


def test_program_json_has_the_strokes_with_units(small_run_dir, small_program):
    data = json.loads((small_run_dir / "program.json").read_text())
    report = json.loads((small_run_dir / "report.json").read_text())
    assert "program.json" in report["outputs"]
    s = data["strokes"][0]
    assert {"patch", "stroke", "branch", "speed_mm_s", "length_mm", "start_s", "end_s", "first_row", "last_row",
            "waypoints"} <= set(s)
    assert set(s["waypoints"][0]) == {"row", "time_s", "position_mm", "quaternion_wxyz"}
    assert set(data["transitions"][0]["waypoints"][0]) == {"row", "time_s", "q_rad"}
    traj = small_program.trajectory
    gun_rows = np.flatnonzero(traj.gun_on)
    spans = np.concatenate([np.arange(s["first_row"], s["last_row"] + 1) for s in data["strokes"]])
    assert np.array_equal(spans, gun_rows)  # the strokes' rows are exactly the gun-on rows
    for s in data["strokes"]:  # waypoints at most a stroke sample step (10 mm) and one row apart
        p = np.array([w["position_mm"] for w in s["waypoints"]])
        assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 10.0 + s["speed_mm_s"] / data["sample_rate_hz"]


def test_program_json_strokes_are_the_reports(small_run_dir):
    data = json.loads((small_run_dir / "program.json").read_text())
    report = json.loads((small_run_dir / "report.json").read_text())
    run = sum(p["strokes"] for p in report["patches"]) - len(report["unreachable_strokes"]) - len(
        report["skipped_strokes"])
    assert len(data["strokes"]) == run
    rows = sum(s["last_row"] - s["first_row"] + 1 for s in data["strokes"])  # the gun-on samples, 4 ms each
    assert rows / data["sample_rate_hz"] == pytest.approx(report["gun_on_time_s"], abs=1e-6)
    assert data["duration_s"] == pytest.approx(report["cycle_time_s"], abs=1e-9)


def test_tooldata_is_the_urdf_gun_on_the_flange():
    robot = irb52()
    tool = gun_tool(robot)
    want = OPW_FLANGE_TO_LINK6 @ robot.flange_to_tcp  # the model's own constants
    assert np.allclose(tool.tcp_mm, want[:3, 3], atol=1e-9)
    assert tool.mass_kg == pytest.approx(2.0 + 0.5 + 0.001)
    w, x, y, z = tool.tcp_quaternion_wxyz
    assert math.isclose(w, math.cos(math.pi / 8)) and math.isclose(y, -math.sin(math.pi / 8))  # 45 deg about y


def test_a_long_program_splits_into_procs_called_from_main(small_program):
    def moves(module):
        return [(m.kind, m.target, m.speed, m.time_s, m.zone) for m in module.run_order() if isinstance(m, Move)]

    whole = parse_rapid(rapid_module(small_program, small_program.robot))
    text = rapid_module(small_program, small_program.robot, RapidOptions(max_proc_lines=100))
    split = parse_rapid(text)
    assert list(whole.procs) == ["main", "Path1"] and len(split.procs) >= 3
    assert split.procs["main"][-(len(split.procs) - 1):] == [("call", f"Path{i}") for i in range(1, len(split.procs))]
    assert moves(whole) == moves(split)


def test_paint_style_switches_the_brush_and_paints(small_program):
    text = rapid_module(small_program, small_program.robot, RapidOptions(gun_style="paint", brush=3))
    module = parse_rapid(text)
    order = module.run_order()
    assert "SetDO" not in text and "MoveL " not in text
    assert [x.value for x in order if isinstance(x, GunSwitch)] == [0] + [3, 0] * len(small_program.data["strokes"])
    assert prove(module, small_program, small_program.robot).max_position_error_mm <= 0.05


def test_golden_hand_made_program(tmp_path):
    folder = hand_made_run(tmp_path / "run")
    program = read_run(folder)
    text = rapid_module(program, program.robot)
    if os.environ.get("OPL_UPDATE_GOLDEN"):
        GOLDEN.write_text(text)
    assert text == GOLDEN.read_text(), "the RAPID output changed: review it, then OPL_UPDATE_GOLDEN=1"
    proof = prove(parse_rapid(text), program, program.robot)
    assert proof.max_position_error_mm <= 0.05 and proof.time_error <= 0.02 and proof.strokes == 2
    assert "vStroke2 \\V:=200," in text  # the second stroke ran slower than commanded
    paint = rapid_module(program, program.robot, RapidOptions(gun_style="paint"))
    assert "CONST speeddata vStroke2_200 := [200," in paint and "\\V" not in paint  # PaintL takes no \\V
    assert prove(parse_rapid(paint), program, program.robot).time_error <= 1e-3


@pytest.mark.parametrize("scene, name", [("panel", "panel"), ("tiny panel", "tiny_panel"), ("3d-chair", "P3d_chair"),
                                          ("main", "Pmain"), ("x" * 40, "x" * 32)])
def test_module_name_is_a_rapid_identifier(scene, name):
    assert module_name(scene) == name


def test_a_target_the_ik_cannot_re_solve_is_one_error(small_program):
    data = json.loads(json.dumps(small_program.data))
    w = data["strokes"][0]["waypoints"][3]
    w["position_mm"] = [v + 5000.0 for v in w["position_mm"]]  # far out of reach
    with pytest.raises(KinematicsError, match=r"^stroke 1 \(patch \d+, stroke \d+\), trajectory row \d+: pose at"):
        rapid_module(replace(small_program, data=data), small_program.robot)


@pytest.mark.parametrize("text, message", [
    ("MODULE m\nPROC main()\nMoveJ p1, v100, z5, tool0;\nENDPROC\nENDMODULE\n", "m.mod:3: instruction 'MoveJ'"),
    ("MODULE m\nPROC main()\nMoveL [[1,2],[3]], v100, z5, tool0\nENDPROC\nENDMODULE\n", "m.mod:3: statement without"),
    ("MODULE m\nPROC main()\nMoveL [[1,2,,], v100, z5, tool0;\nENDPROC\nENDMODULE\n", "m.mod:3: expected a number"),
    ("MODULE m\nENDMODULE\n", "no PROC main"),
    ("MODULE m\nPROC main()\nPath9;\nENDPROC\nENDMODULE\n", "PROC Path9 called but not defined"),
])
def test_parser_refuses_what_it_does_not_know(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_rapid(text, "m.mod").run_order()
