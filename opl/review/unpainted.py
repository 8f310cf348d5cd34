"""What of the faces to paint got no paint, and why: report.json's `unpainted` section.

A film sample of a face to paint is unpainted when its film is below BARE_FRACTION of the target. Each
such sample is put down to the first of these that applies:
- unreachable: it lies within the footprint's half-length of the aim line of a stroke the robot could
  not reach (the kinematics left it out);
- dropped: ... of a stroke left out of the program (one the planner's reach test found would bring the
  arm into the part with every lean it tried, one the timing found touching the part or the arm itself,
  or one the timing could not run);
- hidden: no such stroke aimed near it: no gun pose the robot ran sprays it (it is hidden from them,
  or lies in a patch the planner could give no stroke).
The areas are of the film samples (mm^2), so `area_mm2` is part of
`thickness.below_tolerance_area_fraction` x `thickness.area_mm2`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: A film sample is unpainted below this fraction of the target thickness.
BARE_FRACTION = 0.1


def _aim_points(segments, keys: set, standoff_mm: float) -> np.ndarray:
    """(m, 3) aim points (nozzle + standoff along the spray axis) of the tool-path strokes in `keys`
    ((patch, stroke) pairs)."""
    pts = [s.positions_mm + standoff_mm * s.rotations[:, :, 2] for s in segments if (s.patch, s.stroke) in keys]
    return np.vstack(pts) if pts else np.zeros((0, 3))


def _near(points: np.ndarray, aims: np.ndarray, radius_mm: float) -> np.ndarray:
    if not len(points) or not len(aims):
        return np.zeros(len(points), dtype=bool)
    d, _ = cKDTree(aims).query(points, distance_upper_bound=radius_mm)
    return np.isfinite(d)


def unpainted_section(result) -> dict:
    """The `unpainted` section of a planned run's report (module docstring)."""
    scene, samples, film = result.scene, result.samples, result.coating.thickness_mm
    to_paint = result.part.paint_mask[samples.source_face]
    bare = to_paint & (film < BARE_FRACTION * scene.coating.target_mm)
    area = samples.areas_mm2
    strokes = result.plan.toolpath.strokes
    radius = float(scene.gun.half_length_mm)
    lost = {(u.patch, u.stroke) for u in result.joint_path.unreachable_strokes}
    skipped = {(s.patch, s.stroke) for s in result.trajectory.skipped}
    pts = samples.points_mm[bare]
    unreachable = _near(pts, _aim_points(strokes, lost, scene.standoff_mm), radius)
    left_out = [f.aims_mm for f in result.plan.reach_fixes if f.dropped and f.aims_mm is not None]
    aims = np.vstack([_aim_points(strokes, skipped, scene.standoff_mm), *left_out])
    dropped = ~unreachable & _near(pts, aims, radius)
    hidden = ~unreachable & ~dropped
    a = area[bare]
    return {
        "area_mm2": float(a.sum()),
        "unreachable_mm2": float(a[unreachable].sum()),
        "dropped_mm2": float(a[dropped].sum()),
        "hidden_mm2": float(a[hidden].sum()),
        "bare_below_fraction_of_target": BARE_FRACTION,
    }
