"""Benchmark of the whole pipeline on the shipped scenes: film quality against the project's targets and
wall time against the painted cycle time (target: the chair at least 10x faster than its cycle, 2 cores).

    .venv/bin/python tools/bench_run.py [--edge-strokes on|off] [--no-cli] [scene ...]
    # default: panel seat chair corner

The pipeline runs with a helper process, as in `opl run` (opl.workers; OPL_HELPER=0 for one process).
Besides the pipeline's wall time (what `opl run` prints: plan to film), each scene is also run end to end
as `opl run SCENE --out TMP --no-progress` in a fresh process (start-up, imports and writing every output
included: the `cli_s` column), and the trajectory.csv it wrote is replayed with `opl play` (`play_s`);
--no-cli skips both.

Scenes with sharp external edges (opl.planning.edges, the scene's [planning] edge_dihedral_max_deg) also get the
film within the band of EDGE_BAND_MM beside those edges ("edge band"); --edge-strokes overrides the
scenes' `edge_strokes` key, to compare the two.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: scene -> (tolerance the target is stated at, area fraction to reach)
TARGETS = {"panel": (0.05, 0.99), "seat": (0.10, 0.95), "chair": (0.10, 0.90), "corner": (0.10, 0.90)}
#: The edge band: painted faces whose centre lies within this of a sharp edge (about a footprint's width).
EDGE_BAND_MM = 150.0


def main(argv: list[str]) -> int:
    from opl.cli import _import_quietly

    _import_quietly("pybullet")
    from opl.planning.edges import faces_near_edges, sharp_edges
    from opl.run.pipeline import run_scene
    from opl.scene import load_scene
    from opl.workers import Helper

    helper = Helper.start()  # as `opl run` does: forked before any ray cast, here shared by every scene

    parser = argparse.ArgumentParser(prog="bench_run", description=__doc__.split("\n")[0])
    parser.add_argument("--edge-strokes", choices=("on", "off"), help="override the scenes' edge_strokes")
    parser.add_argument("--no-cli", action="store_true", help="skip the end-to-end `opl run` timing")
    parser.add_argument("scenes", nargs="*", help=f"scene names under scenes/ (default: {' '.join(TARGETS)})")
    args = parser.parse_args(argv)
    edge_override = None if args.edge_strokes is None else args.edge_strokes == "on"
    names = args.scenes or list(TARGETS)
    for name in names:
        if not (ROOT / "scenes" / f"{name}.toml").is_file():
            parser.error(f"scene {name!r}: no scenes/{name}.toml")
    rows, bands = [], []
    for name in names:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        if edge_override is not None:
            scene = scene.with_planning(edge_strokes=edge_override)
        start = time.perf_counter()
        r = run_scene(scene, show_progress=False, helper=helper)
        wall = time.perf_counter() - start
        tol, goal = TARGETS.get(name, (scene.coating.tolerance, float("nan")))
        target = scene.coating.target_mm
        st = r.coating.statistics(r.plan.part.paint_mask, target_mm=target, tolerance_mm=tol * target)
        cycle = r.trajectory.duration_s
        part = r.plan.part
        edges = sharp_edges(part, None, scene.planning.edge_dihedral_max_rad, scene.planning.edge_min_length_mm)
        band = faces_near_edges(part, edges, EDGE_BAND_MM)
        if band.any():
            bst = r.coating.statistics(band, target_mm=target, tolerance_mm=tol * target)
            bands.append((name, scene.planning.edge_strokes, len(edges), bst.within_fraction, st.within_fraction,
                          bst.mean_mm, bst.min_mm, bst.max_mm, r.plan.timings_s.get("edges", 0.0),
                          sum(r.plan.timings_s.values())))
        cli, play = (math.nan, math.nan) if args.no_cli or edge_override is not None else cli_seconds(name)
        rows.append((name, st.within_fraction, tol, goal, st.mean_mm, st.min_mm, st.max_mm,
                     r.coating.transfer_efficiency, len(r.joint_path.unreachable_strokes),
                     len(r.collisions.contacts), r.execution.max_tracking_error_mm, cycle, wall, cli, play,
                     dict(r.clock.seconds)))
    print(f"{'scene':8} {'within':>8} {'band':>6} {'goal':>6} {'mean':>6} {'min':>6} {'max':>6} {'TE':>6} "
          f"{'unreach':>7} {'contact':>7} {'track':>8} {'cycle_s':>8} {'wall_s':>7} {'ratio':>6} {'cli_s':>6} "
          f"{'ratio':>6} {'play_s':>6} {'ratio':>6}")
    for n, w, tol, goal, mean, lo, hi, te, un, co, tr, cycle, wall, cli, play, _ in rows:
        print(f"{n:8} {w:8.1%} {tol:6.0%} {goal:6.0%} {mean:6.3f} {lo:6.3f} {hi:6.3f} {te:6.1%} {un:7d} {co:7d} "
              f"{tr:8.3f} {cycle:8.1f} {wall:7.1f} {cycle / wall:5.1f}x {cli:6.1f} {cycle / cli:5.1f}x "
              f"{play:6.1f} {cycle / play:5.1f}x")
    if bands:
        print(f"\nedge band (painted faces within {EDGE_BAND_MM:g} mm of a sharp edge):")
        print(f"{'scene':8} {'edges':>5} {'strokes':>7} {'band':>7} {'all':>7} {'mean':>6} {'min':>6} {'max':>6} "
              f"{'edges_s':>7} {'plan_s':>6}")
        for n, on, k, bw, aw, mean, lo, hi, es, ps in bands:
            print(f"{n:8} {k:5d} {'on' if on else 'off':>7} {bw:7.1%} {aw:7.1%} {mean:6.3f} {lo:6.3f} {hi:6.3f} "
                  f"{es:7.2f} {ps:6.2f}")
    print("\nwall time per stage (s):")
    for n, *_, stages in rows:
        print(f"  {n:8} " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    return 0


def cli_seconds(name: str) -> tuple[float, float]:
    """Wall seconds of `opl run scenes/NAME.toml` in a fresh process, every output written, and of
    `opl play` on the trajectory.csv it wrote (the same program executed, coated and written again)."""
    scene = str(ROOT / "scenes" / f"{name}.toml")
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "opl", "run", scene, "--out", out, "--no-progress"], check=True,
                       cwd=ROOT, stdout=subprocess.DEVNULL)
        run_s = time.perf_counter() - start
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "opl", "play", str(Path(out) / "trajectory.csv"), "--scene", scene,
                        "--out", str(Path(out) / "play"), "--no-progress"], check=True, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
        return run_s, time.perf_counter() - start


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
