"""Speeds (`speed_fit`): the film every stroke lays at every painted face (3D deposition law, the part's
self-occlusion) is linear in 1 / speed, so the speeds are fitted to put the largest area within
target +- tolerance (`fit_stroke_speeds`); strips, corner strokes and outermost lines first try tilts
(`tilt_search_strokes`), and strokes that do more harm than good are dropped (`SpeedFit`). Then the
speed may vary along each stroke (`speed_profiles`): 1 / speed at nodes about a footprint's half-length
apart, linear in between, fitted the same way, so that a stroke slows where its neighbours leave the film
thin and speeds up where another patch's overspray already lays some (one speed per stroke can only
split the difference). This is where overspray between patches, narrow strips and curvature are
compensated. The film model itself is opl.planning.film_model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from opl.geometry.part import Part
from opl.planning.film_model import (film_figures, fit_speeds, hat_weights, profile_influence, stroke_influence,
                                     surface_points)
from opl.planning.patterns import with_strokes
from opl.planning.strokes import PatchRaster, Stroke, tilted
from opl.planning.surface_map import TILTS_RAD, stroke_clear
from opl.scene import Scene
from opl.workers import Helper

#: The speed fit predicts the film at up to FIT_MAX_FACES painted faces, strokes sampled every FIT_STEP_MM.
FIT_MAX_FACES = 3000
FIT_STEP_MM = 6.0
#: A tilt of a strip's stroke is kept when the predicted film gains more than this area fraction.
TILT_GAIN = 0.002
#: Of a stroke's tilts, this many (the best at the current speeds) get the quick speed fit that decides.
TILT_SCREEN = 2
#: Speed profiles: nodes this fraction of the footprint's half-length apart along each stroke (the film
#: averages the speed over the footprint's length, so closer nodes buy little), kept where they gain more
#: than PROFILE_GAIN of the area within tolerance over one speed per stroke.
PROFILE_NODE_FRACTION = 1.0
PROFILE_GAIN = 0.002


@dataclass(frozen=True)
class SpeedFit:
    """Per-stroke speeds fitted to the film target over the painted faces (module docstring).

    speeds_mm_s: {(patch, stroke index in the chosen candidate, after drops): speed}; before / after:
    the predicted film's figures over the painted faces (`film_figures`), with the raster speed and with
    the fitted speeds (and profiles); predicted_mm: (m,) film at the samples `fit_points(part, gun)` with the fitted speeds; dropped: (patch, stroke index before drops) of the strokes left out."""

    speeds_mm_s: dict
    before: dict
    after: dict
    predicted_mm: np.ndarray = field(repr=False)
    dropped: tuple[tuple[int, int], ...] = ()
    profiled: int = 0  # strokes whose speed varies along them (speed_mm_s: their fastest)

    def as_dict(self) -> dict:
        v = np.array(list(self.speeds_mm_s.values()), dtype=float)
        return {"strokes": int(len(v)), "min_mm_s": float(v.min()) if len(v) else None,
                "max_mm_s": float(v.max()) if len(v) else None, "before": self.before, "after": self.after,
                "dropped": [{"patch": p, "stroke": i} for p, i in self.dropped],
                "profiled_strokes": int(self.profiled)}


def fit_points(part: Part, gun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the speed fit predicts the film: `surface_points` of the painted faces, at most FIT_MAX_FACES
    (points (m, 3) mm, normals (m, 3), areas (m,) mm^2)."""
    return surface_points(part, part.painted_faces, gun, FIT_MAX_FACES)


def _tilt_options(stroke: Stroke, part: Part, tree, reach, scene: Scene, pts: np.ndarray, nrm: np.ndarray
                  ) -> list[tuple[Stroke, np.ndarray]]:
    """The tilted variants of a stroke (TILTS_RAD, least tilt first) that stay clear of the part and that
    the robot reaches (where `reach` is given), each with its influence column on the fit faces."""
    out = []
    if not stroke.reachable:  # the reach stage tried every tilt already
        return out
    for tilt in TILTS_RAD[1:]:
        cand = tilted(stroke, tilt, scene.standoff_mm)
        if not stroke_clear(part, tree, cand, scene.standoff_mm, scene.planning.min_nozzle_z_mm):
            continue
        if reach is not None and not reach(cand):
            continue
        out.append((cand, stroke_influence(scene.gun, [cand], pts, nrm, part.mesh, step_mm=FIT_STEP_MM)[:, 0]))
    return out


def profile_nodes(stroke: Stroke, spacing_mm: float) -> np.ndarray:
    """Arc positions (mm) of a stroke's speed-profile nodes: both ends and evenly between, at most
    spacing_mm apart."""
    length = float(stroke.arc_mm[-1])
    return np.linspace(0.0, length, max(1, int(math.ceil(length / spacing_mm - 1e-9))) + 1)


def _profile_columns(stroke: Stroke, spacing_mm: float, gun, pts: np.ndarray, nrm: np.ndarray, part: Part
                     ) -> np.ndarray:
    """The stroke's influence per profile node (opl.planning.film_model.profile_influence)."""
    return profile_influence(gun, stroke, profile_nodes(stroke, spacing_mm), pts, nrm, part.mesh, step_mm=FIT_STEP_MM)


