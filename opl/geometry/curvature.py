"""Describing the part (MODELS.md section 1): the paper's rational surface fit and curvature.

- `fit_rational_surface`: z = (p1 + p2 x + p3 y + p4 y^2 + p5 y^3) / (1 + p6 x + p7 x^2 + p8 y), fitted to a
  point cloud by Levenberg-Marquardt (scipy), with RMSE, SSE, R, R^2 and DC.
- `graph_curvature`: Gaussian K and mean H of a graph surface z = f(x, y) from the fundamental forms, with
  the rational surface's derivatives in closed form.
- `mesh_curvature`: discrete Gaussian and mean curvature at mesh vertices (angle defects and edge dihedral
  angles, normalised per vertex area), point values in 1/mm^2 and 1/mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from opl.errors import GeometryError

#: The paper's fitted cushion parameters p1..p8 (its units; x in [5, 45], y in [5, 55]).
PAPER_CUSHION_PARAMS = np.array(
    [
        32.5397935824239,
        -1.74018452670656e-5,
        -0.314596830093201,
        -0.00564951611306279,
        2.74497493502093e-5,
        -0.000675850249664152,
        1.35073771075182e-5,
        -0.01661124127415,
    ]
)
PAPER_CUSHION_DOMAIN = ((5.0, 45.0), (5.0, 55.0))
#: The paper's reported fit statistics, for comparison only.
PAPER_FIT_REPORTED = {"rmse": 0.0889, "sse": 12.187, "r": 0.99830, "r2": 0.99661}


def rational_surface(p: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """z of the paper's rational surface with parameters p (8,) at x, y (broadcast)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    num = p[0] + p[1] * x + p[2] * y + p[3] * y**2 + p[4] * y**3
    den = 1.0 + p[5] * x + p[6] * x**2 + p[7] * y
    return num / den


@dataclass(frozen=True)
class SurfaceFit:
    """A fitted rational surface. params (8,); rmse, sse in z units; r: correlation of fitted and observed
    z; r2 = r^2; dc: coefficient of determination 1 - SSE/SST; n_points; converged."""

    params: np.ndarray
    rmse: float
    sse: float
    r: float
    r2: float
    dc: float
    n_points: int
    converged: bool

    def __call__(self, x, y) -> np.ndarray:
        return rational_surface(self.params, x, y)


def fit_rational_surface(points: np.ndarray, p0: np.ndarray | None = None) -> SurfaceFit:
    """Levenberg-Marquardt fit of the rational surface to points (n, 3) (x, y, z)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 8:
        raise GeometryError(f"surface fit needs an (n >= 8, 3) point array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise GeometryError("surface fit: the point cloud has non-finite coordinates")
    x, y, z = pts.T
    if p0 is None:  # start from the best polynomial numerator with a constant denominator
        a = np.column_stack([np.ones_like(x), x, y, y**2, y**3])
        num, *_ = np.linalg.lstsq(a, z, rcond=None)
        p0 = np.concatenate([num, np.zeros(3)])

    def residual(p):
        return rational_surface(p, x, y) - z

    sol = least_squares(residual, np.asarray(p0, dtype=float), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                        max_nfev=20000)
    zf = rational_surface(sol.x, x, y)
    res = zf - z
    sse = float(np.sum(res**2))
    sst = float(np.sum((z - z.mean()) ** 2))
    r = float(np.corrcoef(zf, z)[0, 1]) if sst > 0 else 1.0
    return SurfaceFit(
        params=sol.x,
        rmse=float(np.sqrt(sse / len(z))),
        sse=sse,
        r=r,
        r2=r * r,
        dc=1.0 - sse / sst if sst > 0 else 1.0,
        n_points=len(z),
        converged=bool(sol.success),
    )


def rational_surface_derivatives(p: np.ndarray, x, y) -> tuple[np.ndarray, ...]:
    """(f, fx, fy, fxx, fxy, fyy) of the rational surface, in closed form via f = N / D."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n = p[0] + p[1] * x + p[2] * y + p[3] * y**2 + p[4] * y**3
    nx = p[1] + 0 * x
    ny = p[2] + 2 * p[3] * y + 3 * p[4] * y**2
    nyy = 2 * p[3] + 6 * p[4] * y
    d = 1.0 + p[5] * x + p[6] * x**2 + p[7] * y
    dx = p[5] + 2 * p[6] * x
    dy = p[7] + 0 * y
    dxx = 2 * p[6] + 0 * x
    f = n / d
    fx = (nx - f * dx) / d
    fy = (ny - f * dy) / d
    fxx = (-2 * fx * dx - f * dxx) / d  # nxx = 0
    fxy = (-fx * dy - fy * dx) / d  # nxy = dxy = 0
    fyy = (nyy - 2 * fy * dy) / d  # dyy = 0
    return f, fx, fy, fxx, fxy, fyy


