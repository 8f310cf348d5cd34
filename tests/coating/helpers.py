"""Meshes and spray records built inside the tests (mm, s)."""

from __future__ import annotations

import numpy as np
import trimesh

from opl.coating.record import SprayRecord
from opl.gun.deposition import gun_frame


def plane_mesh(x0: float, x1: float, y0: float, y1: float, z: float = 0.0, up: bool = True) -> trimesh.Trimesh:
    """Rectangle [x0, x1] x [y0, y1] at height z, two triangles, normal +z (or -z)."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3]]) if up else np.array([[0, 2, 1], [0, 3, 2]])
    return trimesh.Trimesh(v, f, process=False)


def line_record(
    start_mm, end_mm, speed_mm_s: float, frame: np.ndarray, rate_hz: float = 50.0, gun_on: bool = True
) -> SprayRecord:
    """The gun moving on a straight line at constant speed with a fixed frame, sampled at rate_hz."""
    start, end = np.asarray(start_mm, dtype=float), np.asarray(end_mm, dtype=float)
    duration = np.linalg.norm(end - start) / speed_mm_s
    k = max(2, int(round(duration * rate_hz)) + 1)
    t = np.linspace(0.0, duration, k)
    p = start + (end - start) * (t / duration)[:, None]
    on = np.full(k, gun_on)
    return SprayRecord(t, p, np.repeat(frame[None], k, axis=0), on)


def raster_record(
    width_mm: float,
    length_mm: float,
    spacing_mm: float,
    speed_mm_s: float,
    standoff_mm: float = 200.0,
    rate_hz: float = 50.0,
    overrun_mm: float = 150.0,
    turn_gun_on: bool = False,
    tilt_rad: float = 0.0,
) -> SprayRecord:
    """Zig-zag raster over [0, length] x [0, width] (z = 0) with strokes along x at y = spacing/2,
    3 spacing/2, ...: the gun at standoff_mm (along its axis) from the plane, pointing down, tilted by
    tilt_rad about the stroke direction; semicircular turn-arounds at the same speed (gun on or off)
    during which the frame turns with the motion."""
    down = np.array([0.0, 0.0, -1.0])
    axis = np.array([0.0, np.sin(tilt_rad), -np.cos(tilt_rad)])
    height = standoff_mm * np.cos(tilt_rad)
    shift = height * np.tan(tilt_rad)
    t_list, p_list, r_list, on_list = [], [], [], []
    t = 0.0
    dt = 1.0 / rate_hz
    ys = np.arange(spacing_mm / 2, width_mm, spacing_mm)
    for i, y in enumerate(ys):
        direction = 1.0 if i % 2 == 0 else -1.0
        x_a, x_b = (-overrun_mm, length_mm + overrun_mm) if direction > 0 else (length_mm + overrun_mm, -overrun_mm)
        frame = gun_frame(axis, reference=np.cross([direction, 0.0, 0.0], axis))
        n = int(np.ceil(abs(x_b - x_a) / (speed_mm_s * dt)))
        for s in np.arange(n) / n:
            t_list.append(t)
            p_list.append([x_a + (x_b - x_a) * s, y - shift, height])
            r_list.append(frame)
            on_list.append(True)
            t += abs(x_b - x_a) / n / speed_mm_s
        if i + 1 < len(ys):
            radius = spacing_mm / 2
            n = int(np.ceil(np.pi * radius / (speed_mm_s * dt)))
            for s in np.arange(n) / n:
                ang = np.pi * s
                tangent = np.array([direction * np.cos(ang), np.sin(ang), 0.0])
                t_list.append(t)
                p_list.append([x_b + direction * radius * np.sin(ang), y + radius - radius * np.cos(ang) - shift, height])
                r_list.append(gun_frame(down, reference=np.cross(tangent, down)))
                on_list.append(turn_gun_on)
                t += np.pi * radius / n / speed_mm_s
    t_list.append(t)
    p_list.append([x_b, ys[-1] - shift, height])
    r_list.append(r_list[-1])
    on_list.append(False)
    return SprayRecord(np.array(t_list), np.array(p_list), np.array(r_list), np.array(on_list))
