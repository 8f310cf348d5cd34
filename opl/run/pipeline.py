"""The whole OPL run: Scene -> Plan -> JointPath -> JointTrajectory -> ExecutionLog -> CoatingMap.

`run_scene` chains the stages (each timed, with a progress bar, and naming itself in its errors) and
returns a `RunResult` holding every stage's value; nothing is written here (see `opl.run.outputs`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from opl.coating.engine import simulate_coating
from opl.coating.film import CoatingMap, FilmFrames
from opl.coating.record import SprayRecord, coating_sum, record_cuts, split_record
from opl.errors import KinematicsError, TimingError
from opl.robot.model import PLANNED_CLEARANCE_MM, pose_matrix, robot_for
from opl.planning.assemble import Clearance, build_toolpath
from opl.planning.planner import Plan, plan
from opl.planning.patch_geometry import surface_tree
from opl.scene import Scene
from opl.run.stages import StageClock, stage
from opl.geometry.samples import SurfaceSamples, max_edge_for_gun, sample_surface
from opl.workers import Helper, Ref

#: Film snapshots kept for the recording's timeline (the film is also exact at the end).
FILM_FRAMES = 60
#: The helper's copy of the run's SurfaceSamples (`Helper.keep`), for calls to name by Ref(SAMPLES_KEY).
SAMPLES_KEY = "run.samples"
#: The first piece of the run's film (a CoatingMap with its snapshots), kept where it was coated.
FIRST_FILM_KEY = "run.first_film"

#: Collision checks every this many trajectory samples (250 Hz -> 50 checks per second).
COLLISION_STRIDE = 5


@dataclass(frozen=True)
class RunResult:
    """Every stage's value for one scene run, and the wall time per stage (clock). A replay (`replay`,
    `opl play`) executes a given program: it has no plan and no joint path (both None)."""

    scene: Scene
    part: object = field(repr=False)
    plan: Plan | None = field(repr=False)
    robot: object = field(repr=False)
    joint_path: object = field(repr=False)
    trajectory: object = field(repr=False)
    collisions: object = field(repr=False)
    execution: object = field(repr=False)
    samples: SurfaceSamples = field(repr=False)
    coating: CoatingMap = field(repr=False)
    film_frames: FilmFrames = field(repr=False)
    clock: StageClock = field(repr=False)
    placement: object = None  # opl.planning.placement.Placement where the part was placed "auto"

    @property
    def replayed(self) -> bool:
        """True for a replay: the program was given, not planned."""
        return self.plan is None


def time_cost_matrix(robot, plan_: Plan) -> np.ndarray:
    """(2n + 1)^2 node matrix of robot transition times (s): node 2i / 2i + 1 = start / end of the i-th
    planned raster, node 2n = the robot's home pose; C[a, b] = rest-to-rest move from leaving at a to
    entering at b (1000 s where a pose has no IK solution, so the order avoids it)."""
    from opl.robot.gun_off import transition_time_s

    poses = []
    for r in plan_.rasters:
        first, last = r.best.strokes[0], r.best.strokes[-1]
        poses += [pose_matrix(first.rotations[0], first.positions_mm[0]),
                  pose_matrix(last.rotations[-1], last.positions_mm[-1])]
    from opl.robot.kinematics import forward_kinematics

    poses.append(forward_kinematics(robot, robot.home_q_rad[None])[0])  # the program starts and ends at home
    n = len(poses)
    cost = np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            if a != b and not (a < n - 1 and b < n - 1 and a // 2 == b // 2):
                try:
                    cost[a, b] = transition_time_s(robot, poses[a], poses[b])
                except (KinematicsError, TimingError):
                    cost[a, b] = 1e3  # an unreachable end: let the order avoid it, IK reports it later
    return cost


def resequence_by_time(robot, plan_: Plan) -> Plan:
    """The plan with its patch order re-solved on robot transition times instead of distances."""
    from dataclasses import replace

    from opl.planning.sequencing import sequence_patches

    if len(plan_.rasters) < 2:
        return plan_
    cost = time_cost_matrix(robot, plan_)
    endpoints = np.stack([np.stack([r.best.start_mm, r.best.end_mm]) for r in plan_.rasters])
    p = plan_.scene.planning
    seq = sequence_patches(endpoints, method=p.sequencing, cost=cost, home=np.asarray(p.home_mm, float),
                           return_home=True, seed=p.seed)
    ids = np.array([r.patch.index for r in plan_.rasters])
    sequence = replace(seq, order=ids[seq.order])
    by_patch = {r.patch.index: r for r in plan_.rasters}
    meta = dict(plan_.toolpath.meta, sequence_cost=sequence.total_cost, sequence_cost_kind="time")
    clearance = Clearance(*surface_tree(plan_.part), p.approach_mm, p.min_nozzle_z_mm)
    toolpath = build_toolpath(by_patch, sequence, p.home_mm, p.approach_mm, meta, clearance)
    return replace(plan_, sequence=sequence, cost_kind="time", toolpath=toolpath)


#: The record is coated in two pieces cut at the gun-off sample nearest this share of the gun-on time,
#: whether or not a helper takes the first (so the film is the same either way). The first piece is the
#: larger: in `run_scene` the helper starts on it while the execution simulates the rest.
FIRST_PIECE_SHARE = 0.6
#: The same for `replay`, where the helper also imports the outputs' libraries before its piece (it has no
#: plan's end to do that in), so it takes the smaller piece.
REPLAY_FIRST_PIECE_SHARE = 0.4


@dataclass(frozen=True)
class Kept:
    """A value the helper keeps (`Helper.share_call`) and sends here only when asked (`result`): the
    helper's film piece with its 50 MB of snapshots, which only the recording (written there) needs."""

    helper: Helper = field(repr=False)
    ref: Ref

    def result(self):
        return self.helper.fetch(self.ref.key)


