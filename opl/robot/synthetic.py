"""Synthetic tool paths for tests and benchmarks: boustrophedon rasters over flat rectangles.

Poses follow opl.toolpath: z = spray direction, y = motion direction, x = y cross z (footprint long
axis, across the stroke). World frame, mm.
"""

from __future__ import annotations

import numpy as np

from opl.errors import ConfigError
from opl.toolpath import Segment, ToolPath


def _frame(spray, motion) -> np.ndarray:
    z = np.asarray(spray, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(motion, dtype=float)
    y = y - z * (y @ z)
    y = y / np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


def _line(a, b, step_mm: float) -> np.ndarray:
    n = max(2, int(np.ceil(np.linalg.norm(np.subtract(b, a)) / step_mm)) + 1)
    w = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(a, dtype=float) * (1 - w) + np.asarray(b, dtype=float) * w


def panel_raster(
    centre_mm,
    width_mm: float,
    height_mm: float,
    spacing_mm: float = 100.0,
    speed_mm_s: float = 500.0,
    spray=(1.0, 0.0, 0.0),
    across=(0.0, 1.0, 0.0),
    patch: int = 0,
    standoff_mm: float = 0.0,
    step_mm: float = 20.0,
    approach_mm: float = 150.0,
) -> list[Segment]:
    """Segments painting one rectangle with strokes along `across`, stepping along spray x across.

    centre_mm (3,): the rectangle's centre on the gun's plane (or on the surface, with `standoff_mm`
    moving the gun back along -spray). width_mm along `across`, height_mm along the other in-plane axis.
    Returns approach, strokes with U-turns between them (outside the rectangle), and a retreat.
    """
    if width_mm <= 0 or height_mm <= 0 or spacing_mm <= 0 or speed_mm_s <= 0:
        raise ConfigError(f"panel_raster: width_mm = {width_mm}, height_mm = {height_mm}, spacing_mm = "
                          f"{spacing_mm}, speed_mm_s = {speed_mm_s} must all be > 0")
    z = np.asarray(spray, dtype=float) / np.linalg.norm(spray)
    u = _frame(z, across)[:, 1]
    v = np.cross(z, u)
    c = np.asarray(centre_mm, dtype=float) - standoff_mm * z
    n_strokes = int(np.floor(height_mm / spacing_mm)) + 1
    offsets = (np.arange(n_strokes) - (n_strokes - 1) / 2) * spacing_mm
    segs: list[Segment] = []
    for k, off in enumerate(offsets):
        sign = 1.0 if k % 2 == 0 else -1.0
        a = c + off * v - sign * 0.5 * width_mm * u
        b = c + off * v + sign * 0.5 * width_mm * u
        pts = _line(a, b, step_mm)
        rot = np.repeat(_frame(z, sign * u)[None], len(pts), axis=0)
        if k == 0:
            back = a - approach_mm * z
            ap = _line(back, a, step_mm)
            segs.append(Segment("approach", ap, np.repeat(rot[:1], len(ap), axis=0), np.nan, False, patch))
        segs.append(Segment("stroke", pts, rot, speed_mm_s, True, patch, k))
        if k + 1 < n_strokes:
            # U-turn outside the rectangle: half circle from b to the next stroke's start, rotating the
            # gun half a turn about its spray axis (the motion direction reverses).
            nxt = b + (offsets[k + 1] - off) * v
            centre = 0.5 * (b + nxt)
            radius = 0.5 * np.linalg.norm(nxt - b)
            ang = np.linspace(0.0, np.pi, max(5, int(np.ceil(np.pi * radius / step_mm)) + 1))
            dv = np.sign(offsets[k + 1] - off)
            pts_t = (centre[None] - dv * radius * np.cos(ang)[:, None] * v
                     + sign * radius * np.sin(ang)[:, None] * u)
            y_t = sign * np.cos(ang)[:, None] * u + dv * np.sin(ang)[:, None] * v
            rot_t = np.stack([_frame(z, y) for y in y_t])
            segs.append(Segment("turn", pts_t, rot_t, np.nan, False, patch))
        else:
            ret = _line(b, b - approach_mm * z, step_mm)
            segs.append(Segment("retreat", ret, np.repeat(rot[-1:], len(ret), axis=0), np.nan, False, patch))
    return segs


def raster_toolpath(panels: list[dict], step_mm: float = 20.0) -> ToolPath:
    """A ToolPath over several rectangles (each a dict of `panel_raster` keyword arguments), joined by
    straight gun-off transitions; patch ids are the list positions unless given."""
    segs: list[Segment] = []
    for i, kw in enumerate(panels):
        kw = {"patch": i, "step_mm": step_mm, **kw}
        part = panel_raster(**kw)
        if segs:
            a, b = segs[-1], part[0]
            pts = _line(a.positions_mm[-1], b.positions_mm[0], step_mm * 5)
            from scipy.spatial.transform import Rotation, Slerp

            rots = Slerp([0.0, 1.0], Rotation.from_matrix([a.rotations[-1], b.rotations[0]]))(
                np.linspace(0.0, 1.0, len(pts))).as_matrix()
            segs.append(Segment("transition", pts, rots, np.nan, False, -1))
        segs.extend(part)
    return ToolPath(tuple(segs), meta={"synthetic": "raster"})


def _gun_off(kind: str, points, ra: np.ndarray, rb: np.ndarray, patch: int = -1) -> Segment:
    from scipy.spatial.transform import Rotation, Slerp

    pts = np.vstack(points)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    frac = arc / arc[-1] if arc[-1] > 0 else np.linspace(0.0, 1.0, len(pts))
    rots = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([ra, rb])))(frac).as_matrix()
    return Segment(kind, pts, rots, np.nan, False, patch, -1)


def straight_stroke(start_mm, end_mm, spray, speed_mm_s: float = 400.0, patch: int = 0, stroke: int = 0,
                    step_mm: float = 20.0) -> Segment:
    """A straight gun-on stroke from start_mm to end_mm (3,) mm, spraying along `spray` (3,)."""
    pts = _line(start_mm, end_mm, step_mm)
    rot = np.repeat(_frame(spray, np.subtract(end_mm, start_mm))[None], len(pts), axis=0)
    return Segment("stroke", pts, rot, float(speed_mm_s), True, patch, stroke)


def lifted_toolpath(strokes: list[Segment], home_mm, approach_mm: float = 100.0) -> ToolPath:
    """Strokes joined as the planner joins patches (opl.planning.assemble.build_toolpath): an approach from the
    home point via the first stroke's start lifted back along its spray axis by approach_mm, transitions
    through both lifted ends, and a retreat via the last end lifted to the home point."""
    home = np.asarray(home_mm, dtype=float)
    segs: list[Segment] = []
    prev = None
    for s in strokes:
        r0, p0 = s.rotations[0], s.positions_mm[0]
        lift0 = p0 - approach_mm * r0[:, 2]
        if prev is None:
            segs.append(_gun_off("approach", [home, lift0, p0], r0, r0))
        else:
            r1, p1 = prev.rotations[-1], prev.positions_mm[-1]
            segs.append(_gun_off("transition", [p1, p1 - approach_mm * r1[:, 2], lift0, p0], r1, r0))
        segs.append(s)
        prev = s
    r1, p1 = prev.rotations[-1], prev.positions_mm[-1]
    segs.append(_gun_off("retreat", [p1, p1 - approach_mm * r1[:, 2], home], r1, r1))
    return ToolPath(tuple(segs), meta={"synthetic": "lifted"})
