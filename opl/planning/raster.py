"""Strokes within a patch: candidate rasters, mapped onto the surface, scored, the best one picked.

For one patch (opl.planning.segmentation.Patch):

1. Plane. The patch is projected onto its best-fit plane (normal = the patch's L2,1 normal, origin =
   its centroid) or, as the paper does, onto the coordinate plane (XOY, XOZ, YOZ) with the largest
   projected area (`projection` = "best-fit", "coordinate" or "both").
2. Directions. Strokes run along direction d in that plane, tried at the principal axes of the projected
   patch and at a sweep of angles over [0, pi) (`direction_step_rad`).
3. Raster lines. Strokes are parallel lines at the spacing w of `opl.gun.spacing` (the footprint's long axis
   across them), speed v, w measured along the surface across the strokes (`surface_spacing`; the
   plane's t is mapped through the surface's arc length). Across the strokes the raster covers the
   patch's extent plus a margin at each side, with exactly w between lines (so the film law of
   opl.gun.spacing holds); it is anchored on a shared side when only one side is shared, else centred
   (the lattice may fall short of the band by EDGE_SLACK w before a line is added):
     - free side (the part's edge, a face that is not painted, or a border sharper than
       `sharp_edge_rad`): margin = `edge_overspray_across_mm`, by default a_eff - w, where a_eff
       (`effective_half_width_mm`) is the lateral offset beyond which one pass lays less than half the
       film tolerance (about 0.92 a for the paper's gun): the outermost stroke lies at most w - a_eff
       inside the edge (or at least a_eff - w outside it when a_eff > w), so no stroke that would add
       more than that to the edge is missing and the edge keeps the raster's film;
     - shared side (a smooth border with another patch): margin = -w/2, the outermost stroke runs half a
       spacing inside the border, so the two patches' rasters continue each other's spacing across it;
     - closed side (a free edge at a concave corner, where the gun cannot pass: the outermost line keeps
       under half its length once the blocked samples are cut): the raster is anchored there instead,
       its outermost line w - a_eff inside the edge, moved in by 0.1 w steps up to w / 2 until clear.
   A band free at both sides (a panel, a narrow strip) is also rastered with a fitted lattice
   (`LatticeFit`): the fewest lines whose 1D film, the sum of one pass's lateral profile, keeps within
   the spacing ripple over the whole band, edges included, at any spacing (the ripple is not monotone in
   w), centred, the speed scaled to keep the film level; both lattices are candidates. A strip narrower
   than the footprint gets one stroke down its middle.
   Each line's stroke spans the patch within the band of half a spacing either side of it (gaps shorter
   than twice the along-stroke extension are bridged, longer ones split the stroke); an end on a shared
   border is where the line itself crosses the border.
4. Stroke ends. At a free edge the stroke runs on past the edge by `edge_overspray_along_mm`, by default
   the footprint's half-length b, so that the whole footprint passes over the edge and it gets the full
   film. At a shared border the stroke ends with the nozzle's axis on the border.
   Blending rule at shared borders: each side lays the half of its film ramp that reaches across the
   border (a stroke stopping on the border has passed only the leading half of its footprint over the
   border line; a raster whose outermost stroke is w/2 inside leaves the border with half the overlap);
   the two halves add up to the full film when the two rasters are parallel and in phase, and to the
   full film within the half ramps' mismatch otherwise. The coating simulation measures the result.
5. Surface. Each stroke is sampled every `step_mm` in the plane and each sample is cast along -normal
   onto the patch's faces (embree). Samples that miss (extensions beyond the patch) carry on straight
   along the surface tangent at the line's nearest hit, with its gun axis, so the gun keeps its heading
   and attitude past the edge (`opl.planning.surface_map._extend_off_patch`). The gun axis is the patch's
   face normals smoothed over the footprint scale (a Gaussian of radius `normal_smoothing_mm`, default
   the footprint half-width, interpolated barycentrically), so it does not jitter with the mesh; the
   nozzle sits at the standoff along that axis and sprays along -axis, its long axis across the stroke.
   A patch whose normals spread more than 60 deg from its best-fit normal (a sheet rolling round an
   edge) is projected onto the plane bisecting its normals (`minimax_normal`) instead. A line on the
   patch that would lose most of its band to blocked samples (next to a concave corner) tilts the gun
   about its travel axis, 15, 30, 45 deg either way, aimed at the same points, and keeps the first tilt
   that clears 90 % of it (else the best).
6. Patterns. "zigzag" reverses every other line (short turns); "one-way" sprays every line the same
   way and flies back with the gun off over a lifted midpoint.
7. Scores (opl.planning.score). For every candidate (direction x pattern x projection): the paper's dc, ps,
   lm, its G across the patch's candidates, an estimated cycle time and the coverage (area fraction of
   the patch within 0.6 w of a stroke). Stroke samples where the nozzle would be inside the part, have
   part geometry in front of it closer than 0.8 x standoff (closer than its own aim point, for a sample
   aimed at the patch), bring the gun head (60 mm behind the nozzle) within ~30 mm of the part, or go
   below `min_nozzle_z_mm` are cut out (the stroke is split there and pieces that are only extension are
   dropped), which is where coverage can fall short. The chosen candidate: best coverage (within 1 %),
   then within `time_slack` of the fastest, then those along `preferred_axis` if any, then (with
   `film_select`) those whose predicted film after fitted speeds (`film_quality`) keeps the most of the
   patch within 0.8 x the film tolerance, then the largest G.
8. Corners. A boundary edge of a patch where the surface meets a wall (a ray across it, just off the
   face, hits a face turned back within 40 mm: `concave_edges`) is a concave corner; neither face's
   raster can put its footprint past it. `corner_stroke` lays one stroke along it, aimed at the corner
   line with the gun on the bisector of the two normals, running on b past its ends.
9. Film (`stroke_influence`, `fit_speeds`). The film a stroke lays at surface points at 1 mm/s, by the
   3D deposition law of opl.gun.deposition (with the part's self-occlusion, and no far end to the cone: paint
   that passes a narrow face lands on what lies behind it); the planner fits every stroke's speed to it.

The code, by concern: opl.planning.strokes (the values: `RasterOptions`, `PlaneFrame`, `Stroke`, `Candidate`,
`PatchRaster`, and `tilted`, `pitched`), opl.planning.patch_geometry (step 1, the patch's boundary and
smoothed normals, `surface_tree`), this module (steps 2-4 and 7: raster lines, `LatticeFit`, `plan_patch`),
opl.planning.surface_map (step 5 and the clearance tests, `stroke_clear`), opl.planning.patterns (step 6),
opl.planning.corners (step 8) and opl.planning.film_model (step 9 and `film_quality`).

Everything here is in the world frame, mm, s, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from opl.errors import PlanningError
from opl.gun.models import GunModel
from opl.geometry.part import Part
from opl.planning.film_model import QUALITY_MARGIN, film_quality
from opl.planning.patch_geometry import _PatchGeometry, patch_geometry, plane_frames
from opl.planning.patterns import order_strokes
from opl.planning.score import cycle_time_s, g_scores, plan_figures, select
from opl.planning.segmentation import Patch
from opl.planning.strokes import Candidate, PatchRaster, PlaneFrame, RasterOptions, Stroke, _Line2D
from opl.planning.surface_map import _map_lines
from opl.gun.spacing import SpacingResult

_INTERVAL_FLOATS = 1_000_000  # floats per chunk of _line_intervals
BAND_SAMPLES = 5  # lines sampled across each stroke's band of +-w/2
MIN_STROKE_MM = 1.0
#: The raster lattice (n - 1) w may fall short of the band it should span by this fraction of w in total
#: (half at each side) before another stroke is added: a band a few mm wider than the lattice would
#: otherwise cost a whole stroke for a film change far inside the tolerance.
EDGE_SLACK = 0.1
#: A face counts as covered when a stroke's aimed surface point is within this many spacings of it (the
#: raster leaves no point farther than w/2 from a stroke, plus slack for the sampling step).
COVER_RADIUS = 0.6
#: A side is closed (a concave corner) when its outermost raster line keeps under this fraction of its
#: length after the blocked nozzle samples are cut; the closed-side search moves the line in by CLOSED_STEP w.
CLOSED_KEPT_FRACTION = 0.5
CLOSED_STEP = 0.1
#: Strokes within this angle of `preferred_axis` count as running along it.
PREFERRED_AXIS_RAD = math.radians(5.0)


# ----------------------------------------------------------------------------------- 2D raster lines


def _line_intervals(tri_st: np.ndarray, t0: np.ndarray, chunk: int | None = None) -> list[np.ndarray]:
    """For each line t = t0[j], the merged s-intervals (k, 2) where it crosses the triangles (m, 3, 2).
    Vectorised over chunks of consecutive lines (`chunk` of them; default about _INTERVAL_FLOATS floats'
    worth), each crossed only with the triangles whose t-range meets the chunk's: give lines that lie
    close together consecutively."""
    s, t = tri_st[..., 0], tri_st[..., 1]  # (m, 3)
    s1, t1 = np.roll(s, -1, axis=1), np.roll(t, -1, axis=1)
    ds, dt, edge = s1 - s, t1 - t, t != t1
    t_lo, t_hi = t.min(axis=1), t.max(axis=1)
    t0 = np.atleast_1d(np.asarray(t0, dtype=float))
    out = []
    if chunk is None:
        chunk = max(1, _INTERVAL_FLOATS // max(1, 3 * len(s)))
    for a in range(0, len(t0), chunk):
        tc = t0[a:a + chunk]
        near = np.flatnonzero((t_hi >= tc.min()) & (t_lo <= tc.max()))  # the others cannot cross
        ss, tt, tt1, dss, dtt, ee = s[near], t[near], t1[near], ds[near], dt[near], edge[near]
        tj = tc[:, None, None]
        cross = ((tt - tj) * (tt1 - tj) <= 0) & ee
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = ss + (tj - tt) * dss / dtt
        lo = np.where(cross, sx, np.inf).min(axis=2, initial=np.inf)
        hi = np.where(cross, sx, -np.inf).max(axis=2, initial=-np.inf)
        ok = np.isfinite(lo) & np.isfinite(hi)
        for r in range(len(lo)):
            out.append(_merge(np.column_stack([lo[r][ok[r]], hi[r][ok[r]]]), 1e-6))
    return out


def _merge(iv: np.ndarray, gap: float) -> np.ndarray:
    """Merge intervals (k, 2) whose gaps are <= gap."""
    if len(iv) == 0:
        return iv.reshape(0, 2)
    iv = iv[np.argsort(iv[:, 0], kind="stable")]
    reach = np.maximum.accumulate(iv[:, 1])
    start = np.concatenate([[True], iv[1:, 0] > reach[:-1] + gap])
    lo = iv[start, 0]
    last = np.append(np.flatnonzero(start)[1:] - 1, len(iv) - 1)  # reach is non-decreasing: a group's max
    return np.column_stack([lo, reach[last]])


def _nearest_free(points: np.ndarray, seg: np.ndarray, free: np.ndarray) -> np.ndarray:
    """For 2D points (k, 2): is the nearest boundary segment (e, 2, 2) a free edge?"""
    if len(seg) == 0:
        return np.ones(len(points), dtype=bool)
    a, b = seg[:, 0], seg[:, 1]
    ab = b - a
    l2 = np.maximum((ab**2).sum(axis=1), 1e-18)
    ap = points[:, None, :] - a[None]
    tt = np.clip((ap * ab[None]).sum(-1) / l2[None], 0.0, 1.0)
    d = ((ap - tt[..., None] * ab[None]) ** 2).sum(-1)
    return free[np.argmin(d, axis=1)]


def _side(seg_t: np.ndarray, seg_len: np.ndarray, free: np.ndarray, edge: float, side: int, w: float
          ) -> tuple[bool, float]:
    """Kind of the raster's side (side = -1: low t, +1: high t) and where its border lies.

    Looks at the boundary segments within w/2 of the extreme t, weighted by length: mostly free edge ->
    (True, the extreme t); mostly shared -> (False, the length-weighted mean t of those shared segments,
    which both patches of a border see alike)."""
    near = (seg_t.max(axis=1) >= edge - w / 2) if side > 0 else (seg_t.min(axis=1) <= edge + w / 2)
    if not near.any() or seg_len[near & free].sum() >= 0.5 * seg_len[near].sum():
        return True, edge
    shared = near & ~free
    mid = seg_t[shared].mean(axis=1)
    return False, float(np.average(mid, weights=np.maximum(seg_len[shared], 1e-12)))


def surface_arc(tri_st: np.ndarray, normals_etn: np.ndarray, areas: np.ndarray, w: float, bin_mm: float = 5.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Arc length across the strokes on the surface as a function of the plane's t: (t_grid, arc_grid).

    A face whose normal, in the (along, across, plane normal) frame, is normals_etn contributes the stretch
    sqrt(1 + slope^2) with slope = n_across / n_normal (how much surface one mm of t covers); stretches
    are area-averaged in bins of bin_mm along t and integrated. Beyond the patch (and in empty bins) the
    stretch is 1."""
    tc = tri_st[..., 1].mean(axis=1)
    lo, hi = float(tri_st[..., 1].min()) - 3 * w, float(tri_st[..., 1].max()) + 3 * w
    nb = max(1, int(math.ceil((hi - lo) / bin_mm)))
    edges = lo + np.arange(nb + 1) * bin_mm
    nz = np.where(np.abs(normals_etn[:, 2]) > 0.2, np.abs(normals_etn[:, 2]), 0.2)  # cap the stretch at ~5
    stretch = np.sqrt(1.0 + (normals_etn[:, 1] / nz) ** 2)
    b = np.clip(((tc - lo) / bin_mm).astype(int), 0, nb - 1)
    wsum = np.bincount(b, weights=areas, minlength=nb)
    ssum = np.bincount(b, weights=areas * stretch, minlength=nb)
    k = np.where(wsum > 0, ssum / np.where(wsum > 0, wsum, 1.0), 1.0)
    arc = np.concatenate([[0.0], np.cumsum(k * bin_mm)])
    return edges, arc


