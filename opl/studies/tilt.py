"""The variable tilt of the 3D corner study (`opl.studies.corner3d`): the paper's zones on strokes parallel to
the edge (an edge stroke on the bisector, the face strokes near the edge tilted by the zones' profile, then
the vertical raster), the parameter vector that makes them (`_TiltProblem`) and its optimisation (the
paper's swarm or differential evolution, `opl.studies.corner2d`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from opl.errors import ConfigError
from opl.studies.corner3d import CornerStroke, CornerStudy, StrategyResult, _result, _swap_faces, _symmetric_film


def _corner_count(study: CornerStudy) -> int:
    """M: the face strokes of the nominal raster (at k w, k >= 1) that lie in the paper's two zones."""
    return sum(1 for k in range(1, 1000) if k * study.spacing_mm < study.ramp_mm + study.constant_mm)


@dataclass(frozen=True)
class _TiltProblem:
    """The parameter vector of the variable-tilt strategies and how it becomes strokes.

    p = [e, H_edge, H_1 .. H_M] (+ [d2, d1] with free zones): the edge stroke on the bisector, the M corner
    strokes at e + k w (k < M) with the tilt profile of the zones, then the vertical raster.
    """

    study: CornerStudy
    free_zones: bool
    free_speed: bool

    @property
    def m(self) -> int:
        return _corner_count(self.study)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        st, m = self.study, self.m
        hlo, hhi = st.standoff_bounds_mm
        zone = st.ramp_mm + st.constant_mm
        lo = [0.3 * st.spacing_mm] + [hlo] * (m + 1) + ([0.0, 1.0] if self.free_zones else [])
        hi = [1.5 * st.spacing_mm] + [hhi] * (m + 1) + ([zone, zone] if self.free_zones else [])
        return np.array(lo), np.array(hi)

    def strokes(self, p: np.ndarray) -> tuple[list[CornerStroke], list[CornerStroke]]:
        """(corner strokes: edge first then face 1, vertical raster beyond them), all at the raster speed."""
        st, m = self.study, self.m
        e, hs = float(p[0]), p[1 : m + 2]
        d2, d1 = (float(p[m + 2]), float(p[m + 3])) if self.free_zones else (None, None)
        corner = [st.edge_stroke(standoff_mm=float(hs[0]))]
        for k in range(m):
            u = e + k * st.spacing_mm
            corner.append(CornerStroke(1, u, st.tilt_at(u, d2, d1), float(hs[k + 1]), st.speed_mm_s))
        return corner, st.raster(e + m * st.spacing_mm, 1)

    def speeds(self, corner, rest) -> tuple[np.ndarray, np.ndarray]:
        """(speeds (M+1,), film (2k,)): the corner strokes' speeds, best in least squares within the study's
        speed bounds when free_speed, else the raster speed."""
        st = self.study
        if not self.free_speed:
            return np.full(len(corner), st.speed_mm_s), _symmetric_film(st, corner + rest)
        from scipy.optimize import lsq_linear

        unit = st.films([replace(s, speed_mm_s=1.0) for s in corner])
        unit[1:] += _swap_faces(unit[1:])
        base = _symmetric_film(st, rest)
        vlo, vhi = st.speed_bounds_mm_s
        res = lsq_linear(unit.T / st.target_mm, 1.0 - base / st.target_mm, bounds=(1.0 / vhi, 1.0 / vlo))
        return 1.0 / res.x, base + res.x @ unit

    def deviation(self, pop: np.ndarray) -> np.ndarray:
        return np.array([float(self.study.deviation(self.speeds(*self.strokes(p))[1])) for p in pop])

    def result(self, name: str, p: np.ndarray, opt) -> StrategyResult:
        corner, rest = self.strokes(p)
        speeds, _ = self.speeds(corner, rest)
        corner = [replace(s, speed_mm_s=float(v)) for s, v in zip(corner, speeds)]
        m = self.m
        params = {
            "first_offset_mm": float(p[0]),
            "constant_zone_mm": float(p[m + 2]) if self.free_zones else self.study.constant_mm,
            "ramp_zone_mm": float(p[m + 3]) if self.free_zones else self.study.ramp_mm,
            "offsets_mm": [round(s.offset_mm, 3) for s in corner],
            "standoffs_mm": [round(s.standoff_mm, 3) for s in corner],
            "tilts_deg": [round(math.degrees(s.tilt_rad), 3) for s in corner],
            "speeds_mm_s": [round(s.speed_mm_s, 3) for s in corner],
            "optimiser": opt.method,
            "evaluations": opt.evaluations,
            "objective_rel2": opt.value,
        }
        return _result(self.study, name, corner + rest, params)


def variable_tilt_strategy(study: CornerStudy, optimise_profiles: bool = False, method: str = "pso",
                           seed: int = 0) -> StrategyResult:
    """The continuous variable tilt: the paper's zones on strokes parallel to the edge. An edge stroke on the
    bisector, M face strokes (those of the nominal raster within d1 + d2 of the edge) tilted by the zones'
    profile (`CornerStudy.tilt_at`), then the vertical raster.

    Optimised for the least squared deviation by `method` ("pso": the paper's swarm, 40 x 50, seeded; "de":
    scipy differential_evolution, seeded): the first face stroke's offset e and every corner stroke's
    standoff. With optimise_profiles ("variable_tilt_opt") the zone lengths d2, d1 (the tilt profile) are
    optimised too, and every corner stroke's speed is the least-squares best within the study's speed
    bounds for each candidate (the speed profile)."""
    problem, opt = _optimise_tilt(study, optimise_profiles, method, seed)
    return problem.result("variable_tilt_opt" if optimise_profiles else "variable_tilt", opt.x, opt)


#: A swarm generation is cut into this many pieces for the two processes (each takes the next when free;
#: more pieces cost more in transfers than they gain in balance).
SWARM_PIECES = 2


class _Deviations:
    """problem.deviation as a callable object, for a map to send once and call on each piece."""

    def __init__(self, problem: "_TiltProblem") -> None:
        self.problem = problem

    def __call__(self, pop: np.ndarray) -> np.ndarray:
        return self.problem.deviation(pop)


def _optimise_tilt(study: CornerStudy, optimise_profiles: bool, method: str, seed: int, map=None):
    """The tilt problem and its optimum. map: a map-like callable map(fn, items, *args) -> list that may
    share out each swarm generation's particles (default: the whole generation at once, here)."""
    from opl.studies.corner2d import de_minimise, pso_minimise

    problem = _TiltProblem(study, optimise_profiles, optimise_profiles)
    lo, hi = problem.bounds()
    if method == "pso":
        fun = problem.deviation
        if map is not None:  # each generation's particles in SWARM_PIECES, in order
            deviations = _Deviations(problem)

            def fun(pop):
                return np.concatenate(map(deviations, np.array_split(pop, SWARM_PIECES)))
        opt = pso_minimise(fun, lo, hi, np.random.default_rng(seed))
    elif method == "de":
        opt = de_minimise(problem.deviation, lo, hi, seed=seed, maxiter=60, popsize=8)
    else:
        raise ConfigError(f"unknown optimiser {method!r} (known: pso, de)")
    return problem, opt
