"""PNG of a gun calibration: each stripe's measured film and the fitted model's (matplotlib, lazily)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from opl.calibration.fit import CalibrationFit
from opl.io.atomic import atomic_path


def plot_calibration(fit: CalibrationFit, path: str | os.PathLike) -> Path:
    """One panel per stripe: the readings (dots), the fitted film at them (line) and, where the gauge
    clipped its noise at 0, the reading expected from it (dotted), with the stripe's speed, standoff,
    rotation, rmse and R^2 in its title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(fit.stripes)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.3 * rows), dpi=110, squeeze=False)
    for ax, sf in zip(axes.ravel(), fit.stripes):
        s = sf.stripe
        order = np.argsort(s.x_mm, kind="stable")
        ax.plot(s.x_mm[order], s.thickness_mm[order], ".", ms=2.5, color="0.45", label="measured")
        ax.plot(s.x_mm[order], sf.film_mm[order], "-", color="tab:red", lw=1.5, label=f"fitted {fit.model}")
        if sf.noise_floor_mm > 0:  # what a gauge clipping at 0 reads on average
            ax.plot(s.x_mm[order], sf.fitted_mm[order], ":", color="tab:blue", lw=1.0,
                    label="expected reading (gauge clips at 0)")
        ax.set_title(f"{s.name}: {s.speed_mm_s:g} mm/s, H {s.standoff_mm:g} mm, rot {s.rotation_deg:g} deg\n"
                     f"rmse {sf.rmse_mm:.4f} mm, R^2 {sf.r2:.4f}"
                     + (f", clipped noise {sf.noise_floor_mm:.3g} mm" if sf.noise_floor_mm > 0 else ""), fontsize=8.5)
        ax.set_xlabel("offset across the stroke (mm)", fontsize=8)
        ax.set_ylabel("film (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes.ravel()[0].legend(fontsize=6, loc="upper left", framealpha=0.8)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.suptitle(f"gun calibration: {fit.model} at {fit.standoff_mm:g} mm, rmse {fit.rmse_mm:.4f} mm, "
                 f"R^2 {fit.r2:.4f}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path