@dataclass(frozen=True)
class LatticeFit:
    """Stroke lines across a band free at both sides (module docstring, step 3): the fewest lines whose
    1D film (the sum of one pass's lateral profile over the lines) keeps within +-tolerance over the
    whole band, edges included, with the line spacing free (w_min .. 2 a) and the speed setting the level.

    gun: its `stroke_profile`; w_mm, v_mm_s: the periodic raster's spacing and speed (the speed scale of a
    fit is relative to them); tolerance: the ripple allowed."""

    gun: GunModel
    w_mm: float
    v_mm_s: float
    tolerance: float
    w_min_mm: float = 40.0
    sample_mm: float = 2.0

    def fit(self, lo: float, hi: float, inset_lo: float | None = None, inset_hi: float | None = None
            ) -> tuple[np.ndarray, float, float]:
        """(centres (n,), speed scale, film ripple) for the band [lo, hi] (mm along the surface); a side
        with an inset keeps its outermost line at least that far inside (a closed side)."""
        span = max(hi - lo, 0.0)
        x = np.linspace(lo, hi, max(3, int(math.ceil(span / self.sample_mm)) + 1))
        mid = 0.5 * (lo + hi)
        w_hi = 2.0 * self.gun.half_width_mm
        ws = np.arange(self.w_min_mm, w_hi + 0.5, 1.0)
        n_lo = max(1, int(math.ceil(span / w_hi)))  # fewer lines than this leave a gap
        n_max = max(n_lo, int(math.ceil(span / self.w_mm)) + 2)
        best = None
        for n in range(n_lo, n_max + 1):
            wn = np.array([0.0]) if n == 1 else ws
            c = mid + (np.arange(n)[None, :] - (n - 1) / 2.0) * wn[:, None]  # (k, n)
            ok = np.ones(len(wn), dtype=bool)
            if inset_lo is not None:
                ok &= c[:, 0] >= lo + inset_lo - 1e-9
            if inset_hi is not None:
                ok &= c[:, -1] <= hi - inset_hi + 1e-9
            if not ok.any():
                continue
            c = c[ok]
            f = self.gun.stroke_profile(x[None, :, None] - c[:, None, :], 1.0).sum(axis=2)  # (k, m)
            fmax, fmin = f.max(axis=1), f.min(axis=1)
            dev = np.where(fmax > 0, (fmax - fmin) / np.maximum(fmax + fmin, 1e-300), 1.0)
            i = int(np.argmin(dev))
            cand = (float(dev[i]), n, c[i], 0.5 * float(fmax[i] + fmin[i]))
            if best is None or cand[0] < best[0] - 1e-4:
                best = cand
            if cand[0] <= self.tolerance:
                best = cand
                break
        if best is None:  # the insets leave no room: one line at the middle
            p = self.gun.stroke_profile(x - mid, 1.0)
            best = (1.0, 1, np.array([mid]), 0.5 * float(p.max() + p.min()))
        dev, _, centres, level = best
        p = self.gun.stroke_profile(np.linspace(0.0, self.w_mm, 401)[:, None] - self.w_mm * np.arange(-3, 4), 1.0)
        periodic = 0.5 * float(p.sum(axis=1).max() + p.sum(axis=1).min())
        return centres, level / periodic, dev


