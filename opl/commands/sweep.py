"""`opl sweep SWEEP.toml --out DIR`: many scenes and settings at once, each case a normal run, on a local
process pool or a Ray cluster; DIR/sweep.csv and DIR/pareto.png compare them."""

from __future__ import annotations

import sys


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="many scenes and settings at once: one run per case, sweep.csv, pareto.png")
    p.add_argument("sweep", help="sweep file (TOML): scene or scenes, [grid], [zip]")
    p.add_argument("--out", required=True, help="output folder: cases/<case id>/, sweep.csv, pareto.png")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: a process pool on this machine (default); ray: Ray tasks (pip install 'opl[ray]')")
    p.add_argument("--workers", type=int, help="cases at once (default: one per core; ray: as the cluster schedules)")
    p.add_argument("--address", help="ray: the cluster to run on (e.g. auto, ray://head:10001; default a Ray "
                   "instance started here)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-recording", action="store_true", help="skip each case's recording.rrd")
    p.set_defaults(run=run)


def run(args) -> int:
    from opl.sweep.case import load_sweep
    from opl.sweep.runner import run_sweep

    sweep = load_sweep(args.sweep)
    result = run_sweep(sweep, args.out, backend=args.backend, workers=args.workers, address=args.address,
                       recording=not args.no_recording, show_progress=not args.no_progress)
    ok, failed = result.count("ok"), result.count("failed")
    print(f"opl sweep {sweep.source}: {len(result.tasks)} cases, {ok} finished "
          f"({result.count('ok', reused=True)} from an earlier sweep), {failed} failed")
    print(f"  {result.csv_path}")
    print(f"  {result.pareto_path}")
    for task in result.tasks:
        o = result.outcomes.get(task.case_id)
        if o is not None and o.status == "failed":
            print(f"  failed: {task.case_id}: {o.error}", file=sys.stderr)
            if o.bug_traceback:
                print(o.bug_traceback, file=sys.stderr)
    return 0
