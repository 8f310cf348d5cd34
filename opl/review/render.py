"""A small software renderer for the film pictures: flat-coloured triangles, orthographic, z-buffered.

`rasterize` fills the pixels whose centres lie inside a triangle (inclusive edges, so a closed mesh leaves
no cracks) with the triangle's colour, keeping at each pixel the triangle nearest the viewer. Numpy
only, in chunks of triangles so that the (triangle, pixel) candidates stay bounded. It replaces a
painter's-algorithm PolyCollection, which sorted whole triangles (wrong where long triangles overlap) and
was several times slower.
"""

from __future__ import annotations

import numpy as np

from opl.errors import GeometryError

#: (triangle, pixel) candidates per chunk.
CHUNK_CANDIDATES = 2_000_000
#: Barycentric slack for "inside": pixel centres on a shared edge belong to both triangles.
INSIDE_EPS = 1e-9


def rasterize(xy_px: np.ndarray, depth: np.ndarray, colours: np.ndarray, width: int, height: int,
              background=(1.0, 1.0, 1.0, 0.0)) -> np.ndarray:
    """RGBA image (height, width, 4) of triangles (f, 3, 2) in pixel coordinates (x right, y down; pixel
    (i, j) has its centre at x = j + 0.5, y = i + 0.5), with per-vertex depth (f, 3) (larger: nearer the
    viewer) and flat colours (f, 3) or (f, 4) in 0..1. Uncovered pixels get `background`."""
    xy = np.asarray(xy_px, dtype=float)
    z = np.asarray(depth, dtype=float)
    col = np.asarray(colours, dtype=float)
    f = len(xy)
    if xy.shape != (f, 3, 2) or z.shape != (f, 3) or col.ndim != 2 or col.shape[0] != f or col.shape[1] not in (3, 4):
        raise GeometryError(f"rasterize: triangles {xy.shape}, depth {z.shape}, colours {col.shape}: "
                            f"want (f, 3, 2), (f, 3), (f, 3 or 4)")
    if not (int(width) >= 1 and int(height) >= 1):
        raise GeometryError(f"rasterize: image {width} x {height} px: want at least 1 x 1")
    width, height = int(width), int(height)
    if col.shape[1] == 3:
        col = np.column_stack([col, np.ones(f)])
    image = np.empty((height * width, 4))
    image[:] = background
    zbuf = np.full(height * width, -np.inf)
    if f == 0:
        return image.reshape(height, width, 4)
    # pixel-centre ranges each triangle's box spans (clipped to the image)
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    j0 = np.clip(np.ceil(lo[:, 0] - 0.5), 0, width).astype(np.int64)
    j1 = np.clip(np.floor(hi[:, 0] - 0.5), -1, width - 1).astype(np.int64)
    i0 = np.clip(np.ceil(lo[:, 1] - 0.5), 0, height).astype(np.int64)
    i1 = np.clip(np.floor(hi[:, 1] - 0.5), -1, height - 1).astype(np.int64)
    nx, ny = np.maximum(j1 - j0 + 1, 0), np.maximum(i1 - i0 + 1, 0)
    count = nx * ny
    a, b, c = xy[:, 0], xy[:, 1], xy[:, 2]
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    live = (count > 0) & (np.abs(area2) > 1e-12)
    inv = np.divide(1.0, area2, out=np.zeros_like(area2), where=live)
    # the barycentric weights of a point and its depth are affine in (x, y): per triangle, the planes
    # w = p x + q y + r of wa (opposite vertex a), wb and z
    pa, qa, ra = (b[:, 1] - c[:, 1]) * inv, (c[:, 0] - b[:, 0]) * inv, (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]) * inv
    pb, qb, rb = (c[:, 1] - a[:, 1]) * inv, (a[:, 0] - c[:, 0]) * inv, (c[:, 0] * a[:, 1] - c[:, 1] * a[:, 0]) * inv
    dza, dzb = z[:, 0] - z[:, 2], z[:, 1] - z[:, 2]
    pz, qz = pa * dza + pb * dzb, qa * dza + qb * dzb
    rz = z[:, 2] + ra * dza + rb * dzb
    live = np.flatnonzero(live)
    # chunks of consecutive live triangles holding about CHUNK_CANDIDATES candidates each
    ends = np.cumsum(count[live])
    cuts = np.searchsorted(ends, np.arange(CHUNK_CANDIDATES, ends[-1] if len(ends) else 0, CHUNK_CANDIDATES))
    for part in np.split(live, cuts) if len(live) else ():
        if len(part) == 0:
            continue
        n = count[part]
        tri = np.repeat(part, n)
        k = np.arange(len(tri)) - np.repeat(np.cumsum(n) - n, n)  # index within the triangle's box
        w = nx[tri]
        px = j0[tri] + k % w
        py = i0[tri] + k // w
        cx, cy = px + 0.5, py + 0.5
        wa = pa[tri] * cx + qa[tri] * cy + ra[tri]
        wb = pb[tri] * cx + qb[tri] * cy + rb[tri]
        inside = (wa >= -INSIDE_EPS) & (wb >= -INSIDE_EPS) & (wa + wb <= 1.0 + INSIDE_EPS)
        tri, pix = tri[inside], (py * width + px)[inside]
        zz = pz[tri] * cx[inside] + qz[tri] * cy[inside] + rz[tri]
        np.maximum.at(zbuf, pix, zz)
        win = zz >= zbuf[pix]
        image[pix[win]] = col[tri[win]]
    return image.reshape(height, width, 4)


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-filter an (H, W, C) image by an integer factor (antialiasing after rendering at factor x size);
    colours are averaged weighted by alpha, so a background pixel does not darken an edge."""
    if factor == 1:
        return image
    h, w, _ = image.shape
    h, w = h - h % factor, w - w % factor
    blocks = image[:h, :w].reshape(h // factor, factor, w // factor, factor, -1)
    alpha = blocks[..., 3:4]
    a = alpha.mean(axis=(1, 3))
    rgb = (blocks[..., :3] * alpha).sum(axis=(1, 3)) / np.maximum(alpha.sum(axis=(1, 3)), 1e-12)
    bg = blocks[..., :3].mean(axis=(1, 3))
    rgb = np.where(a > 0, rgb, bg)
    return np.concatenate([rgb, a], axis=-1)