def raster_lines(tri_st: np.ndarray, seg_st: np.ndarray, free: np.ndarray, w: float, ext_along: float,
                 margin_free: float, arc: tuple[np.ndarray, np.ndarray] | None = None,
                 closed: tuple[float | None, float | None] = (None, None),
                 lattice: LatticeFit | None = None) -> list[_Line2D]:
    """2D strokes in (s, t) coordinates (s along the strokes) for a patch whose projected triangles are
    tri_st (m, 3, 2) and boundary segments seg_st (e, 2, 2) with kinds `free` (module docstring, step 3-4).

    arc: (t_grid, arc_grid) from `surface_arc`; the lines are then spaced w apart along the surface, not
    along the plane (None: the plane). closed: for the low-t and high-t sides, None (open) or the inset
    (mm along the surface) of the outermost stroke from a free edge the gun cannot pass (a concave
    corner, step 3): the raster is anchored there. lattice: where given, a band free at both sides gets
    its lines from `LatticeFit.fit` (spacing and speed fitted to the band) instead of the periodic w."""
    t_all = tri_st[..., 1]
    t_min, t_max = float(t_all.min()), float(t_all.max())
    if arc is None:
        arc = (np.array([t_min - 1e6, t_max + 1e6]), np.array([0.0, t_max - t_min + 2e6]))
    to_arc = lambda t: np.interp(t, arc[0], arc[1])  # noqa: E731
    to_t = lambda a: np.interp(a, arc[1], arc[0])  # noqa: E731
    seg_t = seg_st[..., 1]
    seg_len = np.linalg.norm(seg_st[:, 1] - seg_st[:, 0], axis=1)
    free_lo, t_lo = _side(seg_t, seg_len, free, t_min, -1, w)
    free_hi, t_hi = _side(seg_t, seg_len, free, t_max, 1, w)
    lo = to_arc(t_lo) - margin_free if free_lo else to_arc(t_lo) + w / 2
    hi = to_arc(t_hi) + margin_free if free_hi else to_arc(t_hi) - w / 2
    anchor_lo, anchor_hi = not free_lo, not free_hi
    if free_lo and closed[0] is not None:
        lo, anchor_lo = to_arc(t_lo) + closed[0], True
    if free_hi and closed[1] is not None:
        hi, anchor_hi = to_arc(t_hi) - closed[1], True
    span = hi - lo
    n = 1 + max(0, int(math.ceil(span / w - EDGE_SLACK)))  # the lattice may fall short by EDGE_SLACK w
    scale = 1.0
    if lattice is not None and free_lo and free_hi:
        a_s, scale, _ = lattice.fit(to_arc(t_lo), to_arc(t_hi), closed[0], closed[1])
    elif anchor_hi and not anchor_lo:  # anchor the outermost stroke half a spacing inside a shared border
        a_s = hi - (n - 1 - np.arange(n)) * w
    elif anchor_lo and not anchor_hi:
        a_s = lo + np.arange(n) * w
    else:
        ac = 0.5 * (lo + hi) if span > 0 else to_arc(0.5 * (t_min + t_max))
        a_s = ac + (np.arange(n) - (n - 1) / 2.0) * w
    ts = to_t(a_s)
    eps = 1e-6 * max(1.0, t_max - t_min)
    lines = []
    bridge = 2.0 * max(ext_along, 1.0)
    band = []
    for tj in ts:
        b_lo, b_hi = tj - w / 2, tj + w / 2
        if b_hi < t_min:  # a line beyond the patch (margin at a free edge) serves the edge strip
            b_lo, b_hi = t_min, t_min + w / 2
        elif b_lo > t_max:
            b_lo, b_hi = t_max - w / 2, t_max
        band.append(np.clip(np.linspace(b_lo, b_hi, BAND_SAMPLES), t_min + eps, t_max - eps))
    # per line, its band samples and the line itself, crossed with the triangles near them at once
    k = BAND_SAMPLES + 1
    crossings = _line_intervals(tri_st, np.concatenate([np.append(b, tj) for b, tj in zip(band, ts)]), chunk=k)
    for j, tj in enumerate(ts):
        ivs = [iv for iv in crossings[j * k:j * k + BAND_SAMPLES] if len(iv)]
        if not ivs:
            continue
        merged = _merge(np.vstack(ivs), bridge)
        tq = float(np.clip(tj, t_min, t_max))
        ends = np.column_stack([merged.ravel(), np.full(merged.size, tq)])
        kinds = _nearest_free(ends, seg_st, free).reshape(-1, 2)
        centre = None
        if not kinds.all() and t_min < tj < t_max:
            centre = crossings[j * k + BAND_SAMPLES]
        for (c0, c1), (f0, f1) in zip(merged, kinds):
            if centre is not None and len(centre) and not (f0 and f1):
                # a shared end stops where the line itself meets the border, not at the band's farthest
                # extent (which overshoots into the neighbour along a slanted border)
                inner = centre[(centre[:, 1] >= c0) & (centre[:, 0] <= c1)]
                if len(inner):
                    c0 = c0 if f0 else max(c0, float(inner[:, 0].min()))
                    c1 = c1 if f1 else min(c1, float(inner[:, 1].max()))
            s0 = c0 - (ext_along if f0 else 0.0)
            s1 = c1 + (ext_along if f1 else 0.0)
            if s1 - s0 >= MIN_STROKE_MM:
                lines.append(_Line2D(j, float(tj), float(s0), float(s1), float(c0), float(c1), scale))
    return lines


