"""From a scene to an ordered spray tool path: Scene -> Part -> patches -> rasters -> sequence -> ToolPath.

`plan(scene)` runs the stages in order:

1. part: the mesh in world mm with its paint mask (opl.geometry.part; read from disk unless a Part is passed in);
2. segmentation: patches (opl.planning.segmentation; K fixed or "auto");
3. spacing: stroke spacing w and speed v of the periodic raster, for the film target with a ripple of
   `Scene.spacing_tolerance` (by default half the coating tolerance; opl.gun.spacing): the other half is
   left to what the periodic raster does not see (edges, curvature, borders, the robot);
4. rasters: per patch, every candidate raster scored and the best one chosen (opl.planning.raster; with the
   speed fit on, candidates that tie on coverage and time are ranked by their predicted film);
5. corners (`corner_strokes`): a stroke along each concave corner, on its bisector (opl.planning.corners);
   edges (`edge_strokes`): at each sharp external edge between painted faces, opl.studies.corner3d's
   variable-tilt strokes, the adjacent patches' raster strokes cut out of its band (opl.planning.edges,
   `_with_edge_strokes`); the speed fit below refits their speeds too, since the corner model's speeds
   assume two endless faces with an ideal raster beyond the band and no other patch's overspray;
6. reach (`reach_tilt`, where the scene names a robot): a stroke the robot's IK cannot reach is tilted
   about its travel axis until it can (`robot_reach`, `ReachFix`);
7. speeds (`speed_fit`): the film every stroke lays at every painted face (3D deposition law, the part's
   self-occlusion) is linear in 1 / speed, so the speeds are fitted to put the largest area within
   target +- tolerance; strips, corner strokes and outermost lines first try tilts, and strokes that do
   more harm than good are dropped (`SpeedFit`). This is where overspray between patches, narrow strips
   and curvature are compensated;
8. sequence: patch order and direction over the chosen rasters' (start, end) nozzle points
   (opl.planning.sequencing), from the home point and back; cost = straight-line distance, or a cost injected by
   the caller (`transition_cost`: a callable cost(exit_point, entry_point) or a matrix as
   opl.planning.sequencing takes it, e.g. the robot's transition time);
9. tool path: approach from home, each patch's strokes (gun on) joined by turns (gun off), transitions
   between patches, retreat to home (opl.toolpath).

Turn, transition, approach and retreat segments are a few waypoints only (start, lifted points, end);
the robot's timing fills them in. A transition lifts the gun back along its spray axis by approach_mm at
both ends; where the straight legs between those lifted points (and home) come closer to the part than
approach_mm, or below `min_nozzle_z_mm`, detour waypoints take them round it (`Clearance`). An
`OplError` raised in a stage is re-raised with the stage named.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp


from opl.planning.edges import (MIN_FACE_SPACINGS, ON_SURFACE_SPACINGS, SharpEdge, edge_stroke_set, face_extent_mm,
                    keep_out, on_surface, parallel_line_mm, sharp_edges, zigzag)
from opl.errors import ConfigError, OplError, PlanningError
from opl.geometry.part import Part, load_part
from opl.planning.corners import corner_stroke
from opl.planning.film_model import film_figures, fit_speeds, stroke_influence
from opl.planning.patch_geometry import surface_tree
from opl.planning.patterns import connections
from opl.planning.raster import plan_patch
from opl.planning.strokes import Candidate, PatchRaster, RasterOptions, Stroke, pitched, tilted
from opl.planning.surface_map import TILTS_RAD, stroke_clear
from opl.geometry.rays import first_hits
from opl.scene import Scene
from opl.planning.segmentation import Patch, PatchCountChoice, SegmentationParams, choose_patch_count, segment
from opl.gun.spacing import SpacingResult, optimise_spacing
from opl.toolpath import Segment, ToolPath
from opl.workers import Helper


#: A corner stroke whose aim points lie (median) within this of another's is the same corner.
CORNER_DUPLICATE_MM = 40.0
#: The speed fit predicts the film at up to FIT_MAX_FACES painted faces, strokes sampled every FIT_STEP_MM.
FIT_MAX_FACES = 3000
FIT_STEP_MM = 6.0
#: A tilt of a strip's stroke is kept when the predicted film gains more than this area fraction.
TILT_GAIN = 0.002
#: Gun-off moves: legs are checked every DETOUR_SAMPLE_MM, with up to DETOUR_DEPTH levels of detours.
DETOUR_SAMPLE_MM = 20.0
DETOUR_DEPTH = 4
DETOUR_REACH_MM = 2000.0  # the farthest a detour point moves from the leg


@dataclass(frozen=True)
class PatchOrder:
    """The patch sequence used: order (n,) patch indices; reversed (n,) bool (patch entered at its end);
    total_cost and transition_costs (home -> first, between patches, last -> home) in the cost's units;
    method; cost_kind ("distance" or "injected")."""

    order: np.ndarray
    reversed: np.ndarray
    total_cost: float
    transition_costs: tuple[float, ...]
    method: str
    cost_kind: str


@dataclass(frozen=True)
class Plan:
    """Everything the planner decided, with the figures behind each decision.

    patches: the segmentation; patch_count: the "auto" enumeration (None when K was fixed); labels:
    (n_faces,) patch index per part face (-1: not painted); spacing; rasters: one per planned patch (in
    patch order), with every candidate and its scores; order: patch indices in spray order; toolpath;
    timings_s: wall time per stage; skipped: (patch index, reason) of patches no raster could spray;
    edges: the `EdgePlan` of each sharp edge sprayed with edge strokes.
    """

    scene: Scene
    part: Part = field(repr=False)
    patches: tuple[Patch, ...]
    patch_count: PatchCountChoice | None
    labels: np.ndarray = field(repr=False)
    spacing: SpacingResult
    rasters: tuple[PatchRaster, ...] = field(repr=False)
    order: PatchOrder
    toolpath: ToolPath = field(repr=False)
    timings_s: dict
    skipped: tuple[tuple[int, str], ...] = ()
    speed_fit: "SpeedFit | None" = None
    reach_fixes: tuple = ()
    edges: tuple = ()

    @property
    def chosen(self) -> tuple[Candidate, ...]:
        return tuple(r.best for r in self.rasters)

    @property
    def n_strokes(self) -> int:
        return len(self.toolpath.strokes)

    def lengths_mm(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for s in self.toolpath.segments:
            out[s.kind] = out.get(s.kind, 0.0) + s.length_mm
        return out

    def summary(self) -> dict:
        """Plain figures for reports (JSON-ready)."""
        lengths = self.lengths_mm()
        return {
            "scene": self.scene.name,
            "gun": getattr(self.scene.gun, "name", "custom"),
            "standoff_mm": self.scene.standoff_mm,
            "target_mm": self.scene.coating.target_mm,
            "tolerance": self.scene.coating.tolerance,
            "spacing_tolerance": self.scene.spacing_tolerance,
            "painted_faces": int(self.part.paint_mask.sum()),
            "painted_area_mm2": self.part.painted_area_mm2,
            "segmentation": self.scene.planning.segmentation,
            "patch_count": None if self.patch_count is None else self.patch_count.as_dict(),
            "patches": [
                {
                    "index": p.index,
                    "faces": len(p.faces),
                    "area_mm2": p.area_mm2,
                    "normal": p.normal.tolist(),
                    "normal_deviation_deg": math.degrees(p.normal_deviation_rad),
                    "chosen": r.best.summary() | {"g": float(r.scores.g[r.chosen])},
                    "candidates": r.table(),
                }
                for p, r in ((r.patch, r) for r in self.rasters)
            ],
            "skipped": [{"patch": i, "reason": why} for i, why in self.skipped],
            "spacing": self.spacing.as_dict(),
            "speed_fit": None if self.speed_fit is None else self.speed_fit.as_dict(),
            "edges": [e.as_dict() for e in self.edges],
            "reach_tilts": [{"patch": f.patch, "stroke": f.stroke,
                             "tilt_deg": None if f.tilt_rad is None else math.degrees(f.tilt_rad),
                             "pitch_deg": None if f.pitch_rad is None else math.degrees(f.pitch_rad)}
                            for f in self.reach_fixes],
            "sequence": {
                "order": self.order.order.tolist(),
                "reversed": self.order.reversed.tolist(),
                "total_cost": self.order.total_cost,
                "method": self.order.method,
                "cost": self.order.cost_kind,
            },
            "strokes": self.n_strokes,
            "length_mm": lengths,
            "spray_length_mm": lengths.get("stroke", 0.0),
            "estimated_spray_time_s": sum(r.best.time_s for r in self.rasters),
            "timings_s": dict(self.timings_s),
        }


# ------------------------------------------------------------------------------------------ helpers


@contextmanager
def _stage(name: str, timings: dict):
    start = time.perf_counter()
    try:
        yield
    except OplError as exc:
        raise type(exc)(f"{name}: {exc}") from exc
    finally:
        timings[name] = time.perf_counter() - start


def segmentation_params(scene: Scene) -> SegmentationParams:
    p = scene.planning
    return SegmentationParams(curvature_weight_mm=p.curvature_weight_mm, normal_weight=p.normal_weight,
                              max_patches=p.max_patches, patch_cost_rad=p.patch_cost_rad,
                              sharp_edge_rad=p.sharp_edge_rad)


def _sequence(endpoints: np.ndarray, scene: Scene, cost) -> PatchOrder:
    p = scene.planning
    kind = "distance" if cost is None else "injected"
    if p.sequencing_cost == "time" and cost is None:
        raise ConfigError(
            f"{scene.source}: [planning] sequencing_cost = \"time\" needs the robot's transition-time model, "
            f"passed to plan(..., transition_cost=...); use \"distance\" to plan without it"
        )
    home = np.asarray(p.home_mm, dtype=float)
    if len(endpoints) == 1:
        fwd = np.linalg.norm(endpoints[0, 0] - home) + np.linalg.norm(endpoints[0, 1] - home)
        return PatchOrder(np.array([0]), np.array([False]), float(fwd) if cost is None else float("nan"),
                          (), p.sequencing, kind)
    try:
        from opl.planning.sequencing import sequence_patches
    except ImportError:  # pragma: no cover - opl.planning.sequencing ships with the package
        return _greedy_order(endpoints, home, p.sequencing, kind)
    seq = sequence_patches(endpoints, method=p.sequencing, cost=cost, home=home, return_home=True, seed=p.seed)
    return PatchOrder(np.asarray(seq.order, dtype=int), np.asarray(seq.reversed, dtype=bool),
                      float(seq.total_cost), tuple(seq.transition_costs), seq.method, kind)


def _greedy_order(endpoints: np.ndarray, home: np.ndarray, method: str, kind: str) -> PatchOrder:
    """Nearest-neighbour fallback (distance only)."""
    left = list(range(len(endpoints)))
    cur, order, rev, legs = home, [], [], []
    while left:
        d = [(np.linalg.norm(endpoints[i, e] - cur), i, e) for i in left for e in (0, 1)]
        dist, i, e = min(d)
        order.append(i)
        rev.append(bool(e))
        legs.append(float(dist))
        cur = endpoints[i, 1 - e]
        left.remove(i)
    legs.append(float(np.linalg.norm(home - cur)))
    return PatchOrder(np.array(order), np.array(rev), float(sum(legs)), tuple(legs), "greedy", kind)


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


def build_toolpath(rasters: dict[int, PatchRaster], order: PatchOrder, home_mm, approach_mm: float,
                   meta: dict | None = None, clearance: Clearance | None = None) -> ToolPath:
    """Approach, strokes, turns, transitions and retreat in the given patch order (module docstring).
    rasters: by patch index. clearance: where given, gun-off moves between the lifted points get
    detour waypoints that keep them clear of the part (`Clearance.path`)."""
    home = np.asarray(home_mm, dtype=float)
    route = (lambda pts: pts) if clearance is None else clearance.path  # noqa: E731
    segs: list[Segment] = []
    prev: Stroke | None = None
    for pid, rev in zip(order.order, order.reversed):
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
            segs.append(Segment("stroke", s.positions_mm, s.rotations, s.speed_mm_s, True, int(pid), i))
            if i < len(conns):
                segs.append(_move("turn", list(conns[i]), s.rotations[-1], strokes[i + 1].rotations[0], int(pid)))
        prev = strokes[-1]
    r1 = prev.rotations[-1]
    lift = prev.end_mm - approach_mm * r1[:, 2]
    segs.append(_move("retreat", route([prev.end_mm, lift, home]), r1, r1))
    return ToolPath(tuple(segs), dict(meta or {}))


# ------------------------------------------------------------------------------------ stroke speeds


@dataclass(frozen=True)
class SpeedFit:
    """Per-stroke speeds fitted to the film target over the painted faces (module docstring).

    speeds_mm_s: {(patch, stroke index in the chosen candidate, after drops): speed}; before / after:
    the predicted film's figures over the painted faces (`film_figures`), with the raster speed and with
    the fitted speeds; predicted_mm: (m,) film at the faces `fit_faces(part)` with the fitted speeds; dropped: (patch, stroke index before drops) of the strokes left out."""

    speeds_mm_s: dict
    before: dict
    after: dict
    predicted_mm: np.ndarray = field(repr=False)
    dropped: tuple[tuple[int, int], ...] = ()

    def as_dict(self) -> dict:
        v = np.array(list(self.speeds_mm_s.values()), dtype=float)
        return {"strokes": int(len(v)), "min_mm_s": float(v.min()) if len(v) else None,
                "max_mm_s": float(v.max()) if len(v) else None, "before": self.before, "after": self.after,
                "dropped": [{"patch": p, "stroke": i} for p, i in self.dropped]}


# -------------------------------------------------------------------------------------------- plan


def robot_reach(scene: Scene):
    """A reach test for strokes from the scene's robot: a callable(stroke) -> bool, true when the
    robot's IK (opl.robot.joint_path.solve_toolpath) reaches the whole stroke on one branch within the
    joint limits with the arm clear of itself (opl.robot.collision.SelfClearance); None when the scene
    names no robot."""
    if scene.robot.urdf is None:
        return None
    from opl.errors import KinematicsError
    from opl.robot.collision import shared_self_clearance
    from opl.robot.joint_path import solve_toolpath
    from opl.robot.model import robot_for

    robot = robot_for(scene)
    arm = shared_self_clearance(robot)

    def reach(stroke: Stroke) -> bool:
        seg = Segment("stroke", stroke.positions_mm, stroke.rotations, stroke.speed_mm_s, True, stroke.patch, 0)
        try:
            return not solve_toolpath(robot, ToolPath((seg,)), self_clear=arm.clear,
                                      require_self_clear=True).unreachable
        except KinematicsError:
            return False

    return reach


@dataclass(frozen=True)
class ReachFix:
    """A stroke the robot could not reach along the surface normal: patch, stroke index (in the chosen
    candidate), the tilt used (rad, about the travel axis; None: none worked, the stroke is kept as it
    was), and the pitch (rad, about the footprint's long axis) where a pitch was needed instead."""

    patch: int
    stroke: int
    tilt_rad: float | None
    pitch_rad: float | None = None


def _reaches(stroke: Stroke, reach) -> bool:
    return bool(reach(stroke))


def _reachable_rasters(rasters: tuple[PatchRaster, ...], reach, part: Part, tree, scene: Scene,
                       helper: Helper | None = None, shared_reach=None
                       ) -> tuple[tuple[PatchRaster, ...], tuple[ReachFix, ...]]:
    """The chosen rasters with every stroke the robot cannot reach tilted about its travel axis (least
    tilt first, TILTS_RAD) until it is reachable and still clear of the part; the connections between
    strokes follow. A stroke no tilt makes reachable is kept (the robot stages report it). The strokes
    as planned are tested first, shared with the helper (shared_reach: its `reach`)."""
    p = scene.planning
    if helper is None or shared_reach is None:
        helper, shared_reach = Helper(), reach
    flat = [s for r in rasters for s in r.best.strokes]
    reached = iter(helper.map(_reaches, flat, shared_reach))
    out, fixes = [], []
    for r in rasters:
        best = r.best
        strokes = list(best.strokes)
        changed = False
        for i, s in enumerate(strokes):
            if next(reached):
                continue
            fix = pitch = None
            for tilt in TILTS_RAD[1:]:
                cand = tilted(s, tilt, scene.standoff_mm)
                if stroke_clear(part, tree, cand, scene.standoff_mm, p.min_nozzle_z_mm) and reach(cand):
                    strokes[i], fix, changed = cand, tilt, True
                    break
            if fix is None:  # then lean the spray along the travel (the wrist and gun move along the stroke)
                for angle in TILTS_RAD[1:]:
                    cand = pitched(s, angle, scene.standoff_mm)
                    if stroke_clear(part, tree, cand, scene.standoff_mm, p.min_nozzle_z_mm) and reach(cand):
                        strokes[i], fix, pitch, changed = cand, 0.0, angle, True
                        break
            fixes.append(ReachFix(r.patch.index, i, fix, pitch))
        if changed:
            conns = connections(strokes, best.pattern, best.plane.normal, p.approach_mm)
            cands = list(r.candidates)
            cands[r.chosen] = replace(best, strokes=tuple(strokes), connections=tuple(conns))
            r = replace(r, candidates=tuple(cands))
        out.append(r)
    return tuple(out), tuple(fixes)


def _with_corner_strokes(rasters: tuple[PatchRaster, ...], part: Part, tree, scene: Scene, v_mm_s: float
                         ) -> tuple[PatchRaster, ...]:
    """The chosen rasters with a stroke along each concave corner (opl.planning.corners.corner_stroke) added
    to the patch it bounds, at the start or the end of its strokes (whichever is nearer), flown toward the
    neighbouring stroke's end. A corner two patches share gets one stroke (the larger patch's)."""
    p = scene.planning
    by_area = sorted(range(len(rasters)), key=lambda i: -rasters[i].patch.area_mm2)
    out = list(rasters)
    taken: list[np.ndarray] = []
    for i in by_area:
        r = rasters[i]
        best = r.best
        line = max(s.line for s in best.strokes) + 1
        c = corner_stroke(part, r.patch, scene.gun, v_mm_s, p.step_mm, line, tree, p.min_nozzle_z_mm)
        if c is None:
            continue
        if any(np.median(cKDTree(t).query(c.surface_mm)[0]) < CORNER_DUPLICATE_MM for t in taken):
            continue
        taken.append(c.surface_mm)
        strokes = list(best.strokes)
        first, last = strokes[0].start_mm, strokes[-1].end_mm
        d_first = min(np.linalg.norm(c.start_mm - first), np.linalg.norm(c.end_mm - first))
        d_last = min(np.linalg.norm(c.start_mm - last), np.linalg.norm(c.end_mm - last))
        if d_last <= d_first:
            c = c if np.linalg.norm(c.start_mm - last) <= np.linalg.norm(c.end_mm - last) else c.reversed()
            strokes.append(c)
        else:
            c = c if np.linalg.norm(c.end_mm - first) <= np.linalg.norm(c.start_mm - first) else c.reversed()
            strokes.insert(0, c)
        conns = connections(strokes, best.pattern, best.plane.normal, p.approach_mm)
        cands = list(r.candidates)
        cands[r.chosen] = replace(best, strokes=tuple(strokes), connections=tuple(conns))
        out[i] = replace(r, candidates=tuple(cands))
    return tuple(out)


@dataclass(frozen=True)
class EdgePlan:
    """The edge strokes laid at one sharp edge (opl.planning.edges): the edge, the set's raster_start_mm, the patch
    the strokes were added to (-1: none), how many of the set's strokes were kept (aimed at the painted
    surface and clear of the part) of how many, and why none were laid ("" when some were)."""

    edge: SharpEdge
    raster_start_mm: float
    patch: int
    strokes: int
    of: int
    skipped: str = ""

    def as_dict(self) -> dict:
        start = None if math.isnan(self.raster_start_mm) else self.raster_start_mm
        return self.edge.as_dict() | {"raster_start_mm": start, "patch": self.patch,
                                      "strokes": self.strokes, "of": self.of, "skipped": self.skipped}


def _with_edge_strokes(rasters: tuple[PatchRaster, ...], part: Part, labels: np.ndarray, tree, scene: Scene,
                       spacing: SpacingResult, helper: Helper | None = None) -> tuple[tuple[PatchRaster, ...], tuple[EdgePlan, ...]]:
    """The chosen rasters with the variable-tilt strokes of every sharp external edge (opl.planning.edges): the
    two adjacent patches' raster strokes cut out of the edge's band, each face's edge strokes spread to
    meet a raster line parallel to the edge just past it, the strokes aimed at the painted surface and
    clear of the part kept, zigzagged across the edge and added to the larger adjacent patch that still
    has strokes, at the start or the end of its strokes (whichever is nearer). A patch left with no
    stroke is dropped (the edge strokes paint it). An edge beside a patch that reaches under
    MIN_FACE_SPACINGS spacings from it is left to the rasters (opl.planning.edges)."""
    p = scene.planning
    edges = sharp_edges(part, labels, p.edge_dihedral_max_rad, p.edge_min_length_mm)
    if not edges:
        return rasters, ()
    w, v = spacing.w_mm, spacing.v_mm_s
    index = {r.patch.index: i for i, r in enumerate(rasters)}
    sets, report = [], []
    for e in edges:
        reach = [face_extent_mm(part, rasters[index[q]].patch.faces, e, f) if q in index else 0.0
                 for f, q in zip((1, 2), e.patches)]
        if min(reach) < MIN_FACE_SPACINGS * w:
            report.append(EdgePlan(e, math.nan, -1, 0, 0,
                                   f"a side reaches {min(reach):.0f} mm from the edge, under {MIN_FACE_SPACINGS:g} "
                                   f"spacing ({w:.0f} mm): left to the rasters"))
            continue
        sets.append(edge_stroke_set(e, scene.gun, scene.standoff_mm, scene.coating.target_mm, w, v,
                                    p.edge_overspray_along_mm, p.seed, helper))
    painted = cKDTree(part.face_centers_mm[part.paint_mask])
    near = ON_SURFACE_SPACINGS * w
    strokes = {r.patch.index: list(r.best.strokes) for r in rasters}
    for pid in strokes:
        mine = [es for es in sets if pid in es.edge.patches]
        strokes[pid] = keep_out(strokes[pid], mine, 2.0 * scene.gun.half_length_mm, painted, near)
    extra: dict[int, list[Stroke]] = {}
    for es in sets:
        for face, pid in zip((1, 2), es.edge.patches):
            es = es.meeting(face, parallel_line_mm(es, face, strokes.get(pid, [])))
        owners = [q for q in es.edge.patches if q in strokes]
        if not owners:
            continue
        owner = max(owners, key=lambda q: (len(strokes[q]) > 0, rasters[index[q]].patch.area_mm2, -q))
        line = max([s.line for s in strokes[owner]] + [s.line for s in extra.get(owner, [])] + [-1]) + 1
        world = es.world_strokes(p.step_mm, owner, line)
        keep = [i for i, s in enumerate(world) if on_surface(s, painted, near, es.edge)
                and stroke_clear(part, tree, s, es.strokes[i].standoff_mm, p.min_nozzle_z_mm)]
        if not keep:
            report.append(EdgePlan(es.edge, es.raster_start_mm, owner, 0, len(world)))
            continue
        across = [float((world[i].surface_mm[0] - es.edge.start_mm) @ es.frame[:, 0]) for i in keep]
        extra.setdefault(owner, []).extend(zigzag([world[i] for i in keep], across))
        report.append(EdgePlan(es.edge, es.raster_start_mm, owner, len(keep), len(world)))
    out = []
    for r in rasters:
        pid = r.patch.index
        own, add = strokes[pid], extra.get(pid, [])
        if add and own:
            first, last = own[0].start_mm, own[-1].end_mm
            options = [(np.linalg.norm(seq[0].start_mm - last), "end", seq) for seq in (add, _flipped(add))]
            options += [(np.linalg.norm(seq[-1].end_mm - first), "start", seq) for seq in (add, _flipped(add))]
            _, where, seq = min(options, key=lambda o: o[0])
            own = own + seq if where == "end" else seq + own
        elif add:
            own = add
        if not own:
            continue
        best = r.best
        conns = connections(own, best.pattern, best.plane.normal, p.approach_mm)
        cands = list(r.candidates)
        cands[r.chosen] = replace(best, strokes=tuple(own), connections=tuple(conns))
        out.append(replace(r, candidates=tuple(cands)))
    return tuple(out), tuple(report)


def _flipped(strokes: list[Stroke]) -> list[Stroke]:
    """The same strokes flown in the opposite order and direction."""
    return [s.reversed() for s in strokes[::-1]]


def fit_faces(part: Part) -> np.ndarray:
    """The painted faces the speed fit predicts the film at: all of them, or every k-th of more than
    FIT_MAX_FACES (the film is smooth over the footprint's scale, tens of faces across)."""
    faces = part.painted_faces
    return faces[:: max(1, int(math.ceil(len(faces) / FIT_MAX_FACES)))]


def _tilt_options(stroke: Stroke, part: Part, tree, reach, scene: Scene, pts: np.ndarray, nrm: np.ndarray
                  ) -> list[tuple[Stroke, np.ndarray]]:
    """The tilted variants of a stroke (TILTS_RAD, least tilt first) that stay clear of the part and that
    the robot reaches (where `reach` is given), each with its influence column on the fit faces."""
    out = []
    for tilt in TILTS_RAD[1:]:
        cand = tilted(stroke, tilt, scene.standoff_mm)
        if not stroke_clear(part, tree, cand, scene.standoff_mm, scene.planning.min_nozzle_z_mm):
            continue
        if reach is not None and not reach(cand):
            continue
        out.append((cand, stroke_influence(scene.gun, [cand], pts, nrm, part.mesh, step_mm=FIT_STEP_MM)[:, 0]))
    return out


def _influence_column(stroke: Stroke, gun, pts: np.ndarray, nrm: np.ndarray, part: Part) -> np.ndarray:
    """`stroke_influence` of one stroke (its column of the speed fit's matrix)."""
    return stroke_influence(gun, [stroke], pts, nrm, part.mesh, step_mm=FIT_STEP_MM)[:, 0]


def tilt_search_strokes(strokes: list[Stroke], rasters, lines_per_side: int) -> list[int]:
    """Indices of the strokes the tilt search tries: corner and edge strokes, the one stroke of a patch,
    and the `lines_per_side` raster lines on each side of every patch (the planning's tilt_search_lines)."""
    single = {r.patch.index for r in rasters if len(r.best.strokes) == 1}
    outer = set()
    for r in rasters:
        lines = sorted({s.line for s in r.best.strokes if s.kind == "raster"})
        k = min(lines_per_side, (len(lines) + 1) // 2)
        outer |= {(r.patch.index, line) for line in lines[:k] + lines[len(lines) - k:]}
    return [j for j, s in enumerate(strokes)
            if s.kind in ("corner", "edge") or s.patch in single or (s.patch, s.line) in outer]


def _refine_tilts(strokes: list[Stroke], infl: np.ndarray, rasters, part: Part, tree, reach, scene: Scene,
                  area: np.ndarray, helper: Helper | None = None, refs: tuple = ()) -> tuple[list[Stroke], np.ndarray]:
    """`_fit_stroke_speeds`' tilt search: the strokes and their influence columns after it. The tilted
    variants do not depend on one another, so they are built first (shared with the helper: refs are its
    (part, tree, reach)); the choice among them goes stroke after stroke."""
    p = scene.planning
    target, tol = scene.coating.target_mm, scene.coating.tolerance
    faces = fit_faces(part)
    pts, nrm = part.face_centers_mm[faces], part.face_normals[faces]
    v0 = np.array([s.speed_mm_s for s in strokes])
    strokes, infl = list(strokes), infl.copy()
    tried = tilt_search_strokes(strokes, rasters, p.tilt_search_lines)
    if helper is None or not refs:
        helper, refs = Helper(), (part, tree, reach)
    if refs[2] is None:
        refs = (*refs[:2], reach)
    options = dict(zip(tried, helper.map(_tilt_options, [strokes[j] for j in tried], *refs, scene, pts, nrm)))

    fit = (area, target, v0, tol, p.v_max_mm_s)
    current = _tilt_score(None, infl, 0, *fit)
    for j in tried:
        best = None
        scores = helper.map(_tilt_score, [col for _, col in options[j]], infl, j, *fit)
        for (cand, col), got in zip(options[j], scores):
            if got > current + TILT_GAIN and (best is None or got > best[0]):
                best = (got, cand, col)
        if best is not None:
            current, strokes[j], infl[:, j] = best[0], best[1], best[2]
    return strokes, infl


def _tilt_score(col: np.ndarray | None, infl: np.ndarray, j: int, area: np.ndarray, target: float, v0: np.ndarray,
                tol: float, v_max_mm_s: float) -> float:
    """The tilt search's figure: the predicted area fraction within tolerance after a quick speed fit, with
    column j of the influence matrix replaced by col (None: as it is)."""
    if col is not None:
        infl = infl.copy()
        infl[:, j] = col
    v = fit_speeds(infl, area, target, v0, tol, v_max_mm_s=v_max_mm_s, thorough=False)
    return film_figures(infl @ (1.0 / v), area, target, tol)["within_tolerance_area_fraction"]


def _fit_stroke_speeds(part: Part, rasters: tuple[PatchRaster, ...], scene: Scene, tree=None, reach=None,
                       helper: Helper | None = None, refs: tuple = ()) -> tuple[tuple[PatchRaster, ...], SpeedFit]:
    """The chosen rasters with each stroke's speed fitted to the film target over every painted face
    (opl.planning.film_model.fit_speeds, strokes that do more harm than good dropped). Before that, the strokes
    that paint a strip on their own (the one stroke of a patch, corner strokes) and each raster's outermost
    lines (the planning's tilt_search_lines on each side) try the tilts of TILTS_RAD about their travel
    axis, one stroke after the other, each keeping the tilt (clear of the part,
    reachable where `reach` is given) with the best predicted film after a quick speed fit (gain over
    TILT_GAIN): where to aim a narrow strip's overspray is a film question, not a geometric one."""
    p = scene.planning
    strokes = [s for r in rasters for s in r.best.strokes]
    faces = fit_faces(part)
    pts, nrm, area = part.face_centers_mm[faces], part.face_normals[faces], part.face_areas_mm2[faces]
    if helper is None or not refs:
        helper, refs = Helper(), (part, tree, reach)
    columns = helper.map(_influence_column, strokes, scene.gun, pts, nrm, refs[0])  # one per stroke
    infl = np.column_stack(columns) if columns else np.zeros((len(pts), 0))
    v0 = np.array([s.speed_mm_s for s in strokes])
    target, tol = scene.coating.target_mm, scene.coating.tolerance
    if tree is not None:
        strokes, infl = _refine_tilts(strokes, infl, rasters, part, tree, reach, scene, area, helper, refs)
    helper.idle()  # the final fit and the sequencing are this process's alone
    v = fit_speeds(infl, area, target, v0, tol, v_max_mm_s=p.v_max_mm_s, drop=True)
    before = film_figures(infl @ (1.0 / v0), area, target, tol)
    film = infl @ np.where(np.isfinite(v), 1.0 / v, 0.0)
    after = film_figures(film, area, target, tol)
    out, speeds, dropped, k = [], {}, [], 0
    for r in rasters:
        best = r.best
        new = []
        for i in range(len(best.strokes)):
            s = strokes[k]
            if np.isfinite(v[k]):
                new.append(replace(s, speed_mm_s=float(v[k])))
                speeds[(r.patch.index, len(new) - 1)] = float(v[k])
            else:
                dropped.append((r.patch.index, i))
            k += 1
        if not new:  # every stroke of the patch dropped: its neighbours' overspray paints it
            continue
        conns = connections(new, best.pattern, best.plane.normal, p.approach_mm)
        cands = list(r.candidates)
        cands[r.chosen] = replace(best, strokes=tuple(new), connections=tuple(conns))
        out.append(replace(r, candidates=tuple(cands)))
    return tuple(out), SpeedFit(speeds, before, after, film, tuple(dropped))


def _ready_tree(part: Part) -> cKDTree:
    """`surface_tree(part)[0]`, with the part's ray scene built too (one cast), ready for the rasters."""
    first_hits(part.mesh, part.face_centers_mm[:1] + part.face_normals[:1], -part.face_normals[:1])
    return surface_tree(part)[0]


def _patch_raster(patch: Patch, part: Part, labels: np.ndarray, tree, gun, spacing: SpacingResult,
                  options: RasterOptions) -> PatchRaster | PlanningError:
    """One patch's `plan_patch`, or the PlanningError that says why it cannot be sprayed (a value, so
    that the other patches go on, in whichever process runs it)."""
    try:
        return plan_patch(part, patch, labels, gun, spacing, options, tree)
    except PlanningError as exc:
        return exc


def plan(scene: Scene, part: Part | None = None, *, transition_cost=None, helper: Helper | None = None) -> Plan:
    """Plan the scene's spray tool path (module docstring). part: a Part already built for the scene
    (default: read the scene's mesh). transition_cost: injected patch-to-patch cost for the sequencing
    (a callable cost(exit_point, entry_point) or a node matrix); required when sequencing_cost = "time".
    helper: an `opl.workers.Helper` that takes a share of the patches and strokes (the plan is the same
    with or without one)."""
    timings: dict[str, float] = {}
    helper = Helper() if helper is None else helper
    p = scene.planning
    with _stage("part", timings):
        part = load_part(scene) if part is None else part
    # the helper optimises the spacing, then builds its own tree and ray scene of the part, while this
    # process segments the part and builds its tree
    spacing_task = helper.submit(optimise_spacing, scene.gun, scene.coating.target_mm, p.spacing_method,
                                 scene.spacing_tolerance, p.v_max_mm_s)
    shared_part = helper.share("plan.part", part)
    shared_tree = helper.share_call("plan.tree", _ready_tree, shared_part)
    with _stage("segmentation", timings):
        params = segmentation_params(scene)
        count = None
        if p.patches == "auto":
            count = choose_patch_count(part, p.segmentation, p.seed, params)
            patches = tuple(count.patches)
        else:
            patches = tuple(segment(part, p.segmentation, p.patches, p.seed, params))
        labels = np.full(part.n_faces, -1, dtype=np.int64)
        for q in patches:
            labels[q.faces] = q.index
    with _stage("surface", timings):
        tree, tree_pts, tree_normals = surface_tree(part)
        helper.set_local("plan.tree", tree)
    with _stage("spacing", timings):
        spacing = spacing_task.result()
    with _stage("rasters", timings):
        options = replace(RasterOptions.from_planning(p), film_tolerance=scene.coating.tolerance)
        rasters, skipped = [], []
        shared = (shared_part, helper.share("plan.labels", labels), shared_tree)
        by_cost = sorted(patches, key=lambda q: -len(q.faces))  # the costly patches first, for the helper
        planned = dict(zip((q.index for q in by_cost),
                           helper.map(_patch_raster, by_cost, *shared, scene.gun, spacing, options)))
        for q in patches:
            if isinstance(planned[q.index], PlanningError):
                skipped.append((q.index, str(planned[q.index])))
            else:
                rasters.append(planned[q.index])
        if not rasters:
            raise PlanningError(f"{scene.source}: no patch can be sprayed: {skipped[0][1]}")
        rasters = tuple(rasters)
    if p.corner_strokes:
        with _stage("corners", timings):
            rasters = _with_corner_strokes(rasters, part, tree, scene, spacing.v_mm_s)
    edge_plans: tuple[EdgePlan, ...] = ()
    if p.edge_strokes:
        with _stage("edges", timings):
            rasters, edge_plans = _with_edge_strokes(rasters, part, labels, tree, scene, spacing, helper)
            if not rasters:
                raise PlanningError(f"{scene.source}: no strokes left after the edge strokes")
    reach_fixes: tuple[ReachFix, ...] = ()
    reach = robot_reach(scene) if p.reach_tilt else None
    # the helper builds its own robot for the reach tests (a PyBullet client does not pickle)
    shared_reach = None if reach is None else helper.share_call("plan.reach", robot_reach, scene, here=reach)
    if reach is not None:
        with _stage("reach", timings):
            rasters, reach_fixes = _reachable_rasters(rasters, reach, part, tree, scene, helper, shared_reach)
    speed_fit = None
    if p.speed_fit:
        with _stage("speeds", timings):
            rasters, speed_fit = _fit_stroke_speeds(part, rasters, scene, tree, reach, helper,
                                                    (shared_part, shared_tree, shared_reach))
    with _stage("sequence", timings):
        endpoints = np.stack([np.stack([r.best.start_mm, r.best.end_mm]) for r in rasters])
        local = _sequence(endpoints, scene, transition_cost)
        ids = np.array([r.patch.index for r in rasters])
        order = PatchOrder(ids[local.order], local.reversed, local.total_cost, local.transition_costs,
                           local.method, local.cost_kind)
    with _stage("toolpath", timings):
        meta = {
            "scene": scene.name,
            "spacing": spacing.as_dict(),
            "patches": len(patches),
            "sequence_cost": order.total_cost,
            "sequence_cost_kind": order.cost_kind,
            "standoff_mm": scene.standoff_mm,
            "target_mm": scene.coating.target_mm,
        }
        by_patch = {r.patch.index: r for r in rasters}
        clearance = Clearance(tree, tree_pts, tree_normals, p.approach_mm, p.min_nozzle_z_mm)
        toolpath = build_toolpath(by_patch, order, p.home_mm, p.approach_mm, meta, clearance)
    return Plan(scene, part, patches, count, labels, spacing, rasters, order, toolpath, timings, tuple(skipped),
                speed_fit, reach_fixes, edge_plans)
