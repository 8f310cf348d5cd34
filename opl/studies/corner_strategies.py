"""The strategies the 3D corner study (`opl.studies.corner3d`) compares, in `STRATEGIES` order
(`run_strategies`): the vertical rasters, the bisector edge stroke, and the variable tilt
(`opl.studies.tilt`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from opl.studies.corner3d import CornerStudy, StrategyResult, _result, _symmetric_film
from opl.studies.tilt import variable_tilt_strategy

#: The strategies `run_strategies` compares, in order. vertical_patch: gun normal to each face, the last
#: stroke half a spacing from the edge (a patch raster); vertical: the same with that distance tuned;
#: bisector: plus one edge stroke on the bisector (edge offset and its standoff tuned); variable_tilt: the
#: paper's zones (tilt ramping to the bisector near the edge), standoffs and first offset optimised;
#: variable_tilt_opt: the zone lengths (tilt profile) and the corner strokes' speeds optimised as well.
STRATEGIES = ("vertical_patch", "vertical", "bisector", "variable_tilt", "variable_tilt_opt")


def _scan_offset(objective, w: float, step: float = 1.0) -> float:
    """Minimise a 1-D objective on [0, w]: a scan at `step`, then a bounded refinement."""
    from scipy.optimize import minimize_scalar

    grid = np.arange(0.0, w + 0.5 * step, step)
    values = np.array([objective(e) for e in grid])
    i = int(np.argmin(values))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    if hi > lo:
        res = minimize_scalar(objective, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
        if res.fun < values[i]:
            return float(res.x)
    return float(grid[i])


def vertical_strategy(study: CornerStudy, edge_offset_mm: float | None = None) -> StrategyResult:
    """Gun normal to each face at H0, raster up to the edge: strokes at e + k w on both faces. The edge
    offset e (the last stroke's distance from the edge) is tuned in [0, w] to the least squared deviation
    unless given: the fairest version of this baseline."""

    def objective(e: float) -> float:
        return float(study.deviation(_symmetric_film(study, study.raster(e, 1))))

    e = _scan_offset(objective, study.spacing_mm) if edge_offset_mm is None else float(edge_offset_mm)
    return _result(study, "vertical", study.raster(e, 1), {"edge_offset_mm": e})


def bisector_strategy(study: CornerStudy, edge_offset_mm: float | None = None) -> StrategyResult:
    """Constant tilt on the bisector: one edge stroke with the gun along the bisector at the raster speed,
    plus the vertical rasters at e + k w on both faces. The edge offset e (in [0, w]) and the edge stroke's
    standoff (in the study's bounds) are tuned to the least squared deviation (a scan, then Nelder-Mead);
    with edge_offset_mm given, only the standoff is tuned."""
    from scipy.optimize import minimize

    lo, hi = study.standoff_bounds_mm
    w = study.spacing_mm

    def objective(e: float, h: float) -> float:
        edge = study.edge_stroke(standoff_mm=h)
        return float(study.deviation(study.film([edge]) + _symmetric_film(study, study.raster(e, 1))))

    hs = np.linspace(lo, hi, 11)
    if edge_offset_mm is None:
        es = np.arange(0.0, w + 0.5, 2.0)
        grid = np.array([[objective(e, h) for h in hs] for e in es])
        i, j = np.unravel_index(int(np.argmin(grid)), grid.shape)
        start = np.array([es[i], hs[j]])
    else:
        start = np.array([float(edge_offset_mm), hs[int(np.argmin([objective(edge_offset_mm, h) for h in hs]))]])
    bounds = [(0.0, w) if edge_offset_mm is None else (start[0], start[0]), (lo, hi)]
    res = minimize(lambda p: objective(*p), start, method="Nelder-Mead", bounds=bounds,
                   options={"xatol": 1e-3, "fatol": 1e-12})
    e, h = (res.x if res.fun < objective(*start) else start)
    strokes = [study.edge_stroke(standoff_mm=float(h))] + study.raster(float(e), 1)
    return _result(study, "bisector", strokes, {"edge_offset_mm": float(e), "edge_standoff_mm": float(h)})


def run_strategies(study: CornerStudy, seed: int = 0, method: str = "pso") -> list[StrategyResult]:
    """Every strategy of STRATEGIES on one study, in that order."""
    return [
        replace(vertical_strategy(study, study.spacing_mm / 2.0), name="vertical_patch"),
        vertical_strategy(study),
        bisector_strategy(study),
        variable_tilt_strategy(study, method=method, seed=seed),
        variable_tilt_strategy(study, optimise_profiles=True, method=method, seed=seed),
    ]
