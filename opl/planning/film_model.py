"""The planner's film model and speed fit (opl.planning.raster, step 9).

`stroke_influence`: the film each stroke lays at surface points at 1 mm/s, by the 3D deposition law of
opl.gun.deposition (with the part's self-occlusion, and no far end to the cone); `fit_speeds`: the stroke
speeds that put as much of the area as they can within the film tolerance (strokes that do more harm
than good optionally dropped); `film_figures`: the film's figures against the target; `film_quality`: the
predicted film of a candidate raster after fitted speeds, which ranks the candidates.
Everything here is in the world frame, mm, s.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import lsq_linear

from opl.gun.deposition import deposition_rate
from opl.gun.models import GunModel
from opl.geometry.part import Part
from opl.geometry.rays import first_hits
from opl.planning.segmentation import Patch
from opl.planning.strokes import Stroke

#: Fitted stroke speeds stay within these factors of the raster's speed.
SLOWEST = 0.5
FASTEST = 6.0
#: Half-widths of the saturating loss of `fit_speeds`, in tolerances, run in turn.
FIT_SCHEDULE = (2.0, 1.0, 0.5, 0.25)
FIT_MAX_ITER = 60
#: `fit_speeds(drop=True)` drops a stroke when that gains more than this area fraction within tolerance.
DROP_GAIN = 0.002
#: The film prediction that ranks candidate rasters samples the strokes every QUALITY_STEP_MM.
QUALITY_STEP_MM = 8.0
#: ... on at most about this many of the patch's faces (every k-th face of a larger patch), within this
#: fraction of the film tolerance (a plan that keeps the film well inside the band is the robust one).
QUALITY_MAX_FACES = 2000
QUALITY_MARGIN = 0.8


def film_figures(film_mm: np.ndarray, areas_mm2: np.ndarray, target_mm: float, tolerance: float) -> dict:
    """Area-weighted mean, min, max (relative to target) and the area fraction within +-tolerance."""
    rel = np.asarray(film_mm, dtype=float) / target_mm
    a = np.asarray(areas_mm2, dtype=float)
    return {"mean_rel": float(np.average(rel, weights=a)), "min_rel": float(rel.min()), "max_rel": float(rel.max()),
            "within_tolerance_area_fraction": float(a[np.abs(rel - 1.0) <= tolerance].sum() / a.sum())}


def _resample(stroke: Stroke, step_mm: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Poses every step_mm along a stroke (cell centres): positions (k, 3), rotations (k, 3, 3), cell length."""
    p, r = stroke.positions_mm, stroke.rotations
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    k = max(1, int(math.ceil(arc[-1] / step_mm)))
    ds = arc[-1] / k
    u = (np.arange(k) + 0.5) * ds
    pos = np.stack([np.interp(u, arc, p[:, i]) for i in range(3)], axis=1)
    rot = r[np.clip(np.searchsorted(arc, u) - 1, 0, len(p) - 2)]
    return pos, rot, ds


def _rates(gun: GunModel, stroke: Stroke, pts: np.ndarray, nrm: np.ndarray, mesh, step_mm: float,
           occlusion_step_mm: float):
    """A stroke resampled every step_mm and the deposition rate of its poses at the points that may get
    paint: (near, ds, cells, chunks), near the indices of those points, ds the cell length, chunks yielding
    (first cell, rate (c, len(near)) mm/s) in runs of up to 64 cells (occluded rates zeroed when mesh is
    given, tested every occlusion_step_mm), and the number of cells."""
    pos, rot, ds = _resample(stroke, step_mm)
    near = _in_cone(gun, pos, rot, pts, step_mm)
    every = max(1, int(round(occlusion_step_mm / step_mm)))

    def chunks():
        for a in range(0, len(pos), 64):
            rate = deposition_rate(gun, pos[a:a + 64], rot[a:a + 64], pts[near], nrm[near])  # (c, n)
            if mesh is not None:
                rate *= _visible(mesh, pos[a:a + 64], pts[near], nrm[near], rate > 0, every)
            yield a, rate

    return near, ds, len(pos), chunks


