"""Plots for the corner study: film across the corner, unfolded, per strategy (matplotlib, imported lazily)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from opl.io.atomic import atomic_path
from opl.studies.corner3d import CornerStudy, StrategyResult


def plot_corner(study: CornerStudy, results: list[StrategyResult], path: str | os.PathLike) -> Path:
    """Film / target against the unfolded distance from the edge (face 1 negative, face 2 positive), one
    line per strategy, with the +-tolerance band; written atomically to `path` (format from its suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u = study.u_mm
    x = np.concatenate([-u[::-1], u])
    fig, ax = plt.subplots(figsize=(9.0, 5.6), constrained_layout=True)
    tol = study.tolerance
    ax.axhspan(1.0 - tol, 1.0 + tol, color="0.9", label=f"target +-{tol:.0%}")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.axvline(0.0, color="k", lw=0.8, ls=":")
    for r in results:
        k = len(u)
        film = np.concatenate([r.film_rel[:k][::-1], r.film_rel[k:]])
        m = r.metrics
        ax.plot(x, film, lw=1.4, label=f"{r.name} ({m.within_fraction:.0%} within, std {m.rel_std:.1%}, "
                                          f"TE {m.transfer_efficiency:.0%})")
    deg = np.degrees(study.corner.dihedral_rad)
    ax.set_title(f"External corner {deg:.0f} deg, gun {study.gun.name}, target {study.target_mm:g} mm")
    ax.set_xlabel("distance from the edge, unfolded (mm): face 1 < 0 < face 2")
    ax.set_ylabel("film / target")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=120)
    plt.close(fig)
    return path
