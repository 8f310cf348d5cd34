"""Face winding as the part needs it: consistent across shared edges, closed bodies outward, open sheets
turned toward the robot.

STL and OBJ exports often carry inverted or mixed winding, and every stage after the part takes a face's
normal as the side to spray from. `orient_faces(mesh, ...)` is pure and vectorised:

1. Patches: faces joined across manifold edges (edges of exactly two faces). Within a patch the winding
   is made consistent (two faces traverse their shared edge in opposite directions) along a breadth-first
   tree from the patch's lowest face, and the patch keeps the winding most of its faces have in the file.
   A patch that cannot be made consistent (a Moebius strip) is left as read, and so is its body.
2. Junctions: patches that meet only at non-manifold edges (a leg standing under a backrest, with the
   leg's top and the backrest's bottom coincident) have no relative winding; largest first, each takes
   the winding that leaves the edges it shares with the larger ones traversed as often one way as the
   other.
3. Bodies: patches joined across any shared edge. A body whose every edge is traversed as often one way
   as the other is closed: it is turned outward (positive signed volume). Any other body is an open sheet:
   it is turned so that its faces seen from the view point (a ray from the face to it meets no other face)
   face it, area-weighted; with `facing` the view is from far along that direction.

Ties keep the file's winding, so the result is deterministic and a mesh that already satisfies the rules
comes back unchanged. A flip reverses a face's vertex order (`face[::-1]`): flipping twice is the identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from opl.geometry.rays import first_hits

#: Where open sheets are turned to when the paint selection names no view point or direction: the
#: robot's shoulder above its base at the origin, where `opl scene new` puts `view_point_mm` too. The base
#: itself would turn a horizontal sheet above the floor (a table top) face down.
DEFAULT_VIEW_POINT_MM = (0.0, 0.0, 1200.0)
#: A closed body whose |signed volume| is below this fraction of its area^(3/2) is flat (two coincident
#: sheets back to back; a sphere has 0.09): its sign is chosen as an open sheet's.
FLAT_VOLUME_FRACTION = 1e-9
#: Rays toward the view point start this fraction of the mesh's extent off the face, clear of the face.
RAY_OFFSET_FRACTION = 1e-6


@dataclass(frozen=True)
class Orientation:
    """faces (f, 3) int64: the oriented faces, same order as given; flipped (f,) bool: faces whose vertex
    order was reversed relative to the input; closed_bodies / open_bodies: how many bodies were turned
    outward by their volume or toward the view by their visible area."""

    faces: np.ndarray
    flipped: np.ndarray
    closed_bodies: int
    open_bodies: int

    @property
    def flipped_count(self) -> int:
        return int(self.flipped.sum())


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) int component label of each node of the undirected graph with edges (a[k], b[k])."""
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n)).tocsr()
    return connected_components(graph, directed=False)[1]


