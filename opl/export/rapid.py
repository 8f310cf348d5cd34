"""ABB RAPID: a run's program (`opl.export.program.RunProgram`) as one RAPID module.

The module holds the gun as `PERS tooldata` (its tcp and load from the URDF, `opl.export.tool`), one
`speeddata` per stroke at its commanded tcp speed (a leg the run passes slower gets its own as `\\V`),
and PROCs called from `main`. Each stroke is `MoveL`s through its waypoints as robtargets in wobj0 (the
robot base frame): mm, the quaternion scalar first, confdata from the trajectory's own joints at that row
(`opl.export.confdata`), `ConfL \\On` so that the controller keeps that configuration; `z5` inside a
stroke, `fine` at its end. Gun-off transitions are `MoveAbsJ` through the run's joint waypoints (joint
targets, so the branch is exact), each move given the run's time for it (`\\T`), `fine` where a stroke
starts. The gun is switched with `SetDO` on a signal (gun style "setdo") or with RobotWare Paint's
`SetBrush` and `PaintL` (gun style "paint").

Before it writes, every robtarget as printed is solved again by our IK on the configuration its confdata
names and must land on the trajectory's joints (`check_targets`); one that does not is a KinematicsError.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opl.errors import ConfigError, KinematicsError
from opl.export.confdata import confdata, solve_confdata, solve_confdata_many
from opl.export.tool import gun_tool

SUFFIX = ".mod"
#: Lines of one PROC at most before the program is split (RoboDK's ABB post processor splits at 5000).
MAX_PROC_LINES = 5000
GUN_STYLES = ("setdo", "paint")
DEFAULT_GUN_SIGNAL = "doGunOn"
TOOL_NAME = "tGun"
#: The external axes' field of every target: no external axes (RAPID's "not used" value).
NO_EAX = "[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]"
#: A stroke leg the run passes this much slower than the stroke's speed gets its own tcp speed (MoveL \V).
SLOWED_FRACTION = 0.01
#: A robtarget re-solved on its confdata may land this far (rad) from the trajectory's joints.
CHECK_TOLERANCE_RAD = math.radians(0.01)
#: speeddata fields besides the tcp speed: reorientation (deg/s), external axes (mm/s, deg/s), as v1000's.
V_ORI_DEG_S, V_LEAX_MM_S, V_REAX_DEG_S = 500, 5000, 1000
ZONE_STROKE, ZONE_TRANSITION = "z5", "z20"
# Words RAPID keeps for itself that a scene's name could spell.
_RESERVED = {"module", "endmodule", "proc", "endproc", "const", "pers", "var", "if", "for", "while", "func",
             "trap", "main", "true", "false", "and", "or", "not", "div", "mod", "xor", "return", "goto"}


@dataclass(frozen=True)
class RapidOptions:
    """gun_style: "setdo" or "paint"; gun_signal: the digital output switching the gun (setdo);
    brush: the brush number each stroke sprays with (paint); max_proc_lines: split PROCs longer than that."""

    gun_style: str = "setdo"
    gun_signal: str = DEFAULT_GUN_SIGNAL
    brush: int = 1
    max_proc_lines: int = MAX_PROC_LINES

    def __post_init__(self) -> None:
        if self.gun_style not in GUN_STYLES:
            raise ConfigError(f"--gun-style {self.gun_style!r}: want one of {', '.join(GUN_STYLES)}")
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,31}", self.gun_signal or ""):
            raise ConfigError(f"--gun-signal {self.gun_signal!r}: not a RAPID name (a letter, then up to 31 "
                              "letters, digits or _)")
        if not (isinstance(self.brush, int) and 0 < self.brush < 1000):
            raise ConfigError(f"--brush {self.brush!r}: want an integer 1..999")
        if self.max_proc_lines < 20:
            raise ConfigError(f"max_proc_lines = {self.max_proc_lines} must be >= 20")


#: The options of this writer, under the name every writer gives them (`opl.export`).
Options = RapidOptions


def module_name(scene_name: str) -> str:
    """The scene's name as a RAPID identifier: letters, digits and _, a letter first, 32 characters at
    most, not a reserved word."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", str(scene_name))
    if not name or not name[0].isalpha():
        name = "P" + name
    name = name[:32]
    return "P" + name[:31] if name.lower() in _RESERVED else name


def _num(x: float, digits: int) -> str:
    text = f"{x:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _pos(p) -> str:
    return "[" + ",".join(_num(v, 4) for v in p) + "]"


def _quat(q) -> str:
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    return "[" + ",".join(_num(v, 9) for v in q) + "]"