def _line_blocked(lines: list[_Line2D], strokes: list[Stroke], line: int) -> bool:
    """Whether raster line `line` lost most of its length to blocked nozzle samples (under half kept)."""
    total = sum(ln.s1 - ln.s0 for ln in lines if ln.line == line)
    kept = sum(s.length_mm for s in strokes if s.line == line)
    return total > 0 and kept < CLOSED_KEPT_FRACTION * total


def _closed_side_raster(tri_st, seg_st, geom: _PatchGeometry, w: float, ext_along: float, margin: float, arc,
                        plane: PlaneFrame, theta: float, gun: GunModel, speed: float, step: float,
                        patch_index: int, lattice: LatticeFit | None = None) -> tuple[list[_Line2D], list[Stroke]]:
    """Raster lines and their strokes (module docstring, step 3), re-anchored at a free side the gun cannot
    pass: when the outermost line at a free side is mostly blocked (a concave corner: the nozzle would be
    inside the neighbouring geometry), the lattice is anchored at that side with its outermost line
    w - a_eff inside the edge (the free-edge rule without the margin beyond it), moved further in by
    steps of CLOSED_STEP w up to w / 2 until that line is clear."""
    lines = raster_lines(tri_st, seg_st, geom.free, w, ext_along, margin, arc, lattice=lattice)
    if not lines:
        return lines, []
    strokes = _map_lines(lines, plane, theta, geom, gun, speed, step, patch_index, w)
    first, last = min(ln.line for ln in lines), max(ln.line for ln in lines)
    closed_lo, closed_hi = _line_blocked(lines, strokes, first), _line_blocked(lines, strokes, last)
    if not (closed_lo or closed_hi) or (first == last):
        return lines, strokes
    inset0 = max(0.0, -margin)
    for k in range(int(math.floor((w / 2 - inset0) / (CLOSED_STEP * w))) + 1):
        inset = inset0 + k * CLOSED_STEP * w
        closed = (inset if closed_lo else None, inset if closed_hi else None)
        cand = raster_lines(tri_st, seg_st, geom.free, w, ext_along, margin, arc, closed, lattice)
        if not cand:
            continue
        got = _map_lines(cand, plane, theta, geom, gun, speed, step, patch_index, w)
        a, b = min(ln.line for ln in cand), max(ln.line for ln in cand)
        if not ((closed_lo and _line_blocked(cand, got, a)) or (closed_hi and _line_blocked(cand, got, b))):
            return cand, got
    return lines, strokes


