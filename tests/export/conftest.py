"""A run of the small panel scene exported to RAPID (once per session), and a hand-made two-stroke
program that does not depend on the planner or the timing (for the golden file)."""

import importlib.util
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from opl.cli import main
from opl.export.program import build_program, read_run
from opl.io.trajectory_csv import write_trajectory_csv
from opl.robot.gun_off import GunOffMove
from opl.robot.kinematics import N_BRANCHES, forward_kinematics, inverse_kinematics, solve_pose
from opl.robot.model import irb52, pose_matrix
from opl.robot.trajectory import JointTrajectory
from opl.run.outputs import write_json

HERE = Path(__file__).resolve().parent
RATE_HZ = 250.0


def _small_scene_writer():
    spec = importlib.util.spec_from_file_location("pipeline_conftest", HERE.parent / "pipeline" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.write_small_scene


@pytest.fixture(scope="session")
def small_run_dir(tmp_path_factory) -> Path:
    """`opl run --export rapid` on the small panel scene: its folder (with small.mod)."""
    folder = tmp_path_factory.mktemp("export_run")
    scene = _small_scene_writer()(folder / "scene")
    out = folder / "out"
    assert main(["run", str(scene), "--out", str(out), "--no-progress", "--no-recording", "--export", "rapid"]) == 0
    return out


@pytest.fixture(scope="session")
def small_export(small_run_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export_rapid")
    assert main(["export", str(small_run_dir), "--format", "rapid", "--out", str(out)]) == 0
    (path,) = out.glob("*.mod")
    return path


@pytest.fixture(scope="session")
def small_program(small_run_dir):
    return read_run(small_run_dir)


def _branch(robot, pose, q) -> int:
    ik = inverse_kinematics(robot, pose[None])
    d = [np.abs((ik.joints[0, b] - q + math.pi) % (2 * math.pi) - math.pi).max() for b in range(N_BRANCHES)]
    return int(np.nanargmin(d))


def hand_made_run(folder: Path, name: str = "tiny panel") -> Path:
    """Two vertical 200 mm strokes at 200 mm/s in front of the robot, sampled at 4 ms by IK, joined by
    smooth joint moves from and to home; written as a run folder (trajectory.csv, program.json). The second
    is commanded at 250 mm/s, as if a joint limit had slowed the run to 200 mm/s along all of it."""
    robot = irb52()
    # spray +x (z), strokes along world z (y), the footprint across them (x)
    rot = np.column_stack([np.cross([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]), [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    speed, dt = 200.0, 1.0 / RATE_HZ
    lines = [((1000.0, -100.0, 900.0), (1000.0, -100.0, 1100.0)), ((1000.0, 100.0, 1100.0), (1000.0, 100.0, 900.0))]
    q_rows, gun, moves, strokes = [robot.home_q_rad], [False], [], []
    q_near = robot.home_q_rad
    for k, (a, b) in enumerate(lines):
        n = int(round(np.linalg.norm(np.subtract(b, a)) / speed * RATE_HZ)) + 1
        pts = np.linspace(a, b, n)
        qs = []
        for p in pts:
            q_near = solve_pose(robot, pose_matrix(rot, p), q_near=q_near)
            qs.append(q_near)
        # the move from the last row to the stroke's first: smoothstep in joint space, within half the speed limit
        q0, q1 = q_rows[-1], qs[0]
        steps = max(2, int(math.ceil(1.5 * np.max(np.abs(q1 - q0) / (0.5 * robot.velocity_rad_s)) * RATE_HZ)))
        s = np.arange(1, steps) / steps
        w = (3 * s**2 - 2 * s**3)[:, None]
        start = (len(q_rows) - 0.5) * dt
        q_rows += list(q0 + w * (q1 - q0))
        gun += [False] * (steps - 1)
        moves.append(GunOffMove(after_stroke=None if k == 0 else (0, k - 1), before_stroke=(0, k), segments=(),
                                start_s=start, duration_s=len(q_rows) * dt - start, waypoints=0))
        q_rows += qs
        gun += [True] * n
        strokes.append(SimpleNamespace(patch=0, stroke=k, branch=_branch(robot, pose_matrix(rot, pts[0]), qs[0]),
                                       flipped=False, speed_mm_s=speed + 50.0 * k,  # the 2nd run slower
                                       arc_mm=np.linspace(0.0, np.linalg.norm(np.subtract(b, a)), 21)))
    q0, q1 = q_rows[-1], robot.home_q_rad
    steps = max(2, int(math.ceil(1.5 * np.max(np.abs(q1 - q0) / (0.5 * robot.velocity_rad_s)) * RATE_HZ)))
    s = np.arange(1, steps + 1) / steps
    start = (len(q_rows) - 0.5) * dt
    q_rows += list(q0 + (3 * s**2 - 2 * s**3)[:, None] * (q1 - q0))
    gun += [False] * steps
    moves.append(GunOffMove(after_stroke=(0, 1), before_stroke=None, segments=(), start_s=start,
                            duration_s=(len(q_rows) - 1) * dt - start, waypoints=0))
    q = np.array(q_rows)
    poses = forward_kinematics(robot, q)
    traj = JointTrajectory(time_s=np.arange(len(q)) * dt, q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q),
                           gun_on=np.array(gun), patch=np.where(gun, 0, -1), tcp_position_mm=poses[:, :3, 3],
                           tcp_rotation=poses[:, :3, :3], sample_rate_hz=RATE_HZ, moves=tuple(moves))
    result = SimpleNamespace(trajectory=traj, robot=robot, joint_path=SimpleNamespace(strokes=tuple(strokes)),
                             scene=SimpleNamespace(name=name))
    folder.mkdir(parents=True, exist_ok=True)
    write_trajectory_csv(folder / "trajectory.csv", robot, traj)
    write_json(folder / "program.json", build_program(result))
    return folder