def robtarget(position_mm, quaternion_wxyz, conf) -> str:
    return f"[{_pos(position_mm)},{_quat(quaternion_wxyz)},[{','.join(str(int(c)) for c in conf)}],{NO_EAX}]"


def jointtarget(q_rad) -> str:
    return "[[" + ",".join(_num(v, 5) for v in np.degrees(q_rad)) + f"],{NO_EAX}]"


def _printed_pose(position_mm, quaternion_wxyz) -> np.ndarray:
    """The (4, 4) base-frame pose a controller reads from a robtarget as printed here."""
    from scipy.spatial.transform import Rotation

    p = np.array([float(_num(v, 4)) for v in position_mm])
    q = np.asarray(quaternion_wxyz, dtype=float)
    q = np.array([float(_num(v, 9)) for v in q / np.linalg.norm(q)])
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat(q, scalar_first=True).as_matrix()
    t[:3, 3] = p
    return t


def check_targets(program, robot) -> float:
    """Solve every stroke waypoint as printed on its confdata with our IK and compare with the
    trajectory's joints at its row; returns the largest joint difference (rad). Raises KinematicsError
    naming the stroke and row where a target has no solution on its configuration or lands elsewhere."""
    traj = program.trajectory
    worst = 0.0
    for k, s in enumerate(program.data["strokes"]):
        rows = [w["row"] for w in s["waypoints"]]
        poses = np.array([_printed_pose(w["position_mm"], w["quaternion_wxyz"]) for w in s["waypoints"]])
        poses[:, :3, 3] += robot.base_position_mm
        confs = confdata(robot, traj.q[rows])
        try:
            q = solve_confdata_many(robot, poses, confs)
        except KinematicsError:  # again one by one, to name the row
            for row, pose, conf in zip(rows, poses, confs):
                try:
                    solve_confdata(robot, pose, conf)
                except KinematicsError as exc:
                    raise KinematicsError(f"{_stroke_name(k, s)}, trajectory row {row}: {exc}") from None
            raise
        d = np.abs(q - traj.q[rows]).max(axis=1)
        if d.max() > CHECK_TOLERANCE_RAD:
            i = int(np.argmax(d))
            raise KinematicsError(f"{_stroke_name(k, s)}, trajectory row {rows[i]}: the robtarget re-solved on its "
                                  f"confdata lands {math.degrees(d[i]):.4f} deg from the trajectory's joints")
        worst = max(worst, float(d.max()))
    return worst


def _stroke_name(k: int, s: dict) -> str:
    return f"stroke {k + 1} (patch {s['patch']}, stroke {s['stroke']})"


def _speed_name(k: int) -> str:
    return f"vStroke{k + 1}"


def _slowed(a: dict, b: dict, speed_mm_s: float) -> str | None:
    """The tcp speed (mm/s, as printed) at which the run passes from waypoint a to b where that is slower
    than the stroke's speed by more than SLOWED_FRACTION (a joint limit, or a stroke end at rest), else None."""
    length = math.dist(a["position_mm"], b["position_mm"])
    v = length / max(b["time_s"] - a["time_s"], 1e-9)
    return _num(v, 2) if v < (1.0 - SLOWED_FRACTION) * speed_mm_s else None