# -------------------------------------------------------------------------------------------- public


def directions(tri_st: np.ndarray, areas: np.ndarray, step_rad: float) -> list[float]:
    """Stroke angles in [0, pi): a sweep at step_rad, then the projected patch's principal axes unless
    the sweep already has an angle within 1 degree of them."""
    c = tri_st.mean(axis=1)
    mu = np.average(c, axis=0, weights=areas)
    cov = np.cov((c - mu).T, aweights=areas) if len(c) > 1 else np.eye(2)
    evals, evecs = np.linalg.eigh(np.atleast_2d(cov))
    major = float(math.atan2(evecs[1, -1], evecs[0, -1]) % math.pi)
    if math.pi - major < 1e-9:
        major = 0.0
    cand = list(np.arange(0.0, math.pi - 1e-9, step_rad)) + [major, (major + math.pi / 2) % math.pi]
    out = []
    for a in cand:
        if all(min(abs(a - b), math.pi - abs(a - b)) > math.radians(1.0) for b in out):
            out.append(float(a))
    return out


def coverage(strokes: list[Stroke], centers_mm: np.ndarray, areas_mm2: np.ndarray, radius_mm: float) -> float:
    """Area fraction of the faces (centres (m, 3)) within radius_mm of a stroke's aimed surface points."""
    pts = np.vstack([s.surface_mm for s in strokes])
    d, _ = cKDTree(pts).query(centers_mm, distance_upper_bound=radius_mm)
    return float(areas_mm2[np.isfinite(d)].sum() / areas_mm2.sum())


