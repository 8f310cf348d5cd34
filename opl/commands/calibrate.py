"""`opl calibrate STRIPES.csv`: fit a gun model to measured stripes and write it as a gun file."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from opl.errors import ConfigError

MODEL_CHOICES = ("elliptical_beta", "beta", "gaussian", "auto")


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="fit a gun model to films measured across test strokes")
    p.add_argument("stripes", help="STRIPES.csv: stripe,x_mm,thickness_mm,speed_mm_s,standoff_mm,gun_rotation_deg"
                   "[,flow_mm3_s], one row per reading")
    p.add_argument("--model", default="auto", help=f"{', '.join(MODEL_CHOICES[:-1])} or auto (default: the "
                   "lowest BIC)")
    p.add_argument("--out", required=True, metavar="GUN.toml", help="the gun file to write")
    p.add_argument("--standoff-mm", type=float, default=None,
                   help="the gun file's reference standoff (default: the one most readings were taken at)")
    p.add_argument("--fix", action="append", default=[], metavar="KEY=VALUE",
                   help="hold a parameter at a value instead of fitting it (repeatable), e.g. b2=4.72: "
                   "separates what stripes at one rotation cannot")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw measured and fitted film per stripe")
    p.set_defaults(run=run)


def _fixed(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not key.strip() or not math.isfinite(number):
            raise ConfigError(f"--fix {item!r}: want KEY=VALUE with a finite number, e.g. b2=4.72")
        out[key.strip()] = number
    return out


def _check(args) -> dict[str, float]:
    if args.model not in MODEL_CHOICES:
        raise ConfigError(f"--model {args.model!r}: unknown (known: {', '.join(MODEL_CHOICES)})")
    if not args.out.lower().endswith(".toml"):
        raise ConfigError(f"--out {args.out}: the gun file must end in .toml")
    if Path(args.out).is_dir():
        raise ConfigError(f"--out {args.out}: a folder, not a gun file")
    if args.plot and not args.plot.lower().endswith(".png"):
        raise ConfigError(f"--plot {args.plot}: the plot file must end in .png")
    if args.standoff_mm is not None:
        from opl.scene import STANDOFF_RANGE_MM

        lo, hi = STANDOFF_RANGE_MM
        if not (math.isfinite(args.standoff_mm) and lo <= args.standoff_mm <= hi):
            raise ConfigError(f"--standoff-mm {args.standoff_mm:g} must be between {lo:g} and {hi:g} mm")
    return _fixed(args.fix)


def _fmt(v: float | None, e: float | None = None) -> str:
    if v is None:
        return "not separated"
    return f"{v:.6g}" + ("" if e is None else f" +- {e:.2g}")


def summary_lines(fit, comparison, source: str, gun_file: str | None) -> list[str]:
    lines = [f"opl calibrate {source}: {fit.model} at standoff {fit.standoff_mm:g} mm, {len(fit.stripes)} stripes, "
             f"{fit.readings} readings"]
    if comparison is not None:
        lines.append("  models (the lowest BIC decides; within 2 of it, the most general):")
        for row in comparison.as_dict():
            mark = "*" if row["model"] == fit.model else " "
            lines.append(f"   {mark} {row['model']:<16} k {row['fitted_parameters']}  rmse {row['rmse_mm']:.4g} mm  "
                         f"R^2 {row['r2']:.4f}  dAIC {row['delta_aic']:8.1f}  dBIC {row['delta_bic']:8.1f}")
    width = max(len(k) for k in fit.params)
    for key, value in fit.params.items():
        note = " (fixed)" if key in fit.fixed else ""
        lines.append(f"  {key:<{width}}  {_fmt(value, fit.stderr[key])}{note}")
    for u in fit.unseparated:
        lines.append(f"  the stripes are all at one rotation ({fit.rotations} the stroke): they do not separate "
                     f"{', '.join(u['params'])}; only {u['combination']} = {u['value']:.6g} +- {u['stderr']:.2g} "
                     f"{u['unit']}")
    for p, q, c in fit.trade_offs:
        lines.append(f"  {p} and {q} trade off (correlation {c:+.3f}): judge them by the footprint together")
    if fit.transfer_efficiency is not None:
        lines.append(f"  transfer efficiency {fit.transfer_efficiency:.1%} (measured film volume x speed / flow)")
    lines.append(f"  rmse {fit.rmse_mm:.4g} mm, R^2 {fit.r2:.4f}, AIC {fit.aic:.1f}, BIC {fit.bic:.1f}")
    lines.append(f"  {'stripe':<12} {'speed_mm_s':>10} {'standoff_mm':>11} {'rotation_deg':>12} {'readings':>8} "
                 f"{'peak_mm':>8} {'rmse_mm':>8} {'r2':>7}")
    for sf in fit.stripes:
        s = sf.stripe
        lines.append(f"  {s.name:<12} {s.speed_mm_s:>10g} {s.standoff_mm:>11g} {s.rotation_deg:>12g} {s.count:>8d} "
                     f"{s.peak_mm:>8.4f} {sf.rmse_mm:>8.4f} {sf.r2:>7.4f}")
    lines += [f"  warning: {w}" for w in fit.warnings]
    lines.append(f"  gun file: {gun_file}" if gun_file else "  gun file: not written")
    return lines


def run(args) -> int:
    from opl.calibration.fit import BIC_TIE, compare_models, fit_stripes
    from opl.calibration.gun_file import gun_file_text
    from opl.io.atomic import atomic_open
    from opl.io.stripes_csv import read_stripes_csv

    fixed = _check(args)
    stripes = read_stripes_csv(args.stripes)
    source = Path(args.stripes).name
    comparison = None
    if args.model == "auto":
        comparison = compare_models(stripes, standoff_mm=args.standoff_mm, fixed=fixed)
        fit = comparison.chosen
    else:
        fit = fit_stripes(stripes, args.model, args.standoff_mm, fixed)
    written = None
    if fit.identified:
        with atomic_open(args.out, "w") as fh:
            fh.write(gun_file_text(fit, source, comparison))
        written = args.out
    if args.plot:
        from opl.review.calibration_plot import plot_calibration

        plot_calibration(fit, args.plot)
    if args.json:
        out = fit.as_dict()
        out["gun_file"] = written
        if comparison is not None:
            out["selected_by"] = comparison.criterion
            out["models"] = comparison.as_dict()
        print(json.dumps(_finite(out), sort_keys=False, allow_nan=False))
    else:
        print("\n".join(summary_lines(fit, comparison, source, written)))
        if args.plot:
            print(f"  plot: {args.plot}")
    if not fit.identified:
        u = fit.unseparated[0]
        keep = [p for p in u["params"] if p != "qu_mm_s"]
        tied = ([f.model for f in comparison.fits if f.identified and f.bic <= fit.bic + BIC_TIE]
                if comparison is not None else [])
        also = f" (or, if the footprint is round, --model {tied[0]}, which fits as well)" if tied else ""
        sys.stderr.write(f"opl: {args.out} not written: stripes at one rotation ({fit.rotations}) do not separate "
                         f"{', '.join(u['params'])}; add a stripe at the other rotation, or fix "
                         f"{' and '.join(keep)} with --fix{also}\n")
        return 2
    return 0


def _finite(v):
    """JSON-ready: numpy scalars as Python numbers, nan and inf (R^2 of a flat stripe, say) as null."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
