"""`opl run SCENE.toml`: plan, time, execute and coat a scene; write CSVs, report, recording and plots."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from opl import trace
from opl.errors import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="the whole pipeline: plan -> robot -> execution -> film -> outputs")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("--out", help="output folder (default out/<scene name>/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-recording", action="store_true", help="skip recording.rrd")
    p.add_argument("--spawn", action="store_true", help="open the rerun viewer on the recording afterwards")
    p.add_argument("--export", metavar="FORMAT", help="also write the program for a controller into the run's "
                   "folder, as `opl export DIR --format FORMAT` does (rapid)")
    p.set_defaults(run=run)


def _collision_line(c: dict) -> str:
    line = f"{c['count']} contacts within {c['margin_mm']:g} mm"
    if c["count"]:
        line += f" at {c['samples_with_contact']} samples"
        if c["self_count"]:
            line += f" ({c['self_count']} of the arm with itself)"
    return line


def summary_lines(report: dict, out_dir: Path, whole_run_s: float | None = None) -> list[str]:
    th, thc, paint = report["thickness"], report["thickness_covered"], report["paint"]
    tol = th["tolerance"]

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.1f} %"

    rows = [
        ("cycle time", f"{report['cycle_time_s']:.1f} s (gun on {report['gun_on_time_s']:.1f} s)"),
        ("patches / strokes", f"{len(report['patches'])} / {sum(p['strokes'] for p in report['patches'])}"),
        ("tool path", f"{report['path_length_mm'] / 1000:.2f} m (spraying {report['spray_length_mm'] / 1000:.2f} m)"),
        ("film target", f"{th['target_mm']:g} mm +-{100 * tol:g} %"),
        ("film mean/min/max", f"{th['mean_mm']:.3f} / {th['min_mm']:.3f} / {th['max_mm']:.3f} mm (std {th['std_mm']:.3f})"),
        ("within tolerance", f"{pct(th['within_tolerance_area_fraction'])} of the area to paint, "
                             f"{pct(thc['within_tolerance_area_fraction'])} of the area covered"),
        ("unpainted", _unpainted_line(report.get("unpainted"))),
        ("paint", f"sprayed {paint['sprayed_mm3'] / 1000:.1f} cm3, deposited {paint['deposited_mm3'] / 1000:.1f} cm3, "
                  f"transfer efficiency {pct(paint['transfer_efficiency'])}"),
        ("tracking error", f"max {report['tracking_error']['max_mm']:.3f} mm, rms {report['tracking_error']['rms_mm']:.3f} mm"),
        ("joint limits used", f"velocity {pct(report['joints']['max_velocity_fraction'])}, "
                              f"acceleration {pct(report['joints']['max_acceleration_fraction'])}"
                              + _samples_over(report["joints"].get("sampled"))),
        ("part placed", _placement_line(report.get("placement"))),
        ("unreachable strokes", str(len(report["unreachable_strokes"]))),
        ("skipped strokes", str(len(report.get("skipped_strokes", ())))),
        ("slowed strokes", str(len(report["speed_shortfalls"]))),
        ("collisions", _collision_line(report["collisions"])),
        ("wall time", f"{report['timing_s']['total']:.1f} s plan to film ({report['timing_s']['cycle_to_wall_ratio']}x "
                      f"the cycle)" + ("" if whole_run_s is None else
                                       f"; {whole_run_s:.1f} s with start-up and outputs "
                                       f"({report['cycle_time_s'] / whole_run_s:.1f}x)")),
        ("outputs", str(out_dir)),
    ]
    width = max(len(k) for k, _ in rows)
    return [f"  {k:<{width}}  {v}" for k, v in rows]


def _unpainted_line(unpainted: dict | None) -> str:
    """How much of the faces to paint got no paint, and why (opl.review.unpainted)."""
    if not unpainted:
        return "-"
    if unpainted["area_mm2"] <= 0.0:
        return "none"
    return (f"{unpainted['area_mm2'] / 100:.0f} cm2 (out of reach {unpainted['unreachable_mm2'] / 100:.0f}, "
            f"strokes left out {unpainted['dropped_mm2'] / 100:.0f}, no stroke sprays it "
            f"{unpainted['hidden_mm2'] / 100:.0f})")


def _placement_line(placement: dict | None) -> str:
    if placement is None:
        return "-"
    x, y, z = placement["position_mm"]
    rx, ry, rz = placement["rotation_deg"]
    how = (f"auto: {placement['reachable_area_fraction']:.0%} of the faces to paint in reach"
           if placement["auto"] else "as given")
    return f"at [{x:.0f}, {y:.0f}, {z:.0f}] mm, turned [{rx:.0f}, {ry:.0f}, {rz:.0f}] deg ({how})"


def _samples_over(sampled: dict | None) -> str:
    """What the check on the trajectory's own samples found (finite differences)."""
    if sampled is None:
        return ""
    over = (sampled["samples_over_velocity_limit"] + sampled["samples_over_acceleration_limit"]
            + sampled.get("samples_over_position_limit", 0))
    return "; on the samples: " + ("none over" if over == 0 else f"{over} OVER THE LIMITS")


def run(args) -> int:
    from opl.cli import STARTED_S
    from opl.run.outputs import write_outputs
    from opl.run.pipeline import run_scene
    from opl.scene import load_scene

    scene = load_scene(args.scene)
    out_dir = Path(args.out) if args.out else Path("out") / scene.name
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    from opl.run.outputs import OutputFiles
    from opl.robot.model import robot_for
    from opl.commands import import_stages
    from opl.workers import Helper

    if args.export is not None:
        from opl.export import FORMATS

        if args.export not in FORMATS:  # before the run, not after it
            raise ConfigError(f"--export {args.export!r}: unknown; known: {', '.join(FORMATS)}")
    import_stages()  # first, so that the helper inherits the modules instead of importing them again
    with Helper.start() as helper:  # the second core: forked now, before any Embree or PyBullet state
        # the CSVs and the recording's motion, which the helper writes while the run goes on
        files = OutputFiles(out_dir, helper, robot_for(scene), scene, recording=not args.no_recording)
        try:
            trace.record("stage start-up", time.time() - (time.perf_counter() - STARTED_S))
            result = run_scene(scene, show_progress=not args.no_progress, helper=helper, on_stage=files)
            with trace.span("stage outputs"):
                written, report = write_outputs(result, out_dir, recording=not args.no_recording, helper=helper,
                                                files=files)
        except BaseException:
            files.discard()
            raise
    print(f"opl run {scene.name}:")
    print("\n".join(summary_lines(report, out_dir, time.perf_counter() - STARTED_S)))
    if args.export is not None:  # from the files just written, as `opl export` reads them
        from opl.commands.export import export_run

        print(f"  {'program':<19}  {export_run(out_dir, args.export, out_dir)}")
    for u in report["unreachable_strokes"][:10]:
        print(f"  unreachable: {u['reason']}", file=sys.stderr)
    for u in report["skipped_strokes"][:10]:
        print(f"  skipped: {u['reason']}", file=sys.stderr)
    if args.spawn and "recording.rrd" in written:
        from opl.commands.view import viewer_command
        import subprocess

        subprocess.Popen(viewer_command(written["recording.rrd"], False, None))
    return 0
