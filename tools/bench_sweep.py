"""Benchmark of `opl sweep`: cases per minute on the local pool with 1 and with 2 workers (target on a
2-core machine: 2 workers at least 1.7x one), and the Ray backend's overhead per case against the pool.

    .venv/bin/python tools/bench_sweep.py [--scene scenes/panel.toml] [--cases 4] [--no-ray]

The sweep varies `planning.seed` over --cases values on the scene (cases of about the same cost), each
measurement into a fresh folder (no case reused), without recordings. The pool's time includes starting
its workers; Ray's start (`ray.init`, a local instance) is timed apart from its cases. Run it on an idle
machine: other processes on the cores make every figure, and the ratio most of all, worse (the CPU
time per case, of this process and the pool's workers, says whether the pool itself costs more).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def _cpu_s() -> float:
    """CPU time of this process and of its children that have ended (the pool's workers), s."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def timed_sweep(sweep_file: Path, backend: str, workers: int) -> tuple[float, int, float]:
    """Wall time (s) of a sweep into a fresh folder, how many cases finished, and the CPU time it took
    here and in the pool's workers (s; Ray's workers are not this process's children: not counted)."""
    from opl.sweep.case import load_sweep
    from opl.sweep.runner import run_sweep

    with tempfile.TemporaryDirectory(prefix="opl-bench-sweep-") as out:
        start, cpu = time.perf_counter(), _cpu_s()
        result = run_sweep(load_sweep(sweep_file), out, backend=backend, workers=workers, show_progress=False)
        wall, cpu = time.perf_counter() - start, _cpu_s() - cpu
    failed = [o.error for o in result.outcomes.values() if o.status != "ok"]
    if failed:
        raise SystemExit(f"bench_sweep: {len(failed)} cases failed, e.g. {failed[0]}")
    return wall, result.count("ok"), cpu


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench_sweep", description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "panel.toml"), help="scene file (default the panel)")
    parser.add_argument("--cases", type=int, default=4, help="cases in the sweep (default 4)")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray backend")
    args = parser.parse_args(argv)
    scene = Path(args.scene).resolve()
    with tempfile.TemporaryDirectory(prefix="opl-bench-sweep-in-") as folder:
        sweep_file = Path(folder) / "bench.toml"
        seeds = ", ".join(str(i) for i in range(args.cases))
        sweep_file.write_text(f'scene = "{scene}"\n\n[grid]\n"planning.seed" = [{seeds}]\n')
        print(f"bench_sweep: {args.cases} cases of {scene.name} (planning.seed), {os.cpu_count()} cores, "
              f"load average {os.getloadavg()[0]:.2f} at the start")
        rows = []
        one, n, cpu = timed_sweep(sweep_file, "local", 1)
        rows.append(("local, 1 worker", one, n, cpu))
        two, n, cpu = timed_sweep(sweep_file, "local", 2)
        rows.append(("local, 2 workers", two, n, cpu))
        ray_row = None
        if not args.no_ray:
            import ray

            from opl.sweep.backends import start_ray

            start = time.perf_counter()
            start_ray(2)  # as `opl sweep --backend ray --workers 2` starts it (and then uses it)
            init_s = time.perf_counter() - start
            try:
                wall, n, _ = timed_sweep(sweep_file, "ray", 2)
            finally:
                ray.shutdown()
            rows.append(("ray, 2 workers", wall, n, None))
            ray_row = (init_s, wall)
    print(f"  {'backend':<18} {'wall_s':>8} {'cases':>6} {'cases/min':>10} {'cpu_s/case':>11}")
    for name, wall, n, cpu in rows:
        shown = "-" if cpu is None else f"{cpu / n:.2f}"
        print(f"  {name:<18} {wall:>8.1f} {n:>6} {60.0 * n / wall:>10.2f} {shown:>11}")
    ratio = one / two
    print(f"  2 workers / 1 worker: {ratio:.2f}x cases per minute (target >= 1.7x: "
          f"{'met' if ratio >= 1.7 else 'NOT met'})")
    if ray_row is not None:
        init_s, wall = ray_row
        print(f"  ray: start {init_s:.1f} s (once per sweep), then {(wall - two) / args.cases:+.2f} s per case "
              f"against the local pool ({wall / two:.2f}x its wall time)")
    print(f"  load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