def _speed_profiles(strokes: list[Stroke], v: np.ndarray, v0: np.ndarray, film: np.ndarray, pts, nrm, area,
                    scene: Scene, part: Part, helper: Helper, refs: tuple):
    """Speed profiles along the strokes (module docstring): each kept stroke's 1 / speed at nodes
    PROFILE_NODE_FRACTION x the footprint's half-length apart, linear in between, fitted to the film target
    from the speeds of the fit as a start, within [SLOWEST, FASTEST] x the raster's speed like them. Returns
    (strokes, film) with the profiles, or the strokes and film as given where the profiles gain less than
    PROFILE_GAIN of the area within tolerance."""
    from opl.planning.film_model import FASTEST, SLOWEST

    target, tol = scene.coating.target_mm, scene.coating.tolerance
    spacing = PROFILE_NODE_FRACTION * scene.gun.half_length_mm
    kept = [k for k in range(len(strokes)) if np.isfinite(v[k]) and strokes[k].reachable]
    if not kept:
        return strokes, film
    blocks = helper.map(_profile_columns, [strokes[k] for k in kept], spacing, scene.gun, pts, nrm, refs[0])
    owner = np.concatenate([np.full(b.shape[1], k) for k, b in zip(kept, blocks)])
    cols = np.hstack(blocks)
    start = v[owner]  # (strokes the robot will not run lay nothing in the fit: they are not among them)
    u = 1.0 / fit_speeds(cols, area, target, v0[owner], tol, slowest=SLOWEST, fastest=FASTEST,
                         v_max_mm_s=scene.planning.v_max_mm_s, thorough=False, near_mm_s=start)
    new_film = cols @ u
    before = film_figures(film, area, target, tol)["within_tolerance_area_fraction"]
    after = film_figures(new_film, area, target, tol)["within_tolerance_area_fraction"]
    if after <= before + PROFILE_GAIN:
        return strokes, film
    out = list(strokes)
    for k in kept:
        s = strokes[k]
        uk = u[owner == k]
        prof = 1.0 / (hat_weights(s.arc_mm, profile_nodes(s, spacing)) @ uk)
        out[k] = s.with_speed(float(prof.max())) if np.ptp(uk) <= 1e-9 * uk.max() else \
            replace(s, speed_mm_s=float(prof.max()), profile_mm_s=prof)
    return out, new_film


def _influence_column(stroke: Stroke, gun, pts: np.ndarray, nrm: np.ndarray, part: Part) -> np.ndarray:
    """`stroke_influence` of one stroke (its column of the speed fit's matrix)."""
    return stroke_influence(gun, [stroke], pts, nrm, part.mesh, step_mm=FIT_STEP_MM)[:, 0]


