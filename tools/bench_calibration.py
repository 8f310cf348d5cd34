#!/usr/bin/env python3
"""Gun calibration on synthetic stripes: how well `opl calibrate`'s fit recovers a known gun.

The issue's plan (five stripes: 200 and 400 mm/s at rotation 0 and 300 mm/s at 90 at the reference
standoff, one of each rotation at 250 mm; a reading every 1 mm, noise 3 % of each stripe's peak, negatives
clipped to 0), over --seeds seeds: for the paper's double beta as truth, the relative errors of every
parameter, the deposition-rate map's rms error (fraction of its peak), a held-out stripe's rms error
(250 mm/s at 230 mm, fraction of its peak, against its noise-free film) and the fit's time; then which
model `auto` picks (lowest BIC) for each model as truth.

Run: .venv/bin/python tools/bench_calibration.py [--seeds 20] [--noise 0.03]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from opl.calibration.fit import compare_models, fit_stripes  # noqa: E402
from opl.calibration.profile import film_across_stroke  # noqa: E402
from opl.calibration.synthetic import rate_map_rms_error, synthetic_stripe  # noqa: E402
from opl.gun.models import GUN_PRESETS, BetaGun, GaussianGun  # noqa: E402

PLAN = ((200.0, 200.0, 0.0), (400.0, 200.0, 0.0), (300.0, 200.0, 90.0), (300.0, 250.0, 0.0), (300.0, 250.0, 90.0))
HELD_OUT = (250.0, 230.0, 0.0)
TRUTHS = {
    "elliptical_beta": GUN_PRESETS["gasparetto2010"],
    "beta": BetaGun(qu_mm_s=1.2, radius_mm=110.0, beta=2.5, standoff_mm=200.0),
    "gaussian": GaussianGun(qu_mm_s=1.5, sigma_x_mm=50.0, sigma_y_mm=20.0, standoff_mm=200.0),
}


def stripes(gun, seed, noise):
    rng = np.random.default_rng(seed)
    return [synthetic_stripe(gun, f"s{i}", v, h, r, rng=rng, noise=noise) for i, (v, h, r) in enumerate(PLAN)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--noise", type=float, default=0.03)
    args = ap.parse_args()
    true = TRUTHS["elliptical_beta"]
    keys = ("qu_mm_s", "a_mm", "b_mm", "b1", "b2")
    rows, times = [], []
    held = synthetic_stripe(true, "held", *HELD_OUT)
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        fit = fit_stripes(stripes(true, seed, args.noise), "elliptical_beta")
        times.append(time.perf_counter() - t0)
        g = fit.gun
        pred = film_across_stroke(g, held.x_mm, held.speed_mm_s, held.standoff_mm, held.rotation_rad)
        rows.append([getattr(g, k) / getattr(true, k) - 1 for k in keys]
                    + [rate_map_rms_error(g, true), math.sqrt(np.mean((pred - held.thickness_mm) ** 2)) / held.peak_mm])
    err = np.abs(np.array(rows))
    names = [*keys, "rate map", "held out"]
    print(f"elliptical_beta truth (gasparetto2010), {args.seeds} seeds, noise {args.noise:.0%} of each peak")
    print(f"  {'':<10} {'max |err|':>10} {'mean |err|':>11}")
    for name, col in zip(names, err.T):
        print(f"  {name:<10} {col.max():>10.2%} {col.mean():>11.2%}")
    print(f"  fit time   {np.mean(times):.2f} s mean, {np.max(times):.2f} s max")
    for kind, gun in TRUTHS.items():
        picks, t0 = [], time.perf_counter()
        n = min(args.seeds, 5)
        for seed in range(n):
            picks.append(compare_models(stripes(gun, seed, args.noise)).chosen.model)
        print(f"auto on a {kind} truth: {picks.count(kind)} of {n} seeds pick it "
              f"({', '.join(sorted(set(picks)))}; {(time.perf_counter() - t0) / n:.1f} s each)")


if __name__ == "__main__":
    main()
