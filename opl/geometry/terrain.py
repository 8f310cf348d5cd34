"""Terrain pieces of an occluder mesh, for the exact visibility certificates of `opl.geometry.visibility`.
Units: mm.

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
#: Relative tolerance (x the occluder's size) of every geometric test.
TOLERANCE = 1e-9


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
