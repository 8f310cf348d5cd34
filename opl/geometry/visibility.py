"""Exact visibility certificates for the film engine's occlusion (`opl.coating.occlusion`): which (apex ball, leaf
of samples) pairs are certainly visible or certainly hidden without casting a ray. Units: mm.

The occluder mesh is cut into *terrain pieces*: connected sets of faces that are the graph of a continuous
height function eta over a plane P (axis m): every face has n . m >= MIN_AXIS_COS, the mesh is manifold
and consistently wound, the projection onto P is a local homeomorphism (the projected angles around each
inner vertex add up to 2 pi, around each boundary vertex to less) and the piece has a single boundary loop
whose projection is a simple polygon, so the projection is one-to-one onto the polygon's inside D. Each
piece keeps its slab lo <= m . x <= hi and a convex polygon K inside D (the convex hull of D shrunk by
the largest distance from a boundary edge to the hull's boundary, and checked to lie in D), with cheap
forms of at most 8 edges around the hull (outer) and inside K (core). Each piece is described twice: over
the axis with the thinnest slab (for segments ending elsewhere) and over the one with the most convex D
(for segments ending on it). Faces that fit no piece are *loose*. Faces are grouped in clusters of
CLUSTER_SIZE (one piece each) with bounding spheres and normal cones.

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
TOLERANCE x the part's size), so a certificate never contradicts an exact ray; float32 ray casters differ
only on grazing segments. The tests check the verdicts against exact float64 segment tests.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

#: A piece grows over connected faces whose normal is within acos(GROW_COS) (72.5 deg) of an axis.
GROW_COS = 0.3
#: Every face of a terrain piece has n . m at least this (height slope at most 20).
MIN_AXIS_COS = 0.05
#: A piece is also tried over its mean normal where that slab is thinner than this x the growth axis's.
MEAN_AXIS_GAIN = 0.8
#: Pieces: at least this many faces, at most this many pieces, at most this many boundary edges.
MIN_PIECE_FACES = 2
MAX_PIECES = 24
MAX_BOUNDARY_EDGES = 4096
#: Faces per occluder cluster; a jump of more than CLUSTER_JUMP x the face size between consecutive
#: faces on the Morton curve starts a new cluster.
CLUSTER_SIZE = 16
CLUSTER_JUMP = 2.0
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
#: Relative tolerance (x the occluder's size) of every geometric test.
TOLERANCE = 1e-9

VISIBLE, HIDDEN, UNCERTAIN = 1, 2, 3


@dataclass(frozen=True)
class Terrain:
    """One terrain piece: axis (3,) unit m, frame (2, 3) in-plane unit axes (e1 x e2 = m), slab (lo, hi)
    of m . x over its vertices (mm); hull (h, 3) and inner (k, 3) half-planes [nx, ny, c] (n . p <= c, n
    unit) of D's convex hull and of K (empty if K is), in frame coordinates (mm), K being the hull
    shrunk by shrink_mm; outer and core, polygons of at most 8 edges around the hull and inside K (the
    cheap forms the per-pair tests use) (0: D is convex, K = D up to TOLERANCE); band_hi the highest m . x of a face
    that reaches outside K (-inf when D is convex); faces (f,) occluder face indices."""

    axis: np.ndarray
    frame: np.ndarray
    lo: float
    hi: float
    hull: np.ndarray
    inner: np.ndarray
    outer: np.ndarray
    core: np.ndarray
    shrink_mm: float
    band_hi: float
    faces: np.ndarray


@dataclass(frozen=True)
class Clusters:
    """Occluder faces in clusters of CLUSTER_SIZE: center (C, 3), radius (C,) bounding spheres (mm);
    piece (C,) terrain index or -1 (loose); normal (C, 3) mean unit normal and cos_spread, sin_spread
    (C,) of the widest face normal about it; tri_normal (C, S, 3) and tri_offset (C, S) face planes
    n . x = d (padded by repeating a face)."""

    center: np.ndarray
    radius: np.ndarray
    piece: np.ndarray
    normal: np.ndarray
    cos_spread: np.ndarray
    sin_spread: np.ndarray
    tri_normal: np.ndarray
    tri_offset: np.ndarray


@dataclass(frozen=True)
class Occluders:
    """The occluder cut into terrain pieces and clusters: pieces (the thinnest slab, for segments that
    end elsewhere) and own (the same faces over the axis with the most convex D, for segments that end
    on the piece); face_piece (F,) terrain index of each input face or -1; size_mm the bounding box
    diagonal; tol_mm = TOLERANCE x size_mm."""

    pieces: list
    own: list
    face_piece: np.ndarray
    clusters: Clusters
    size_mm: float
    tol_mm: float


# --------------------------------------------------------------------------------------------------
# terrain pieces


def build_occluders(vertices_mm: np.ndarray, faces: np.ndarray) -> Occluders:
    """Terrain pieces and clusters of a triangle mesh (vertices (V, 3) mm, faces (F, 3))."""
    vertices = np.asarray(vertices_mm, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    uniq, inverse = _merge_vertices(vertices)
    tri = inverse[faces]  # faces on merged vertices
    size = float(np.linalg.norm(uniq.max(axis=0) - uniq.min(axis=0))) if len(uniq) else 1.0
    tol = TOLERANCE * max(size, 1.0)
    p = uniq[tri]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    good = area2 > tol * tol
    normals = cross / np.where(good, area2, 1.0)[:, None]
    adj0, adj1 = _face_adjacency(tri, len(uniq))
    face_piece = np.full(len(faces), -1, dtype=np.int64)
    pieces: list[Terrain] = []
    own: list[Terrain] = []
    for axis, members in _patches(normals, good, adj0, adj1):
        thin, convex = _best_terrain(uniq, tri, normals, members, axis, cross, tol)
        if thin is not None:
            face_piece[members] = len(pieces)
            pieces.append(thin)
            own.append(convex)
    clusters = _clusters(uniq, tri, normals, face_piece, tol)
    return Occluders(pieces=pieces, own=own, face_piece=face_piece, clusters=clusters, size_mm=size, tol_mm=tol)


def _merge_vertices(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct vertices (exactly equal coordinates merged) and each input vertex's index among them."""
    if len(vertices) == 0:
        return vertices, np.zeros(0, dtype=np.int64)
    order = np.lexsort(vertices.T[::-1])
    sv = vertices[order]
    new = np.r_[True, (sv[1:] != sv[:-1]).any(axis=1)]
    inverse = np.empty(len(vertices), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return sv[new], inverse


def _face_adjacency(tri: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of faces (a, b) sharing an edge that exactly these two faces use, in opposite directions."""
    directed = tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    face = np.repeat(np.arange(len(tri)), 3)
    key = np.minimum(directed[:, 0], directed[:, 1]) * n_vertices + np.maximum(directed[:, 0], directed[:, 1])
    order = np.argsort(key, kind="stable")
    k = key[order]
    first = np.r_[True, k[1:] != k[:-1]]
    start = np.flatnonzero(first)
    count = np.diff(np.r_[start, len(k)])
    pair = start[count == 2]
    a, b = order[pair], order[pair + 1]
    opposite = (directed[a, 0] == directed[b, 1]) & (directed[a, 1] == directed[b, 0])
    return face[a[opposite]], face[b[opposite]]


def _patches(normals, good, adj0, adj1):
    """Greedy: the largest connected set of unclaimed faces within acos(GROW_COS) of one of the six axis
    directions, then the next, up to MAX_PIECES sets of MIN_PIECE_FACES faces or more; yields (axis,
    faces). Components are recomputed only for an axis whose best set lost faces to an earlier one."""
    n = len(normals)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    free = good.copy()

    def components(k):
        ok = free & (normals @ axes[k] > GROW_COS)
        sel = ok[adj0] & ok[adj1]
        graph = coo_matrix((np.ones(int(sel.sum())), (adj0[sel], adj1[sel])), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        label = np.where(ok, label, -1)
        counts = np.bincount(label[ok], minlength=1) if ok.any() else np.zeros(1, dtype=np.int64)
        return label, counts

    state = [components(k) for k in range(6)]
    taken = 0
    while taken < MAX_PIECES:
        sizes = [int(c.max()) if len(c) else 0 for _, c in state]
        k = int(np.argmax(sizes))
        if sizes[k] < MIN_PIECE_FACES:
            return
        label, counts = state[k]
        members = np.flatnonzero(label == int(np.argmax(counts)))
        if not free[members].all():
            state[k] = components(k)
            continue
        free[members] = False
        taken += 1
        counts[int(np.argmax(counts))] = 0
        yield axes[k], members


def _best_terrain(v, tri, normals, members, axis, cross, tol):
    """(thin, convex): the faces `members` as a terrain over the growth axis or their mean normal: the
    valid one with the thinner slab and the one with the smaller shrink (then the thinner slab); the mean
    normal is tried only where its slab is clearly thinner (MEAN_AXIS_GAIN) or the axis is not valid;
    (None, None) if neither is valid."""
    topo = _topology(tri[members], len(v))
    if topo is None:
        return None, None
    mean = cross[members].sum(axis=0)
    mean = mean / max(np.linalg.norm(mean), 1e-300)
    used = np.zeros(len(v), dtype=bool)
    used[tri[members].ravel()] = True
    pts = v[used]
    first = _terrain(v, tri, normals, members, axis, topo, pts, tol)
    valid = [] if first is None else [first]
    if first is None or np.ptp(pts @ mean) < MEAN_AXIS_GAIN * (first.hi - first.lo):
        other = _terrain(v, tri, normals, members, mean, topo, pts, tol)
        valid += [] if other is None else [other]
    if not valid:
        return None, None
    thin = min(valid, key=lambda t: (len(t.inner) == 0, t.hi - t.lo))
    convex = min(valid, key=lambda t: (len(t.inner) == 0, t.shrink_mm, t.hi - t.lo))
    return thin, _with_band(v, tri[members], convex, tol)


def _topology(faces: np.ndarray, n_v: int):
    """(boundary loop vertices, on_boundary (V,) bool) of a face set that is manifold, wound alike and
    bounded by one loop; None otherwise."""
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    code = np.sort(directed[:, 0] * n_v + directed[:, 1])
    if (code[1:] == code[:-1]).any():  # an edge used twice in one direction
        return None
    reverse = directed[:, 1] * n_v + directed[:, 0]
    at = np.minimum(np.searchsorted(code, reverse), len(code) - 1)
    boundary = directed[code[at] != reverse]
    if len(boundary) < 3 or len(boundary) > MAX_BOUNDARY_EDGES:
        return None
    out_deg = np.bincount(boundary[:, 0], minlength=n_v)
    in_deg = np.bincount(boundary[:, 1], minlength=n_v)
    on_boundary = (out_deg > 0) | (in_deg > 0)
    if (out_deg[on_boundary] != 1).any() or (in_deg[on_boundary] != 1).any():
        return None
    loop = _single_loop(boundary, n_v)
    if loop is None:
        return None
    return loop, on_boundary


def _plane_frame(m: np.ndarray) -> np.ndarray:
    """(2, 3) unit axes e1, e2 with e1 x e2 = m."""
    helper = np.eye(3)[int(np.argmin(np.abs(m)))]
    e1 = np.cross(helper, m)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(m, e1)])


def _terrain(v, tri, normals, members, m, topo, pts, tol) -> Terrain | None:
    """The faces `members` (topology `topo` from `_topology`, vertices pts) as a terrain over the plane
    with normal m, or None if they are not one (module docstring)."""
    if (normals[members] @ m).min() < MIN_AXIS_COS:
        return None
    loop, on_boundary = topo
    faces = tri[members]
    frame = _plane_frame(m)
    q = v @ frame.T  # (V, 2) projected vertices
    if not _local_homeomorphism(q, faces, on_boundary, tol):
        return None
    poly = q[loop]
    if _signed_area(poly) <= 0 or not _simple_polygon(poly, tol):
        return None
    hull, inner, shrink, deep = _hull_and_inner(poly, q[faces[::max(1, len(faces) // 64)]].mean(axis=1), tol)
    if hull is None:
        return None
    outer, _ = _few_sided(hull, deep, tol)
    _, core = _few_sided(inner, deep, tol) if len(inner) else (None, inner)
    height = pts @ m
    return Terrain(axis=m, frame=frame, lo=float(height.min()), hi=float(height.max()), hull=hull,
                   inner=inner, outer=outer, core=core, shrink_mm=shrink, band_hi=-math.inf, faces=members)


def _with_band(v, faces, piece: Terrain, tol) -> Terrain:
    """The piece with band_hi: the highest m . x of a face that reaches outside its core (-inf where the
    core is D itself: D convex with at most 8 edges)."""
    if not len(piece.core) or (piece.shrink_mm == 0 and len(piece.inner) <= 8):
        return piece
    qf = v[faces] @ piece.frame.T  # (f, 3, 2)
    depth = piece.core[:, 2][None, None, :] - qf @ piece.core[:, :2].T  # (f, 3, k)
    reach = (depth.min(axis=2) <= tol).any(axis=1)
    band = float((v[faces[reach]] @ piece.axis).max()) if reach.any() else -math.inf
    return dataclasses.replace(piece, band_hi=band)


def _local_homeomorphism(q: np.ndarray, faces: np.ndarray, on_boundary: np.ndarray, tol: float) -> bool:
    """Projected faces all positively oriented; angle sums 2 pi at inner vertices, < 2 pi at boundary
    ones."""
    p = q[faces]  # (f, 3, 2)
    angles = np.zeros(faces.shape)
    for i in range(3):
        a = p[:, (i + 1) % 3] - p[:, i]
        b = p[:, (i + 2) % 3] - p[:, i]
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        if i == 0 and (cross <= tol * tol).any():
            return False
        angles[:, i] = np.arctan2(cross, (a * b).sum(axis=1))
    total = np.bincount(faces.ravel(), weights=angles.ravel(), minlength=len(q))
    used = np.zeros(len(q), dtype=bool)
    used[faces.ravel()] = True
    inner = used & ~on_boundary
    if (np.abs(total[inner] - 2 * np.pi) > 1e-6).any():
        return False
    return bool((total[on_boundary] < 2 * np.pi - 1e-9).all())


def _single_loop(boundary: np.ndarray, n_v: int) -> np.ndarray | None:
    """The boundary's vertices in loop order if the directed boundary edges form one loop, else None."""
    nxt = np.full(n_v, -1, dtype=np.int64)
    nxt[boundary[:, 0]] = boundary[:, 1]
    start = int(boundary[0, 0])
    loop = [start]
    at = int(nxt[start])
    while at != start and len(loop) <= len(boundary):
        loop.append(at)
        at = int(nxt[at])
    if at != start or len(loop) != len(boundary):
        return None
    return np.asarray(loop)


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _simple_polygon(poly: np.ndarray, tol: float, chunk: int = 1024) -> bool:
    """No two non-adjacent edges of the closed polygon (b, 2) meet (touching, within tol, counts)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    n = len(poly)
    lo, hi = np.minimum(a, b) - tol, np.maximum(a, b) + tol
    for s in range(0, n, chunk):
        i = np.arange(s, min(s + chunk, n))[:, None]
        j = np.arange(n)[None, :]
        near = (lo[i, 0] <= hi[None, :, 0]) & (lo[None, :, 0] <= hi[i, 0])
        near &= (lo[i, 1] <= hi[None, :, 1]) & (lo[None, :, 1] <= hi[i, 1])
        near &= (j > i + 1) & ~((i == 0) & (j == n - 1))
        ii, jj = np.nonzero(near)
        ii = ii + s
        if len(ii) and _segments_meet(a[ii], b[ii], a[jj], b[jj], tol).any():
            return False
    return True


def _segments_meet(p1, p2, p3, p4, tol) -> np.ndarray:
    """Conservative: may the 2D segments p1p2 and p3p4 meet (within tol)?"""
    def orient(a, b, c):
        return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])

    d1, d2 = orient(p3, p4, p1), orient(p3, p4, p2)
    d3, d4 = orient(p1, p2, p3), orient(p1, p2, p4)
    len34 = np.linalg.norm(p4 - p3, axis=1)
    len12 = np.linalg.norm(p2 - p1, axis=1)
    e34, e12 = tol * (len34 + tol), tol * (len12 + tol)
    apart = ((d1 > e34) & (d2 > e34)) | ((d1 < -e34) & (d2 < -e34))
    apart |= ((d3 > e12) & (d4 > e12)) | ((d3 < -e12) & (d4 < -e12))
    # collinear-ish: the boxes must overlap too
    lo1, hi1 = np.minimum(p1, p2), np.maximum(p1, p2)
    lo2, hi2 = np.minimum(p3, p4), np.maximum(p3, p4)
    apart |= ((hi1 < lo2 - tol) | (hi2 < lo1 - tol)).any(axis=1)
    return ~apart


def _hull_and_inner(poly: np.ndarray, face_centers: np.ndarray, tol: float):
    """Half-planes [nx, ny, c] (n . p <= c) of the polygon's convex hull and of K, the hull shrunk by
    the largest distance from a polygon edge to the hull's boundary (no polygon edge enters K, so K lies
    in the polygon or outside it; a face centre deep in K proves it inside). K is empty ((0, 3)) when no
    face centre is that deep."""
    try:
        hull = ConvexHull(poly)
    except (QhullError, ValueError):
        return None, None, 0.0, None
    eq = hull.equations  # n . p + off <= 0 inside, n unit
    planes = np.column_stack([eq[:, 0], eq[:, 1], -eq[:, 2]])
    depth = planes[:, 2][None, :] - poly @ planes[:, :2].T  # (b, h) distance of each vertex inside each edge line
    nxt = np.roll(depth, -1, axis=0)
    shrink = float(np.max(np.min(np.maximum(depth, nxt), axis=1)))
    shrink = 0.0 if shrink <= tol else shrink + 2 * tol  # 0: the polygon is its hull (convex, up to tol)
    inner = planes.copy()
    inner[:, 2] -= shrink + tol
    centre_depth = np.min(inner[:, 2][None, :] - face_centers @ inner[:, :2].T, axis=1)
    if not (centre_depth > tol).any():
        inner = np.zeros((0, 3))
    return planes, inner, shrink, face_centers[int(np.argmax(centre_depth))]


def _few_sided(planes: np.ndarray, inside_point, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(outer, core): half-planes of a convex polygon of at most 8 edges holding the convex polygon of
    `planes` (its extents along 8 directions) and of one inside it (the hull of its vertices extreme
    along those directions; empty if it has none), for cheap tests."""
    if len(planes) == 0:
        return planes, planes
    vert = HalfspaceIntersection(np.column_stack([planes[:, :2], -planes[:, 2]]), inside_point).intersections
    ang = np.arange(8) * np.pi / 4
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    outer = np.column_stack([d, (vert @ d.T).max(axis=0) + tol])
    if len(planes) <= 8:
        return outer, planes
    pick = vert[np.unique(np.argmax(vert @ d.T, axis=0))]
    try:
        eq = ConvexHull(pick).equations
    except (QhullError, ValueError):
        return outer, np.zeros((0, 3))
    return outer, np.column_stack([eq[:, 0], eq[:, 1], -eq[:, 2] - tol])


# --------------------------------------------------------------------------------------------------
# clusters


def _morton_order(points: np.ndarray) -> np.ndarray:
    """Indices sorting points (k, 3) along a 10-bit-per-axis Morton curve."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) / np.where(hi > lo, hi - lo, 1.0) * 1023).astype(np.int64)

    def spread(x):  # 10 bits to every third bit
        x = (x | (x << 16)) & 0x030000FF
        x = (x | (x << 8)) & 0x0300F00F
        x = (x | (x << 4)) & 0x030C30C3
        return (x | (x << 2)) & 0x09249249

    return np.argsort(spread(q[:, 0]) | (spread(q[:, 1]) << 1) | (spread(q[:, 2]) << 2), kind="stable")


def _clusters(v, tri, normals, face_piece, tol) -> Clusters:
    """Clusters of CLUSTER_SIZE faces of one piece each (loose faces among themselves), in Morton order
    of the face centres within each piece."""
    corners = v[tri]
    p0, p1, p2 = corners[:, 0], corners[:, 1], corners[:, 2]
    centers = (p0 + p1 + p2) / 3.0
    box_lo = np.minimum(np.minimum(p0, p1), p2)
    box_hi = np.maximum(np.maximum(p0, p1), p2)
    order = np.argsort(face_piece, kind="stable")
    starts = np.flatnonzero(np.r_[True, face_piece[order][1:] != face_piece[order][:-1]])
    for a, b in zip(starts, np.r_[starts[1:], len(order)]):
        members = order[a:b]
        order[a:b] = members[_morton_order(centers[members])]
    # a new run (and cluster) at each piece change and each jump along the curve of more than
    # CLUSTER_JUMP x the larger face's diameter
    size = np.sqrt(((box_hi - box_lo) ** 2).sum(axis=1))[order]
    step = np.linalg.norm(centers[order][1:] - centers[order][:-1], axis=1)
    cut = (face_piece[order][1:] != face_piece[order][:-1]) | (step > CLUSTER_JUMP * np.maximum(size[1:], size[:-1]))
    starts = np.r_[0, np.flatnonzero(cut) + 1]
    stops = np.r_[starts[1:], len(order)]
    # cluster of each sorted face: consecutive runs of CLUSTER_SIZE within its piece
    rank = np.arange(len(order)) - np.repeat(starts, stops - starts)
    per_piece = -(-(stops - starts) // CLUSTER_SIZE)
    first_cluster = np.cumsum(per_piece) - per_piece
    cluster = np.repeat(first_cluster, stops - starts) + rank // CLUSTER_SIZE
    count = int(per_piece.sum())
    slot = rank % CLUSTER_SIZE
    idx = np.empty((count, CLUSTER_SIZE), dtype=np.int64)
    last = np.zeros(count, dtype=np.int64)
    last[cluster] = order  # faces in increasing order: the last face of each cluster wins
    idx[:] = last[:, None]  # padding repeats a face of the cluster
    idx[cluster, slot] = order
    piece = face_piece[idx[:, 0]]
    # bounds from the faces in sorted order: each cluster is a run of consecutive sorted faces
    first = np.r_[0, np.flatnonzero(np.diff(cluster)) + 1]
    lo = np.minimum.reduceat(box_lo[order], first)
    hi = np.maximum.reduceat(box_hi[order], first)
    center = 0.5 * (lo + hi)
    at = center[cluster]
    reach = np.maximum(np.maximum(((p0[order] - at) ** 2).sum(axis=1), ((p1[order] - at) ** 2).sum(axis=1)),
                       ((p2[order] - at) ** 2).sum(axis=1))
    reach = np.sqrt(reach)
    radius = np.maximum.reduceat(reach, first) * (1 + 1e-9) + tol
    ns = normals[order]  # degenerate faces have zero normals
    total = np.add.reduceat(ns, first)
    norm = np.linalg.norm(total, axis=1)
    mean = total / np.where(norm > 0, norm, 1.0)[:, None]
    cos_spread = np.minimum.reduceat(np.einsum("fj,fj->f", ns, mean[cluster]), first)
    cos_spread = np.clip(np.where(norm > 0, cos_spread, -1.0) - 1e-9, -1.0, 1.0)
    n = normals[idx]  # (C, S, 3)
    offset = np.einsum("csj,csj->cs", n, v[tri[idx, 0]])
    return Clusters(center=center, radius=radius, piece=piece, normal=mean, cos_spread=cos_spread,
                    sin_spread=np.sqrt(1.0 - cos_spread**2), tri_normal=n, tri_offset=offset)


# --------------------------------------------------------------------------------------------------
# certificates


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