def graph_curvature(fx, fy, fxx, fxy, fyy) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian K = (LN - M^2)/(EG - F^2) and mean H = (EN - 2FM + GL)/(2(EG - F^2)) of z = f(x, y), with
    the upward normal (-fx, -fy, 1)/w: E = 1 + fx^2, F = fx fy, G = 1 + fy^2, L = fxx/w, M = fxy/w,
    N = fyy/w, w = sqrt(1 + fx^2 + fy^2). H > 0 where the surface is convex from below (a bowl)."""
    fx, fy, fxx, fxy, fyy = (np.asarray(a, dtype=float) for a in (fx, fy, fxx, fxy, fyy))
    e, f, g = 1 + fx**2, fx * fy, 1 + fy**2
    w = np.sqrt(1 + fx**2 + fy**2)
    l_, m, n = fxx / w, fxy / w, fyy / w
    det = e * g - f**2
    return (l_ * n - m**2) / det, (e * n - 2 * f * m + g * l_) / (2 * det)


def rational_surface_curvature(p: np.ndarray, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Analytic (K, H) of the rational surface at x, y."""
    _, fx, fy, fxx, fxy, fyy = rational_surface_derivatives(p, x, y)
    return graph_curvature(fx, fy, fxx, fxy, fyy)


def mesh_curvature(mesh, radius_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Discrete Gaussian (1/mm^2) and mean (1/mm) curvature at the mesh vertices, as point values.

    Gaussian: the angle defect at each vertex (trimesh's `vertex_defects`, the pieces of its Gaussian
    curvature measure); mean: half the sum of edge length x signed dihedral angle over the edges at the
    vertex, halved again (each edge's measure is shared by its two ends): H_i = sum_e l_e theta_e / (4 A_i).
    Both are measures; dividing by the vertex's barycentric area A_i (a third of its faces' area) makes them
    point values. With radius_mm > 0 both are pooled over the ball of that radius around each vertex
    (measure sum / area sum), which smooths mesh noise on scanned parts. H > 0 on convex regions with
    outward normals (a sphere of radius r: K = 1/r^2, H = 1/r).
    """
    verts = np.asarray(mesh.vertices, dtype=float)
    if len(verts) == 0 or len(mesh.faces) == 0:
        raise GeometryError("curvature: the mesh is empty")
    area = np.zeros(len(verts))
    np.add.at(area, mesh.faces.ravel(), np.repeat(mesh.area_faces / 3.0, 3))
    gauss = np.asarray(mesh.vertex_defects, dtype=float)
    edges = mesh.face_adjacency_edges
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    signed = np.where(mesh.face_adjacency_convex, 1.0, -1.0) * mesh.face_adjacency_angles * length / 4.0
    mean = np.zeros(len(verts))
    np.add.at(mean, edges[:, 0], signed)
    np.add.at(mean, edges[:, 1], signed)
    if radius_mm > 0:
        from scipy.sparse import csr_matrix
        from scipy.spatial import cKDTree

        pairs = cKDTree(verts).query_pairs(radius_mm, output_type="ndarray")
        n = len(verts)
        rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
        cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
        ball = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
        gauss, mean, area = ball @ gauss, ball @ mean, ball @ area
    elif radius_mm < 0:
        raise GeometryError(f"curvature radius_mm = {radius_mm!r} must be >= 0")
    safe = np.where(area > 0, area, 1.0)
    return np.where(area > 0, gauss / safe, 0.0), np.where(area > 0, mean / safe, 0.0)
