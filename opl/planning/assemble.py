"""The tool path from the planned rasters in patch order (`build_toolpath`): approach from home, each
patch's strokes (gun on) joined by turns (gun off), transitions between patches, retreat to home
(opl.toolpath).

Turn, transition, approach and retreat segments are a few waypoints only (start, lifted points, end);
the robot's timing fills them in. A transition lifts the gun back along its spray axis by approach_mm at
both ends; where the straight legs between those lifted points (and home) come closer to the part than
approach_mm, or below `min_nozzle_z_mm`, detour waypoints take them round it (`Clearance`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp

from opl.planning.sequencing import Sequence
from opl.planning.strokes import Candidate, PatchRaster, Stroke
from opl.toolpath import Segment, ToolPath

#: Gun-off moves: legs are checked every DETOUR_SAMPLE_MM, with up to DETOUR_DEPTH levels of detours.
DETOUR_SAMPLE_MM = 20.0
DETOUR_DEPTH = 4
DETOUR_REACH_MM = 2000.0  # the farthest a detour point moves from the leg


def _slerp(ra: np.ndarray, rb: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    key = Rotation.from_matrix(np.stack([ra, rb]))
    return Slerp([0.0, 1.0], key)(np.asarray(fractions, dtype=float)).as_matrix()


def _move(kind: str, points: list[np.ndarray], ra: np.ndarray, rb: np.ndarray, patch: int = -1) -> Segment:
    pts = np.vstack(points)
    seg_len = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    frac = seg_len / seg_len[-1] if seg_len[-1] > 0 else np.linspace(0.0, 1.0, len(pts))
    return Segment(kind, pts, _slerp(ra, rb, frac), float("nan"), False, patch, -1)


def _oriented(c: Candidate, reverse: bool) -> tuple[list[Stroke], list[np.ndarray]]:
    if not reverse:
        return list(c.strokes), list(c.connections)
    return [s.reversed() for s in c.strokes[::-1]], [w[::-1].copy() for w in c.connections[::-1]]


@dataclass(frozen=True)
class Clearance:
    """Where gun-off moves may go: at least `distance_mm` from the part's surface (points in `tree`, a
    cKDTree of (m, 3) mm points sampled on it, with their outward unit normals) and not below `min_z_mm`
    (`opl.planning.patch_geometry.surface_tree` gives the three)."""

    tree: cKDTree
    points_mm: np.ndarray
    normals: np.ndarray
    distance_mm: float
    min_z_mm: float = -math.inf

    def path(self, points: list[np.ndarray], depth: int = DETOUR_DEPTH) -> list[np.ndarray]:
        """The polyline through `points` with detour waypoints inserted where a leg comes closer to the
        part than distance_mm (or below min_z_mm): the worst sample of the leg is moved across the leg
        until it is 1.2 x distance_mm clear (`_push`; and raised to min_z_mm), then both halves are checked
        again, up to `depth` times. End points are kept as given (they sit at the stroke's standoff)."""
        out = [np.asarray(points[0], dtype=float)]
        for a, b in zip(points[:-1], points[1:]):
            out += self._leg(np.asarray(a, dtype=float), np.asarray(b, dtype=float), depth)[1:]
        return out

    def _push(self, q: np.ndarray, along: np.ndarray, d: float, nearest: int) -> np.ndarray:
        """q moved across the leg (direction `along`) until it is 1.2 x distance_mm clear of the part:
        along the nearest surface point's normal without its component along the leg (else up), out of
        the part first where q is inside it (behind that point's face)."""
        if d >= self.distance_mm:
            return q.copy()
        n = self.normals[nearest]
        side = n - np.dot(n, along) * along
        if np.linalg.norm(side) < 0.3:
            up = np.array([0.0, 0.0, 1.0])
            side = up - np.dot(up, along) * along
            if np.linalg.norm(side) < 0.3:
                side = np.array([1.0, 0.0, 0.0]) - along[0] * along
        side /= np.linalg.norm(side)
        inside = float(np.dot(q - self.points_mm[nearest], n)) < 0.0
        crossed = not inside
        for k in range(1, int(DETOUR_REACH_MM / DETOUR_SAMPLE_MM) + 1):
            p = q + k * DETOUR_SAMPLE_MM * side
            dist, j = self.tree.query(p)
            if not crossed and np.dot(p - self.points_mm[j], self.normals[j]) > 0.0:
                crossed = True
            if crossed and dist >= 1.2 * self.distance_mm:
                return p
        return q + DETOUR_REACH_MM * side

    def _leg(self, a: np.ndarray, b: np.ndarray, depth: int) -> list[np.ndarray]:
        length = float(np.linalg.norm(b - a))
        k = max(2, int(math.ceil(length / DETOUR_SAMPLE_MM)) + 1)
        t = np.linspace(0.0, 1.0, k)[1:-1]
        if depth <= 0 or len(t) == 0:
            return [a, b]
        q = a[None] + t[:, None] * (b - a)[None]
        d, idx = self.tree.query(q)
        short = np.maximum(self.distance_mm - d, 0.0) / self.distance_mm
        low = np.maximum(self.min_z_mm - q[:, 2], 0.0) / self.distance_mm
        bad = short + low
        if bad.max() <= 1e-9:
            return [a, b]
        i = int(np.argmax(bad))
        p = self._push(q[i], (b - a) / max(length, 1e-9), d[i], idx[i])
        p[2] = max(p[2], self.min_z_mm)
        return self._leg(a, p, depth - 1) + self._leg(p, b, depth - 1)[1:]


def build_toolpath(rasters: dict[int, PatchRaster], sequence: Sequence, home_mm, approach_mm: float,
                   meta: dict | None = None, clearance: Clearance | None = None) -> ToolPath:
    """Approach, strokes, turns, transitions and retreat in the given patch order (module docstring).
    rasters: by patch index; sequence: their order and directions (order holds patch indices). clearance: where given, gun-off moves between the lifted points get
    detour waypoints that keep them clear of the part (`Clearance.path`)."""
    home = np.asarray(home_mm, dtype=float)
    route = (lambda pts: pts) if clearance is None else clearance.path  # noqa: E731
    segs: list[Segment] = []
    prev: Stroke | None = None
    for pid, rev in zip(sequence.order, sequence.reversed):
        strokes, conns = _oriented(rasters[int(pid)].best, bool(rev))
        first = strokes[0]
        r0 = first.rotations[0]
        lift0 = first.start_mm - approach_mm * r0[:, 2]
        if prev is None:
            segs.append(_move("approach", route([home, lift0, first.start_mm]), r0, r0))
        else:
            r1 = prev.rotations[-1]
            lift1 = prev.end_mm - approach_mm * r1[:, 2]
            segs.append(_move("transition", route([prev.end_mm, lift1, lift0, first.start_mm]), r1, r0))
        for i, s in enumerate(strokes):
            segs.append(Segment("stroke", s.positions_mm, s.rotations, s.speed_mm_s, True, int(pid), i,
                                s.profile_mm_s))
            if i < len(conns):
                segs.append(_move("turn", list(conns[i]), s.rotations[-1], strokes[i + 1].rotations[0], int(pid)))
        prev = strokes[-1]
    r1 = prev.rotations[-1]
    lift = prev.end_mm - approach_mm * r1[:, 2]
    segs.append(_move("retreat", route([prev.end_mm, lift, home]), r1, r1))
    return ToolPath(tuple(segs), dict(meta or {}))
