"""Deposition on arbitrary surfaces for an arbitrary gun pose (MODELS.md section 4).

A surface point S with unit normal n receives q_s = q(S') (H / H_s)^2 cos(eta) / cos(theta), where S' is S
mapped through the gun apex onto the reference plane at standoff H, H_s the axial distance of S, theta the
angle between the ray apex->S and the spray axis and eta the angle between n and the ray S->apex. This is
the solid-angle change of variables from the reference plane to the surface, so the paint landing on any
surface that catches the whole cone equals the model's flux. Points behind the gun, outside the
footprint, or facing away from the gun get zero. Occlusion is not handled here (see the coating engine).

A gun pose is an apex position (3,) mm and a frame (3, 3) whose columns are the footprint's long axis x,
short axis y and the spray direction z (`opl.toolpath`).
"""

from __future__ import annotations

import numpy as np

from opl.gun.models import GunModel


def gun_frame(axis: np.ndarray, roll_rad: float = 0.0, reference: np.ndarray | None = None) -> np.ndarray:
    """Frame (3, 3) with spray direction `axis`; long axis x is `reference` (default: world x, or world y
    if the axis is nearly parallel to x) projected perpendicular to the axis, then rolled by roll_rad."""
    z = np.asarray(axis, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if reference is None else np.asarray(reference, dtype=float)
    if abs(np.dot(ref, z)) > 0.99 * np.linalg.norm(ref):
        ref = np.array([0.0, 1.0, 0.0])
    x = ref - np.dot(ref, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    return np.column_stack([x, y, z])


def deposition_rate(
    gun: GunModel,
    apex_mm: np.ndarray,
    frame: np.ndarray,
    points_mm: np.ndarray,
    normals: np.ndarray,
) -> np.ndarray:
    """Film growth rate (mm/s) at surface points for one or many gun poses.

    apex_mm: (3,) or (m, 3); frame: (3, 3) or (m, 3, 3); points_mm, normals: (n, 3) (normals unit length).
    Returns (n,) for one pose or (m, n) for m poses.
    """
    apex = np.asarray(apex_mm, dtype=float)
    frame = np.asarray(frame, dtype=float)
    single = apex.ndim == 1
    apex = apex.reshape(-1, 3)
    frame = frame.reshape(-1, 3, 3)
    pts = np.asarray(points_mm, dtype=float)
    nrm = np.asarray(normals, dtype=float)
    # ray from apex to each point and the normals, in each gun frame: (m, n, 3) local coordinates
    # (batched matmul: the equivalent einsum does not reach BLAS here)
    local = np.matmul(pts[None, :, :] - apex[:, None, :], frame)
    n_local = np.matmul(nrm, frame)
    rate = rate_in_gun_frame(gun, local[..., 0], local[..., 1], local[..., 2],
                             n_local[..., 0], n_local[..., 1], n_local[..., 2])
    return rate[0] if single else rate


def rate_in_gun_frame(gun: GunModel, x, y, h, nx, ny, nz) -> np.ndarray:
    """The deposition law for points already in the gun frame (apex at the origin, spray along +z):
    point (x, y, h) mm with unit normal (nx, ny, nz), all arrays of one shape; returns mm/s."""
    x, y, h = (np.asarray(a, dtype=float) for a in (x, y, h))
    dist = np.sqrt(x * x + y * y + h * h)
    front = h > 1e-9
    h_safe = np.where(front, h, 1.0)
    scale = gun.standoff_mm / h_safe
    q = gun.rate_plane(x * scale, y * scale)
    d_safe = np.where(dist > 0, dist, 1.0)
    cos_theta = h_safe / d_safe
    cos_eta = -(x * nx + y * ny + h * nz) / d_safe
    ok = front & (cos_eta > 0) & (q > 0)
    return np.where(ok, q * scale**2 * np.clip(cos_eta, 0.0, None) / cos_theta, 0.0)
