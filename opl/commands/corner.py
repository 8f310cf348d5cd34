"""`opl corner`: spraying an external corner; strategies compared in 3D, and the paper's model (--paper)."""

from __future__ import annotations

import json
import math

from opl.errors import ConfigError
from opl.gun.models import GUN_PRESETS, gun_preset


def add_parser(sub) -> None:
    p = sub.add_parser("corner", help="spray an external corner: compare strategies, or the paper's model")
    p.add_argument("--angle-deg", type=float, default=90.0, help="dihedral angle of the corner, 60 to 150 (default 90)")
    p.add_argument("--gun", default="gasparetto2010", help=f"gun preset ({', '.join(sorted(GUN_PRESETS))})")
    p.add_argument("--target-mm", type=float, default=0.1, help="film target, mm (default 0.1)")
    p.add_argument("--band-mm", type=float, default=300.0, help="judge the film within this distance of the edge, mm")
    p.add_argument("--seed", type=int, default=0, help="optimiser seed (default 0)")
    p.add_argument("--optimiser", default="pso", help="pso (the paper's swarm, default) or de (scipy)")
    p.add_argument("--paper", action="store_true", help="the paper's planar model instead: heights and deviation")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw the film across the corner per strategy")
    p.set_defaults(run=run)


def _check(args) -> None:
    from opl.studies.corner3d import check_dihedral_deg

    check_dihedral_deg(args.angle_deg, "--angle-deg")
    if not (math.isfinite(args.target_mm) and args.target_mm > 0):
        raise ConfigError(f"--target-mm {args.target_mm!r} must be > 0")
    if not (math.isfinite(args.band_mm) and args.band_mm > 0):
        raise ConfigError(f"--band-mm {args.band_mm!r} must be > 0")
    if args.optimiser not in ("pso", "de"):
        raise ConfigError(f"--optimiser {args.optimiser!r}: unknown (known: pso, de)")
    if args.plot and not args.plot.lower().endswith(".png"):
        raise ConfigError(f"--plot {args.plot}: the plot file must end in .png")
    if args.paper and args.plot:
        raise ConfigError("--plot draws the 3D strategies; it does not go with --paper")


def run(args) -> int:
    _check(args)
    if args.paper:
        return _run_paper(args)
    from opl.studies.corner3d import make_study
    from opl.studies.corner_strategies import run_strategies

    study = make_study(gun_preset(args.gun), args.angle_deg, args.target_mm, band_mm=args.band_mm)
    results = run_strategies(study, seed=args.seed, method=args.optimiser)
    if args.plot:
        from opl.review.corner_plot import plot_corner

        plot_corner(study, results, args.plot)
    out = {
        "angle_deg": args.angle_deg,
        "gun": study.gun.name,
        "target_mm": study.target_mm,
        "spacing_mm": study.spacing_mm,
        "speed_mm_s": study.speed_mm_s,
        "standoff_mm": study.standoff_mm,
        "band_mm": study.band_mm,
        "cell_mm": study.step_mm,
        "tolerance_rel": study.tolerance,
        "seed": args.seed,
        "optimiser": args.optimiser,
        "strategies": [{"name": r.name, **r.metrics.as_dict(), "parameters": r.parameters} for r in results],
    }
    if args.plot:
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(out, sort_keys=True))
        return 0
    print(format_table(study, results))
    if args.plot:
        print(f"plot: {args.plot}")
    return 0


def format_table(study, results) -> str:
    """The per-strategy table as text."""
    deg = math.degrees(study.corner.dihedral_rad)
    lines = [
        f"external corner {deg:g} deg, gun {study.gun.name}, target {study.target_mm:g} mm, raster "
        f"{study.spacing_mm:.1f} mm at {study.speed_mm_s:.1f} mm/s, standoff {study.standoff_mm:g} mm",
        f"film judged within {study.band_mm:g} mm of the edge on both faces ({study.step_mm:g} mm cells); "
        f"paint per metre of edge",
        f"{'strategy':<20} {'within +-' + format(study.tolerance, '.0%'):>11} {'rel std':>8} {'min':>6} "
        f"{'max':>6} {'sprayed mm3/m':>14} {'lost mm3/m':>11} {'TE':>6}",
    ]
    for r in results:
        m = r.metrics
        lines.append(
            f"{r.name:<20} {m.within_fraction:>10.1%} {m.rel_std:>8.2%} {m.min_rel:>6.3f} {m.max_rel:>6.3f} "
            f"{m.sprayed_mm3_per_m:>14.0f} {m.lost_mm3_per_m:>11.0f} {m.transfer_efficiency:>6.1%}"
        )
    return "\n".join(lines)


def _run_paper(args) -> int:
    from opl.studies.corner2d import PAPER_DEVIATION, PAPER_HEIGHTS_MM, PaperCornerCase, solve_paper_corner

    result = solve_paper_corner(PaperCornerCase(), method=args.optimiser, seed=args.seed)
    out = result.as_dict()
    if args.json:
        print(json.dumps({"paper": out}, sort_keys=True))
        return 0
    c = result.case
    print(f"the paper's corner model (90 deg, alpha_th {math.degrees(c.tilt_rad):g} deg, d1 {c.ramp_mm:g} mm, "
          f"d2 {c.constant_mm:g} mm, Td {c.target_mm * 1e3:g} um, v {c.speed_mm_s:g} mm/s, w {c.spacing_mm:g} mm, "
          f"A {c.A_mm_s_per_mm2:g} mm/s/mm^2, R {c.radius_mm:g} mm, standoff model {c.standoff_model!r})")
    print(f"optimiser {result.optimum.method}, seed {args.seed}, {result.optimum.evaluations} evaluations")
    print(f"grid: {result.grid}")
    print("            " + " ".join(f"{'H' + str(i + 1):>7}" for i in range(len(result.heights_mm))))
    print("ours   mm   " + " ".join(f"{h:7.2f}" for h in result.heights_mm))
    print("paper  mm   " + " ".join(f"{h:7.2f}" for h in PAPER_HEIGHTS_MM))
    print(f"deviation E = int int (T - Td)^2 dx dy: ours {result.deviation_um2mm2:.4g} um^2 mm^2 "
          f"(rms {result.rms_um:.3f} um, grid sum {result.sum_sq_um2:.4g} um^2); "
          f"at the paper's heights {result.paper_deviation_um2mm2:.4g}; all at 200 mm {result.uniform_200_um2mm2:.4g}")
    print(f"paper's reported deviation {PAPER_DEVIATION} (units and grid not given)")
    print(f"film on the grid: {result.film_range_um[0]:.2f} .. {result.film_range_um[1]:.2f} um")
    return 0
