"""Time the robot stage on a synthetic raster over a flat panel in front of the IRB 52. Prints rates.

    .venv/bin/python tools/bench_robot.py [--width 1000] [--height 600] [--spacing 50] [--speed 500]
                                          [--x 1100] [--z 1200] [--vertical]

The panel's centre is at (x, 0, z) mm on the gun's plane (the surface is a standoff further along +x),
with the gun spraying +x; strokes run along y (or z with --vertical).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from opl.robot.collision import check_collisions
from opl.robot.execution import DEFAULT_PHYSICS_RATE_HZ, execute
from opl.robot.joint_path import solve_toolpath
from opl.robot.kinematics import forward_kinematics, inverse_kinematics
from opl.robot.model import irb52
from opl.robot.synthetic import lifted_toolpath, raster_toolpath, straight_stroke
from opl.robot.timing import time_joint_path


def best_of(fn, repeats: int = 3):
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=float, default=1000.0)
    ap.add_argument("--height", type=float, default=600.0)
    ap.add_argument("--spacing", type=float, default=50.0)
    ap.add_argument("--speed", type=float, default=500.0)
    ap.add_argument("--x", type=float, default=1100.0)
    ap.add_argument("--z", type=float, default=1200.0)
    ap.add_argument("--standoff", type=float, default=200.0)
    ap.add_argument("--vertical", action="store_true")
    args = ap.parse_args()

    robot = irb52()
    panel = dict(centre_mm=(args.x, 0.0, args.z), width_mm=args.width, height_mm=args.height,
                 spacing_mm=args.spacing, speed_mm_s=args.speed)
    if args.vertical:
        panel.update(width_mm=args.height, height_mm=args.width, across=(0.0, 0.0, 1.0))
    toolpath = raster_toolpath([panel])
    n_strokes = len(toolpath.strokes)
    print(f"panel {args.width:.0f} x {args.height:.0f} mm at gun plane x = {args.x:.0f} mm, centre z = "
          f"{args.z:.0f} mm, {n_strokes} {'vertical' if args.vertical else 'horizontal'} strokes at "
          f"{args.speed:.0f} mm/s, spacing {args.spacing:.0f} mm")

    # Raw analytic IK: all eight branches of random reachable poses.
    rng = np.random.default_rng(0)
    q = robot.lower_rad + (robot.upper_rad - robot.lower_rad) * rng.random((20000, 6))
    poses = forward_kinematics(robot, q)
    t_ik, _ = best_of(lambda: inverse_kinematics(robot, poses))
    print(f"IK (8 branches per pose):     {len(poses) / t_ik:12,.0f} poses/s")
    t_fk, _ = best_of(lambda: forward_kinematics(robot, q))
    print(f"FK:                           {len(q) / t_fk:12,.0f} poses/s")

    t_solve, jp = best_of(lambda: solve_toolpath(robot, toolpath))
    n_dense = sum(len(s.q) for s in jp.segments)
    print(f"solve_toolpath:               {t_solve * 1e3:12.1f} ms  ({n_dense / t_solve:,.0f} dense samples/s, "
          f"{len(jp.unreachable_strokes)} unreachable strokes, branches {jp.patch_branches})")
    worst = min(min(s.limit_margin_rad, s.wrist_angle_rad) for s in jp.strokes)
    print(f"  closest approach to a joint limit or the wrist singularity: {np.degrees(worst):.1f} deg")

    t_time, tr = best_of(lambda: time_joint_path(robot, jp))
    print(f"time_joint_path:              {t_time * 1e3:12.1f} ms  for a {tr.duration_s:.2f} s program "
          f"({tr.duration_s / t_time:,.0f}x real time, {len(tr)} samples at {tr.sample_rate_hz:.0f} Hz, "
          f"gun on {100 * tr.gun_on.mean():.0f}% of the time, {len(tr.shortfalls)} speed shortfalls)")

    part = trimesh.creation.box(extents=(20.0, args.width + 400.0, args.height + 400.0))
    part.apply_translation((args.x + args.standoff + 10.0, 0.0, args.z))
    t_col, report = best_of(lambda: check_collisions(robot, tr.time_s, tr.q, part_mesh=part, floor=True), 1)
    print(f"check_collisions (every sample): {t_col * 1e3:9.1f} ms  ({len(tr) / t_col:,.0f} samples/s, "
          f"{len(report.samples)} samples with contacts)")

    t_checked, tr_checked = best_of(lambda: time_joint_path(robot, jp, part_mesh=part))
    print(f"time_joint_path + clearance:  {t_checked * 1e3:12.1f} ms  (gun-off moves checked against the panel, "
          f"{sum(m.contact_samples for m in tr_checked.moves)} contact samples left)")

    for rate in (DEFAULT_PHYSICS_RATE_HZ, 1000.0):
        log = execute(robot, tr, part_mesh=part, physics_rate_hz=rate)
        print(f"execute (PyBullet, {log.physics_rate_hz:4.0f} Hz):  {log.wall_time_s * 1e3:12.1f} ms  "
              f"({log.real_time_factor:,.1f}x real time)")
        print(f"  tracking error: max {log.max_tracking_error_mm:.4f} mm, RMS {log.rms_tracking_error_mm:.4f} mm; "
              f"gun on: max {log.max_tracking_error_gun_on_mm:.4f} mm, RMS {log.rms_tracking_error_gun_on_mm:.4f} mm")

    # Two strokes spraying down either side of a box on a table, joined as the planner joins patches:
    # the planned 100 mm lift hits the box, the re-planned move goes over it.
    a = straight_stroke((1100.0, -550.0, 700.0), (1100.0, -250.0, 700.0), (0.0, 0.0, -1.0), patch=0)
    b = straight_stroke((1100.0, 250.0, 700.0), (1100.0, 550.0, 700.0), (0.0, 0.0, -1.0), patch=1)
    jp2 = solve_toolpath(robot, lifted_toolpath([a, b], (800.0, 0.0, 1100.0), 100.0))
    table = trimesh.creation.box(extents=(600.0, 1400.0, 20.0))
    table.apply_translation((1100.0, 0.0, 490.0))
    box = trimesh.creation.box(extents=(300.0, 300.0, 320.0))
    box.apply_translation((1100.0, 0.0, 660.0))
    obstacle = trimesh.util.concatenate([table, box])
    t_plain, plain = best_of(lambda: time_joint_path(robot, jp2))
    t_box, over = best_of(lambda: time_joint_path(robot, jp2, part_mesh=obstacle))
    hits = [check_collisions(robot, x.time_s, x.q, part_mesh=obstacle) for x in (plain, over)]
    print(f"box between two strokes:      {t_plain * 1e3:9.1f} ms planned ({len(hits[0].samples)} samples in contact), "
          f"{t_box * 1e3:.1f} ms re-planned ({len(hits[1].samples)}, route {over.moves[1].route!r}, "
          f"cycle {plain.duration_s:.2f} -> {over.duration_s:.2f} s)")


if __name__ == "__main__":
    main()
