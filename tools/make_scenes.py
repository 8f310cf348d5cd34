#!/usr/bin/env python3
"""Generate the meshes of the shipped scenes (deterministic; run from the repository root):

    .venv/bin/python tools/make_scenes.py [--out scenes]

- panel.obj: a flat 600 x 1000 mm panel in its local x-y plane (normal +z), 10 mm grid. panel.toml turns
  it upright facing the robot (-x).
- seat.obj: the paper's seat cushion (MODELS.md section 1): the fitted rational surface over x in [5, 45],
  y in [5, 55] read as centimetres, a 400 x 500 mm top, as a closed slab (flat bottom at z = 0, top 40 mm
  above it at the surface's lowest point). Local frame: x = depth (the paper's y, reversed, so the paper's
  y = 55 edge, where the surface rolls down, is the front at local x = -250), y = width (the paper's x),
  z up. Top grid 10 mm.
- chair.obj: that cushion on four 40 x 40 mm legs, with a 40 mm backrest at the back (+x), as separate OBJ
  objects (face groups): cushion, backrest, leg_front_left, leg_front_right, leg_back_left,
  leg_back_right. Local frame: floor centre at the origin, front toward -x.
- corner.obj: a closed 300 x 400 x 250 mm box (depth x, width y, height z), 20 mm grid, bottom centre at
  the origin: sharp 90 deg external edges for the planner's edge strokes (scenes/corner.toml).

The files are plain OBJ written with fixed precision, so the same code writes the same bytes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from opl.geometry.curvature import PAPER_CUSHION_PARAMS, rational_surface  # noqa: E402

CUSHION_DEPTH_MM = 500.0  # the paper's y range, 5..55 cm
CUSHION_WIDTH_MM = 400.0  # the paper's x range, 5..45 cm
CUSHION_MIN_THICKNESS_MM = 40.0
LEG_MM = 40.0
LEG_HEIGHT_MM = 420.0
BACKREST_THICKNESS_MM = 40.0
BACKREST_HEIGHT_MM = 480.0  # above the cushion's bottom
CORNER_BOX_MM = (300.0, 400.0, 250.0)  # depth x, width y, height z


def grid(nu: int, nv: int) -> np.ndarray:
    """Triangles (2 nu nv, 3) of an (nu + 1) x (nv + 1) vertex grid, row-major in v, alternating diagonals."""
    tris = []
    for i in range(nu):
        for j in range(nv):
            a = i * (nv + 1) + j
            b, c, d = a + 1, a + nv + 1, a + nv + 2
            if (i + j) % 2 == 0:
                tris += [(a, c, d), (a, d, b)]
            else:
                tris += [(a, c, b), (b, c, d)]
    return np.array(tris, dtype=np.int64)


def panel(width_mm=600.0, height_mm=1000.0, step_mm=10.0):
    nu, nv = int(round(width_mm / step_mm)), int(round(height_mm / step_mm))
    u, v = np.meshgrid(np.linspace(-width_mm / 2, width_mm / 2, nu + 1),
                       np.linspace(-height_mm / 2, height_mm / 2, nv + 1), indexing="ij")
    verts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    return verts, grid(nu, nv)


def cushion_top(x_local, y_local):
    """Top height (mm above the slab bottom) at local x (depth, front = -250) and y (width)."""
    px = (y_local + CUSHION_WIDTH_MM / 2) / 10.0 + 5.0  # paper x, cm
    py = (CUSHION_DEPTH_MM / 2 - x_local) / 10.0 + 5.0  # paper y, cm (front = 55)
    z = 10.0 * rational_surface(PAPER_CUSHION_PARAMS, px, py)
    return z


def cushion(step_mm=10.0, wall_rows=4):
    """Closed slab: top = the rational surface, flat bottom, vertical walls. Returns vertices, faces."""
    nx, ny = int(round(CUSHION_DEPTH_MM / step_mm)), int(round(CUSHION_WIDTH_MM / step_mm))
    xs = np.linspace(-CUSHION_DEPTH_MM / 2, CUSHION_DEPTH_MM / 2, nx + 1)
    ys = np.linspace(-CUSHION_WIDTH_MM / 2, CUSHION_WIDTH_MM / 2, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    zmin = cushion_top(X, Y).min()
    top_z = cushion_top(X, Y) - zmin + CUSHION_MIN_THICKNESS_MM
    top = np.column_stack([X.ravel(), Y.ravel(), top_z.ravel()])
    bottom = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    g = grid(nx, ny)  # normals +z for a grid with u = x, v = y
    faces = [g, g[:, ::-1] + len(top)]
    verts = [top, bottom]
    # walls: walk the boundary loop counter-clockwise seen from above; rows of vertices from bottom to top
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    loop = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    n = len(loop)
    base = len(top) + len(bottom)
    rows = []
    for r in range(1, wall_rows):
        t = r / wall_rows
        rows.append(np.column_stack([top[loop, 0], top[loop, 1], t * top[loop, 2]]))
    verts += rows
    ring = [loop + len(top)] + [base + r * n + np.arange(n) for r in range(wall_rows - 1)] + [loop]
    wall = []
    for lo, hi in zip(ring[:-1], ring[1:]):
        for i in range(n):
            j = (i + 1) % n
            wall += [(lo[i], lo[j], hi[j]), (lo[i], hi[j], hi[i])]
    faces.append(np.array(wall, dtype=np.int64))
    return np.vstack(verts), np.vstack(faces)


def box(lo, hi, step_mm=20.0):
    """Axis-aligned closed box, each side a grid with edges <= step_mm, outward normals, shared corners."""
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, faces = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        nu = max(1, int(np.ceil((hi[u] - lo[u]) / step_mm - 1e-9)))
        nv = max(1, int(np.ceil((hi[v] - lo[v]) / step_mm - 1e-9)))
        U, V = np.meshgrid(np.linspace(lo[u], hi[u], nu + 1), np.linspace(lo[v], hi[v], nv + 1), indexing="ij")
        g = grid(nu, nv)
        for side, value in ((-1, lo[axis]), (1, hi[axis])):
            p = np.zeros((U.size, 3))
            p[:, u], p[:, v], p[:, axis] = U.ravel(), V.ravel(), value
            n = np.cross(p[g[0, 1]] - p[g[0, 0]], p[g[0, 2]] - p[g[0, 0]])
            f = g if n[axis] * side > 0 else g[:, ::-1]
            faces.append(f + sum(len(x) for x in verts))
            verts.append(p)
    mesh = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=True)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def chair(step_mm=10.0):
    """Named parts of the chair in its local frame (floor centre at the origin, front toward -x)."""
    parts = {}
    cv, cf = cushion(step_mm)
    cv = cv + [0.0, 0.0, LEG_HEIGHT_MM]
    parts["cushion"] = (cv, cf)
    hx, hy = CUSHION_DEPTH_MM / 2, CUSHION_WIDTH_MM / 2
    parts["backrest"] = box([hx - BACKREST_THICKNESS_MM, -hy, LEG_HEIGHT_MM],
                            [hx, hy, LEG_HEIGHT_MM + BACKREST_HEIGHT_MM])
    inset = 20.0
    for name, sx, sy in (("leg_front_left", -1, 1), ("leg_front_right", -1, -1),
                         ("leg_back_left", 1, 1), ("leg_back_right", 1, -1)):
        cx = sx * (hx - inset - LEG_MM / 2)
        cy = sy * (hy - inset - LEG_MM / 2)
        parts[name] = box([cx - LEG_MM / 2, cy - LEG_MM / 2, 0.0], [cx + LEG_MM / 2, cy + LEG_MM / 2, LEG_HEIGHT_MM])
    return parts


def write_obj(path: Path, parts: dict[str, tuple[np.ndarray, np.ndarray]], comment: str) -> None:
    lines = [f"# {comment}", "# generated by tools/make_scenes.py; units mm"]
    offset = 1
    for name, (v, f) in parts.items():
        lines.append(f"o {name}")
        lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in np.asarray(v)]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in np.asarray(f)]
        offset += len(v)
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "scenes"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_obj(out / "panel.obj", {"panel": panel()}, "flat 600 x 1000 mm panel, normal +z")
    write_obj(out / "seat.obj", {"cushion": cushion()}, "the paper's seat cushion, 500 x 400 mm, closed slab")
    write_obj(out / "chair.obj", chair(), "chair: cushion, backrest, four legs")
    dx, dy, dz = CORNER_BOX_MM
    write_obj(out / "corner.obj", {"box": box([-dx / 2, -dy / 2, 0.0], [dx / 2, dy / 2, dz])},
              "closed 300 x 400 x 250 mm box, bottom centre at the origin")
    for name in ("panel.obj", "seat.obj", "chair.obj", "corner.obj"):
        p = out / name
        print(f"{p}: {p.stat().st_size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
