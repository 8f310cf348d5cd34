"""Exact visibility certificates for the film engine's occlusion (`opl.coating.occlusion`): which (apex ball, leaf
of samples) pairs are certainly visible or certainly hidden without casting a ray. Units: mm.

The occluder's terrain pieces and clusters come from `opl.geometry.terrain` (`build_occluders`; its
module docstring defines them).

For a segment from a point a of the apex ball (centre, rho) to a sample s, let phi = m . x - eta(x) along
the part of the segment over D. The certificates, for every such segment to the samples of one leaf (a
ball c, r), are:

- Terrain (s on piece S): phi is continuous where the segment is over D, zero at s, and positive just
  before s when s faces a. The segment can cross S downwards (phi + to -) only through a face that faces
  a and upwards only through one that faces away. If every face of S that may meet the segment faces the
  whole apex ball, and the part of the segment no higher than the highest face reaching outside the core
  stays over the core (convex, so the segment never leaves D there; no such face when D is convex), then
  phi cannot change sign before s: S does not block. (A crossing down would need a crossing up to come
  back to phi > 0 at s.)
- Other piece Q, clear: the apex ball and the leaf ball on the same side of Q's slab; or the part of the
  segments inside the slab projects outside D's hull.
- Other piece Q, blocks: the two balls on opposite sides of Q's slab (by SLAB_MARGIN_MM) and the part of
  the segments inside the slab projects into the core: phi changes sign over D, so the segment crosses Q
  at least SLAB_MARGIN_MM before s (more than the rays' RAY_END_MARGIN_MM).
- Any cluster: clear if its sphere, grown by rho, misses the cone from the ball's centre around the leaf
  ball (a segment from the ball runs within rho of its parallel from the centre).

A pair is visible if its own piece's terrain test holds and every other piece or cluster in the row's fan
(the pyramid from the apex over the leaves asked about, within a cap of directions) is clear; hidden if
some piece blocks; else uncertain, and the engine casts rays. Every test is conservative (margins of
opl.geometry.terrain.TOLERANCE x the part's size), so a certificate never contradicts an exact ray;
float32 ray casters differ only on grazing segments. The tests check the verdicts against exact float64
segment tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from opl.geometry.terrain import Clusters, Occluders, Terrain

#: Slab margin (mm) of the crossing tests; more than the rays' end margin (RAY_END_MARGIN_MM = 0.05).
SLAB_MARGIN_MM = 0.1
#: A key's fan holds only leaves whose radius is at most this x their depth in the gun frame (wider
#: leaves stay uncertain).
FAN_RADIUS_RATIO = 0.25
#: Work bounds: a fan with more pieces or loose clusters than these is left to rays, and so is a pair
#: that would need more than MAX_CLUSTER_TESTS cluster tests against one piece.
MAX_FAN_PIECES = 8
MAX_FAN_LOOSE = 8
MAX_CLUSTER_TESTS = 32

VISIBLE, HIDDEN, UNCERTAIN = 1, 2, 3


@dataclass(frozen=True)
class Leaves:
    """Balls of sample leaves: center (n, 3), radius (n,) mm; mean unit normal (n, 3) with cos_spread,
    sin_spread (n,) of the widest sample normal about it (cos -1: undefined); piece (n,) the terrain all
    the leaf's samples lie on (-1 none or several); in_k (n,) the leaf's samples project into that
    piece's core (inside K)."""

    center: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    cos_spread: np.ndarray
    sin_spread: np.ndarray
    piece: np.ndarray
    in_k: np.ndarray


