"""`opl plan SCENE.toml [--out DIR]`: plan the spray tool path of a scene and write it out.

Writes, each atomically, into DIR (default out/<scene name>/):

- toolpath.csv: one row per tool-path waypoint, in path order. Columns: segment (index), kind (stroke,
  turn, transition, approach, retreat), patch (-1 between patches), stroke (index within its patch, -1
  off strokes), point (index within the segment), x_mm, y_mm, z_mm (nozzle position, world frame),
  qx, qy, qz, qw (gun orientation, w >= 0; the rotation's columns are the footprint's long axis, the
  travel direction and the spray direction), spray_x, spray_y, spray_z (unit spray direction),
  speed_mm_s (commanded tool speed at the point on strokes, nan elsewhere), gun_on (0/1). Floats are written in
  Python's shortest round-trip form (`read_toolpath_csv` gives back the same numbers).
- plan.json: the plan's figures: patches, every candidate raster with its dc, ps, lm, G and time, the
  chosen one, spacing, sequence, lengths, stage times.
- plan.rrd: a rerun recording: the part coloured by patch (world/patches/<id>, unpainted faces under
  world/patches/unpainted), strokes coloured by patch (world/path/planned), gun-off moves in grey
  (world/path/moves), spray axes at the stroke starts (world/path/spray_axes), the home point.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from opl.io.atomic import atomic_open, atomic_path
from opl.errors import ConfigError

CSV_COLUMNS = ("segment", "kind", "patch", "stroke", "point", "x_mm", "y_mm", "z_mm", "qx", "qy", "qz", "qw",
               "spray_x", "spray_y", "spray_z", "speed_mm_s", "gun_on")


def add_parser(sub) -> None:
    p = sub.add_parser("plan", help="plan a scene's spray tool path (patches, strokes, order)")
    p.add_argument("scene", help="scene file (.toml)")
    p.add_argument("--out", metavar="DIR", help="output folder (default out/<scene name>/)")
    p.add_argument("--no-rrd", action="store_true", help="do not write the rerun recording plan.rrd")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(run=run)


# ------------------------------------------------------------------------------------------ csv


def _f(x: float) -> str:
    return repr(float(x))


def toolpath_rows(toolpath) -> list[list]:
    """CSV rows (without the header) of a ToolPath."""
    from scipy.spatial.transform import Rotation

    rows = []
    for i, seg in enumerate(toolpath.segments):
        quat = Rotation.from_matrix(seg.rotations).as_quat()  # x, y, z, w
        quat = np.where(quat[:, 3:4] < 0, -quat, quat)
        for k in range(len(seg.positions_mm)):
            p, q, z = seg.positions_mm[k], quat[k], seg.rotations[k, :, 2]
            v = seg.speed_mm_s if seg.profile_mm_s is None else seg.profile_mm_s[k]
            rows.append([i, seg.kind, seg.patch, seg.stroke, k, *map(_f, p), *map(_f, q), *map(_f, z),
                         _f(v), int(seg.gun_on)])
    return rows


def write_toolpath_csv(path, toolpath) -> Path:
    """Write toolpath.csv atomically (module docstring)."""
    path = Path(path)
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        w.writerows(toolpath_rows(toolpath))
    return path


def read_toolpath_csv(path):
    """Read a toolpath.csv back into a ToolPath (ConfigError naming the file and line on bad input)."""
    from scipy.spatial.transform import Rotation

    from opl.toolpath import SEGMENT_KINDS, Segment, ToolPath

    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    if not rows or tuple(rows[0]) != CSV_COLUMNS:
        raise ConfigError(f"{path.name}: line 1: header must be {','.join(CSV_COLUMNS)}")
    groups: dict[int, list] = {}
    for ln, row in enumerate(rows[1:], start=2):
        if len(row) != len(CSV_COLUMNS):
            raise ConfigError(f"{path.name}: line {ln}: {len(row)} columns, want {len(CSV_COLUMNS)}")
        try:
            seg, kind, patch, stroke = int(row[0]), row[1], int(row[2]), int(row[3])
            nums = [float(x) for x in row[5:16]]
            on = int(row[16])
        except ValueError as exc:
            raise ConfigError(f"{path.name}: line {ln}: {exc}") from None
        if kind not in SEGMENT_KINDS:
            raise ConfigError(f"{path.name}: line {ln}, column kind: {kind!r} is not one of {', '.join(SEGMENT_KINDS)}")
        groups.setdefault(seg, []).append((kind, patch, stroke, nums, on, ln))
    segments = []
    for seg in sorted(groups):
        g = groups[seg]
        kind, patch, stroke, _, on, ln = g[0]
        pos = np.array([x[3][0:3] for x in g])
        quat = np.array([x[3][3:7] for x in g])
        if not np.allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-6):
            raise ConfigError(f"{path.name}: segment {seg} (from line {ln}): quaternion qx..qw is not unit length")
        rot = Rotation.from_quat(quat).as_matrix()
        speeds = np.array([x[3][10] for x in g])
        varies = kind == "stroke" and np.isfinite(speeds).all() and np.ptp(speeds) > 0
        try:
            segments.append(Segment(kind, pos, rot, float(speeds.max()) if varies else speeds[0], bool(on), patch,
                                    stroke, speeds if varies else None))
        except ValueError as exc:
            raise ConfigError(f"{path.name}: segment {seg} (from line {ln}): {exc}") from None
    return ToolPath(tuple(segments))


# ---------------------------------------------------------------------------------------- rerun


def _colors(ids) -> np.ndarray:
    try:
        from opl.review.recording import patch_colors
    except ImportError:  # pragma: no cover
        ids = np.asarray(ids)
        h = (ids * 0.618033988749895) % 1.0
        out = np.zeros((len(ids), 4), dtype=np.uint8)
        out[:, 0] = 80 + 175 * h
        out[:, 1] = 80 + 175 * (1 - h)
        out[:, 2] = 160
        out[:, 3] = 255
        out[ids < 0] = (150, 150, 150, 255)
        return out
    return patch_colors(ids)


def write_recording(path, plan) -> Path:
    """plan.rrd: part by patch, planned strokes, gun-off moves, spray axes (module docstring)."""
    import rerun as rr

    path = Path(path)
    mesh = plan.part.mesh
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream("opl")
        try:
            rec.save(str(tmp))
            _log_plan(rec, plan, v, f)
            rec.flush()
        finally:
            rec.disconnect()  # closes the file (and writes its footer)
    return path


def _log_plan(rec, plan, v: np.ndarray, f: np.ndarray) -> None:
    import rerun as rr

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    ids = np.unique(plan.labels)
    for pid, color in zip(ids, _colors(ids)):
        faces = f[plan.labels == pid]
        used, inverse = np.unique(faces.ravel(), return_inverse=True)
        name = "unpainted" if pid < 0 else str(int(pid))
        rec.log(f"world/patches/{name}",
                rr.Mesh3D(vertex_positions=v[used], triangle_indices=inverse.reshape(-1, 3).astype(np.uint32),
                          albedo_factor=[int(c) for c in color]), static=True)
    strokes = plan.toolpath.strokes
    if strokes:
        rec.log("world/path/planned",
                rr.LineStrips3D([s.positions_mm for s in strokes], colors=_colors([s.patch for s in strokes]),
                                radii=1.5), static=True)
        starts = np.array([s.positions_mm[0] for s in strokes])
        axes = np.array([s.spray_axes[0] * plan.scene.standoff_mm for s in strokes])
        rec.log("world/path/spray_axes", rr.Arrows3D(origins=starts, vectors=axes, radii=1.0), static=True)
    moves = [s.positions_mm for s in plan.toolpath.segments if s.kind != "stroke"]
    if moves:
        rec.log("world/path/moves", rr.LineStrips3D(moves, colors=[150, 150, 150, 255], radii=0.6), static=True)
    rec.log("world/home", rr.Points3D([plan.scene.planning.home_mm], radii=8.0, colors=[255, 255, 255, 255]),
            static=True)


# ------------------------------------------------------------------------------------------ run


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    raise TypeError(type(o).__name__)


def _clean(o):
    """JSON has no inf/nan: write them as null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def run(args) -> int:
    from opl.planning.planner import plan
    from opl.scene import load_scene

    scene = load_scene(args.scene)
    out = Path(args.out) if args.out else Path("out") / scene.name
    result = plan(scene)
    write_toolpath_csv(out / "toolpath.csv", result.toolpath)
    summary = _clean(json.loads(json.dumps(result.summary(), default=_json_default)))
    with atomic_open(out / "plan.json", "w") as fh:
        json.dump(summary, fh, indent=1, sort_keys=True)
    if not args.no_rrd:
        write_recording(out / "plan.rrd", result)
    if args.json:
        print(json.dumps({k: summary[k] for k in ("scene", "strokes", "length_mm", "estimated_spray_time_s",
                                                   "timings_s")} | {"patches": len(result.patches), "out": str(out)},
                         sort_keys=True))
        return 0
    lengths = result.lengths_mm()
    print(f"scene {scene.name}: {int(result.part.paint_mask.sum())} of {result.part.n_faces} faces painted, "
          f"{result.part.painted_area_mm2 / 1e6:.3f} m^2")
    k = f"auto K = {result.patch_count.k}" if result.patch_count else f"K = {scene.planning.patches}"
    print(f"  patches    {len(result.patches)} ({scene.planning.segmentation}, {k})")
    print(f"  spacing    w {result.spacing.w_mm:.1f} mm, v {result.spacing.v_mm_s:.1f} mm/s, film {scene.coating.target_mm:g} mm "
          f"+-{scene.coating.tolerance:.0%}, raster ripple +-{scene.spacing_tolerance:.1%} ({result.spacing.method})")
    fit = result.speed_fit
    if fit is not None:
        v = list(fit.speeds_mm_s.values())
        print(f"  speeds     fitted {min(v):.0f}..{max(v):.0f} mm/s, {fit.profiled} varying along the stroke, "
              f"{len(fit.dropped)} stroke(s) dropped; predicted film "
              f"within tolerance {fit.before['within_tolerance_area_fraction']:.1%} -> "
              f"{fit.after['within_tolerance_area_fraction']:.1%} of the area (no robot, occlusion included)")
    leans = [f for f in result.reach_fixes if f.lean_rad is not None]
    tilts = [f for f in result.reach_fixes if f.tilt_rad is not None and f.lean_rad is None]
    if result.reach_fixes:
        print(f"  reach      {len(tilts)} stroke(s) tilted into reach, {len(leans)} leaned clear of the part "
              f"(within {math.degrees(scene.planning.max_gun_tilt_rad):g} deg), "
              f"{len(result.reach_fixes) - len(tilts) - len(leans)} left out (out of reach, or only with the "
              "arm in the part or itself)")
    print(f"  strokes    {result.n_strokes}, spray length {lengths.get('stroke', 0.0) / 1000:.2f} m, "
          f"estimated spray time {sum(r.best.time_s for r in result.rasters):.1f} s")
    print(f"  path       {result.toolpath.length_mm / 1000:.2f} m in total; order {result.sequence.order.tolist()} "
          f"({result.sequence.method}, {result.cost_kind} {result.sequence.total_cost:.0f})")
    print(f"  planned in {sum(result.timings_s.values()):.2f} s; wrote {out}/toolpath.csv, plan.json"
          + ("" if args.no_rrd else ", plan.rrd"))
    return 0
