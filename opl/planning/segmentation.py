"""Splitting the painted surface into patches that are each sprayed as one raster (MODELS.md section 4).

One interface, `segment(part, method, k, seed) -> list[Patch]`. Every method returns patches that cover
each painted face exactly once and are connected through shared mesh edges, and the same seed gives the
same patches. Each connected component of the painted faces is at least one patch.

Methods:

- "none": one patch per connected component of the painted faces.
- "smooth": one patch per smooth region: the connected components of the painted faces once the edges
  where two faces meet at more than `sharp_edge_rad` (a crease, a corner) are cut. A part made of smooth
  sheets joined at creases (a chair's cushion, backrest top and front, legs) gets one patch per sheet,
  whatever its curvature; the raster follows the curvature through the surface spacing and the gun axis.
- "kmeans": plain Lloyd K-means on face centroids, area-weighted, k-means++ start.
- "curvature-kmeans": the paper's curvature weighting, made to act. The paper's Q_i = 1 + A|K_i + H_i|
  multiplies all of face i's distances, so it never changes the nearest centre. Here each centre k has a
  position mu_k and a unit normal nu_k and face i (centroid c_i, normal n_i) goes to the centre that
  minimises

      D_ik = |c_i - mu_k|^2 / s^2 + lambda * Q_i * |n_i - nu_k|^2,      s^2 = (painted area) / (pi k)

  i.e. position plus a normal-deviation term that counts Q_i times more where the surface is curved
  (s is the radius of a round patch of the mean size, so both terms are dimensionless; |n_i - nu_k|^2 =
  2 (1 - cos angle)). Curvature therefore changes the assignment: around a curved zone faces with
  different normals go to different centres, on a flat zone position alone decides. Centres are updated
  with weights area_i * Q_i (the paper's effect on the centre update is kept). K and H are vertex point
  values (opl.geometry.curvature.mesh_curvature on the painted faces; the boundary's angle defect is not curvature
  and is zeroed), averaged over each face's vertices; A = curvature_weight_mm, lambda = normal_weight.
- "planar": variational shape approximation with the L2,1 metric (Cohen-Steiner, Alliez, Desbrun 2004):
  proxies are unit normals, the error of face i against proxy k is area_i |n_i - nu_k|^2, regions grow
  from one seed face per proxy by priority-queue flooding over face adjacency (so they are connected),
  proxies are refitted to their region's area-weighted mean normal and seeds moved to each region's
  best-fitting face, until the partition stops changing. K grows one proxy at a time: the next seed is
  the worst-fitting face of the region with the largest total error.

After K-means, a cluster that falls into several pieces is split: a piece of at least `split_fraction`
of its cluster's largest piece becomes its own patch, a smaller one joins the neighbouring patch that
shares the most edges with it.

K = "auto" (`choose_patch_count`): K = 1..max_patches, and the K minimising

      J(K) = F(K) + patch_cost_rad * n_patches(K)

wins, where F is the flatness: the area-weighted mean angle between the face normals and their patch's
plane normal (rad). The enumeration stops early once F(K) + c n(K) < c (K + 1), since every larger K then
costs more (n_patches >= K).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components

from opl.errors import ConfigError, GeometryError
from opl.geometry.part import Part
from opl.geometry.curvature import mesh_curvature

METHODS = ("none", "smooth", "kmeans", "curvature-kmeans", "planar")
KMEANS_MAX_ITER = 100
VSA_MAX_ITER = 30
VSA_REFINE_ITER = 8  # Lloyd iterations after each proxy insertion while growing K


@dataclass(frozen=True)
class SegmentationParams:
    """Knobs of the methods (see the module docstring). curvature_radius_mm: the ball over which vertex
    curvatures are pooled (0: none); split_fraction: K-means pieces at least this fraction of their
    cluster's largest piece become patches of their own."""

    curvature_weight_mm: float = 500.0
    normal_weight: float = 1.0
    max_patches: int = 12
    patch_cost_rad: float = math.radians(1.0)
    curvature_radius_mm: float = 20.0
    split_fraction: float = 0.25
    sharp_edge_rad: float = math.radians(30.0)