def effective_half_width_mm(gun: GunModel, w_mm: float, tolerance: float = 0.05) -> float:
    """The lateral offset beyond which one pass lays less than tolerance / 2 of the raster's film (mm).

    A stroke missing beyond the edge then costs the edge at most half the film tolerance. For the
    paper's gun (a = 122 mm, w = 140 mm, tolerance 0.05) this is about 0.92 a."""
    if not (0 < tolerance < 1):
        tolerance = 0.05
    x = np.linspace(0.0, gun.half_width_mm, 2001)
    t = gun.stroke_profile(x, 1.0)
    film = 2.0 * np.trapezoid(t, x) / w_mm  # mean film of the periodic raster (v = 1)
    ok = np.flatnonzero(t >= 0.5 * tolerance * film)
    return float(x[ok[-1]]) if len(ok) else float(gun.half_width_mm)


def plan_patch(part: Part, patch: Patch, labels: np.ndarray, gun: GunModel, spacing: SpacingResult,
               options: RasterOptions = RasterOptions(), tree: cKDTree | None = None) -> PatchRaster:
    """All candidate rasters of a patch, scored, with the chosen one (module docstring).

    labels: (n_faces,) patch index of every part face, -1 for faces not painted (to tell shared borders
    from free edges). spacing: w_mm and v_mm_s of the raster. tree: `surface_tree(part)[0]`, built here when
    not given (a planner of several patches builds it once).
    """
    geom = patch_geometry(part, patch, labels, options, gun, tree)
    w, v = spacing.w_mm, spacing.v_mm_s
    ext_along = gun.half_length_mm if options.edge_overspray_along_mm is None else options.edge_overspray_along_mm
    if options.edge_overspray_across_mm is None:
        tol = spacing.tolerance if options.film_tolerance is None else options.film_tolerance
        margin = effective_half_width_mm(gun, w, tol) - w
    else:
        margin = options.edge_overspray_across_mm
    lattice = None
    if options.fit_lattice:
        lattice = LatticeFit(gun, w, v, spacing.tolerance if math.isfinite(spacing.tolerance) else spacing.max_rel_dev)
    tri3 = np.asarray(part.mesh.vertices)[np.asarray(part.mesh.faces)[patch.faces]]
    areas = part.face_areas_mm2[patch.faces]
    face_n = part.face_normals[patch.faces]
    centers = part.face_centers_mm[patch.faces]
    cands: list[Candidate] = []
    axes: list[np.ndarray] = []  # each candidate's stroke direction in the world
    keys: list[tuple] = []  # candidates with the same key have the same strokes (they differ in pattern)
    blocked_everywhere = False
    for plane in plane_frames(patch, part, options.projection):
        tri2 = plane.to2d(tri3)
        seg2 = plane.to2d(geom.boundary)
        for theta in directions(tri2, areas, options.direction_step_rad):
            rot = np.array([[math.cos(theta), math.sin(theta)], [-math.sin(theta), math.cos(theta)]])
            tri_st = tri2 @ rot.T
            d3 = math.cos(theta) * plane.u + math.sin(theta) * plane.v
            e3 = -math.sin(theta) * plane.u + math.cos(theta) * plane.v
            etn = face_n @ np.column_stack([d3, e3, plane.normal])
            arc = surface_arc(tri_st, etn, areas, w) if options.surface_spacing else None
            done: list[np.ndarray] = []
            for lat_kind, lat in (("periodic", None), ("fitted", lattice)):
                if lat_kind == "fitted" and lattice is None:
                    continue
                lines, strokes = _closed_side_raster(tri_st, seg2 @ rot.T, geom, w, ext_along, margin, arc,
                                                     plane, theta, gun, v, options.step_mm, patch.index, lat)
                if not lines:
                    continue
                ts = np.array(sorted({ln.t for ln in lines}))
                if any(len(d) == len(ts) and np.allclose(d, ts, atol=0.5) for d in done):
                    continue  # the fitted lattice is the periodic one (a shared side)
                done.append(ts)
                if not strokes:
                    blocked_everywhere = True
                    continue
                cover = coverage(strokes, centers, areas, COVER_RADIUS * w)
                for pattern in options.patterns:
                    ordered, conns = order_strokes(strokes, pattern, plane.normal, options.lift_mm)
                    legs = []
                    for i, s in enumerate(ordered):
                        legs.append(s.positions_mm)
                        if i < len(conns):
                            legs.append(conns[i])
                    figs = plan_figures(legs, [s.direction for s in ordered])
                    conn_len = [float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) for c in conns]
                    t = cycle_time_s([s.length_mm for s in ordered], v, conn_len, options.travel_speed_mm_s,
                                     options.accel_mm_s2)
                    cands.append(Candidate(patch.index, plane.kind, theta, pattern, tuple(ordered), tuple(conns),
                                           figs, t, plane, cover, lat_kind))
                    axes.append(d3)
                    keys.append((plane.kind, round(theta, 9), lat_kind))
    if not cands:
        why = ("the nozzle would be inside or right behind the part on every raster line" if blocked_everywhere
               else "no raster line crosses it")
        raise PlanningError(f"patch {patch.index} ({len(patch.faces)} faces, {patch.area_mm2:.0f} mm^2): {why}")
    scores = g_scores([c.figures for c in cands], options.score_weights)
    preferred = None
    if options.preferred_axis is not None:
        axis = np.asarray(options.preferred_axis, dtype=float)
        cos = np.abs(np.array(axes) @ (axis / np.linalg.norm(axis)))
        preferred = cos >= math.cos(PREFERRED_AXIS_RAD)
    film: dict[tuple, float] = {}

    def quality(idx: np.ndarray) -> np.ndarray:
        for i in idx:
            if keys[i] not in film:
                film[keys[i]] = film_quality(part, patch, cands[i].strokes, gun, spacing.target_mm, film_tol)
        return np.array([film[keys[i]] for i in idx])

    film_tol = QUALITY_MARGIN * (spacing.tolerance if options.film_tolerance is None else options.film_tolerance)
    chosen = select(scores.g, np.array([c.time_s for c in cands]), options.time_slack,
                    np.array([c.coverage for c in cands]), preferred=preferred,
                    quality=quality if options.film_select else None)
    cands = [replace(c, film_within=film.get(k, math.nan)) for c, k in zip(cands, keys)]
    return PatchRaster(patch, tuple(cands), scores, chosen)