def _coat_piece(record: SprayRecord, gun, samples: SurfaceSamples, mesh, times: np.ndarray) -> CoatingMap:
    return simulate_coating(gun, samples, record, occluder_mesh=mesh, snapshot_times_s=times)


def _without_snapshots(coating: CoatingMap) -> CoatingMap:
    return replace(coating, snapshots=None)


def film_over_time(gun, samples: SurfaceSamples, record: SprayRecord, frames: int, progress, mesh,
                   helper: Helper | None = None, helper_samples=None, first=None,
                   first_share: float = FIRST_PIECE_SHARE) -> tuple[CoatingMap, FilmFrames]:
    """The final coating (without snapshots) and the cumulative film frames at `frames` + 1 evenly spaced
    times (from the record's start to its end). The record is coated in two pieces (`opl.coating.record.split_record`
    at first_share), the first by the helper where there is one, and summed. helper_samples: a Ref to
    the helper's copy of samples, if it has one; first: the first piece, where the helper coats it already
    (see `run_scene`): (its CoatingMap with snapshots, as a Task or `Kept`, a Task of it without)."""
    times = snapshot_times(record.times_s, frames)
    helper = Helper() if helper is None else helper
    pieces = split_record(record, shares=(first_share,))
    if len(pieces) == 1:
        coating = simulate_coating(gun, samples, record, occluder_mesh=mesh, snapshot_times_s=times, progress=progress)
        progress(1.0)
        return _without_snapshots(coating), FilmFrames(times, coating.thickness_mm, (coating.snapshots,))
    if first is None:
        there = samples if helper_samples is None else helper_samples
        whole = helper.submit(_coat_piece, pieces[0], gun, there, mesh, times)
        first = (whole, whole)
    last = pieces[1]
    share = float(last.gun_on_time_s / max(record.gun_on_time_s, 1e-12))
    second = simulate_coating(gun, samples, last, occluder_mesh=mesh, snapshot_times_s=times,
                              progress=lambda f: progress(f * share))
    coating = coating_sum([_without_snapshots(first[1].result()), _without_snapshots(second)])
    progress(1.0)
    return coating, FilmFrames(times, coating.thickness_mm, (first[0], second.snapshots))


def snapshot_times(times_s: np.ndarray, frames: int) -> np.ndarray:
    """`frames` + 1 evenly spaced times from the record's start to its end (s)."""
    return np.linspace(times_s[0], times_s[-1], frames + 1) if len(times_s) else np.zeros(1)


def run_scene(scene: Scene, *, show_progress: bool = True, film_frames: int = FILM_FRAMES,
              helper: Helper | None = None, on_stage=None) -> RunResult:
    """Plan, time, execute and coat the scene's part (module docstring). helper: an `opl.workers.Helper`
    that takes a share of the work on the second core (the result is the same with or without one).
    on_stage: called as on_stage("plan", Plan), on_stage("kinematics", JointPath), on_stage("trajectory",
    JointTrajectory) and on_stage("execution", ExecutionLog) as soon as each is ready (`opl.run.outputs.OutputFiles`
    starts writing outputs then)."""
    on_stage = (lambda name, value: None) if on_stage is None else on_stage
    helper = Helper() if helper is None else helper
    from opl.robot.collision import ArmClearance
    from opl.robot.joint_path import solve_toolpath
    from opl.robot.timing import time_joint_path

    clock = StageClock()
    robot = robot_for(scene)
    with stage("plan", clock, show_progress) as progress:
        if scene.planning.sequencing_cost == "time":  # order by distance first, then by robot time
            planned = resequence_by_time(robot, plan(scene.with_planning(sequencing_cost="distance"),
                                                                helper=helper))
        else:
            planned = plan(scene, helper=helper)
        progress(1.0)
    scene = replace(scene, part=planned.scene.part)  # placed, where its position was "auto"
    mesh = planned.part.mesh
    # the film's samples, while this process solves and times the robot's motion
    on_stage("plan", planned)
    helper.idle()
    samples_task = helper.keep(SAMPLES_KEY, sample_surface, mesh, max_edge_for_gun(scene.gun))
    with stage("kinematics", clock, show_progress) as progress:
        # strokes on branches where the arm keeps clear of itself and of the part, where one does
        with ArmClearance(robot, mesh, PLANNED_CLEARANCE_MM) as arm:
            joint_path = solve_toolpath(robot, planned.toolpath, self_clear=arm.clear)
        progress(1.0)
    on_stage("kinematics", joint_path)
    with stage("timing", clock, show_progress) as progress:
        trajectory = time_joint_path(robot, joint_path, part_mesh=mesh, margin_mm=PLANNED_CLEARANCE_MM,
                                     map=helper.map if helper.parallel else None, strokes_cleared=True)
        progress(1.0)
    on_stage("trajectory", trajectory)
    collisions, log, samples, coating, frames = _execute_and_coat(scene, robot, trajectory, mesh, samples_task,
                                                                  clock, show_progress, film_frames, helper, on_stage)
    clock.processes = 2 if helper.parallel else 1
    return RunResult(scene, planned.part, planned, robot, joint_path, trajectory, collisions, log, samples, coating,
                     frames, clock, planned.placement)


