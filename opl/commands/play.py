"""`opl play TRAJECTORY.csv --scene SCENE.toml`: execute an exported or hand-edited joint program."""

from __future__ import annotations

from pathlib import Path

from opl.errors import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("play", help="execute a trajectory CSV on the scene's part and predict the film")
    p.add_argument("trajectory", help="trajectory CSV (the header of trajectory.csv / executed.csv)")
    p.add_argument("--scene", required=True, help="scene file (TOML) with the part, gun and robot")
    p.add_argument("--out", help="output folder (default out/<scene name>/play/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-recording", action="store_true", help="skip recording.rrd")
    p.set_defaults(run=run)


def run(args) -> int:
    from opl.run.outputs import OutputFiles, write_outputs
    from opl.robot.model import robot_for
    from opl.commands import import_stages
    from opl.run.pipeline import replay
    from opl.review.report import build_replay_report
    from opl.io.trajectory_csv import read_trajectory_csv
    from opl.scene import load_scene
    from opl.workers import Helper

    scene = load_scene(args.scene)
    out_dir = Path(args.out) if args.out else Path("out") / scene.name / "play"
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    robot = robot_for(scene)
    trajectory = read_trajectory_csv(args.trajectory, robot)
    import_stages()  # first, so that the helper inherits the modules instead of importing them again
    with Helper.start() as helper:  # as `opl run`: the collision check, half the film and the outputs
        files = OutputFiles(out_dir, helper, robot, scene, recording=not args.no_recording)
        try:
            result = replay(scene, trajectory, robot, show_progress=not args.no_progress, helper=helper,
                            on_stage=files)
            _, report = write_outputs(result, out_dir, recording=not args.no_recording, helper=helper, files=files,
                                      report_of=lambda r: build_replay_report(r, args.trajectory))
        except BaseException:
            files.discard()
            raise
    th = report["thickness"]
    print(f"opl play {Path(args.trajectory).name} on {scene.name}: cycle {report['cycle_time_s']:.1f} s, film mean "
          f"{th['mean_mm']:.3f} mm, {100 * (th['within_tolerance_area_fraction'] or 0):.1f} % within "
          f"+-{100 * th['tolerance']:g} %, tracking max {report['tracking_error']['max_mm']:.3f} mm -> {out_dir}")
    return 0
