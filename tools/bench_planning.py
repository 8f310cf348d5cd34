#!/usr/bin/env python3
"""Planning benchmark: time, patches, strokes and path lengths per shipped scene; segmentation methods
compared on flatness; the planner's predicted film (speed fit, with occlusion); optionally the film the
chosen strokes lay by an independent integral (3D deposition law, no occlusion).

    .venv/bin/python tools/bench_planning.py [--scenes panel seat chair] [--film] [--repeat 3]

Prints a table; not a test (nothing fails). Film figures: film / target at face centres, p5/median/p95
and the area fraction within the tolerance.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from opl.gun.deposition import deposition_rate  # noqa: E402
from opl.geometry.part import load_part  # noqa: E402
from opl.planning.planner import plan  # noqa: E402
from opl.scene import load_scene  # noqa: E402
from opl.planning.segmentation import METHODS, flatness, segment  # noqa: E402


def film(pl, step_mm: float = 3.0) -> np.ndarray:
    part = pl.part
    pts, nrm = part.face_centers_mm, part.face_normals
    out = np.zeros(len(pts))
    for s in pl.toolpath.strokes:
        p, r = s.positions_mm, s.rotations
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        u = np.arange(0.0, arc[-1], step_mm) + step_mm / 2
        pi = np.stack([np.interp(u, arc, p[:, i]) for i in range(3)], 1)
        ri = r[np.clip(np.searchsorted(arc, u) - 1, 0, len(p) - 2)]
        for a in range(0, len(u), 200):
            out += deposition_rate(pl.scene.gun, pi[a:a + 200], ri[a:a + 200], pts, nrm).sum(0) * step_mm / s.speed_mm_s
    return out / pl.scene.coating.target_mm


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["panel", "seat", "chair"])
    ap.add_argument("--film", action="store_true", help="also simulate the film (slower)")
    ap.add_argument("--repeat", type=int, default=1, help="time the best of N runs")
    args = ap.parse_args(argv)
    print(f"{'scene':8} {'faces':>6} {'patches':>7} {'strokes':>7} {'spray m':>8} {'path m':>7} "
          f"{'spray s':>8} {'plan s':>7}  stages (s)")
    for name in args.scenes:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        best, pl = math.inf, None
        for _ in range(args.repeat):
            t = time.perf_counter()
            pl = plan(scene)
            best = min(best, time.perf_counter() - t)
        lengths = pl.lengths_mm()
        stages = " ".join(f"{k} {v:.2f}" for k, v in pl.timings_s.items())
        print(f"{name:8} {int(pl.part.paint_mask.sum()):6d} {len(pl.patches):7d} {pl.n_strokes:7d} "
              f"{lengths.get('stroke', 0) / 1000:8.2f} {pl.toolpath.length_mm / 1000:7.2f} "
              f"{sum(r.best.time_s for r in pl.rasters):8.1f} {best:7.2f}  {stages}")
        if args.film:
            f = film(pl)
            m = pl.part.paint_mask
            a = pl.part.face_areas_mm2[m]
            within = a[np.abs(f[m] - 1) <= scene.coating.tolerance].sum() / a.sum()
            p5, p50, p95 = np.percentile(f[m], [5, 50, 95])
            print(f"{'':8} film/target p5 {p5:.3f} median {p50:.3f} p95 {p95:.3f}; "
                  f"{within:.1%} of the area within +-{scene.coating.tolerance:.0%}")
        if pl.speed_fit is not None:  # the planner's own prediction (occlusion included)
            b, a_ = pl.speed_fit.before, pl.speed_fit.after
            print(f"{'':8} speed fit: predicted within +-{scene.coating.tolerance:.0%} "
                  f"{b['within_tolerance_area_fraction']:.1%} (raster speeds) -> {a_['within_tolerance_area_fraction']:.1%} "
                  f"(fitted), mean {a_['mean_rel']:.3f}, {len(pl.speed_fit.dropped)} stroke(s) dropped")
    print()
    print("segmentation on the seat (same K): area-weighted mean normal deviation, deg; time, s")
    part = load_part(load_scene(ROOT / "scenes" / "seat.toml"))
    print(f"{'K':>3} " + " ".join(f"{m:>18}" for m in METHODS if m != "none"))
    for k in (4, 6, 8, 10):
        cells = []
        for method in METHODS:
            if method == "none":
                continue
            t = time.perf_counter()
            patches = segment(part, method, k)
            cells.append(f"{math.degrees(flatness(patches)):7.2f} ({len(patches):2d}) {time.perf_counter() - t:5.2f}s")
        print(f"{k:3d} " + " ".join(f"{c:>18}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