def _tree_parity(n: int, a: np.ndarray, b: np.ndarray, rel: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(n,) bool: for each node, the XOR of `rel` along the breadth-first tree path from the lowest node
    of its component (`labels`), over edges (a, b) with relation rel (True: the two faces disagree)."""
    n_comp = int(labels.max()) + 1 if n else 0
    root = n  # a virtual root joined to the lowest node of every component: one search covers them all
    seeds = np.full(n_comp, n, dtype=np.int64)
    np.minimum.at(seeds, labels, np.arange(n))
    aa = np.concatenate([a, np.full(n_comp, root)])
    bb = np.concatenate([b, seeds])
    graph = coo_matrix((np.ones(len(aa), dtype=np.int8), (aa, bb)), shape=(n + 1, n + 1)).tocsr()
    _, pred = breadth_first_order(graph, root, directed=False, return_predecessors=True)
    pred = pred[:n].astype(np.int64)
    # the relation on each tree edge (pred[i], i), looked up by its sorted node pair
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keys = lo * (n + 1) + hi
    order = np.argsort(keys, kind="stable")
    keys_sorted, rel_sorted = keys[order], rel[order]
    parent = np.where(pred == root, np.arange(n), pred)  # the seeds are their own parents
    tree_keys = np.minimum(parent, np.arange(n)) * (n + 1) + np.maximum(parent, np.arange(n))
    at = np.clip(np.searchsorted(keys_sorted, tree_keys), 0, max(len(keys_sorted) - 1, 0))
    parity = np.zeros(n, dtype=bool)
    has_parent = parent != np.arange(n)
    if len(keys_sorted):
        parity[has_parent] = rel_sorted[at[has_parent]]
    # pointer jumping: parity[i] is the XOR from i up to ptr[i]; each round doubles the span, until every
    # node points at its seed (the only nodes that are their own parents)
    ptr = parent
    while True:
        up = ptr[ptr]
        if np.array_equal(up, ptr):
            return parity
        parity = parity ^ parity[ptr]
        ptr = up


def _balance_junctions(flip: np.ndarray, patch: np.ndarray, he_face: np.ndarray, forward: np.ndarray,
                       edge_id: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(patches,) bool: patches to turn at non-manifold edges, where patches meet with no relative winding
    of their own. Largest first, each patch takes the winding that leaves the edges it shares with the
    larger ones traversed as often one way as the other (a leg follows the backrest it stands under, a
    fragment the patches around it); a tie keeps the file's."""
    n_patches = int(patch.max()) + 1
    turn = np.zeros(n_patches, dtype=bool)
    h = np.flatnonzero(counts[edge_id] >= 3)
    if len(h) == 0:
        return turn
    hp, he = patch[he_face[h]], edge_id[h]
    contrib = np.where(forward[h], 1.0, -1.0) * np.where(flip[he_face[h]], -1.0, 1.0)
    size = np.bincount(patch, minlength=n_patches)
    by_patch = np.lexsort((he, hp, -size[hp]))  # largest patch first, then by patch, then by edge
    starts = np.flatnonzero(np.r_[True, hp[by_patch][1:] != hp[by_patch][:-1]])
    balance = np.zeros(len(counts))  # over the patches decided so far
    for g in np.split(by_patch, starts[1:]):
        edges, c = he[g], contrib[g]
        uniq, at = np.unique(edges, return_inverse=True)
        now = np.bincount(at, weights=c)  # this patch's traversals, per edge
        before = balance[uniq]
        if np.abs(before - now).sum() < np.abs(before + now).sum():
            turn[hp[g[0]]] = True
            now = -now
        balance[uniq] += now
    return turn


def _visible(mesh: trimesh.Trimesh, faces: np.ndarray, target: np.ndarray | None,
             direction: np.ndarray | None) -> np.ndarray:
    """(len(faces),) bool: a ray from the face's centre to the view point (or along `direction`) meets no
    other face of the mesh before it."""
    centres = np.asarray(mesh.triangles_center)[faces]
    if direction is not None:
        dirs = np.broadcast_to(direction, centres.shape).copy()
        dist = np.full(len(faces), np.inf)
    else:
        to = target - centres
        dist = np.linalg.norm(to, axis=1)
        dirs = to / np.where(dist > 0, dist, 1.0)[:, None]
    eps = RAY_OFFSET_FRACTION * float(np.ptp(mesh.vertices, axis=0).max())
    origins = centres + dirs * eps
    hits, index_ray, index_tri = first_hits(mesh, origins, dirs)
    visible = np.ones(len(faces), dtype=bool)
    if len(index_ray):
        d_hit = np.linalg.norm(hits - origins[index_ray], axis=1)
        own = index_tri == faces[index_ray]  # a ray grazing its own face is not blocked
        visible[index_ray[(d_hit < dist[index_ray] - 2 * eps) & ~own]] = False
    return visible


def orient_faces(mesh: trimesh.Trimesh, *, view_point_mm=None, facing=None) -> Orientation:
    """Orient the faces of a mesh (module docstring). mesh: world mm, duplicate vertices merged (adjacency
    is by vertex index), left as it is (its ray scene, built for the sheets' view, stays cached on it for
    later casts); view_point_mm: (3,) world point open sheets are turned to; facing: (3,) unit direction
    they are turned to instead (at most one; neither: DEFAULT_VIEW_POINT_MM)."""
    v = np.asarray(mesh.vertices, dtype=float)
    f = np.asarray(mesh.faces, dtype=np.int64)
    n_faces = len(f)
    if n_faces == 0:
        return Orientation(f.copy(), np.zeros(0, dtype=bool), 0, 0)
    # half-edges: face k traverses (f[k, i], f[k, i+1]); `forward` when it runs from the lower index
    he = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    he_face = np.repeat(np.arange(n_faces), 3)
    lo, hi = he.min(axis=1), he.max(axis=1)
    forward = he[:, 0] < he[:, 1]
    _, edge_id, counts = np.unique(lo * (len(v) + 1) + hi, return_inverse=True, return_counts=True)
    order = np.argsort(edge_id, kind="stable")
    e_sorted = edge_id[order]
    # consecutive half-edges of one edge: all of them join bodies, those of two-face edges join patches
    same = e_sorted[1:] == e_sorted[:-1]
    first, second = order[:-1][same], order[1:][same]
    fa, fb = he_face[first], he_face[second]
    distinct = fa != fb
    manifold = (counts[e_sorted[1:][same]] == 2) & distinct
    pa, pb = fa[manifold], fb[manifold]
    disagree = forward[first][manifold] == forward[second][manifold]  # same direction: one must flip

    patch = _components(n_faces, pa, pb)
    flip = _tree_parity(n_faces, pa, pb, disagree, patch)
    conflict = (flip[pa] ^ flip[pb]) != disagree
    bad_patch = np.zeros(int(patch.max()) + 1, dtype=bool)
    bad_patch[patch[pa[conflict]]] = True
    flip &= ~bad_patch[patch]  # not orientable: leave it as the file has it
    size = np.bincount(patch)
    flip ^= (2 * np.bincount(patch, weights=flip.astype(float)) > size)[patch]  # keep the file's majority

    flip ^= _balance_junctions(flip, patch, he_face, forward, edge_id, counts)[patch]

    body = _components(n_faces, fa[distinct], fb[distinct])
    n_bodies = int(body.max()) + 1
    sign = np.where(flip[he_face], -1, 1) * np.where(forward, 1, -1)
    balance = np.bincount(edge_id, weights=sign)  # per edge: traversals one way less the other
    edge_body = np.empty(len(counts), dtype=np.int64)
    edge_body[edge_id] = body[he_face]
    open_body = np.bincount(edge_body, weights=(balance != 0).astype(float), minlength=n_bodies) > 0

    oriented = np.where(flip[:, None], f[:, ::-1], f)
    tri = v[oriented]
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))  # the volume of a closed body does not depend on it
    t0, t1, t2 = tri[:, 0] - centre, tri[:, 1] - centre, tri[:, 2] - centre
    volume = np.bincount(body, weights=np.einsum("ij,ij->i", t0, np.cross(t1, t2)) / 6.0, minlength=n_bodies)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.bincount(body, weights=0.5 * np.linalg.norm(cross, axis=1), minlength=n_bodies)
    flat = np.abs(volume) <= FLAT_VOLUME_FRACTION * area**1.5
    by_volume = ~open_body & ~flat
    turn = by_volume & (volume < 0)

    sheets = ~by_volume
    if sheets.any():
        idx = np.flatnonzero(sheets[body])
        area_normal = 0.5 * cross[idx]  # of the faces as oriented so far
        if facing is not None:
            direction, target = np.asarray(facing, dtype=float), None
            toward = np.broadcast_to(direction, area_normal.shape)
        else:
            target = np.asarray(DEFAULT_VIEW_POINT_MM if view_point_mm is None else view_point_mm, dtype=float)
            direction = None
            to = target - np.asarray(mesh.triangles_center)[idx]
            toward = to / np.maximum(np.linalg.norm(to, axis=1), 1e-300)[:, None]
        facing_score = np.einsum("ij,ij->i", area_normal, toward)
        seen = _visible(mesh, idx, target, direction)
        score = np.bincount(body[idx], weights=facing_score * seen, minlength=n_bodies)
        unseen = np.bincount(body[idx], weights=seen.astype(float), minlength=n_bodies) == 0
        if unseen[sheets].any():  # a sheet hidden from the view point everywhere: judge it by all its faces
            score = np.where(unseen, np.bincount(body[idx], weights=facing_score, minlength=n_bodies), score)
        turn |= sheets & (score < 0)

    # a body with a non-orientable patch has no outside or facing side to turn to: left as read
    turn &= np.bincount(body, weights=bad_patch[patch].astype(float), minlength=n_bodies) == 0
    flipped = flip ^ turn[body]
    out = np.where(flipped[:, None], f[:, ::-1], f)
    return Orientation(out, flipped, int(by_volume.sum()), int(sheets.sum()))