@dataclass(frozen=True)
class Patch:
    """A connected set of painted faces sprayed as one raster.

    index: position in the segmentation's list. faces: (m,) int part face indices, increasing.
    area_mm2; centroid_mm (3,): area-weighted face-centre mean; normal (3,): unit best-fit plane normal
    for the L2,1 metric (the normalised area-weighted mean face normal); normal_deviation_rad:
    area-weighted mean angle between the face normals and `normal`; max_deviation_rad: the largest.
    """

    index: int
    faces: np.ndarray
    area_mm2: float
    centroid_mm: np.ndarray
    normal: np.ndarray
    normal_deviation_rad: float
    max_deviation_rad: float


@dataclass(frozen=True)
class PatchCountChoice:
    """The "auto" enumeration. ks: the K tried; n_patches, flatness_rad, score: per K (score = flatness +
    patch_cost_rad * n_patches); k: the chosen K; patches: its segmentation."""

    method: str
    ks: tuple[int, ...]
    n_patches: tuple[int, ...]
    flatness_rad: tuple[float, ...]
    score: tuple[float, ...]
    k: int
    patches: tuple[Patch, ...] = field(repr=False)

    def as_dict(self) -> dict:
        return {
            "method": self.method,
            "k": self.k,
            "ks": list(self.ks),
            "n_patches": list(self.n_patches),
            "flatness_deg": [math.degrees(f) for f in self.flatness_rad],
            "score": list(self.score),
        }


# ------------------------------------------------------------------------------------------ helpers


@dataclass(frozen=True)
class _Faces:
    """The painted faces with local indices 0..m-1. graph: (m, m) csr adjacency (shared edges)."""

    ids: np.ndarray
    centers: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    graph: csr_matrix
    n_comp: int
    comp: np.ndarray


