"""Benchmark of the whole pipeline on the shipped scenes: film quality against the project's targets and
wall time against the painted cycle time (target: the chair at least 10x faster than its cycle, 2 cores).

    .venv/bin/python tools/bench_run.py [scene ...]      # default: panel seat chair
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: scene -> (tolerance the target is stated at, area fraction to reach)
TARGETS = {"panel": (0.05, 0.99), "seat": (0.10, 0.95), "chair": (0.10, 0.90)}


def main(argv: list[str]) -> int:
    from opl.cli import _import_quietly

    _import_quietly("pybullet")
    from opl.pipeline import run_scene
    from opl.scene import load_scene

    names = argv or list(TARGETS)
    rows = []
    for name in names:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        start = time.perf_counter()
        r = run_scene(scene, show_progress=False)
        wall = time.perf_counter() - start
        tol, goal = TARGETS.get(name, (scene.coating.tolerance, float("nan")))
        target = scene.coating.target_mm
        st = r.coating.statistics(r.plan.part.paint_mask, target_mm=target, tolerance_mm=tol * target)
        cycle = r.trajectory.duration_s
        rows.append((name, st.within_fraction, tol, goal, st.mean_mm, st.min_mm, st.max_mm,
                     r.coating.transfer_efficiency, len(r.joint_path.unreachable_strokes),
                     len(r.collisions.contacts), r.execution.max_tracking_error_mm, cycle, wall,
                     dict(r.clock.seconds)))
    print(f"{'scene':8} {'within':>8} {'band':>6} {'goal':>6} {'mean':>6} {'min':>6} {'max':>6} {'TE':>6} "
          f"{'unreach':>7} {'contact':>7} {'track':>8} {'cycle_s':>8} {'wall_s':>7} {'ratio':>6}")
    for n, w, tol, goal, mean, lo, hi, te, un, co, tr, cycle, wall, _ in rows:
        print(f"{n:8} {w:8.1%} {tol:6.0%} {goal:6.0%} {mean:6.3f} {lo:6.3f} {hi:6.3f} {te:6.1%} {un:7d} {co:7d} "
              f"{tr:8.3f} {cycle:8.1f} {wall:7.1f} {cycle / wall:5.1f}x")
    print("\nwall time per stage (s):")
    for n, *_, stages in rows:
        print(f"  {n:8} " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
