"""program.json: a run's robot program as a controller program needs it, beside trajectory.csv.

Per stroke (in program order): its patch and stroke ids, IK branch, commanded `speed_mm_s`, its span in
trajectory.csv (`first_row`, `last_row`: 0-based data rows, the header not counted; `start_s`, `end_s`)
and its waypoints: trajectory.csv rows nearest the joint path's stroke samples (at most 10 mm apart), with
the row's time, tcp position (robot base frame, mm) and orientation (unit quaternion, scalar first).
Per gun-off transition (program start -> first stroke, between strokes, last stroke -> program end): the
strokes it joins (indices into `strokes`, null at the program's ends), its route and its joint waypoints
(rows where the joint path bends by more than TRANSITION_TOLERANCE_DEG from the chord between its
neighbours, plus its ends). Every waypoint is a trajectory.csv row, so the program's targets are the run's
own samples.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opl.errors import ConfigError

FORMAT = "opl-program"
VERSION = 1
#: Joint waypoints of a transition: rows where the joint path leaves the chord between kept rows by more.
TRANSITION_TOLERANCE_DEG = 0.5
#: What every stroke and transition of program.json holds (`read_run` checks).
STROKE_KEYS = ("patch", "stroke", "branch", "speed_mm_s", "length_mm", "start_s", "end_s", "first_row", "last_row",
               "waypoints")
TRANSITION_KEYS = ("after_stroke", "before_stroke", "route", "start_s", "end_s", "waypoints")
#: The files `opl export` reads from a run folder.
PROGRAM_FILE = "program.json"
TRAJECTORY_FILE = "trajectory.csv"


def _simplify(points: np.ndarray, tol: float) -> list[int]:
    """Indices of `points` (n, d) kept by Douglas-Peucker at tolerance tol (first and last always)."""
    keep = {0, len(points) - 1}
    stack = [(0, len(points) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = points[b] - points[a]
        rel = points[a + 1:b] - points[a]
        L2 = float(seg @ seg)
        t = np.clip(rel @ seg / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(rel))
        d = np.linalg.norm(rel - t[:, None] * seg, axis=1)
        k = int(np.argmax(d))
        if d[k] > tol:
            keep.add(a + 1 + k)
            stack += [(a, a + 1 + k), (a + 1 + k, b)]
    return sorted(keep)


def _stroke_rows(first: int, last: int, positions_mm: np.ndarray, dense_arc_mm: np.ndarray) -> list[int]:
    """Rows first..last nearest (by arc length fraction) the joint path's dense stroke samples."""
    p = positions_mm[first:last + 1]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if last == first or arc[-1] <= 0 or dense_arc_mm[-1] <= 0:
        return sorted({first, last})
    target = dense_arc_mm / dense_arc_mm[-1] * arc[-1]
    near = np.clip(np.searchsorted(arc, target), 0, len(arc) - 1)
    lower = np.clip(near - 1, 0, len(arc) - 1)
    near = np.where(np.abs(arc[lower] - target) <= np.abs(arc[near] - target), lower, near)
    return sorted({first, last, *(first + near).tolist()})


def _pose_rows(traj, base_mm, rows) -> list[dict]:
    q = traj.tcp_quaternion_xyzw
    return [{"row": int(i), "time_s": float(traj.time_s[i]),
             "position_mm": (traj.tcp_position_mm[i] - base_mm).tolist(),
             "quaternion_wxyz": [float(q[i, 3]), *q[i, :3].tolist()]} for i in rows]


def _joint_rows(traj, rows) -> list[dict]:
    return [{"row": int(i), "time_s": float(traj.time_s[i]), "q_rad": traj.q[i].tolist()} for i in rows]