def leaves_on_pieces(occ: Occluders, center, radius, normal, cos_spread, sample_face, leaf_samples,
                     points) -> Leaves:
    """Leaves from their balls and normal cones; sample_face (n,) the occluder face each sample lies on
    (-1: none), leaf_samples (leaves, L) sample ids (n for padding), points (n, 3) the samples."""
    face = np.append(np.asarray(sample_face), -1)
    piece_of = np.where(face >= 0, occ.face_piece[np.maximum(face, 0)], -1)[leaf_samples]
    real = leaf_samples < len(face) - 1
    first = np.where(real, piece_of, -2).max(axis=1)
    same = np.where(real, piece_of == first[:, None], True).all(axis=1)
    piece = np.where(same & (first >= 0), first, -1)
    in_k = np.zeros(len(piece), dtype=bool)
    pts = np.vstack([points, points[:1]])[np.where(real, leaf_samples, 0)]  # (leaves, L, 3), padding: any sample
    for p, terrain in enumerate(occ.own):
        sel = np.flatnonzero(piece == p)
        if len(sel) and len(terrain.core):
            q = pts[sel] @ terrain.frame.T  # (s, L, 2)
            depth = terrain.core[:, 2][None, None, :] - q @ terrain.core[:, :2].T
            in_k[sel] = (np.where(real[sel], depth.min(axis=2), np.inf) > occ.tol_mm).all(axis=1)
    cos_spread = np.asarray(cos_spread, dtype=float)
    return Leaves(center=np.ascontiguousarray(center), radius=radius, normal=np.ascontiguousarray(normal),
                  cos_spread=cos_spread,
                  sin_spread=np.sqrt(np.clip(1.0 - cos_spread**2, 0.0, 1.0)), piece=piece, in_k=in_k)


def certify(occ: Occluders, leaves: Leaves, apex: np.ndarray, rho: np.ndarray, frames: np.ndarray,
            cap: np.ndarray, pair_key: np.ndarray, pair_leaf: np.ndarray) -> np.ndarray:
    """(N,) int8 VISIBLE, HIDDEN or UNCERTAIN for every segment from a point of the apex ball (apex[k],
    rho[k]) (rows of apex (K, 3) mm, rho (K,) mm, frames (K, 3, 3) gun frames) to a sample of the leaf,
    for the pairs (pair_key, pair_leaf) sorted by pair_key. A row's fan is the pyramid from its apex
    over the leaves it is paired with here that lie within |x / h|, |y / h| <= cap (K, 2) in its gun
    frame; the others stay uncertain (module docstring). Every test holds for the whole ball: clusters
    grown by rho, planes and slabs passed by rho."""
    state = np.full(len(pair_key), UNCERTAIN, dtype=np.int8)
    if len(pair_key) == 0:
        return state
    c = leaves.center[pair_leaf]
    r = leaves.radius[pair_leaf]
    rows, fan, inside = _fans(apex, frames, pair_key, c, r, cap)
    keep = np.flatnonzero(inside)
    if len(keep) == 0:
        return state
    key, leaf, c, r = pair_key[keep], pair_leaf[keep], c[keep], r[keep]
    a_pt, rh = apex[key], rho[key]
    row_of_pair = np.searchsorted(rows, key)
    fan_row, cl = _in_fan(occ.clusters, apex[rows], rho[rows], frames[rows], fan)
    front = _front(occ, apex[rows][fan_row], rho[rows][fan_row], cl)
    n_pieces = len(occ.pieces)
    width = n_pieces + 1  # loose clusters last
    piece_of = np.where(occ.clusters.piece[cl] >= 0, occ.clusters.piece[cl], n_pieces)
    slot = fan_row * width + piece_of
    count = np.bincount(slot, minlength=len(rows) * width).reshape(len(rows), width)
    back = np.bincount(slot, weights=~front, minlength=len(rows) * width).reshape(len(rows), width) > 0
    # rows whose fan holds too much to be worth certifying stay uncertain (rays are cheaper there)
    busy = ((count[:, :n_pieces] > 0).sum(axis=1) > MAX_FAN_PIECES) | (count[:, n_pieces] > MAX_FAN_LOOSE)
    if busy.any():
        sel = np.flatnonzero(~busy[row_of_pair])
        keep, key, leaf, c, r, a_pt, rh, row_of_pair = (v[sel] for v in (keep, key, leaf, c, r, a_pt, rh, row_of_pair))
        if len(keep) == 0:
            return state
    back_entry = np.flatnonzero(~front)
    csr = _csr(slot, np.arange(len(cl)), len(rows) * width), _csr(slot[back_entry], back_entry, len(rows) * width)
    spheres = _entry_spheres(occ, apex[rows][fan_row], rho[rows][fan_row], cl)

    own = leaves.piece[leaf]
    own_ok = (own >= 0) & leaves.in_k[leaf] & _faces_apex(leaves, leaf, a_pt, rh, c, r, occ.tol_mm)
    hidden = np.zeros(len(keep), dtype=bool)
    checked = np.zeros(len(keep), dtype=bool)  # the own piece's terrain test ran
    tests: list[tuple[np.ndarray, int, bool]] = []  # (pairs, piece, back-facing clusters only)
    for q, piece in enumerate(occ.pieces):
        if not count[:, q].any():
            continue
        in_row = count[row_of_pair, q] > 0
        mine = in_row & (own == q)
        checked |= mine
        mine_terrain = occ.own[q]
        if mine_terrain.band_hi > -math.inf:
            k = np.flatnonzero(mine & own_ok)
            own_ok[k] = _band_inside(occ, mine_terrain, a_pt[k], rh[k], c[k], r[k])
        if back[:, q].any():
            tests.append((np.flatnonzero(mine & own_ok & back[row_of_pair, q]), q, True))
        other = np.flatnonzero(in_row & (own != q))
        if len(other):
            clear, blocks = _other_tests(occ, piece, a_pt[other], rh[other], c[other], r[other])
            hidden[other] |= blocks
            tests.append((other[~clear & ~blocks], q, False))
    if count[:, n_pieces].any():
        tests.append((np.flatnonzero(count[row_of_pair, n_pieces] > 0), n_pieces, False))
    candidate = own_ok & checked & ~hidden
    missed = _bundle_misses(csr, spheres, width, row_of_pair, a_pt, c, r, tests, candidate)
    state[keep] = np.where(hidden, HIDDEN, np.where(candidate & missed, VISIBLE, UNCERTAIN))
    return state


