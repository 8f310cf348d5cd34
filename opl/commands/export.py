"""`opl export RUN_DIR --format rapid --out DIR`: a run's program for a robot controller."""

from __future__ import annotations

import importlib
from pathlib import Path

from opl.errors import ConfigError


def add_parser(sub) -> None:
    from opl.export import FORMATS
    from opl.export.rapid import DEFAULT_GUN_SIGNAL, GUN_STYLES

    p = sub.add_parser("export", help="write a run's program for a robot controller (ABB RAPID)")
    p.add_argument("run_dir", help="output folder of an `opl run` (with trajectory.csv and program.json)")
    p.add_argument("--format", default="rapid", help=f"controller language: {', '.join(FORMATS)} (default rapid)")
    p.add_argument("--out", help="folder to write the program into (default RUN_DIR)")
    p.add_argument("--gun-style", default="setdo", help=f"how the gun is switched: {', '.join(GUN_STYLES)} "
                   "(SetDO on a signal, or RobotWare Paint's SetBrush and PaintL; default setdo)")
    p.add_argument("--gun-signal", default=DEFAULT_GUN_SIGNAL, help=f"digital output of the gun (default "
                   f"{DEFAULT_GUN_SIGNAL})")
    p.add_argument("--brush", type=int, default=1, help="brush number of every stroke (--gun-style paint; default 1)")
    p.set_defaults(run=run)


def export_run(run_dir, fmt: str, out_dir, **options) -> Path:
    """Write the program of the run in run_dir in format fmt into out_dir; returns the file's path."""
    from opl.export import FORMATS
    from opl.export.program import read_run

    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: unknown; known: {', '.join(FORMATS)}")
    writer = importlib.import_module(FORMATS[fmt])
    opts = writer.Options(**options)
    program = read_run(run_dir)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    return writer.write(program, program.robot, out_dir, opts)


def run(args) -> int:
    path = export_run(args.run_dir, args.format, args.out or args.run_dir, gun_style=args.gun_style,
                      gun_signal=args.gun_signal, brush=args.brush)
    print(f"opl export {args.format}: {path}")
    return 0
