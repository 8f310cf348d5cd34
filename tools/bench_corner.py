#!/usr/bin/env python3
"""Corner study: the strategy tables at 60, 90 and 120 degrees, and the paper's model next to its table.

For each gun (the double-beta `gasparetto2010`, and the paper's parabolic `paper_corner`) and each
dihedral angle: the per-strategy table of `opl corner` (film within +-10 % of target over 300 mm of both
faces, relative std, paint per metre of edge, transfer efficiency) and, at 90 degrees, the variable-tilt
strategies re-optimised with scipy's differential evolution as a cross-check of the swarm. Then the
paper's planar model (MODELS.md section 6) under its stated choices and the variants its open choices
allow, by the swarm (40 x 50, seed 0) and by differential evolution, next to the paper's table 2.

Run: .venv/bin/python tools/bench_corner.py [--angles 60 90 120] [--guns gasparetto2010 paper_corner]
     [--no-de] [--no-paper] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from opl.commands.corner import format_table  # noqa: E402
from opl.studies.corner2d import PAPER_DEVIATION, PAPER_HEIGHTS_MM, paper_variants, solve_paper_corner  # noqa: E402
from opl.studies.corner3d import make_study  # noqa: E402
from opl.studies.corner_strategies import run_strategies  # noqa: E402
from opl.studies.tilt import variable_tilt_strategy  # noqa: E402


def strategy_tables(guns, angles, seed, de) -> None:
    for gun in guns:
        for angle in angles:
            study = make_study(gun, angle)
            t0 = time.perf_counter()
            results = run_strategies(study, seed=seed)
            dt = time.perf_counter() - t0
            print(format_table(study, results))
            for r in results:
                p = r.parameters
                if "standoffs_mm" in p:
                    print(f"  {r.name}: first offset {p['first_offset_mm']:.1f} mm, zones d2 {p['constant_zone_mm']:.0f} / "
                          f"d1 {p['ramp_zone_mm']:.0f} mm, standoffs {p['standoffs_mm']}, tilts {p['tilts_deg']} deg, "
                          f"speeds {[round(v) for v in p['speeds_mm_s']]} mm/s")
                else:
                    print(f"  {r.name}: {', '.join(f'{k} {v:.1f}' for k, v in p.items())}")
            print(f"  ({dt:.1f} s)")
            if de and angle == 90:
                for profiles in (False, True):
                    pso = next(r for r in results if r.name == ("variable_tilt_opt" if profiles else "variable_tilt"))
                    t0 = time.perf_counter()
                    d = variable_tilt_strategy(study, optimise_profiles=profiles, method="de", seed=seed)
                    print(f"  cross-check {d.name}: objective pso {pso.parameters['objective_rel2']:.3e} "
                          f"({pso.parameters['evaluations']} calls) vs de {d.parameters['objective_rel2']:.3e} "
                          f"({d.parameters['evaluations']} calls, {time.perf_counter() - t0:.1f} s); within "
                          f"{pso.metrics.within_fraction:.1%} vs {d.metrics.within_fraction:.1%}, std "
                          f"{pso.metrics.rel_std:.2%} vs {d.metrics.rel_std:.2%}")
            print()


def paper_model(seed, de) -> None:
    print("the paper's corner model (90 deg): heights H1..H12 (mm) and E = int int (T - Td)^2 dx dy (um^2 mm^2)")
    print(f"  {'paper table 2':<34}" + " ".join(f"{h:7.2f}" for h in PAPER_HEIGHTS_MM)
          + f"   reported {PAPER_DEVIATION} (units, grid not given)")
    for name, case in paper_variants().items():
        methods = ("pso", "de") if de else ("pso",)
        for method in methods:
            t0 = time.perf_counter()
            opts = {"maxiter": 100, "popsize": 8} if method == "de" else {}
            r = solve_paper_corner(case, method, seed=seed, **opts)
            print(f"  {name + ' ' + method:<34}" + " ".join(f"{h:7.2f}" for h in r.heights_mm)
                  + f"   E {r.deviation_um2mm2:8.1f}  rms {r.rms_um:.3f} um  ({r.optimum.evaluations} calls, "
                  f"{time.perf_counter() - t0:.1f} s)")
        print(f"  {'':<34}E at the paper's heights {r.paper_deviation_um2mm2:.1f}, all 200 mm "
              f"{r.uniform_200_um2mm2:.1f}; film {r.film_range_um[0]:.2f} .. {r.film_range_um[1]:.2f} um")
    print(f"  grid: {r.grid}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--angles", type=float, nargs="+", default=[60.0, 90.0, 120.0])
    ap.add_argument("--guns", nargs="+", default=["gasparetto2010", "paper_corner"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-de", action="store_true", help="skip the differential-evolution cross-checks")
    ap.add_argument("--no-paper", action="store_true", help="skip the paper's planar model")
    args = ap.parse_args(argv)
    np.set_printoptions(precision=3, suppress=True)
    strategy_tables(args.guns, args.angles, args.seed, not args.no_de)
    if not args.no_paper:
        paper_model(args.seed, not args.no_de)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