def _fans(apex, frames, pair_key, c, r, cap):
    """Rows (keys present, sorted), per row [umax, vmax, hmax]: the pyramid |x / h| <= umax, |y / h| <=
    vmax, 0 <= h <= hmax in the key's gun frame that holds every segment from the apex to the row's
    leaf balls that lie within |x / h| <= cap[key, 0], |y / h| <= cap[key, 1] and are narrow (r <=
    FAN_RADIUS_RATIO h); and inside (N,) bool, those pairs (the others stay uncertain)."""
    rel = c - apex[pair_key]
    f = frames[pair_key].reshape(-1, 9)
    h = rel[:, 0] * f[:, 2] + rel[:, 1] * f[:, 5] + rel[:, 2] * f[:, 8]
    near = h - r
    near = np.where(near > 0, near, np.nan)  # a ball reaching h <= 0 is never inside
    u = (np.abs(rel[:, 0] * f[:, 0] + rel[:, 1] * f[:, 3] + rel[:, 2] * f[:, 6]) + r) / near
    v = (np.abs(rel[:, 0] * f[:, 1] + rel[:, 1] * f[:, 4] + rel[:, 2] * f[:, 7]) + r) / near
    inside = (r <= FAN_RADIUS_RATIO * h) & (u <= cap[pair_key, 0]) & (v <= cap[pair_key, 1])
    starts = np.flatnonzero(np.r_[True, pair_key[1:] != pair_key[:-1]])
    rows = pair_key[starts]
    fan = np.column_stack([
        np.maximum.reduceat(np.where(inside, u, 0.0), starts),
        np.maximum.reduceat(np.where(inside, v, 0.0), starts),
        np.maximum.reduceat(np.where(inside, h + r, -1.0), starts),
    ])
    return rows, fan, inside


