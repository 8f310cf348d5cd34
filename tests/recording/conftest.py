"""A small synthetic painting run: a curved panel, a raster of strokes, a film that builds up."""

from __future__ import annotations

import numpy as np
import pytest

from opl.review.recording import BoxShape, CylinderShape, LinkTrack, RecordingData


def panel(nx: int = 30, ny: int = 20, size=(600.0, 400.0)):
    """(n, 3) vertices and (f, 3) faces of a gently curved panel in the z = 0 plane region (mm)."""
    x, y = np.meshgrid(np.linspace(0, size[0], nx), np.linspace(0, size[1], ny), indexing="ij")
    z = 40.0 * np.sin(np.pi * x / size[0])
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    b, c, d = a + ny, a + ny + 1, a + 1
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def make_data(nx=30, ny=20, frames=12, k=400, **overrides) -> RecordingData:
    v, f = panel(nx, ny)
    centroid_x = v[f].mean(axis=1)[:, 0]
    face_patch = (centroid_x > 300).astype(int)
    face_patch[:3] = -1
    target = 0.05
    film_t = np.linspace(0.0, 10.0, frames)
    # thickness grows to a field around the target with a thin and a thick corner
    final = target * (1.0 + 0.3 * np.sin(v[:, 0] / 120.0) * np.cos(v[:, 1] / 90.0))
    thickness = np.clip(film_t[:, None] / film_t[-1], 0, 1) * final[None, :]
    t = np.linspace(0.0, 10.0, k)
    s = t / t[-1]
    pos = np.stack([600 * s, 200 + 150 * np.sin(8 * np.pi * s), np.full(k, 250.0)], 1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (k, 1))  # gun z pointing down (180 deg about x)
    gun_on = (np.sin(8 * np.pi * s) > -0.8)
    speed = np.gradient(pos, t, axis=0)
    speed = np.linalg.norm(speed, axis=1)
    q = np.stack([np.sin(s * (j + 1)) for j in range(6)], 1)
    links = (
        LinkTrack("base", CylinderShape(150.0, 300.0, origin_mm=[0, 0, 150]), np.tile([0.0, -800, 0], (k, 1)),
                  np.tile([0, 0, 0, 1.0], (k, 1))),
        LinkTrack("upper_arm", BoxShape([60.0, 60.0, 350.0], origin_mm=[0, 0, 350]),
                  np.stack([300 * s, np.full(k, -800.0), np.full(k, 300.0)], 1), np.tile([0, 0, 0, 1.0], (k, 1))),
    )
    planned = tuple(np.stack([np.full(20, x0), np.linspace(0, 400, 20), np.full(20, 250.0)], 1)
                    for x0 in (100.0, 200.0, 400.0, 500.0))
    data = dict(
        vertices_mm=v, faces=f, face_patch=face_patch, film_times_s=film_t, film_thickness_mm=thickness,
        target_mm=target, tolerance=0.1, times_s=t, gun_positions_mm=pos, gun_quaternions_xyzw=quat,
        gun_on=gun_on, tool_speed_mm_s=speed, joint_positions_rad=q, links=links, planned_paths=planned,
        planned_path_patch=(0, 0, 1, 1), executed_path_mm=pos + 0.5,
        unreachable_paths=(np.array([[650.0, 0, 250], [650, 400, 250]]),),
    )
    data.update(overrides)
    return RecordingData(**data)


@pytest.fixture
def data() -> RecordingData:
    return make_data()