def _chunks(program, robot, options: RapidOptions) -> tuple[list[list[str]], dict[str, str]]:
    """The program body in pieces that a PROC may not split (the way to the first stroke with it, then
    each further transition with its stroke, then the way to the end), and the speeddata of slowed legs
    ({name: tcp speed}: PaintL takes no \\V, so in the paint style a slowed leg names its own)."""
    data, traj = program.data, program.trajectory
    tool = f"{TOOL_NAME} \\WObj:=wobj0"
    strokes, transitions = data["strokes"], data["transitions"]
    out: list[list[str]] = []
    slowed: dict[str, str] = {}
    for k, tr in enumerate(transitions):
        lines = []
        wps = tr["waypoints"]
        to = "the program's end" if tr["before_stroke"] is None else f"stroke {tr['before_stroke'] + 1}"
        lines.append(f"! gun off: to {to} ({tr['route']}, {tr['end_s'] - tr['start_s']:.3f} s)")
        if k == 0:  # from wherever the robot stands: to the program's first sample, no time given
            lines.append(f"MoveAbsJ {jointtarget(traj.q[wps[0]['row']])} \\NoEOffs, v1000, fine, {tool};")
        for i in range(1, len(wps)):
            zone = "fine" if i == len(wps) - 1 else ZONE_TRANSITION
            dt = wps[i]["time_s"] - wps[i - 1]["time_s"]
            lines.append(f"MoveAbsJ {jointtarget(traj.q[wps[i]['row']])} \\NoEOffs, vmax \\T:={_num(dt, 4)}, "
                         f"{zone}, {tool};")
        if k < len(strokes):
            s = strokes[k]
            pts = s["waypoints"]
            lines.append(f"! stroke {k + 1}: patch {s['patch']} stroke {s['stroke']}, {s['length_mm']:.1f} mm at "
                         f"{s['speed_mm_s']:.1f} mm/s, t = {s['start_s']:.3f}-{s['end_s']:.3f} s")
            if options.gun_style == "setdo":
                lines.append(f"SetDO {options.gun_signal}, 1;")
            else:
                lines.append(f"SetBrush {options.brush};")
            move = "MoveL" if options.gun_style == "setdo" else "PaintL"
            for i in range(1, len(pts)):
                w = pts[i]
                conf = confdata(robot, traj.q[w["row"]])[0]
                zone = "fine" if i == len(pts) - 1 else ZONE_STROKE
                speed, v = _speed_name(k), _slowed(pts[i - 1], w, s["speed_mm_s"])
                if v is not None and options.gun_style == "setdo":
                    speed += f" \\V:={v}"
                elif v is not None:
                    speed = f"{speed}_{v.replace('.', 'p')}"
                    slowed[speed] = v
                lines.append(f"{move} {robtarget(w['position_mm'], w['quaternion_wxyz'], conf)}, {speed}, "
                             f"{zone}, {tool};")
            lines.append(f"SetDO {options.gun_signal}, 0;" if options.gun_style == "setdo" else "SetBrush 0;")
        out.append(lines)
    # the first transition and the first stroke go together, as do the last stroke and the way to the end
    if len(out) > 1:
        out[0:2] = [out[0] + out[1]]
    return out, slowed


def rapid_module(program, robot, options: RapidOptions | None = None) -> str:
    """The RAPID module's text for a run's program (checked first: `check_targets`)."""
    options = options or RapidOptions()
    check_targets(program, robot)
    data = program.data
    name = module_name(data["scene"])
    tool = gun_tool(robot)
    chunks, slowed = _chunks(program, robot, options)
    procs: list[list[str]] = [[]]
    for chunk in chunks:
        if procs[-1] and len(procs[-1]) + len(chunk) > options.max_proc_lines - 2:
            procs.append([])
        procs[-1].extend(chunk)
    lines = [f"MODULE {name}",
             f"    ! {name}: {len(data['strokes'])} strokes, {data['duration_s']:.3f} s, written by opl export from "
             f"the run of scene {data['scene']!r}",
             "    ! targets in wobj0 (the robot base frame): mm, quaternions scalar first, confdata [cf1,cf4,cf6,cfx]",
             f"    PERS tooldata {TOOL_NAME} := [TRUE,[{_pos(tool.tcp_mm)},{_quat(tool.tcp_quaternion_wxyz)}],"
             f"[{_num(tool.mass_kg, 3)},{_pos(tool.cog_mm)},[1,0,0,0],0,0,0]];"]
    speeds = {_speed_name(k): _num(s["speed_mm_s"], 2) for k, s in enumerate(data["strokes"])} | slowed
    for name_, v in speeds.items():
        lines.append(f"    CONST speeddata {name_} := [{v},{V_ORI_DEG_S},{V_LEAX_MM_S},{V_REAX_DEG_S}];")
    lines += ["", "    PROC main()", "        ConfJ \\On;", "        ConfL \\On;"]
    lines.append(f"        SetDO {options.gun_signal}, 0;" if options.gun_style == "setdo" else "        SetBrush 0;")
    lines += [f"        Path{i + 1};" for i in range(len(procs))]
    lines.append("    ENDPROC")
    for i, body in enumerate(procs):
        lines += ["", f"    PROC Path{i + 1}()", *("        " + b for b in body), "    ENDPROC"]
    lines.append("ENDMODULE")
    return "\n".join(lines) + "\n"


def write(program, robot, out_dir, options: RapidOptions | None = None) -> Path:
    """Write DIR/<Name>.mod atomically; returns its path."""
    from opl.io.atomic import atomic_open

    text = rapid_module(program, robot, options)
    path = Path(out_dir) / f"{module_name(program.data['scene'])}{SUFFIX}"
    with atomic_open(path, "w", newline="\n") as fh:
        fh.write(text)
    return path