def stroke_influence(gun: GunModel, strokes: list[Stroke], points_mm: np.ndarray, normals: np.ndarray,
                     mesh=None, step_mm: float = 4.0, occlusion_step_mm: float = 24.0) -> np.ndarray:
    """(m, k) film (mm) that each of k strokes lays at m surface points when flown at 1 mm/s, by the 3D
    deposition law (opl.gun.deposition), with the part's self-occlusion when mesh is given (a ray from the
    point to the nozzle that meets the part first blocks it, tested every occlusion_step_mm of the stroke)."""
    pts = np.asarray(points_mm, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    out = np.zeros((len(pts), len(strokes)))
    for j, s in enumerate(strokes):
        near, ds, _, chunks = _rates(gun, s, pts, nrm, mesh, step_mm, occlusion_step_mm)
        if len(near) == 0:
            continue
        film = np.zeros(len(near))
        for _, rate in chunks():
            film += rate.sum(axis=0) * ds
        out[near, j] = film
    return out


def hat_weights(arc_mm: np.ndarray, nodes_mm: np.ndarray) -> np.ndarray:
    """(c, K) the piecewise-linear interpolation weights of the nodes (K,) at the arc positions (c,): 1 at a
    node, falling linearly to 0 at its neighbours; every row sums to 1 between the first and last node."""
    a = np.clip(np.asarray(arc_mm, dtype=float), nodes_mm[0], nodes_mm[-1])
    k = np.clip(np.searchsorted(nodes_mm, a, side="right") - 1, 0, len(nodes_mm) - 2)
    frac = (a - nodes_mm[k]) / np.maximum(nodes_mm[k + 1] - nodes_mm[k], 1e-12)
    w = np.zeros((len(a), len(nodes_mm)))
    w[np.arange(len(a)), k] = 1.0 - frac
    w[np.arange(len(a)), k + 1] += frac
    return w


def profile_influence(gun: GunModel, stroke: Stroke, nodes_mm: np.ndarray, points_mm: np.ndarray,
                      normals: np.ndarray, mesh=None, step_mm: float = 4.0, occlusion_step_mm: float = 24.0
                      ) -> np.ndarray:
    """(m, K) the film the stroke lays at m surface points with 1 / speed = 1 s/mm at node k (K nodes at arc
    positions nodes_mm along it, first at 0 and last at its length) and 0 at the others, 1 / speed linear
    in between: the film of a speed profile is this times its 1 / speed at the nodes. The columns add up
    to `stroke_influence`'s one (the same resampling, law and occlusion)."""
    pts = np.asarray(points_mm, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    nodes = np.asarray(nodes_mm, dtype=float)
    out = np.zeros((len(pts), len(nodes)))
    near, ds, cells, chunks = _rates(gun, stroke, pts, nrm, mesh, step_mm, occlusion_step_mm)
    if len(near) == 0:
        return out
    w = hat_weights((np.arange(cells) + 0.5) * ds, nodes)
    film = np.zeros((len(near), len(nodes)))
    for a, rate in chunks():
        film += rate.T @ w[a:a + 64] * ds
    out[near] = film
    return out


def _in_cone(gun: GunModel, pos: np.ndarray, rot: np.ndarray, pts: np.ndarray, step_mm: float) -> np.ndarray:
    """Indices of the points that may lie in the spray cone of some pose of a stroke (a superset: the cone
    of every ~50 mm of the stroke, widened by the motion between those poses and 10 %). The cone has no
    far end: paint that passes a narrow face lands on whatever lies behind it."""
    every = max(1, int(50.0 // step_mm))
    keys = np.arange(0, len(pos), every)
    slope = 1.1 * max(gun.half_width_mm, gun.half_length_mm) / gun.standoff_mm
    pad = every * step_mm
    near = np.zeros(len(pts), dtype=bool)
    for k in keys:
        ray = pts - pos[k]
        h = ray @ rot[k][:, 2]
        lat = np.linalg.norm(ray - h[:, None] * rot[k][:, 2][None, :], axis=1)
        near |= (h > 0) & (lat <= slope * h + pad)
    return np.flatnonzero(near)


def _visible(mesh, apex: np.ndarray, pts: np.ndarray, nrm: np.ndarray, wet: np.ndarray, every: int) -> np.ndarray:
    """(c, n) 1.0 where the segment from each point to each apex is clear of the part, tested at every
    `every`-th apex and held for the apexes around it; 0.0 where blocked."""
    c = len(apex)
    keys = np.arange(0, c, every)
    vis = np.ones(wet.shape)
    for i, key in enumerate(keys):
        rows = slice(key, min(c, key + every))
        cols = np.flatnonzero(wet[rows].any(axis=0))
        if len(cols) == 0:
            continue
        origin = pts[cols] + 0.5 * nrm[cols]
        ray = apex[min(c - 1, key + every // 2)] - origin
        dist = np.linalg.norm(ray, axis=1)
        hit, ri, _ = first_hits(mesh, origin, ray / dist[:, None])
        if len(ri):
            blocked = np.linalg.norm(hit - origin[ri], axis=1) < dist[ri] - 1.0
            vis[rows, cols[ri[blocked]]] = 0.0
    return vis


#: With more strokes on than this, only this many drop candidates (the best at the current speeds) get
#: a refit each round.
DROP_SCREEN = 12


def fit_speeds(influence: np.ndarray, areas_mm2: np.ndarray, target_mm: float, speeds_mm_s: np.ndarray,
               tolerance: float = 0.05, slowest: float = SLOWEST, fastest: float = FASTEST,
               v_max_mm_s: float = math.inf, drop: bool = False, thorough: bool = True,
               near_mm_s: np.ndarray | None = None) -> np.ndarray:
    """Stroke speeds (k,) that put as much of the area as they can within target +- tolerance (`_fit`);
    with drop, also strokes left out (speed inf): greedily, the stroke whose dropping (and a quick refit
    of the others) gains most, while that gains more than DROP_GAIN of the area (a strip its
    neighbours' overspray already paints, or a stroke whose own overspray costs more than it paints).
    near_mm_s: speeds (k,) fitted to a nearly equal problem (one column changed): a quick fit (not
    thorough) then starts from them alone, at the schedule's narrow end, instead of a fresh
    least-squares start."""
    v = _fit(influence, areas_mm2, target_mm, speeds_mm_s, tolerance, slowest, fastest, v_max_mm_s, thorough,
             near_mm_s)
    if not drop:
        return v
    v0 = np.asarray(speeds_mm_s, dtype=float)
    area = np.asarray(areas_mm2, dtype=float)
    rel = influence / target_mm

    def within(vv):
        u = np.where(np.isfinite(vv), 1.0 / vv, 0.0)
        return float(area[np.abs(rel @ u - 1.0) <= tolerance].sum() / area.sum())

    best, best_in = v, within(v)
    while True:
        on = np.flatnonzero(np.isfinite(best))
        trial = list(on)
        if len(on) <= 1:
            return best
        if len(trial) > DROP_SCREEN:
            # screen first at the current speeds (the film less the stroke's share: O(samples) each) and
            # refit only the most promising few: a refit per stroke made each round quadratic in strokes
            u = np.where(np.isfinite(best), 1.0 / best, 0.0)
            film = rel @ u
            screened = [float(area[np.abs(film - rel[:, j] * u[j] - 1.0) <= tolerance].sum()) for j in trial]
            order = np.argsort(-np.asarray(screened), kind="stable")[:DROP_SCREEN]
            trial = [trial[i] for i in sorted(order)]
        tries = []
        for j in trial:
            keep = on[on != j]
            vv = np.full(len(v0), np.inf)
            vv[keep] = _fit(influence[:, keep], areas_mm2, target_mm, v0[keep], tolerance, slowest, fastest,
                            v_max_mm_s, False, best[keep])
            tries.append((within(vv), j))
        got, j = max(tries, key=lambda t: t[0])
        if got <= best_in + DROP_GAIN:
            return best
        keep = on[on != j]
        vv = np.full(len(v0), np.inf)
        vv[keep] = _fit(influence[:, keep], areas_mm2, target_mm, v0[keep], tolerance, slowest, fastest, v_max_mm_s,
                        True)
        best, best_in = vv, max(got, within(vv))


def _projected_descent(fun, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int) -> np.ndarray:
    """Minimise fun(x) -> (value, gradient) over the box lo <= x <= hi: projected gradient steps with the
    Barzilai-Borwein step length and backtracking (each step lowers the value). Numpy only: a few dozen
    variables, where a general solver's per-iteration overhead dominates."""
    x = np.clip(x0, lo, hi)
    f, g = fun(x)
    scale = float(np.max(hi - lo)) if np.isfinite(hi - lo).all() else 1.0
    step = 0.1 * scale / max(float(np.linalg.norm(g)), 1e-300)
    for _ in range(iterations):
        while True:
            xn = np.clip(x - step * g, lo, hi)
            fn, gn = fun(xn)
            if fn <= f or step < 1e-12 * scale:
                break
            step *= 0.5
        dx, dg = xn - x, gn - g
        if np.abs(dx).max() <= 1e-9 * scale:
            return xn
        denom = float(dx @ dg)
        step = float(dx @ dx) / denom if denom > 1e-300 else 2.0 * step
        x, f, g = xn, fn, gn
    return x


def _fit(influence: np.ndarray, areas_mm2: np.ndarray, target_mm: float, speeds_mm_s: np.ndarray,
         tolerance: float, slowest: float, fastest: float, v_max_mm_s: float, thorough: bool = True,
         near_mm_s: np.ndarray | None = None) -> np.ndarray:
    """Stroke speeds (k,) that put as much of the area as they can within target +- tolerance.

    The film is linear in u = 1 / v: film = influence (m, k) @ u (influence at 1 mm/s). Starts: the
    bounded least-squares fit of sum a (film / target - 1)^2, and unless not thorough the raster's speeds
    and the fit with each stroke in turn at its fastest (on every other half-width of the schedule);
    from each, projected gradient descent (`_projected_descent`) on a saturating loss
    sum a (1 - exp(-(max(0, |e| - h) / h)^2)), e = film / target - 1, h a half-width, which counts a point far outside the band no more than one just outside (it is lost either
    way), so a few overlaps at borders do not drag the rest of the film off target. The speeds with the
    largest area fraction within the band win (the raster's speeds if nothing beats them). The loss's
    half-width h starts wide and narrows (FIT_SCHEDULE x tolerance, each run from the last), which steers
    clear of the poor local optima a narrow band alone falls into. Each speed
    stays within [slowest, fastest] x its raster speed and at or under v_max_mm_s."""
    v0 = np.asarray(speeds_mm_s, dtype=float)
    area = np.asarray(areas_mm2, dtype=float)
    area = area / area.sum()
    rel = influence / target_mm
    used = np.abs(rel).sum(axis=0) > 0
    u0 = 1.0 / v0
    if not used.any():
        return v0.copy()
    # points no stroke reaches add a constant to every objective below: leave them out
    reached = np.abs(rel).sum(axis=1) > 0
    rel, area = np.ascontiguousarray(rel[reached]), area[reached]
    rel_t = np.ascontiguousarray(rel.T)
    lo = 1.0 / np.minimum(fastest * v0, v_max_mm_s)
    hi = 1.0 / (slowest * v0)
    lo, hi = np.where(used, lo, u0), np.where(used, hi, u0)
    total = float(area.sum())
    if near_mm_s is not None and not thorough:
        ls = np.clip(1.0 / np.asarray(near_mm_s, dtype=float), lo, hi)
    else:
        w = np.sqrt(area)
        ls = u0.copy()
        ls[used] = lsq_linear(rel[:, used] * w[:, None], w, bounds=(lo[used], hi[used]), method="bvls").x

    def within(u):
        return float(area[np.abs(rel @ u - 1.0) <= tolerance].sum())

    def loss(u, half):  # the saturating loss and its gradient, with as few array passes as possible
        e = rel @ u
        e -= 1.0
        excess = np.abs(e)
        excess -= half
        np.maximum(excess, 0.0, out=excess)
        excess *= 1.0 / half
        g = np.exp(-(excess * excess))
        g *= area
        f = total - float(g.sum())
        g *= excess
        g *= 2.0 / half
        np.copysign(g, e, out=g)
        return f, rel_t @ g

    best, best_in = u0, within(u0)
    first = FIT_SCHEDULE[-2:] if (near_mm_s is not None and not thorough) else FIT_SCHEDULE
    starts = [(ls, first)] + ([(np.clip(u0, lo, hi), FIT_SCHEDULE)] if thorough else [])
    for j in np.flatnonzero(used) if thorough else ():  # each stroke nearly off: another basin to start from
        off = ls.copy()
        off[j] = lo[j]
        starts.append((off, FIT_SCHEDULE[1::2]))
    for start, schedule in starts:
        u = start
        if within(u) > best_in + 1e-12:
            best, best_in = u, within(u)
        for factor in schedule:  # wide band first, then narrower: fewer poor local optima
            u = _projected_descent(lambda x: loss(x, factor * tolerance), u, lo, hi, FIT_MAX_ITER)
            got = within(u)
            if got > best_in + 1e-12:
                best, best_in = u, got
    return 1.0 / best


#: The planner's film predictions sample the surface with triangles of no edge longer than this fraction
#: of the footprint's smaller semi-axis (a few across the footprint, over which the film is smooth).
SAMPLE_EDGE_FRACTION = 0.65


def surface_points(part: Part, faces: np.ndarray, gun: GunModel, max_count: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the planner predicts the film over the faces `faces` of the part: (points (m, 3) mm, unit
    normals (m, 3), areas (m,) mm^2), whatever the triangulation. Where every face is already smaller than
    SAMPLE_EDGE_FRACTION of the footprint, the faces themselves; else the faces subdivided to that size
    (`opl.geometry.samples.sample_surface`); every k-th of more than max_count. So a wall of two
    triangles is judged over its area, as the run's film is, not at two centroids."""
    from opl.geometry.samples import max_edge_for_gun, sample_surface

    faces = np.asarray(faces, dtype=np.int64)
    edge = max_edge_for_gun(gun, SAMPLE_EDGE_FRACTION)
    tri = np.asarray(part.mesh.vertices)[np.asarray(part.mesh.faces)[faces]]
    longest = float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max()) if len(faces) else 0.0
    if longest <= edge:
        keep = faces[:: max(1, int(math.ceil(len(faces) / max_count)))]
        return part.face_centers_mm[keep], part.face_normals[keep], part.face_areas_mm2[keep]
    samples = sample_surface((np.asarray(part.mesh.vertices), np.asarray(part.mesh.faces)[faces]), edge)
    normals = np.asarray(part.face_normals)[faces][samples.source_face]  # the face's own orientation
    k = slice(None, None, max(1, int(math.ceil(len(samples.points_mm) / max_count))))
    return samples.points_mm[k], normals[k], samples.areas_mm2[k]


def film_quality(part: Part, patch: Patch, strokes, gun: GunModel, target_mm: float, tolerance: float) -> float:
    """The predicted area fraction of the patch's surface within target +- tolerance after the strokes are
    flown at fitted speeds (`stroke_influence` with the part's occlusion on a coarser step, `fit_speeds`;
    at `surface_points`, at most QUALITY_MAX_FACES)."""
    pts, nrm, area = surface_points(part, patch.faces, gun, QUALITY_MAX_FACES)
    infl = stroke_influence(gun, list(strokes), pts, nrm, part.mesh,
                            step_mm=QUALITY_STEP_MM, occlusion_step_mm=4 * QUALITY_STEP_MM)
    v0 = np.array([s.speed_mm_s for s in strokes])
    v = fit_speeds(infl, area, target_mm, v0, tolerance)
    return film_figures(infl @ (1.0 / v), area, target_mm, tolerance)["within_tolerance_area_fraction"]
