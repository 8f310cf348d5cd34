"""PNG of the film across a raster of strokes for a chosen spacing and speed (matplotlib, lazily)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from opl.io.atomic import atomic_path
from opl.gun.models import GunModel
from opl.gun.spacing import SpacingResult, raster_profile


def plot_spacing(gun: GunModel, result: SpacingResult, path: str | os.PathLike, strokes: int = 7) -> Path:
    """Film (mm) across `strokes` strokes at the result's spacing and speed: each stroke's own film,
    their sum (a finite raster, with its fall-off at the two ends), the infinite raster's film and the
    target band (+-tolerance, or the seed result's band)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, v, t = result.w_mm, result.v_mm_s, result.target_mm
    centres = (np.arange(strokes) - (strokes - 1) / 2) * w
    x = np.linspace(centres[0] - 1.3 * gun.half_width_mm, centres[-1] + 1.3 * gun.half_width_mm, 2000)
    single = np.array([gun.stroke_profile(x - c, v) for c in centres])
    tol = result.tolerance if np.isfinite(result.tolerance) else result.max_rel_dev
    fig, ax = plt.subplots(figsize=(9, 4.2), dpi=120)
    ax.axhspan(t * (1 - tol), t * (1 + tol), color="tab:green", alpha=0.15, label=f"target +-{tol:.1%}")
    ax.axhline(t, color="tab:green", lw=1)
    for k, s in enumerate(single):
        ax.plot(x, s, color="0.6", lw=0.8, label="one stroke" if k == 0 else None)
    ax.plot(x, single.sum(axis=0), color="tab:blue", lw=1.8, label=f"{strokes} strokes")
    inner = (x > centres[0]) & (x < centres[-1])
    ax.plot(x[inner], raster_profile(gun, w, x[inner]) / v, "--", color="tab:red", lw=1, label="infinite raster")
    for c in centres:
        ax.axvline(c, color="0.85", lw=0.6, zorder=0)
    ax.set_xlabel("offset across the strokes (mm)")
    ax.set_ylabel("film thickness (mm)")
    ax.set_title(
        f"{result.method}: w = {w:.1f} mm, v = {v:.1f} mm/s, film {t:g} mm, max deviation {result.max_rel_dev:.2%}"
    )
    ax.legend(loc="upper right", fontsize=8)
    ax.set_ylim(0, t * 1.45)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(path)