def _execute_and_coat(scene: Scene, robot, trajectory, mesh, samples_task, clock: StageClock, show_progress: bool,
                      film_frames: int, helper: Helper, on_stage, replaying: bool = False):
    """The stages from a timed trajectory on: the execution with the collision check beside it (the
    helper's, where there is one), then the film; the helper coats the first piece of the record as soon
    as the simulation has passed it. samples_task: the `Helper.keep` task of the film's samples
    (SAMPLES_KEY). Returns (collisions, log, samples, coating, film frames)."""
    from opl.robot.collision import check_collisions
    from opl.robot.execution import execute

    checked = helper.submit(check_collisions, robot, trajectory.time_s, trajectory.q, part_mesh=mesh,
                            stride=COLLISION_STRIDE)
    first_share = FIRST_PIECE_SHARE
    if replaying:  # the helper's imports for the outputs, after the check, before its piece of the film
        helper.idle()
        first_share = REPLAY_FIRST_PIECE_SHARE
    cut = (record_cuts(trajectory.time_s, trajectory.gun_on, (first_share,)) or [None])[0]
    first: list = []
    occluder = (np.asarray(mesh.vertices), np.asarray(mesh.faces))

    def coat_first(partial) -> None:  # kept where it is coated; this process fetches its film without snapshots
        ref = helper.share_call(FIRST_FILM_KEY, _coat_piece, SprayRecord.from_execution_log(partial), scene.gun,
                                Ref(SAMPLES_KEY), occluder, snapshot_times(trajectory.time_s, film_frames))
        first.append((Kept(helper, ref), helper.submit(_without_snapshots, ref)))

    with stage("execution", clock, show_progress) as progress:
        log = execute(robot, trajectory, part_mesh=mesh, checkpoint=None if cut is None else (cut, coat_first))
        progress(1.0)
    on_stage("execution", log)
    with stage("collision", clock, show_progress) as progress:  # here: the wait for the helper's check
        collisions = checked.result()
        progress(1.0)
    with stage("coating", clock, show_progress) as progress:
        samples = samples_task.result()
        record = SprayRecord.from_execution_log(log)
        coating, frames = film_over_time(scene.gun, samples, record, film_frames, progress, occluder, helper,
                                         helper_samples=Ref(SAMPLES_KEY), first=first[0] if first else None,
                                         first_share=first_share)
    return collisions, log, samples, coating, frames


def replay(scene: Scene, trajectory, robot, *, show_progress: bool = True, film_frames: int = FILM_FRAMES,
           helper: Helper | None = None, on_stage=None) -> RunResult:
    """Execute a given JointTrajectory (e.g. a user-edited CSV) on the scene's part and coat it. helper and
    on_stage as for `run_scene` (on_stage gets ("part", Part) and ("execution", ExecutionLog))."""
    from opl.geometry.part import load_part
    from opl.planning.placement import place_part

    on_stage = (lambda name, value: None) if on_stage is None else on_stage
    helper = Helper() if helper is None else helper
    clock = StageClock()
    with stage("part", clock, show_progress) as progress:
        scene, placement = place_part(scene, robot)  # the run's own placement, where it was "auto"
        part = load_part(scene)
        progress(1.0)
    on_stage("part", part)
    mesh = part.mesh
    samples_task = helper.keep(SAMPLES_KEY, sample_surface, mesh, max_edge_for_gun(scene.gun))
    collisions, log, samples, coating, frames = _execute_and_coat(scene, robot, trajectory, mesh, samples_task,
                                                                  clock, show_progress, film_frames, helper, on_stage,
                                                                  replaying=True)
    clock.processes = 2 if helper.parallel else 1
    return RunResult(scene, part, None, robot, None, trajectory, collisions, log, samples, coating, frames, clock,
                     placement)