def build_program(result) -> dict:
    """program.json's content for a RunResult of `opl run` (not a replay: it has no plan)."""
    traj, robot, jp = result.trajectory, result.robot, result.joint_path
    base = np.asarray(robot.base_position_mm, dtype=float)
    t, n = traj.time_s, len(traj.time_s)
    by_id = {(s.patch, s.stroke): s for s in jp.strokes}
    moves = list(traj.moves)
    # The program alternates gun-off moves and strokes: the strokes are those the moves name, in order.
    order = [m.before_stroke for m in moves if m.before_stroke is not None]
    strokes, spans = [], []
    for k, sid in enumerate(order):
        seg = by_id[sid]
        start = moves[k].start_s + moves[k].duration_s
        end = moves[k + 1].start_s if k + 1 < len(moves) else float(t[-1]) + 1.0
        inside = np.flatnonzero((t >= start - 1e-9) & (t < end - 1e-9))
        if inside.size == 0 or not traj.gun_on[inside].all():
            raise ConfigError(f"stroke {seg.stroke} of patch {seg.patch}: trajectory rows {start:.3f}-{end:.3f} s "
                              "are not all gun on (program and trajectory disagree)")
        first, last = int(inside[0]), int(inside[-1])
        spans.append((first, last))
        rows = _stroke_rows(first, last, traj.tcp_position_mm, seg.arc_mm)
        strokes.append({"patch": int(seg.patch), "stroke": int(seg.stroke), "branch": int(seg.branch),
                        "flipped": bool(seg.flipped), "speed_mm_s": float(seg.speed_mm_s),
                        "length_mm": float(seg.arc_mm[-1]), "start_s": float(t[first]), "end_s": float(t[last]),
                        "first_row": first, "last_row": last, "waypoints": _pose_rows(traj, base, rows)})
    transitions = []
    q_deg = np.degrees(traj.q)
    for k in range(len(spans) + 1):
        a = 0 if k == 0 else spans[k - 1][1]
        b = n - 1 if k == len(spans) else spans[k][0]
        rows = [a + i for i in _simplify(q_deg[a:b + 1], TRANSITION_TOLERANCE_DEG)]
        move = next((m for m in moves if (m.after_stroke, m.before_stroke) ==
                     (order[k - 1] if k else None, order[k] if k < len(order) else None)), None)
        transitions.append({"after_stroke": k - 1 if k else None, "before_stroke": k if k < len(spans) else None,
                            "route": move.route if move is not None else "direct",
                            "start_s": float(t[a]), "end_s": float(t[b]), "waypoints": _joint_rows(traj, rows)})
    return {"format": FORMAT, "version": VERSION, "scene": result.scene.name, "robot": robot.name,
            "base_position_mm": base.tolist(), "sample_rate_hz": float(traj.sample_rate_hz),
            "rows": n, "duration_s": float(t[-1]), "strokes": strokes, "transitions": transitions}


# --------------------------------------------------------------------------------------------------
# Reading a run folder back


@dataclass(frozen=True)
class RunProgram:
    """A run's program as `opl export` reads it: program.json (`data`), trajectory.csv (`trajectory`, a
    JointTrajectory; its tcp in the world frame), the robot it was made for, and where they came from."""

    data: dict
    trajectory: object
    robot: object
    folder: Path

    @property
    def scene(self) -> str:
        return str(self.data["scene"])


def _need(cond: bool, path: Path, what: str) -> None:
    if not cond:
        raise ConfigError(f"{path}: {what}")


