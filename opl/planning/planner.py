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
   edges (`edge_strokes`): at each sharp external edge between painted faces, opl.studies.edge_strokes'
   variable-tilt strokes, the adjacent patches' raster strokes cut out of its band (opl.planning.edges,
   `with_edge_strokes`); the speed fit below refits their speeds too, since the corner model's speeds
   assume two endless faces with an ideal raster beyond the band and no other patch's overspray;
6. reach (`reach_tilt`, where the scene names a robot): a stroke the robot's IK cannot reach is tilted
   about its travel axis until it can (opl.planning.reach: `robot_reach`, `ReachFix`);
7. speeds (`speed_fit`): the film every stroke lays at every painted face (3D deposition law, the part's
   self-occlusion) is linear in 1 / speed, so the speeds are fitted to put the largest area within
   target +- tolerance; strips, corner strokes and outermost lines first try tilts, and strokes that do
   more harm than good are dropped (opl.planning.speed_fit: `SpeedFit`). This is where overspray between
   patches, narrow strips and curvature are compensated;
8. sequence: patch order and direction over the chosen rasters' (start, end) nozzle points
   (opl.planning.sequencing), from the home point and back; cost = straight-line distance, or a cost injected by
   the caller (`transition_cost`: a callable cost(exit_point, entry_point) or a matrix as
   opl.planning.sequencing takes it, e.g. the robot's transition time);
9. tool path: approach from home, each patch's strokes (gun on) joined by turns (gun off), transitions
   between patches, retreat to home, gun-off moves kept clear of the part (opl.planning.assemble:
   `build_toolpath`, `Clearance`).

An `OplError` raised in a stage is re-raised with the stage named.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from opl.errors import ConfigError, OplError, PlanningError
from opl.geometry.part import Part, load_part
from opl.geometry.rays import first_hits
from opl.gun.spacing import SpacingResult, optimise_spacing
from opl.planning.assemble import Clearance, build_toolpath
from opl.planning.corners import with_corner_strokes
from opl.planning.edges import EdgePlan, with_edge_strokes
from opl.planning.patch_geometry import surface_tree
from opl.planning.placement import Placement, check_clear_at_home, place_part
from opl.planning.raster import plan_patch
from opl.planning.reach import ReachFix, reachable_rasters, robot_reach
from opl.planning.segmentation import Patch, PatchCountChoice, SegmentationParams, choose_patch_count, segment
from opl.planning.sequencing import Sequence, sequence_patches
from opl.planning.speed_fit import SpeedFit, fit_stroke_speeds
from opl.planning.strokes import Candidate, PatchRaster, RasterOptions
from opl.robot.model import robot_for
from opl.scene import Scene
from opl.toolpath import ToolPath
from opl.workers import Helper


@dataclass(frozen=True)
class Plan:
    """Everything the planner decided, with the figures behind each decision.

    patches: the segmentation; patch_count: the "auto" enumeration (None when K was fixed); labels:
    (n_faces,) patch index per part face (-1: not painted); spacing; rasters: one per planned patch (in
    patch order), with every candidate and its scores; sequence: the patch order and directions
    (opl.planning.sequencing.Sequence, its order in patch indices); cost_kind: what the sequence's costs
    are ("distance", "injected" or "time"); toolpath; timings_s: wall time per stage; skipped: (patch
    index, reason) of patches no raster could spray; edges: the `EdgePlan` of each sharp edge sprayed with
    edge strokes.
    """

    scene: Scene
    part: Part = field(repr=False)
    patches: tuple[Patch, ...]
    patch_count: PatchCountChoice | None
    labels: np.ndarray = field(repr=False)
    spacing: SpacingResult
    rasters: tuple[PatchRaster, ...] = field(repr=False)
    sequence: Sequence
    cost_kind: str
    toolpath: ToolPath = field(repr=False)
    timings_s: dict
    skipped: tuple[tuple[int, str], ...] = ()
    speed_fit: SpeedFit | None = None
    reach_fixes: tuple = ()
    edges: tuple = ()
    placement: Placement | None = None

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
                             "pitch_deg": None if f.pitch_rad is None else math.degrees(f.pitch_rad),
                             "lean_deg": None if f.lean_rad is None else math.degrees(f.lean_rad[0]),
                             "lean_azimuth_deg": None if f.lean_rad is None else math.degrees(f.lean_rad[1]),
                             "dropped": f.dropped, "reason": f.reason}
                            for f in self.reach_fixes],
            "sequence": {
                "order": self.sequence.order.tolist(),
                "reversed": self.sequence.reversed.tolist(),
                "total_cost": self.sequence.total_cost,
                "method": self.sequence.method,
                "cost": self.cost_kind,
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


def _sequence(endpoints: np.ndarray, scene: Scene, cost) -> Sequence:
    """The patch order over the rasters' end points (order: indices into endpoints), from home and back."""
    p = scene.planning
    if p.sequencing_cost == "time" and cost is None:
        raise ConfigError(
            f"{scene.source}: [planning] sequencing_cost = \"time\" needs the robot's transition-time model, "
            f"passed to plan(..., transition_cost=...); use \"distance\" to plan without it"
        )
    home = np.asarray(p.home_mm, dtype=float)
    if len(endpoints) == 1:
        fwd = np.linalg.norm(endpoints[0, 0] - home) + np.linalg.norm(endpoints[0, 1] - home)
        return Sequence(order=np.array([0]), reversed=np.array([False]),
                        total_cost=float(fwd) if cost is None else float("nan"), transition_costs=(),
                        method=p.sequencing)
    return sequence_patches(endpoints, method=p.sequencing, cost=cost, home=home, return_home=True, seed=p.seed)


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


def _out_of_reach(patch: int | None, fixes) -> str:
    """Why the reach stage left a patch (or, with None, every patch) without strokes."""
    why = {f.reason for f in fixes if f.dropped and (patch is None or f.patch == patch)}
    if why == {"contact"}:
        return "every stroke would bring the arm into the part"
    if why == {"unreachable"}:
        return "no stroke can be reached by the robot (outside its joint limits, or only with the arm in itself)"
    return "every stroke is out of the robot's reach or would bring the arm into the part"


def plan(scene: Scene, part: Part | None = None, *, transition_cost=None, helper: Helper | None = None) -> Plan:
    """Plan the scene's spray tool path (module docstring). part: a Part already built for the scene
    (default: read the scene's mesh). transition_cost: injected patch-to-patch cost for the sequencing
    (a callable cost(exit_point, entry_point) or a node matrix); required when sequencing_cost = "time".
    helper: an `opl.workers.Helper` that takes a share of the patches and strokes (the plan is the same
    with or without one)."""
    timings: dict[str, float] = {}
    helper = Helper() if helper is None else helper
    p = scene.planning
    placement = None
    with _stage("part", timings):
        if part is None:
            robot = robot_for(scene)
            scene, placement = place_part(scene, robot)
            part = load_part(scene)
            if placement is None:
                check_clear_at_home(scene, robot, part.mesh)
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
            rasters = with_corner_strokes(rasters, part, tree, scene, spacing.v_mm_s)
    edge_plans: tuple[EdgePlan, ...] = ()
    if p.edge_strokes:
        with _stage("edges", timings):
            rasters, edge_plans = with_edge_strokes(rasters, part, labels, tree, scene, spacing,
                                                    helper.map if helper.parallel else None)
            if not rasters:
                raise PlanningError(f"{scene.source}: no strokes left after the edge strokes")
    reach_fixes: tuple[ReachFix, ...] = ()
    reach = robot_reach(scene, part) if p.reach_tilt else None
    # the helper builds its own robot for the reach tests (a PyBullet client does not pickle)
    shared_reach = None if reach is None else helper.share_call("plan.reach", robot_reach, scene, shared_part,
                                                                here=reach)
    if reach is not None:
        with _stage("reach", timings):
            kept, reach_fixes = reachable_rasters(rasters, reach, part, tree, scene, helper, shared_reach,
                                                  (shared_part, shared_tree))
            gone = {r.patch.index for r in rasters} - {r.patch.index for r in kept}
            skipped += [(i, _out_of_reach(i, reach_fixes)) for i in sorted(gone)]
            rasters = kept
            if not rasters:
                raise PlanningError(f"{scene.source}: " + _out_of_reach(None, reach_fixes) +
                                    ("; the part is out of reach" if all(f.reason == "unreachable"
                                                                       for f in reach_fixes) else ""))
    speed_fit = None
    if p.speed_fit:
        with _stage("speeds", timings):
            rasters, speed_fit = fit_stroke_speeds(part, rasters, scene, tree, reach, helper,
                                                   (shared_part, shared_tree, shared_reach))
    with _stage("sequence", timings):
        endpoints = np.stack([np.stack([r.best.start_mm, r.best.end_mm]) for r in rasters])
        local = _sequence(endpoints, scene, transition_cost)
        ids = np.array([r.patch.index for r in rasters])
        sequence = replace(local, order=ids[local.order])
        cost_kind = "distance" if transition_cost is None else "injected"
    with _stage("toolpath", timings):
        meta = {
            "scene": scene.name,
            "spacing": spacing.as_dict(),
            "patches": len(patches),
            "sequence_cost": sequence.total_cost,
            "sequence_cost_kind": cost_kind,
            "standoff_mm": scene.standoff_mm,
            "target_mm": scene.coating.target_mm,
        }
        by_patch = {r.patch.index: r for r in rasters}
        clearance = Clearance(tree, tree_pts, tree_normals, p.approach_mm, p.min_nozzle_z_mm)
        toolpath = build_toolpath(by_patch, sequence, p.home_mm, p.approach_mm, meta, clearance)
    return Plan(scene, part, patches, count, labels, spacing, rasters, sequence, cost_kind, toolpath, timings,
                tuple(skipped), speed_fit, reach_fixes, edge_plans, placement)