def _painted(part: Part) -> _Faces:
    ids = part.painted_faces
    local = np.full(part.n_faces, -1, dtype=np.int64)
    local[ids] = np.arange(len(ids))
    adj = np.asarray(part.mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)
    a, b = local[adj[:, 0]], local[adj[:, 1]]
    keep = (a >= 0) & (b >= 0)
    a, b = a[keep], b[keep]
    m = len(ids)
    graph = coo_matrix((np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(m, m)).tocsr()
    n_comp, comp = connected_components(graph, directed=False)
    return _Faces(ids, part.face_centers_mm[ids], part.face_normals[ids], part.face_areas_mm2[ids], graph,
                  int(n_comp), comp.astype(np.int64))


def _smooth_labels(pf: _Faces, sharp_rad: float) -> np.ndarray:
    """Connected components of the painted faces over the edges whose faces meet at <= sharp_rad."""
    g = pf.graph.tocoo()
    smooth = np.einsum("ij,ij->i", pf.normals[g.row], pf.normals[g.col]) >= math.cos(sharp_rad)
    sub = csr_matrix((np.ones(smooth.sum()), (g.row[smooth], g.col[smooth])), shape=g.shape)
    return connected_components(sub, directed=False)[1].astype(np.int64)


def _plane_normal(normals: np.ndarray, areas: np.ndarray, centers: np.ndarray) -> np.ndarray:
    s = (areas[:, None] * normals).sum(axis=0)
    norm = np.linalg.norm(s)
    if norm > 1e-6 * areas.sum():
        return s / norm
    # normals cancel (e.g. a closed shell): the points' least-variance axis, oriented with most normals
    c = centers - np.average(centers, axis=0, weights=areas)
    _, _, vt = np.linalg.svd(c * np.sqrt(areas)[:, None], full_matrices=False)
    n = vt[-1]
    return n if (areas * (normals @ n)).sum() >= 0 else -n


def make_patch(part: Part, faces: np.ndarray, index: int = 0) -> Patch:
    """A Patch from part face indices (sorted, unique)."""
    faces = np.unique(np.asarray(faces, dtype=np.int64))
    if len(faces) == 0:
        raise GeometryError("a patch needs at least one face")
    a = part.face_areas_mm2[faces]
    nr = part.face_normals[faces]
    c = part.face_centers_mm[faces]
    n = _plane_normal(nr, a, c)
    dev = np.arccos(np.clip(nr @ n, -1.0, 1.0))
    return Patch(
        index=index,
        faces=faces,
        area_mm2=float(a.sum()),
        centroid_mm=np.average(c, axis=0, weights=a),
        normal=n,
        normal_deviation_rad=float(np.average(dev, weights=a)),
        max_deviation_rad=float(dev.max()),
    )


def _patches_from_labels(part: Part, pf: _Faces, labels: np.ndarray) -> list[Patch]:
    """Patches in order of their smallest face index (deterministic numbering)."""
    groups = {}
    for lab in np.unique(labels):
        groups[int(lab)] = pf.ids[labels == lab]
    ordered = sorted(groups.values(), key=lambda f: int(f.min()))
    return [make_patch(part, f, i) for i, f in enumerate(ordered)]


def flatness(patches: list[Patch]) -> float:
    """Area-weighted mean normal deviation over all patches (rad)."""
    a = np.array([p.area_mm2 for p in patches])
    d = np.array([p.normal_deviation_rad for p in patches])
    return float((a * d).sum() / a.sum())


def _connected_labels(pf: _Faces, labels: np.ndarray, split_fraction: float) -> np.ndarray:
    """Split clusters into connected pieces; small pieces join the neighbour sharing most edges."""
    g = pf.graph.tocoo()
    same = labels[g.row] == labels[g.col]
    sub = csr_matrix((np.ones(same.sum()), (g.row[same], g.col[same])), shape=g.shape)
    n_pieces, piece = connected_components(sub, directed=False)
    area = np.bincount(piece, weights=pf.areas, minlength=n_pieces)
    owner = np.zeros(n_pieces, dtype=np.int64)
    owner[piece] = labels
    largest = np.zeros(labels.max() + 1)
    np.maximum.at(largest, owner, area)
    small = [p for p in np.argsort(area, kind="stable")
             if area[p] < split_fraction * largest[owner[p]] and area[p] < largest[owner[p]]]
    cur = piece.copy()
    rows, cols = g.row, g.col
    for p in small:
        members = cur == cur[np.flatnonzero(piece == p)[0]]
        cross = members[rows] & ~members[cols]
        if not cross.any():
            continue  # an isolated component: it stays a patch of its own
        nb = cur[cols[cross]]
        vals, counts = np.unique(nb, return_counts=True)
        target = vals[np.argmax(counts)]  # ties: lowest id
        cur[members] = target
    _, cur = np.unique(cur, return_inverse=True)
    return cur


def _kmeanspp(dist_to, m: int, k: int, weights: np.ndarray, rng: np.random.Generator) -> list[int]:
    """k-means++ seeding: `dist_to(j)` gives (m,) distances of every face to a centre at face j."""
    first = int(rng.choice(m, p=weights / weights.sum()))
    chosen = [first]
    d = dist_to(first)
    for _ in range(1, k):
        p = weights * d
        total = p.sum()
        if not total > 0:
            rest = np.setdiff1d(np.arange(m), chosen)
            nxt = int(rest[0]) if len(rest) else first
        else:
            nxt = int(rng.choice(m, p=p / total))
        chosen.append(nxt)
        d = np.minimum(d, dist_to(nxt))
    return chosen


def _curvature_q(part: Part, pf: _Faces, params: SegmentationParams) -> np.ndarray:
    """(m,) Q_i = 1 + A |K_i + H_i| per painted face (vertex values averaged over the face)."""
    import trimesh

    faces = np.asarray(part.mesh.faces)[pf.ids]
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    sub = trimesh.Trimesh(np.asarray(part.mesh.vertices)[used], inv.reshape(-1, 3), process=False)
    gauss, mean = mesh_curvature(sub, params.curvature_radius_mm)
    boundary = np.zeros(len(used), dtype=bool)
    edges = sub.edges_sorted
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    boundary[uniq[counts == 1].ravel()] = True
    gauss = np.where(boundary, 0.0, gauss)  # a boundary vertex's angle defect is not Gaussian curvature
    kv = np.abs(gauss + mean)
    return 1.0 + params.curvature_weight_mm * kv[sub.faces].mean(axis=1)


# ------------------------------------------------------------------------------------------ methods


def _kmeans(pf: _Faces, k: int, rng: np.random.Generator, q: np.ndarray | None, lam: float) -> np.ndarray:
    """Lloyd iterations; q None = plain (centroids only), else the curvature-aware distance."""
    m = len(pf.ids)
    k = min(k, m)
    c, n = pf.centers, pf.normals
    s2 = pf.areas.sum() / (math.pi * k)
    w = pf.areas if q is None else pf.areas * q

    def dist(mu, nu):  # (m, k)
        d = ((c[:, None, :] - mu[None, :, :]) ** 2).sum(axis=-1) / s2
        if q is not None:
            d = d + lam * q[:, None] * ((n[:, None, :] - nu[None, :, :]) ** 2).sum(axis=-1)
        return d

    seeds = _kmeanspp(lambda j: dist(c[j][None], n[j][None])[:, 0], m, k, w, rng)
    mu, nu = c[seeds].copy(), n[seeds].copy()
    labels = np.full(m, -1)
    for _ in range(KMEANS_MAX_ITER):
        d = dist(mu, nu)
        new = np.argmin(d, axis=1)
        for j in range(k):  # an empty cluster restarts at the worst-served face
            if not (new == j).any():
                worst = int(np.argmax(d[np.arange(m), new]))
                new[worst] = j
        if np.array_equal(new, labels):
            break
        labels = new
        wsum = np.bincount(labels, weights=w, minlength=k)
        mu = np.stack([np.bincount(labels, weights=w * c[:, i], minlength=k) for i in range(3)], 1) / wsum[:, None]
        nsum = np.stack([np.bincount(labels, weights=w * n[:, i], minlength=k) for i in range(3)], 1)
        nu = nsum / np.maximum(np.linalg.norm(nsum, axis=1, keepdims=True), 1e-12)
    return labels


class _Vsa:
    """Variational shape approximation (L2,1) on the painted faces, with proxy insertion."""

    def __init__(self, pf: _Faces, rng: np.random.Generator):
        self.pf = pf
        self.nbrs = [pf.graph.indices[pf.graph.indptr[i]:pf.graph.indptr[i + 1]].tolist() for i in range(len(pf.ids))]
        # one seed per connected component: a random face of it
        self.seeds = []
        for comp in range(pf.n_comp):
            members = np.flatnonzero(pf.comp == comp)
            self.seeds.append(int(members[rng.integers(len(members))]))
        self.proxies = pf.normals[self.seeds].copy()
        self.labels = self._flood()
        self.lloyd(VSA_MAX_ITER)

    def errors(self) -> np.ndarray:
        """(m, k) L2,1 error of every face against every proxy."""
        d = self.pf.normals[:, None, :] - self.proxies[None, :, :]
        return self.pf.areas[:, None] * (d**2).sum(axis=-1)

    def _flood(self) -> np.ndarray:
        e = self.errors()
        m = len(self.pf.ids)
        labels = np.full(m, -1, dtype=np.int64)
        heap = []
        for k, s in enumerate(self.seeds):
            labels[s] = k
        for k, s in enumerate(self.seeds):
            for nb in self.nbrs[s]:
                if labels[nb] < 0:
                    heap.append((e[nb, k], nb, k))
        heapq.heapify(heap)
        nbrs = self.nbrs
        lab = labels.tolist()
        el = e.tolist()
        while heap:
            _, f, k = heapq.heappop(heap)
            if lab[f] >= 0:
                continue
            lab[f] = k
            row_k = k
            for nb in nbrs[f]:
                if lab[nb] < 0:
                    heapq.heappush(heap, (el[nb][row_k], nb, row_k))
        return np.asarray(lab, dtype=np.int64)

    def _fit(self) -> None:
        pf, k = self.pf, len(self.seeds)
        w = pf.areas
        nsum = np.stack([np.bincount(self.labels, weights=w * pf.normals[:, i], minlength=k) for i in range(3)], 1)
        norm = np.linalg.norm(nsum, axis=1, keepdims=True)
        self.proxies = np.where(norm > 1e-12, nsum / np.maximum(norm, 1e-12), self.proxies)
        e = self.errors()[np.arange(len(pf.ids)), self.labels]
        seeds = []
        for j in range(k):
            members = np.flatnonzero(self.labels == j)
            seeds.append(int(members[np.argmin(e[members])]) if len(members) else self.seeds[j])
        self.seeds = seeds

    def lloyd(self, iterations: int) -> None:
        for _ in range(iterations):
            self._fit()
            new = self._flood()
            if np.array_equal(new, self.labels):
                break
            self.labels = new

    def insert(self) -> bool:
        """Add a proxy at the worst face of the region with the largest total error; False if none can."""
        e = self.errors()[np.arange(len(self.pf.ids)), self.labels]
        k = len(self.seeds)
        total = np.bincount(self.labels, weights=e, minlength=k)
        for j in np.argsort(-total, kind="stable"):
            members = np.flatnonzero(self.labels == j)
            if len(members) < 2:
                continue
            cand = members[members != self.seeds[j]]
            f = int(cand[np.argmax(e[cand])])
            self.seeds.append(f)
            self.proxies = np.vstack([self.proxies, self.pf.normals[f]])
            self.labels = self._flood()
            self.lloyd(VSA_REFINE_ITER)
            return True
        return False


# ------------------------------------------------------------------------------------------ public


def _check(method: str, k) -> None:
    if method not in METHODS:
        raise ConfigError(f"segmentation method = {method!r} is not one of {', '.join(METHODS)}")
    if k != "auto" and not (isinstance(k, (int, np.integer)) and not isinstance(k, bool) and k >= 1):
        raise ConfigError(f"patches = {k!r} must be an integer >= 1 or \"auto\"")


def _labels(part: Part, pf: _Faces, method: str, k: int, seed: int, params: SegmentationParams) -> np.ndarray:
    if method == "none":
        return pf.comp.copy()
    if method == "smooth":
        return _smooth_labels(pf, params.sharp_edge_rad)
    rng = np.random.default_rng(seed)
    if method == "planar":
        vsa = _Vsa(pf, rng)
        while len(vsa.seeds) < min(k, len(pf.ids)) and vsa.insert():
            pass
        return vsa.labels
    q = _curvature_q(part, pf, params) if method == "curvature-kmeans" else None
    labels = _kmeans(pf, k, rng, q, params.normal_weight)
    return _connected_labels(pf, labels, params.split_fraction)


def segment(part: Part, method: str = "planar", k: int | str = "auto", seed: int = 0,
            params: SegmentationParams = SegmentationParams()) -> list[Patch]:
    """Patches covering every painted face of `part` exactly once, each connected (module docstring)."""
    _check(method, k)
    if k == "auto":
        return list(choose_patch_count(part, method, seed, params).patches)
    pf = _painted(part)
    return _patches_from_labels(part, pf, _labels(part, pf, method, int(k), seed, params))


def choose_patch_count(part: Part, method: str = "planar", seed: int = 0,
                       params: SegmentationParams = SegmentationParams()) -> PatchCountChoice:
    """The "auto" K: enumerate K = 1..max_patches and keep the lowest flatness + cost * patches."""
    _check(method, "auto")
    pf = _painted(part)
    c = params.patch_cost_rad
    ks, counts, flats, scores, results = [], [], [], [], []

    def record(k: int, labels: np.ndarray) -> bool:
        patches = _patches_from_labels(part, pf, labels)
        f = flatness(patches)
        ks.append(k)
        counts.append(len(patches))
        flats.append(f)
        scores.append(f + c * len(patches))
        results.append(patches)
        return f + c * len(patches) < c * (k + 1)  # no larger K can score better

    if method in ("none", "smooth"):
        record(1, _labels(part, pf, method, 1, seed, params))
    elif method == "planar":
        vsa = _Vsa(pf, np.random.default_rng(seed))
        k = len(vsa.seeds)
        stop = record(k, vsa.labels)
        while not stop and k < params.max_patches and vsa.insert():
            k = len(vsa.seeds)
            stop = record(k, vsa.labels)
    else:
        for k in range(1, params.max_patches + 1):
            if record(k, _labels(part, pf, method, k, seed, params)) or k >= len(pf.ids):
                break
    best = int(np.argmin(scores))  # ties: the smallest K
    return PatchCountChoice(method, tuple(ks), tuple(counts), tuple(flats), tuple(scores), ks[best],
                            tuple(results[best]))
