"""The raster's values: its options, projection planes, strokes, candidate plans and a patch's candidates,
and the small transforms of a stroke (tilt and pitch of the spray axis about the aim points).

`RasterOptions` are the knobs of opl.planning.raster (its module docstring tells the whole raster);
`Stroke` is one spray pass, `Candidate` one raster plan of a patch, `PatchRaster` all of a patch's
candidates with the chosen one. Everything here is in the world frame, mm, s, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from opl.planning.score import GScores, PlanFigures
from opl.planning.segmentation import Patch
from opl.toolpath import arc_length_mm, commanded_speeds_mm_s, commanded_time_s


@dataclass(frozen=True)
class RasterOptions:
    """Knobs of the raster (opl.planning.raster's module docstring). None = automatic (footprint-derived)."""

    step_mm: float = 8.0
    direction_step_rad: float = math.radians(15.0)
    patterns: tuple[str, ...] = ("zigzag", "one-way")
    projection: str = "best-fit"
    edge_overspray_along_mm: float | None = None
    edge_overspray_across_mm: float | None = None
    sharp_edge_rad: float = math.radians(30.0)
    normal_smoothing_mm: float | None = None
    max_gun_tilt_rad: float = math.radians(20.0)
    time_slack: float = 0.05
    score_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    travel_speed_mm_s: float = 500.0
    accel_mm_s2: float = 2000.0
    lift_mm: float = 100.0
    surface_spacing: bool = True
    film_tolerance: float | None = None
    min_nozzle_z_mm: float = -math.inf
    fit_lattice: bool = True
    film_select: bool = True
    preferred_axis: tuple[float, float, float] | None = None

    @classmethod
    def from_planning(cls, spec) -> "RasterOptions":
        """From an opl.scene.PlanningSpec."""
        return cls(
            step_mm=spec.step_mm,
            direction_step_rad=spec.direction_step_rad,
            patterns=tuple(spec.patterns),
            projection=spec.projection,
            edge_overspray_along_mm=spec.edge_overspray_along_mm,
            edge_overspray_across_mm=spec.edge_overspray_across_mm,
            sharp_edge_rad=spec.sharp_edge_rad,
            normal_smoothing_mm=spec.normal_smoothing_mm,
            max_gun_tilt_rad=spec.max_gun_tilt_rad,
            time_slack=spec.time_slack,
            score_weights=tuple(spec.score_weights),
            travel_speed_mm_s=spec.travel_speed_mm_s,
            accel_mm_s2=spec.accel_mm_s2,
            lift_mm=spec.approach_mm,
            surface_spacing=spec.surface_spacing,
            preferred_axis=spec.preferred_stroke_axis,
            min_nozzle_z_mm=spec.min_nozzle_z_mm,
            film_select=spec.speed_fit,
        )


@dataclass(frozen=True)
class PlaneFrame:
    """A projection plane: origin (3,), in-plane unit axes u, v (3,), unit normal (3,) toward the gun."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    normal: np.ndarray
    kind: str

    def to2d(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float) - self.origin
        return np.stack([p @ self.u, p @ self.v], axis=-1)

    def height(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.origin) @ self.normal

    def to3d(self, st: np.ndarray, h: np.ndarray | float = 0.0) -> np.ndarray:
        st = np.asarray(st, dtype=float)
        return self.origin + st[..., :1] * self.u + st[..., 1:2] * self.v + np.asarray(h)[..., None] * self.normal


@dataclass(frozen=True)
class Stroke:
    """One spray pass. positions_mm (n, 3) nozzle; rotations (n, 3, 3) columns x (footprint long axis,
    across), y (travel), z (spray); surface_mm (n, 3) the aimed surface points; speed_mm_s; patch; line:
    the raster line it lies on (0 = the first line across); kind: "raster", or "corner" for a stroke along a
    concave corner (`corner_stroke`). reachable: False where the planner's reach test found no tilt that
    the robot reaches (opl.planning.reach): it stays in the tool path for the robot stages to report, and
    the speed fit counts on none of its film. profile_mm_s: (n,) the commanded tool speed at each sample
    where it varies along the stroke (opl.planning.speed_fit's speed profiles; its reciprocal is linear
    between samples), else None: speed_mm_s all along. With a profile, speed_mm_s is its largest value."""

    positions_mm: np.ndarray
    rotations: np.ndarray
    surface_mm: np.ndarray
    speed_mm_s: float
    patch: int
    line: int
    kind: str = "raster"
    reachable: bool = True
    profile_mm_s: np.ndarray | None = None

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions_mm, axis=0), axis=1).sum())

    @property
    def arc_mm(self) -> np.ndarray:
        """(n,) arc length at each sample from the first (mm)."""
        return arc_length_mm(self.positions_mm)

    @property
    def speeds_mm_s(self) -> np.ndarray:
        """(n,) the commanded tool speed at each sample (the profile, or speed_mm_s throughout)."""
        return commanded_speeds_mm_s(self.speed_mm_s, self.profile_mm_s, len(self.positions_mm))

    @property
    def duration_s(self) -> float:
        """The time the stroke takes at its commanded speeds (1 / speed linear between samples)."""
        return float(commanded_time_s(self.arc_mm, self.speed_mm_s, self.profile_mm_s)[-1])

    def with_speed(self, speed_mm_s: float) -> "Stroke":
        """The stroke at one speed all along (any profile dropped)."""
        return replace(self, speed_mm_s=float(speed_mm_s), profile_mm_s=None)

    @property
    def start_mm(self) -> np.ndarray:
        return self.positions_mm[0]

    @property
    def end_mm(self) -> np.ndarray:
        return self.positions_mm[-1]

    @property
    def direction(self) -> np.ndarray:
        d = self.positions_mm[-1] - self.positions_mm[0]
        n = np.linalg.norm(d)
        return d / n if n > 0 else self.rotations[0, :, 1]

    def reversed(self) -> "Stroke":
        """The same pass flown the other way (travel and long axis flip, spray axis kept)."""
        r = self.rotations[::-1].copy()
        r[:, :, 0] *= -1.0
        r[:, :, 1] *= -1.0
        return replace(self, positions_mm=self.positions_mm[::-1].copy(), rotations=r,
                       surface_mm=self.surface_mm[::-1].copy(),
                       profile_mm_s=None if self.profile_mm_s is None else self.profile_mm_s[::-1].copy())


@dataclass(frozen=True)
class Candidate:
    """One raster plan for a patch. strokes in spray order (already oriented); connections: the gun-off
    moves between consecutive strokes, each an (k, 3) waypoint polyline (start, [lifted midpoint], end).
    figures: the paper's dc, ps, lm; time_s: estimated cycle time; direction_rad: stroke angle in the
    projection plane (from its u axis)."""

    patch: int
    projection: str
    direction_rad: float
    pattern: str
    strokes: tuple[Stroke, ...]
    connections: tuple[np.ndarray, ...]
    figures: PlanFigures
    time_s: float
    plane: PlaneFrame = field(repr=False)
    coverage: float = 1.0
    lattice: str = "periodic"
    film_within: float = math.nan

    @property
    def start_mm(self) -> np.ndarray:
        return self.strokes[0].start_mm

    @property
    def end_mm(self) -> np.ndarray:
        return self.strokes[-1].end_mm

    @property
    def stroke_length_mm(self) -> float:
        return sum(s.length_mm for s in self.strokes)

    @property
    def connect_length_mm(self) -> float:
        return sum(float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) for c in self.connections)

    def summary(self) -> dict:
        return {
            "projection": self.projection,
            "direction_deg": math.degrees(self.direction_rad),
            "pattern": self.pattern,
            "strokes": len(self.strokes),
            "dc": self.figures.dc,
            "ps": self.figures.ps,
            "lm_mm": self.figures.lm_mm,
            "stroke_length_mm": self.stroke_length_mm,
            "connect_length_mm": self.connect_length_mm,
            "time_s": self.time_s,
            "coverage": self.coverage,
            "lattice": self.lattice,
            "film_within": None if math.isnan(self.film_within) else self.film_within,
        }


@dataclass(frozen=True)
class PatchRaster:
    """All candidates of one patch with their G scores and the chosen one (`chosen` indexes candidates)."""

    patch: Patch
    candidates: tuple[Candidate, ...]
    scores: GScores
    chosen: int

    @property
    def best(self) -> Candidate:
        return self.candidates[self.chosen]

    def table(self) -> list[dict]:
        """One dict per candidate: its figures, normalised columns, G, time and whether it was chosen."""
        rows = []
        for i, c in enumerate(self.candidates):
            row = c.summary()
            row.update({"inv_dc_norm": float(self.scores.columns[i, 0]), "inv_ps_norm": float(self.scores.columns[i, 1]),
                        "lm_norm": float(self.scores.columns[i, 2]), "g": float(self.scores.g[i]),
                        "chosen": i == self.chosen})
            rows.append(row)
        return rows


@dataclass(frozen=True)
class _Line2D:
    """A 2D stroke: line index, t, s0, s1 (with extensions already applied); core0, core1: the part
    of it over the patch's band (without the extensions)."""

    line: int
    t: float
    s0: float
    s1: float
    core0: float = -math.inf
    core1: float = math.inf
    speed_scale: float = 1.0


def tilted(stroke: Stroke, tilt_rad: float, standoff_mm: float) -> Stroke:
    """The stroke with its spray axis tilted by tilt_rad about the travel axis, aimed at the same surface
    points (the nozzle moves round them at the standoff)."""
    r = stroke.rotations
    c, s_ = math.cos(tilt_rad), math.sin(tilt_rad)
    z = c * r[:, :, 2] + s_ * r[:, :, 0]
    x = np.cross(r[:, :, 1], z)
    rot = np.stack([x, r[:, :, 1], z], axis=2)
    return replace(stroke, positions_mm=stroke.surface_mm - standoff_mm * z, rotations=rot)


def leaned(stroke: Stroke, angle_rad: float, azimuth_rad: float, standoff_mm: float) -> Stroke:
    """The stroke with its spray axis leaned by angle_rad toward the direction at azimuth_rad in the gun's
    x-y plane (0: the footprint's long axis x, as `tilted`; pi / 2: the travel y, as `pitched` the other
    way), aimed at the same surface points; the travel axis stays as near the old one as the lean allows."""
    r = stroke.rotations
    toward = math.cos(azimuth_rad) * r[:, :, 0] + math.sin(azimuth_rad) * r[:, :, 1]
    z = math.cos(angle_rad) * r[:, :, 2] + math.sin(angle_rad) * toward
    y = r[:, :, 1] - np.einsum("ij,ij->i", r[:, :, 1], z)[:, None] * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    rot = np.stack([np.cross(y, z), y, z], axis=2)
    return replace(stroke, positions_mm=stroke.surface_mm - standoff_mm * z, rotations=rot)


def pitched(stroke: Stroke, pitch_rad: float, standoff_mm: float) -> Stroke:
    """The stroke with its spray axis pitched by pitch_rad about the footprint's long axis (x: the spray
    leans along the travel direction y), aimed at the same surface points: lifts or lowers the nozzle and
    the gun behind it on a stroke along a wall (a leg's face near the robot's base or the floor)."""
    r = stroke.rotations
    c, s_ = math.cos(pitch_rad), math.sin(pitch_rad)
    z = c * r[:, :, 2] + s_ * r[:, :, 1]
    y = np.cross(z, r[:, :, 0])
    rot = np.stack([r[:, :, 0], y, z], axis=2)
    return replace(stroke, positions_mm=stroke.surface_mm - standoff_mm * z, rotations=rot)
