"""A sweep's own outputs (the I/O edge of `opl sweep`): DIR/sweep.csv, one row per case, and DIR/pareto.png,
film within tolerance against cycle time with the paint as colour and the Pareto front marked. Both are
written atomically (a temporary file renamed onto the name), so a reader never sees half a file.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Sequence

from opl.io.atomic import atomic_open, atomic_path
from opl.sweep.case import FIGURES, CaseOutcome, CaseTask
from opl.sweep.grid import pareto_front

CSV_FILE = "sweep.csv"
PARETO_FILE = "pareto.png"


def csv_columns(keys: Sequence[str]) -> list[str]:
    return ["case_id", "scene", *keys, "status", "error", *FIGURES, "wall_s"]


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)  # the shortest text that reads back as the same number
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def csv_rows(keys: Sequence[str], tasks: Sequence[CaseTask], outcomes: dict[str, CaseOutcome]) -> list[list[str]]:
    """The rows of the cases done (outcomes by case id), in the sweep's case order."""
    rows = []
    for t in tasks:
        o = outcomes.get(t.case_id)
        if o is None:
            continue
        rows.append([t.case_id, t.scene, *(_cell(t.params.get(k)) for k in keys), o.status, o.error,
                     *(_cell(o.figures.get(f)) for f in FIGURES), _cell(o.wall_s)])
    return rows


def write_csv(path: Path, keys: Sequence[str], tasks: Sequence[CaseTask], outcomes: dict[str, CaseOutcome]) -> Path:
    with atomic_open(path, "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(csv_columns(keys))
        writer.writerows(csv_rows(keys, tasks, outcomes))
    return Path(path)


def plot_pareto(path: Path, outcomes: Sequence[CaseOutcome], title: str = "sweep") -> Path:
    """pareto.png: each finished case at (cycle time, film within tolerance), coloured by the paint
    sprayed; the cases no other beats on both (`pareto_front`) ringed and joined."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ok = [o for o in outcomes if o.status == "ok" and o.figures.get("within_tolerance_area_fraction") is not None]
    fig = Figure(figsize=(7, 4.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    if ok:
        t = [float(o.figures["cycle_time_s"]) for o in ok]
        w = [100.0 * float(o.figures["within_tolerance_area_fraction"]) for o in ok]
        paint = [float(o.figures["sprayed_mm3"]) / 1000.0 for o in ok]
        points = ax.scatter(t, w, c=paint, cmap="viridis", s=36, zorder=3)
        fig.colorbar(points, ax=ax, label="paint sprayed (cm³)")
        front = pareto_front(t, w)
        ax.plot([t[i] for i in front], [w[i] for i in front], color="#c62828", lw=1.2, drawstyle="steps-post",
                zorder=2, label="Pareto front")
        ax.scatter([t[i] for i in front], [w[i] for i in front], s=110, facecolors="none", edgecolors="#c62828",
                   linewidths=1.5, zorder=4)
        ax.legend(loc="lower right", fontsize=8, frameon=False)
        low, high = ax.get_ylim()
        ax.set_ylim(low, min(high, 100.5))  # a fraction: no room above 100 %
    else:
        ax.text(0.5, 0.5, "no finished case", ha="center", va="center", transform=ax.transAxes)
    failed = sum(o.status != "ok" for o in outcomes)
    ax.set_xlabel("cycle time (s)")
    ax.set_ylabel("film within tolerance (% of the area to paint)")
    ax.set_title(f"{title}: {len(ok)} finished cases" + (f" ({failed} failed, not shown)" if failed else ""))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    return Path(path)