def read_run(folder) -> RunProgram:
    """program.json and trajectory.csv of an `opl run` folder, checked against each other; a folder
    without them (not a run, or one from `opl play`) or with files that disagree is a one-line ConfigError."""
    from opl.io.trajectory_csv import read_trajectory_csv
    from opl.robot.model import irb52

    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"{folder}: not a folder (want the output folder of an `opl run`)")
    pj, tc = folder / PROGRAM_FILE, folder / TRAJECTORY_FILE
    missing = [p.name for p in (pj, tc) if not p.is_file()]
    if missing:
        raise ConfigError(f"{folder}: no {' or '.join(missing)}: not the output folder of an `opl run` "
                          "(opl play writes no program)")
    try:
        data = json.loads(pj.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{pj}: not JSON ({exc})") from None
    _need(isinstance(data, dict) and data.get("format") == FORMAT, pj, f"format is not {FORMAT!r}")
    _need(data.get("version") == VERSION, pj, f"version = {data.get('version')!r}: this opl reads {VERSION}")
    for key in ("scene", "robot", "base_position_mm", "rows", "strokes", "transitions"):
        _need(key in data, pj, f"key {key!r} missing")
    base = data["base_position_mm"]
    _need(isinstance(base, list) and len(base) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v)
                                                             for v in base), pj, f"base_position_mm = {base!r}")
    robot = irb52(base)
    _need(data["robot"] == robot.name, pj, f"robot = {data['robot']!r}: only {robot.name!r} is known")
    traj = read_trajectory_csv(tc, robot)
    _need(len(traj.time_s) == data["rows"], pj, f"rows = {data['rows']} but {tc.name} has {len(traj.time_s)} rows "
          "(files of different runs?)")
    _need(len(data["transitions"]) == len(data["strokes"]) + 1, pj,
          f"{len(data['transitions'])} transitions for {len(data['strokes'])} strokes (want one more)")
    for k, s in enumerate(data["strokes"]):
        missing = [key for key in STROKE_KEYS if not isinstance(s, dict) or key not in s]
        _need(not missing, pj, f"strokes[{k}]: key {missing[0] if missing else ''!r} missing")
        _need(isinstance(s["speed_mm_s"], (int, float)) and s["speed_mm_s"] > 0, pj,
              f"strokes[{k}]: speed_mm_s = {s['speed_mm_s']!r} must be > 0")
        for w in s.get("waypoints", ()):
            _check_row(pj, tc, traj, f"strokes[{k}]", w, robot)
        _need(len(s.get("waypoints", ())) >= 2, pj, f"strokes[{k}] has fewer than 2 waypoints")
    for k, tr in enumerate(data["transitions"]):
        missing = [key for key in TRANSITION_KEYS if not isinstance(tr, dict) or key not in tr]
        _need(not missing, pj, f"transitions[{k}]: key {missing[0] if missing else ''!r} missing")
        _need(len(tr["waypoints"]) >= 1, pj, f"transitions[{k}] has no waypoints")
        for w in tr.get("waypoints", ()):
            _check_row(pj, tc, traj, f"transitions[{k}]", w, robot, joints=True)
    return RunProgram(data=data, trajectory=traj, robot=robot, folder=folder)


def _check_row(pj: Path, tc: Path, traj, where: str, w: dict, robot, joints: bool = False) -> None:
    row = w.get("row")
    _need(isinstance(row, int) and 0 <= row < len(traj.time_s), pj, f"{where}: row = {row!r} is not a row of {tc.name}")
    _need(abs(float(w.get("time_s", math.nan)) - traj.time_s[row]) < 1e-9, pj,
          f"{where}: time_s = {w.get('time_s')!r} but {tc.name} row {row} is at {traj.time_s[row]!r} s")
    if joints:
        got = np.asarray(w.get("q_rad", ()), dtype=float)
        _need(got.shape == (6,) and np.abs(got - traj.q[row]).max() < 1e-9, pj,
              f"{where}: q_rad at row {row} differs from {tc.name}")
    else:
        quat = np.asarray(w.get("quaternion_wxyz", ()), dtype=float)
        _need(quat.shape == (4,) and abs(np.linalg.norm(quat) - 1.0) < 1e-6, pj,
              f"{where}: quaternion_wxyz at row {row} = {w.get('quaternion_wxyz')!r} is not a unit quaternion")
        got = np.asarray(w.get("position_mm", ()), dtype=float)
        want = traj.tcp_position_mm[row] - robot.base_position_mm
        _need(got.shape == (3,) and np.abs(got - want).max() < 1e-6, pj,
              f"{where}: position_mm at row {row} differs from {tc.name} by more than 1e-6 mm")
