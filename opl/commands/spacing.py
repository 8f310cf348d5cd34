"""`opl spacing`: stroke spacing and tool speed for an even film."""

from __future__ import annotations

import json
import math

from opl.errors import ConfigError
from opl.gun.models import GUN_PRESETS, gun_preset
from opl.gun.spacing import optimise_spacing

PAPER_SEED = {"w_mm": 131.5, "sse_mm2": 0.015}


def add_parser(sub) -> None:
    p = sub.add_parser("spacing", help="stroke spacing and tool speed for an even film")
    p.add_argument("--gun", default="gasparetto2010", help=f"gun preset ({', '.join(sorted(GUN_PRESETS))})")
    p.add_argument("--target-mm", type=float, default=0.9, help="film thickness target, mm (default 0.9)")
    p.add_argument("--method", default="periodic", help="seed (the paper's) or periodic (default)")
    p.add_argument("--tolerance", type=float, default=0.05, help="film band, fraction of target (periodic)")
    p.add_argument("--v-max-mm-s", type=float, default=math.inf, help="highest tool speed, mm/s")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw the film across several strokes")
    p.set_defaults(run=run)


def run(args) -> int:
    if args.plot and not args.plot.lower().endswith(".png"):
        raise ConfigError(f"--plot {args.plot}: the plot file must end in .png")
    gun = gun_preset(args.gun)
    if args.method not in ("seed", "periodic"):
        raise ConfigError(f"--method {args.method!r}: unknown (known: seed, periodic)")
    if not (math.isfinite(args.tolerance) and 0 < args.tolerance < 1):
        raise ConfigError(f"--tolerance {args.tolerance!r} must be in (0, 1)")
    if not (math.isfinite(args.target_mm) and args.target_mm > 0):
        raise ConfigError(f"--target-mm {args.target_mm!r} must be > 0")
    result = optimise_spacing(gun, args.target_mm, args.method, args.tolerance, args.v_max_mm_s)
    if args.plot:
        from opl.review.spacing_plot import plot_spacing

        plot_spacing(gun, result, args.plot)
    out = {"gun": gun.name, **result.as_dict()}
    if args.method == "seed":
        out["paper"] = PAPER_SEED
    if args.json:
        print(json.dumps(out, sort_keys=True))
        return 0
    print(f"gun {gun.name}, method {result.method}, film target {result.target_mm:g} mm")
    print(f"  spacing w          {result.w_mm:9.2f} mm   ({result.strokes_per_m:.2f} strokes per metre)")
    print(f"  tool speed v       {result.v_mm_s:9.2f} mm/s")
    print(f"  film band          {result.band_rel[0]:+.2%} .. {result.band_rel[1]:+.2%} of target (infinite raster)")
    print(f"  seed objective     {result.sse_mm2:9.4f} mm^2 (two strokes, 100 samples on [0, w])")
    if args.method == "seed":
        print(f"  paper              w = {PAPER_SEED['w_mm']} mm, objective {PAPER_SEED['sse_mm2']}")
    if args.plot:
        print(f"  plot               {args.plot}")
    return 0
