"""The planner's output: an ordered tool path of gun poses, in the world frame (mm).

A gun pose is the nozzle position (the spray cone's apex, the robot's `tcp`) and an orientation matrix
whose columns are the footprint's long axis (x, across the stroke), its short axis (y, along the motion)
and the spray direction (z). Strokes move the gun along its y axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SEGMENT_KINDS = ("stroke", "turn", "transition", "approach", "retreat")


def arc_length_mm(points_mm: np.ndarray) -> np.ndarray:
    """(n,) cumulative path length (mm) from the first of the points (n, 3)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_mm, axis=0), axis=1))])


def commanded_speeds_mm_s(speed_mm_s: float, profile_mm_s: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) a stroke's commanded tool speed at each of its n points: its profile, or speed_mm_s throughout."""
    return profile_mm_s if profile_mm_s is not None else np.full(n, float(speed_mm_s))


def commanded_time_s(arc_mm: np.ndarray, speed_mm_s: float, profile_mm_s: np.ndarray | None) -> np.ndarray:
    """(n,) the time at each point (arc positions arc_mm) of a stroke flown at its commanded speeds: arc
    length / speed, or with a profile the integral of 1 / speed, linear between the points."""
    if profile_mm_s is None:
        return arc_mm / speed_mm_s
    u = 1.0 / profile_mm_s
    return np.concatenate([[0.0], np.cumsum(0.5 * (u[1:] + u[:-1]) * np.diff(arc_mm))])


@dataclass(frozen=True)
class Segment:
    """One piece of the tool path.

    kind: one of SEGMENT_KINDS. positions_mm: (n, 3) nozzle positions. rotations: (n, 3, 3) gun
    orientations (columns x, y, z as in the module docstring). speed_mm_s: the commanded tool speed for a
    spray stroke (nan where the robot picks the speed). gun_on: paint flows along this segment.
    patch: patch id (-1 for moves between patches). stroke: stroke index within its patch (-1 if not a stroke).
    profile_mm_s: (n,) the commanded tool speed at each point of a stroke whose speed varies along it (its
    reciprocal linear between points; speed_mm_s is then its largest value), else None.
    """

    kind: str
    positions_mm: np.ndarray
    rotations: np.ndarray
    speed_mm_s: float
    gun_on: bool
    patch: int = -1
    stroke: int = -1
    profile_mm_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.positions_mm, dtype=float)
        r = np.asarray(self.rotations, dtype=float)
        if self.kind not in SEGMENT_KINDS:
            raise ValueError(f"segment kind {self.kind!r} not in {SEGMENT_KINDS}")
        if p.ndim != 2 or p.shape[1] != 3 or r.shape != (len(p), 3, 3):
            raise ValueError(f"segment shapes {p.shape}, {r.shape}: want (n, 3) and (n, 3, 3)")
        object.__setattr__(self, "positions_mm", p)
        object.__setattr__(self, "rotations", r)
        if self.profile_mm_s is not None:
            v = np.asarray(self.profile_mm_s, dtype=float)
            if v.shape != (len(p),) or not (np.isfinite(v).all() and (v > 0).all()):
                raise ValueError(f"segment speed profile {v.shape}: want (n,) finite speeds > 0")
            object.__setattr__(self, "profile_mm_s", v)

    @property
    def speeds_mm_s(self) -> np.ndarray:
        """(n,) the commanded tool speed at each point (the profile, or speed_mm_s throughout)."""
        return commanded_speeds_mm_s(self.speed_mm_s, self.profile_mm_s, len(self.positions_mm))

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions_mm, axis=0), axis=1).sum())

    @property
    def spray_axes(self) -> np.ndarray:
        """(n, 3) unit spray directions."""
        return self.rotations[:, :, 2]


@dataclass(frozen=True)
class ToolPath:
    """Ordered segments; `meta` carries planner figures (scores, spacing) for the report."""

    segments: tuple[Segment, ...]
    meta: dict = field(default_factory=dict)

    @property
    def strokes(self) -> tuple[Segment, ...]:
        return tuple(s for s in self.segments if s.kind == "stroke")

    @property
    def length_mm(self) -> float:
        return sum(s.length_mm for s in self.segments)