def _in_fan(clusters: Clusters, apex, rho, frames, fan, budget: int = 4_000_000):
    """(row, cluster) pairs whose bounding sphere, grown by the row's apex radius rho, may meet the row's
    pyramid (`_fans`): every segment from the apex ball to the row's leaves lies within rho of the fan."""
    out_r, out_c = [], []
    count = len(clusters.radius)
    step = max(1, budget // max(3 * count, 1))
    for a in range(0, len(apex), step):
        f = frames[a:a + step]  # (k, 3, 3)
        k = len(f)
        g = f.transpose(0, 2, 1).reshape(3 * k, 3) @ clusters.center.T  # (3 k, C): x, y, h per key
        g = g.reshape(k, 3, count) - np.einsum("ki,kij->kj", apex[a:a + step], f)[:, :, None]
        x, y, h = g[:, 0], g[:, 1], g[:, 2]
        rad = clusters.radius[None, :] + rho[a:a + step, None]
        fa = fan[a:a + step]
        ok = (h > -rad) & (h < fa[:, 2:3] + rad)
        for col, comp in ((0, x), (1, y)):
            u = fa[:, col:col + 1]
            ok &= np.abs(comp) - u * h <= rad * np.sqrt(1.0 + u * u)
        rr, cc = np.nonzero(ok)
        out_r.append(rr + a)
        out_c.append(cc)
    return np.concatenate(out_r), np.concatenate(out_c)


def _front(occ: Occluders, apex, rho, cl) -> np.ndarray:
    """(m,) bool: every face of cluster cl[i] has the whole apex ball (apex[i], rho[i]) strictly in front
    of its plane."""
    cs = occ.clusters
    w = apex - cs.center[cl]
    dist = np.sqrt((w * w).sum(axis=1))
    cos_phi = (w * cs.normal[cl]).sum(axis=1) / np.maximum(dist, 1e-300)
    sin_phi = np.sqrt(np.clip(1.0 - cos_phi**2, 0.0, 1.0))
    ca, sa = cs.cos_spread[cl], cs.sin_spread[cl]
    bound = dist * (cos_phi * ca - sin_phi * sa) - cs.radius[cl]
    out = (cos_phi > 0) & (ca > 0) & (bound > rho + occ.tol_mm)
    rest = np.flatnonzero(~out)
    if len(rest):
        side = np.einsum("isj,ij->is", cs.tri_normal[cl[rest]], apex[rest]) - cs.tri_offset[cl[rest]]
        out[rest] = (side > (rho[rest] + occ.tol_mm)[:, None]).all(axis=1)
    return out


def _faces_apex(leaves: Leaves, leaf, a_pt, rho, c, r, tol) -> np.ndarray:
    """(N,) bool: every sample of the leaf faces every point of the apex ball (n . (a - s) > 0), from its
    normal cone."""
    w = a_pt - c
    dist = np.sqrt((w * w).sum(axis=1))
    cos_phi = (w * leaves.normal[leaf]).sum(axis=1) / np.maximum(dist, 1e-300)
    sin_phi = np.sqrt(np.clip(1.0 - cos_phi**2, 0.0, 1.0))
    ca, sa = leaves.cos_spread[leaf], leaves.sin_spread[leaf]
    return (cos_phi > 0) & (ca > 0) & (dist * (cos_phi * ca - sin_phi * sa) > r + rho + tol)


def _other_tests(occ: Occluders, piece: Terrain, a_pt, rho, c, r):
    """For the segments from the apex balls (a_pt, rho) to the leaf balls (c, r), not on this piece:
    (clear, blocks), (N,) bool: clear - no segment meets the piece's slab, or the part inside it
    projects outside D's hull; blocks - the apex ball and the leaf ball lie beyond opposite faces of the
    slab and the part inside projects into the piece's core (inside K)."""
    eps = SLAB_MARGIN_MM + occ.tol_mm
    lo, hi = piece.lo - eps, piece.hi + eps
    a = a_pt @ piece.axis
    l = c @ piece.axis
    clear = ((a - rho > hi) & (l - r > hi)) | ((a + rho < lo) & (l + r < lo))
    blocks = np.zeros(len(a), dtype=bool)
    rest = np.flatnonzero(~clear)
    if len(rest):
        a, l, r, rho, a_pt, c = a[rest], l[rest], r[rest], rho[rest], a_pt[rest], c[rest]
        t0, t1 = _slab_interval(a, l, rho, r, lo, hi)
        p0, p1, r0, r1 = _capsule(piece, a_pt, rho, c, r, t0, t1, occ.tol_mm)
        clear[rest] = _capsule_outside(piece.outer, p0, p1, r0, r1)
        across = ((a - rho > hi) & (l + r < lo)) | ((a + rho < lo) & (l - r > hi))
        k = np.flatnonzero(across)
        if len(k):
            blocks[rest[k]] = _capsule_inside(piece.core, p0[k], p1[k], r0[k], r1[k])
    return clear, blocks


def _band_inside(occ: Occluders, piece: Terrain, a_pt, rho, c, r):
    """(N,) bool, for leaves on this piece: the part of the segments no higher than band_hi projects
    into the core, so that wherever a segment is over D but not over the core it is above the piece."""
    eps = SLAB_MARGIN_MM + occ.tol_mm
    t0, t1 = _slab_interval(a_pt @ piece.axis, c @ piece.axis, rho, r, -math.inf, piece.band_hi + eps)
    p0, p1, r0, r1 = _capsule(piece, a_pt, rho, c, r, t0, t1, occ.tol_mm)
    return (t0 > t1) | _capsule_inside(piece.core, p0, p1, r0, r1)


def _capsule(piece: Terrain, a_pt, rho, c, r, t0, t1, tol):
    """End points (N, 2) in the piece's frame and radii (N,) of a 2D tapered capsule (the hull of two
    discs) holding the projections of the points at t in [t0, t1] of every segment from the ball (a_pt,
    rho) to the ball (c, r): within (1 - t) rho + t r of the axis point a_pt + t (c - a_pt)."""
    p0 = (a_pt + t0[:, None] * (c - a_pt)) @ piece.frame.T
    p1 = (a_pt + t1[:, None] * (c - a_pt)) @ piece.frame.T
    t0, t1 = np.clip(t0, 0.0, 1.0), np.clip(t1, 0.0, 1.0)
    return p0, p1, (1 - t0) * rho + t0 * r + tol, (1 - t1) * rho + t1 * r + tol


def _capsule_inside(planes, p0, p1, r0, r1) -> np.ndarray:
    """The tapered capsules (discs p0, r0 and p1, r1 and their hull) lie inside the convex polygon of
    half-planes (k, 3) (False if it has none)."""
    if len(planes) == 0:
        return np.zeros(len(p0), dtype=bool)
    n, off = planes[:, :2].T, planes[:, 2][None, :]
    return ((p0 @ n <= off - r0[:, None]) & (p1 @ n <= off - r1[:, None])).all(axis=1)


def _capsule_outside(planes, p0, p1, r0, r1) -> np.ndarray:
    """The tapered capsules lie beyond one edge line of the convex polygon of half-planes (k, 3)."""
    n, off = planes[:, :2].T, planes[:, 2][None, :]
    return ((p0 @ n >= off + r0[:, None]) & (p1 @ n >= off + r1[:, None])).any(axis=1)


def _slab_interval(a, l, rho, r, lo, hi):
    """[t0, t1] in [0, 1] (t0 = 1 > t1 = 0 if empty) holding every t at which a point of a segment from
    the ball (height a, radius rho) to the ball (height l, radius r) can lie in [lo, hi] (lo may be
    -inf): its height is within (1 - t) rho + t r of a + t (l - a), so where the lower bound a - rho +
    t (l - a - r + rho) <= hi and the upper bound a + rho + t (l - a + r - rho) >= lo."""
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    with np.errstate(invalid="ignore", over="ignore"):
        for alpha, beta in ((a - rho - hi, l - a - r + rho), (lo - a - rho, -(l - a + r - rho))):  # alpha + beta t <= 0
            if np.isneginf(alpha).all():
                continue
            root = -alpha / np.where(beta != 0, beta, 1.0)
            t1 = np.where(beta > 0, np.minimum(t1, root), t1)
            t0 = np.where(beta < 0, np.maximum(t0, root), t0)
            t1 = np.where((beta == 0) & (alpha > 0), -1.0, t1)
    empty = ~(t0 <= t1)
    return np.where(empty, 1.0, t0), np.where(empty, 0.0, t1)


def _csr(slot: np.ndarray, entry: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (size + 1,), entries sorted by slot): the entries of slot i are at offsets[i]:offsets[i+1]."""
    order = np.argsort(slot, kind="stable")
    return np.concatenate([[0], np.cumsum(np.bincount(slot, minlength=size))]), entry[order]


def _entry_spheres(occ: Occluders, apex, rho, cl):
    """Per in-fan (key, cluster) entry, the cluster sphere grown by the key's apex radius rho, seen from
    the apex's centre: w (m, 3) = centre - apex, |w|, the radius R (with tolerance), sin and cos of the
    half-angle asin(R / |w|) (1, 0 if the apex is inside). A segment from the ball that meets the
    cluster has its parallel from the centre within rho of it."""
    w = occ.clusters.center[cl] - apex
    wn = np.sqrt((w * w).sum(axis=1))
    R = occ.clusters.radius[cl] + rho + occ.tol_mm
    sin_g = np.minimum(R / np.maximum(wn, 1e-300), 1.0)
    return w, wn, R, sin_g, np.sqrt(1.0 - sin_g * sin_g)


def _bundle_misses(csr, spheres, width, row_of_pair, a_pt, c, r, tests, candidate) -> np.ndarray:
    """(N,) bool: for every (pairs, piece, back only) in tests, the pair's cone from the apex around its
    leaf ball misses each in-fan cluster of that piece (only the back-facing ones if back only): the
    sphere lies beyond the ball, behind the apex, or wider in angle from the cone's axis than the cone's
    and its own half-angles (the truncated cone holds every segment from the apex to the ball). csr: (all
    entries, the back-facing ones) by row x width + piece (`_csr`); spheres: `_entry_spheres`."""
    ok = np.ones(len(a_pt), dtype=bool)
    w, wn, R, sin_g, cos_g = spheres
    axis = c - a_pt
    d = np.sqrt((axis * axis).sum(axis=1))
    u = axis / np.maximum(d, 1e-300)[:, None]
    sin_b = np.minimum(r / np.maximum(d, 1e-300), 1.0)
    cos_b = np.sqrt(1.0 - sin_b * sin_b)
    for pairs, q, back_only in tests:
        pairs = pairs[candidate[pairs] & ok[pairs]]
        if len(pairs) == 0:
            continue
        offsets, entries = csr[1] if back_only else csr[0]
        at = row_of_pair[pairs] * width + q
        start, count = offsets[at], offsets[at + 1] - offsets[at]
        many = count > MAX_CLUSTER_TESTS  # too many clusters to test: uncertain
        if many.any():
            ok[pairs[many]] = False
            pairs, start, count = pairs[~many], start[~many], count[~many]
        pair = np.repeat(pairs, count)
        e = entries[np.repeat(start - np.cumsum(count) + count, count) + np.arange(int(count.sum()))]
        we, ue = w[e], u[pair]
        wu = we[:, 0] * ue[:, 0] + we[:, 1] * ue[:, 1] + we[:, 2] * ue[:, 2]
        Re, de, re = R[e], d[pair], r[pair]
        wide = (de > re) & (wn[e] > Re) & (wu < wn[e] * (cos_b[pair] * cos_g[e] - sin_b[pair] * sin_g[e]))
        hit = ~(wide | (wu - Re > de + re) | (wu + Re < 0))
        ok[pair[hit]] = False
    return ok