def tilt_search_strokes(strokes: list[Stroke], rasters, lines_per_side: int) -> list[int]:
    """Indices of the strokes the tilt search tries: corner and edge strokes, the one stroke of a patch,
    and the `lines_per_side` raster lines on each side of every patch (the planning's tilt_search_lines)."""
    single = {r.patch.index for r in rasters if len(r.best.strokes) == 1}
    outer = set()
    for r in rasters:
        lines = sorted({s.line for s in r.best.strokes if s.kind == "raster"})
        k = min(lines_per_side, (len(lines) + 1) // 2)
        outer |= {(r.patch.index, line) for line in lines[:k] + lines[len(lines) - k:]}
    return [j for j, s in enumerate(strokes)
            if s.kind in ("corner", "edge") or s.patch in single or (s.patch, s.line) in outer]


def _refine_tilts(strokes: list[Stroke], infl: np.ndarray, rasters, part: Part, tree, reach, scene: Scene,
                  area: np.ndarray, helper: Helper | None = None, refs: tuple = ()) -> tuple[list[Stroke], np.ndarray]:
    """`fit_stroke_speeds`' tilt search: the strokes and their influence columns after it. The tilted
    variants do not depend on one another, so they are built first (shared with the helper: refs are its
    (part, tree, reach)); the choice among them goes stroke after stroke."""
    p = scene.planning
    target, tol = scene.coating.target_mm, scene.coating.tolerance
    pts, nrm, _ = fit_points(part, scene.gun)
    v0 = np.array([s.speed_mm_s for s in strokes])
    strokes, infl = list(strokes), infl.copy()
    tried = tilt_search_strokes(strokes, rasters, p.tilt_search_lines)
    if helper is None or not refs:
        helper, refs = Helper(), (part, tree, reach)
    if refs[2] is None:
        refs = (*refs[:2], reach)
    options = dict(zip(tried, helper.map(_tilt_options, [strokes[j] for j in tried], *refs, scene, pts, nrm)))

    fit = (area, target, v0, tol, p.v_max_mm_s)
    v_now = fit_speeds(infl, area, target, v0, tol, v_max_mm_s=p.v_max_mm_s, thorough=False)
    current = film_figures(infl @ (1.0 / v_now), area, target, tol)["within_tolerance_area_fraction"]
    for j in tried:
        if not options[j]:
            continue
        # screened at the current speeds (column j swapped: O(samples) each), the best few refitted
        film = infl @ (1.0 / v_now)
        screened = [film_figures(film + (col - infl[:, j]) / v_now[j], area, target, tol)
                    ["within_tolerance_area_fraction"] for _, col in options[j]]
        keep = sorted(np.argsort(-np.asarray(screened), kind="stable")[:TILT_SCREEN])
        picked = [options[j][i] for i in keep]
        best = None
        scores = helper.map(_tilt_score, [col for _, col in picked], infl, j, *fit, v_now)
        for (cand, col), got in zip(picked, scores):
            if got > current + TILT_GAIN and (best is None or got > best[0]):
                best = (got, cand, col)
        if best is not None:
            current, strokes[j], infl[:, j] = best[0], best[1], best[2]
            v_now = fit_speeds(infl, area, target, v0, tol, v_max_mm_s=p.v_max_mm_s, thorough=False)
    return strokes, infl


def _tilt_score(col: np.ndarray | None, infl: np.ndarray, j: int, area: np.ndarray, target: float, v0: np.ndarray,
                tol: float, v_max_mm_s: float, near_mm_s: np.ndarray | None = None) -> float:
    """The tilt search's figure: the predicted area fraction within tolerance after a quick speed fit, with
    column j of the influence matrix replaced by col (None: as it is), started from near_mm_s where given
    (the speeds fitted before the column changed)."""
    if col is not None:
        infl = infl.copy()
        infl[:, j] = col
    v = fit_speeds(infl, area, target, v0, tol, v_max_mm_s=v_max_mm_s, thorough=False, near_mm_s=near_mm_s)
    return film_figures(infl @ (1.0 / v), area, target, tol)["within_tolerance_area_fraction"]


def fit_stroke_speeds(part: Part, rasters: tuple[PatchRaster, ...], scene: Scene, tree=None, reach=None,
                      helper: Helper | None = None, refs: tuple = ()) -> tuple[tuple[PatchRaster, ...], SpeedFit]:
    """The chosen rasters with each stroke's speed fitted to the film target over every painted face
    (opl.planning.film_model.fit_speeds, strokes that do more harm than good dropped). Before that, the strokes
    that paint a strip on their own (the one stroke of a patch, corner strokes) and each raster's outermost
    lines (the planning's tilt_search_lines on each side) try the tilts of TILTS_RAD about their travel
    axis, one stroke after the other, each keeping the tilt (clear of the part,
    reachable where `reach` is given) with the best predicted film after a quick speed fit (gain over
    TILT_GAIN): where to aim a narrow strip's overspray is a film question, not a geometric one."""
    p = scene.planning
    strokes = [s for r in rasters for s in r.best.strokes]
    pts, nrm, area = fit_points(part, scene.gun)
    if helper is None or not refs:
        helper, refs = Helper(), (part, tree, reach)
    columns = helper.map(_influence_column, strokes, scene.gun, pts, nrm, refs[0])  # one per stroke
    infl = np.column_stack(columns) if columns else np.zeros((len(pts), 0))
    lost = np.array([not s.reachable for s in strokes], dtype=bool)
    infl[:, lost] = 0.0  # the robot will not run them: their neighbours' speeds make up what they can
    v0 = np.array([s.speed_mm_s for s in strokes])
    target, tol = scene.coating.target_mm, scene.coating.tolerance
    if tree is not None:
        strokes, infl = _refine_tilts(strokes, infl, rasters, part, tree, reach, scene, area, helper, refs)
    v = fit_speeds(infl, area, target, v0, tol, v_max_mm_s=p.v_max_mm_s, drop=True)
    v = np.where(lost, v0, v)  # kept as planned, for the robot stages to report
    before = film_figures(infl @ (1.0 / v0), area, target, tol)
    film = infl @ np.where(np.isfinite(v), 1.0 / v, 0.0)
    strokes = [s.with_speed(v[k]) if np.isfinite(v[k]) else s for k, s in enumerate(strokes)]
    if p.speed_profiles:
        strokes, film = _speed_profiles(strokes, v, v0, film, pts, nrm, area, scene, part, helper, refs)
    helper.idle()  # the sequencing is this process's alone
    after = film_figures(film, area, target, tol)
    out, speeds, dropped, k = [], {}, [], 0
    for r in rasters:
        new = []
        for i in range(len(r.best.strokes)):
            s = strokes[k]
            if np.isfinite(v[k]):
                new.append(s)
                speeds[(r.patch.index, len(new) - 1)] = float(s.speed_mm_s)
            else:
                dropped.append((r.patch.index, i))
            k += 1
        if not new:  # every stroke of the patch dropped: its neighbours' overspray paints it
            continue
        out.append(with_strokes(r, new, p.approach_mm))
    profiled = sum(s.profile_mm_s is not None for r in out for s in r.best.strokes)
    return tuple(out), SpeedFit(speeds, before, after, film, tuple(dropped), profiled)
