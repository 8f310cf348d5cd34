"""`opl play TRAJECTORY.csv --scene SCENE.toml`: execute an exported or hand-edited joint program."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("play", help="execute a trajectory CSV on the scene's part and predict the film")
    p.add_argument("trajectory", help="trajectory CSV (the header of trajectory.csv / executed.csv)")
    p.add_argument("--scene", required=True, help="scene file (TOML) with the part, gun and robot")
    p.add_argument("--out", help="output folder (default out/<scene name>/play/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-recording", action="store_true", help="skip recording.rrd")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..outputs import write_coating_csv, write_film_plots, write_json
    from ..pipeline import replay, robot_for
    from ..report import build_replay_report
    from ..robot.trajectory_csv import read_trajectory_csv, write_execution_csv
    from ..scene import load_scene

    scene = load_scene(args.scene)
    out_dir = Path(args.out) if args.out else Path("out") / scene.name / "play"
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    robot = robot_for(scene)
    trajectory = read_trajectory_csv(args.trajectory, robot)
    result = replay(scene, trajectory, robot, show_progress=not args.no_progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {
        "executed.csv": write_execution_csv(out_dir / "executed.csv", robot, result.execution),
        "coating.csv": write_coating_csv(out_dir / "coating.csv", result.coating),
    }
    written.update(write_film_plots(scene, result.part, result.coating, out_dir))
    if not args.no_recording:
        from ..outputs import recording_data
        from ..recording import write_recording

        data = recording_data(scene, robot, result.execution, result.samples, result.film_frames,
                              face_patch=[-1] * len(result.samples.faces),
                              paint_faces=result.samples.mask_from_source_faces(result.part.paint_mask))
        written["recording.rrd"] = write_recording(data, out_dir / "recording.rrd")
    report = build_replay_report(result, args.trajectory)
    report["outputs"] = sorted(list(written) + ["report.json"])
    write_json(out_dir / "report.json", report)
    th = report["thickness"]
    print(f"opl play {Path(args.trajectory).name} on {scene.name}: cycle {report['cycle_time_s']:.1f} s, film mean "
          f"{th['mean_mm']:.3f} mm, {100 * (th['within_tolerance_area_fraction'] or 0):.1f} % within "
          f"+-{100 * th['tolerance']:g} %, tracking max {report['tracking_error']['max_mm']:.3f} mm -> {out_dir}")
    return 0
