"""Writing a run's outputs (the I/O edge of `opl run` and `opl play`): CSVs, report.json, the rerun
recording, plots.

Each file is written to a hidden temporary file beside its target and all are renamed into place together
at the end (`OutputFiles`), so a failed or interrupted run never leaves a truncated or new file, and an
earlier run's files stay until replaced. With a helper process, the files a run can start early
(trajectory.csv, executed.csv, the recording's motion) are written while the run goes on.
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from opl.io.atomic import atomic_open
from opl.review.report import build_report
from opl.workers import Helper, Ref

if TYPE_CHECKING:
    from opl.coating.film import FilmFrames

#: What `opl.review.plots` imports when it draws: the helper imports it ahead of the plots (`OutputFiles`).
PLOT_IMPORTS = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.cm", "matplotlib.colors")

#: Name start of an output's temporary file in the output folder, followed by the run's process id.
TMP_PREFIX = ".opl-"

_LOG_KEY = "run.execution"  # the helper's copy of the ExecutionLog
_RECORDING_KEY = "run.recording"  # the helper's RecordingWriter

#: Motion samples per second kept in the recording (the simulation runs at 250 Hz).
RECORDING_RATE_HZ = 25.0
COATING_COLUMNS = ("x_mm", "y_mm", "z_mm", "nx", "ny", "nz", "area_mm2", "thickness_mm")


def write_coating_csv(path: Path, coating) -> Path:
    """coating.csv: one row per surface sample, every value as Python's shortest round-trip repr."""
    s = coating.samples
    data = np.column_stack([s.points_mm, s.normals, s.areas_mm2, coating.thickness_mm])
    with atomic_open(path, "w", newline="") as fh:
        fh.write(",".join(COATING_COLUMNS) + "\n")
        fh.writelines(",".join(map(repr, row)) + "\n" for row in data.tolist())
    return Path(path)


def write_json(path: Path, data: dict) -> Path:
    with atomic_open(path, "w") as fh:
        json.dump(data, fh, indent=2, sort_keys=False, allow_nan=False)
        fh.write("\n")
    return Path(path)


def vertex_film(samples, face_film: np.ndarray) -> np.ndarray:
    """Per-vertex film (..., n_vertices) of the sample mesh: area-weighted mean of the faces around it."""
    from scipy.sparse import csr_matrix

    faces = samples.faces
    n = len(samples.vertices_mm)
    film = np.atleast_2d(face_film)
    weights = np.repeat(samples.areas_mm2, 3)
    # (vertices x faces) incidence weighted by face area, rows normalised; one sparse product per frame
    # (on all frames at once, the transposed copies cost more than the products)
    m = csr_matrix((weights, (faces.ravel(), np.repeat(np.arange(len(faces)), 3))), shape=(n, len(faces)))
    total = np.asarray(m.sum(axis=1)).ravel()
    m = csr_matrix(m.multiply((1.0 / np.where(total > 0, total, 1.0))[:, None]))
    out = np.empty((len(film), n))
    for i, frame in enumerate(film):
        out[i] = m @ frame
    return out


def run_recording_data(result):
    """The `RecordingData` of an `opl run` (planned strokes by patch, unreachable strokes in red) or of an
    `opl play` (a replayed RunResult: no patches, no planned strokes)."""
    return _run_recording(result.scene, result.robot, result.execution, result.samples, result.film_frames,
                          _recording_lines(result))


def _recording_lines(result) -> dict:
    return replay_lines(result.part) if result.replayed else plan_lines(result.plan, result.joint_path)


def replay_lines(part) -> dict:
    """`plan_lines` of a replayed program: no patch labels (-1), no planned or unreachable strokes."""
    return dict(labels=np.full(len(part.mesh.faces), -1), paint_mask=np.asarray(part.paint_mask),
                planned_paths=(), planned_path_patch=(), unreachable_paths=())


def plan_lines(plan, joint_path) -> dict:
    """What a run's recording takes from its plan (small, to send to the helper): the patch label per
    part face, the faces to paint, the planned strokes with their patch ids, the unreachable strokes."""
    segs = plan.toolpath.segments
    unreachable = sorted({u.segment_index for u in joint_path.unreachable_strokes})
    return dict(labels=np.asarray(plan.labels), paint_mask=np.asarray(plan.part.paint_mask),
                planned_paths=tuple(s.positions_mm for s in plan.toolpath.strokes),
                planned_path_patch=tuple(int(s.patch) for s in plan.toolpath.strokes),
                unreachable_paths=tuple(segs[i].positions_mm for i in unreachable))


def _run_recording(scene, robot, log, samples, film_frames, lines: dict):
    return recording_data(
        scene, robot, log, samples, film_frames,
        face_patch=lines["labels"][samples.source_face],
        paint_faces=samples.mask_from_source_faces(lines["paint_mask"]),
        planned_paths=lines["planned_paths"], planned_path_patch=lines["planned_path_patch"],
        unreachable_paths=lines["unreachable_paths"],
    )


def recording_data(scene, robot, log, samples, film_frames, *, face_patch, planned_paths=(), planned_path_patch=(),
                   unreachable_paths=(), paint_faces=None):
    """`RecordingData` for an executed program: the sample mesh with film frames (film_frames None: no
    film yet, see `RecordingData.with_film`), the gun, the robot's links (at RECORDING_RATE_HZ), the paths
    and the time series; paint_faces (samples,) bool: the faces the film statistics are taken over (those
    to paint; None: all)."""
    from opl.review.recording_data import BoxShape, CylinderShape, LinkTrack, RecordingData
    from opl.robot.visuals import link_poses, link_visuals

    t = log.time_s
    step = max(1, int(round((len(t) / max(t[-1] - t[0], 1e-9)) / RECORDING_RATE_HZ)))
    idx = np.arange(0, len(t), step)
    if idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    pos = log.tcp_position_mm
    speed = np.zeros(len(t))
    speed[1:] = np.linalg.norm(np.diff(pos, axis=0), axis=1) / np.maximum(np.diff(t), 1e-12)
    visuals = link_visuals(robot.urdf_path)
    poses = link_poses(robot, log.q[idx], sorted({v.link for v in visuals}))
    links = []
    counts: dict[str, int] = {}
    for v in visuals:
        k = counts[v.link] = counts.get(v.link, -1) + 1
        shape = (BoxShape(np.asarray(v.size_mm) / 2, np.asarray(v.origin_mm), np.asarray(v.quat_xyzw), v.rgba)
                 if v.kind == "box" else
                 CylinderShape(v.radius_mm, v.length_mm, np.asarray(v.origin_mm), np.asarray(v.quat_xyzw), v.rgba))
        p, q = poses[v.link]
        links.append(LinkTrack(f"{v.link}-{k}", shape, p, q))
    return RecordingData(
        vertices_mm=samples.vertices_mm,
        faces=samples.faces,
        face_patch=np.asarray(face_patch, dtype=np.int64),
        film_times_s=None if film_frames is None else film_frames.times_s,
        film_thickness_mm=None if film_frames is None else vertex_film(samples, film_frames.thickness_mm),
        face_film_mm=None if film_frames is None else film_frames.thickness_mm,
        target_mm=scene.coating.target_mm,
        tolerance=scene.coating.tolerance,
        times_s=t[idx],
        gun_positions_mm=pos[idx],
        gun_quaternions_xyzw=log.tcp_quaternion_xyzw[idx],
        gun_on=log.gun_on[idx],
        tool_speed_mm_s=speed[idx],
        joint_positions_rad=log.q[idx],
        links=tuple(links),
        planned_paths=tuple(planned_paths),
        planned_path_patch=tuple(planned_path_patch),
        executed_path_mm=pos[idx],
        unreachable_paths=tuple(unreachable_paths),
        joint_names=tuple(f"q{j + 1}" for j in range(6)),
        gun_standoff_mm=scene.standoff_mm,
        gun_half_angle_rad=float(np.arctan(scene.gun.cone_tan)),
        name=f"opl {scene.name}",
        paint_faces=None if paint_faces is None else np.asarray(paint_faces, dtype=bool),
    )


#: The film picture's viewpoints: this far up (deg), and turned this far round from the robot (deg).
PICTURE_ELEVATION_DEG = 30.0
PICTURE_TURN_DEG = 30.0


def film_view_points(scene, samples) -> tuple:
    """The film picture's two panels: the part seen from the robot's side (PICTURE_ELEVATION_DEG up,
    PICTURE_TURN_DEG round, where the faces it paints are) and from behind; the fixed "iso" pair where the
    robot stands right above or below the part's centre."""
    v = samples.vertices_mm
    d = np.asarray(scene.robot.base_position_mm, dtype=float) - 0.5 * (v.min(axis=0) + v.max(axis=0))
    if math.hypot(d[0], d[1]) < 1e-6:
        return ("iso", "iso_back")
    azim = math.degrees(math.atan2(d[1], d[0])) - PICTURE_TURN_DEG
    return (("seen from the robot", PICTURE_ELEVATION_DEG, azim),
            ("from behind", PICTURE_ELEVATION_DEG, azim + 180.0))


def film_picture(coating, scene):
    """The film picture's rendered panels (`opl.review.plots.film_views`): numpy only, for `write_film_plots`."""
    from opl.review.plots import film_views

    s = coating.samples
    return film_views(s.vertices_mm, s.faces, coating.thickness_mm, scene.coating.target_mm, scene.coating.tolerance,
                      view=film_view_points(scene, s))


#: The plots of a run, in out_dir.
PLOT_FILES = ("thickness_histogram.png", "film.png")


def write_film_plots(scene, part, coating, out_dir: Path, views=None, paths: dict | None = None) -> dict[str, Path]:
    """The film-thickness histogram (faces to be painted) and a picture of the part coloured by film
    (views: its panels from `film_picture`, if rendered already); paths: {name: path} to write them to
    instead of out_dir/name (PLOT_FILES). Returns {name: path written}."""
    from opl.review.plots import plot_part_film, plot_thickness_histogram

    paths = {name: Path(out_dir) / name for name in PLOT_FILES} | dict(paths or {})
    samples = coating.samples
    mask = samples.mask_from_source_faces(part.paint_mask)
    target, tol = scene.coating.target_mm, scene.coating.tolerance
    return {
        "thickness_histogram.png": plot_thickness_histogram(
            coating.thickness_mm[mask], samples.areas_mm2[mask], target, tol, paths["thickness_histogram.png"]),
        "film.png": plot_part_film(samples.vertices_mm, samples.faces, coating.thickness_mm, target, tol,
                                   paths["film.png"], view=film_view_points(scene, samples),
                                   title=f"{scene.name}: film thickness", views=views),
    }


class _ForkedWriters:
    """Writers run in a forked child process while the parent writes the rest (on two cores, half the
    output time): `writers` is a list of callables, each writing its files and returning {name: path}.
    Where fork is not available, or the child fails, they run here instead on join (so an error surfaces
    as usual). Each writer writes atomically, so a failed child leaves no partial file."""

    def __init__(self, writers, fork: bool = True):
        import multiprocessing as mp

        self.writers = list(writers)
        self.process = None
        self.queue = None
        if fork and self.writers and "fork" in mp.get_all_start_methods() and (os.cpu_count() or 1) > 1:
            ctx = mp.get_context("fork")
            sys.stdout.flush()  # else the child would print the parent's buffered text again
            sys.stderr.flush()
            self.queue = ctx.SimpleQueue()
            self.process = ctx.Process(target=_run_writers, args=(self.writers, self.queue), daemon=True)
            self.process.start()

    def join(self) -> dict[str, Path]:
        if self.process is not None:
            self.process.join()
            if self.process.exitcode == 0 and not self.queue.empty():
                return {name: Path(path) for name, path in self.queue.get().items()}
        written: dict[str, Path] = {}
        for writer in self.writers:
            written.update(writer())
        return written


def _run_writers(writers, queue) -> None:
    try:
        written: dict[str, str] = {}
        for writer in writers:
            written.update({name: str(path) for name, path in writer().items()})
        queue.put(written)
    except BaseException:  # the parent runs them again and reports the error
        os._exit(1)


def _write_early(writer, tmp: Path, *args) -> Path:  # a CSV, in the helper, while the run goes on
    return writer(tmp, *args)


def _start_recording(tmp: Path, scene, robot, log, samples, lines: dict):
    """In the helper: a `RecordingWriter` at tmp with everything of the run's recording but the film."""
    from opl.review.recording import RecordingWriter

    return RecordingWriter(tmp, _run_recording(scene, robot, log, samples, None, lines))


def _finish_recording(writer, samples, times_s: np.ndarray, final_mm: np.ndarray, *pieces) -> Path:
    """In the helper: add the film (`opl.coating.film.FilmFrames`; pieces: (F, n) snapshot arrays or CoatingMaps
    with snapshots, the helper's own first piece) and close the file."""
    from opl.coating.film import sum_snapshots

    arrays = [p if isinstance(p, np.ndarray) else p.snapshots for p in pieces]
    sent = [i for i, p in enumerate(pieces) if isinstance(p, np.ndarray)]  # unpacked for this call: ours
    film = sum_snapshots(final_mm, arrays, into=sent[0] if sent else None)  # not into the kept piece
    path = writer.finish(times_s, vertex_film(samples, film), film)
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())
    return path


def _discard_recording(writer) -> None:
    writer.discard()


class OutputFiles:
    """A run's outputs, each written to a hidden temporary file beside its target and renamed onto it by
    `commit` once every one is written, so a run that fails leaves no new file (`discard`) and the earlier
    run's files stay. Call it as run_scene's on_stage: the helper then writes what a run can write before it
    ends, in its idle stretches: trajectory.csv once the motion is timed, executed.csv once it is executed,
    and, with `recording`, recording.rrd's motion part once executed (its film is added by
    `finish_recording`). The recording is started early only where a helper process runs (else
    `write_outputs` writes it whole)."""

    def __init__(self, out_dir: Path, helper: Helper, robot, scene=None, recording: bool = False) -> None:
        self.out_dir, self.helper, self.robot, self.scene = Path(out_dir), helper, robot, scene
        self.recording = recording and scene is not None and helper.parallel
        self._seen: dict[str, object] = {}
        self._pending: dict[str, tuple] = {}  # name: (Task writing it or None, temporary path)
        self._recording_tmp: Path | None = None
        if self.out_dir.is_dir():
            self.remove_stale(self.out_dir)
        # the outputs' libraries, imported by the helper at the end of the plan (`Helper.idle`), where this
        # process fits the speeds and sequences the patches on its own
        helper.warm(("rerun",) * self.recording + PLOT_IMPORTS)

    @staticmethod
    def remove_stale(out_dir: Path) -> None:
        """Remove the temporary files that runs killed outright (no clean-up) left in out_dir."""
        from opl.workers import alive

        for path in Path(out_dir).glob(f"{TMP_PREFIX}*-*"):
            pid = path.name[len(TMP_PREFIX):].split("-", 1)[0]
            if pid.isdigit() and int(pid) != os.getpid() and not alive(int(pid)):
                path.unlink(missing_ok=True)

    def tmp(self, name: str) -> Path:
        """The temporary path that output `name` is written to (hidden, with the name's suffix)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        return self.out_dir / f"{TMP_PREFIX}{os.getpid()}-{name}"

    def add(self, name: str, tmp: Path, task=None) -> None:
        """Output `name` is (or, when `task` has run, will be) at tmp."""
        self._pending[name] = (task, Path(tmp))

    def __call__(self, stage: str, value) -> None:
        from opl.io.trajectory_csv import write_execution_csv, write_trajectory_csv

        self._seen[stage] = value
        if stage == "trajectory":
            tmp = self.tmp("trajectory.csv")
            self.add("trajectory.csv", tmp, self.helper.submit(_write_early, write_trajectory_csv, tmp, self.robot,
                                                               value))
        elif stage == "execution":
            log = self.helper.share(_LOG_KEY, value)  # sent once, for the CSV and the recording
            tmp = self.tmp("executed.csv")
            self.add("executed.csv", tmp, self.helper.submit(_write_early, write_execution_csv, tmp, self.robot, log))
            if "plan" in self._seen and "kinematics" in self._seen:  # opl run
                lines = plan_lines(self._seen["plan"], self._seen["kinematics"])
            elif "part" in self._seen:  # opl play
                lines = replay_lines(self._seen["part"])
            else:
                lines = None
            if self.recording and lines is not None:
                from opl.run.pipeline import SAMPLES_KEY

                self._recording_tmp = self.tmp("recording.rrd")
                self.helper.share_call(_RECORDING_KEY, _start_recording, self._recording_tmp, self.scene,
                                       self.robot, log, Ref(SAMPLES_KEY), lines)

    @property
    def names(self) -> list[str]:
        """The outputs written or being written, by name."""
        return list(self._pending)

    @property
    def recording_started(self) -> bool:
        return self._recording_tmp is not None

    def finish_recording(self, film_frames: FilmFrames) -> None:
        """Have the helper add the film to the recording started at the execution (`commit` waits)."""
        from opl.run.pipeline import SAMPLES_KEY

        pieces = [p.ref if getattr(p, "ref", None) is not None else p for p in film_frames.pieces]
        if any(not isinstance(p, (np.ndarray, Ref)) for p in pieces):
            pieces = [film_frames.thickness_mm]  # a piece only this process has: summed here
        task = self.helper.submit(_finish_recording, Ref(_RECORDING_KEY), Ref(SAMPLES_KEY), film_frames.times_s,
                                  film_frames.final_mm, *pieces)
        self.add("recording.rrd", self._recording_tmp, task)

    def commit(self) -> dict[str, Path]:
        """Wait for the files and move them into place; returns {name: path}."""
        for task, _tmp in self._pending.values():
            if task is not None:
                task.result()
        done = {}
        for name, (_task, tmp) in self._pending.items():
            os.replace(tmp, self.out_dir / name)
            done[name] = self.out_dir / name
        self._pending, self._recording_tmp = {}, None
        return done

    def discard(self) -> None:
        """Wait for the files being written and remove every temporary file."""
        for _name, (task, tmp) in self._pending.items():
            if task is not None and not task.take():  # one not started is not run at all
                try:
                    task.result()
                except BaseException:  # noqa: BLE001 - the run's own error (or Ctrl-C, which the helper
                    pass  # got too and sends back) is the one to report
            tmp.unlink(missing_ok=True)
        if self._recording_tmp is not None:
            self.helper.drop(_RECORDING_KEY, _discard_recording)
            self._recording_tmp.unlink(missing_ok=True)
        self._pending, self._recording_tmp = {}, None


def _write_recording_at(data, path: Path) -> Path:
    from opl.review.recording import write_recording

    return write_recording(data, path)


def write_outputs(result, out_dir: Path, *, recording: bool = True, plots: bool = True,
                  helper: Helper | None = None, files: OutputFiles | None = None,
                  report_of=build_report, fork: bool = True) -> tuple[dict[str, Path], dict]:
    """Write every output of a run into out_dir; returns ({name: path}, the report). result: a RunResult
    (`opl run`: every output) or a replayed one (`opl play`: no trajectory.csv, the program is the input),
    report_of: its report.json builder (result -> dict). Every file goes to a
    temporary name first and all are renamed into place at the end (`OutputFiles`), so a failure leaves
    none. helper: an `opl.workers.Helper`; where it runs a process, that process draws the plots and
    writes the recording (it has imported matplotlib and rerun meanwhile) while this one writes the CSVs;
    else a child forked here draws the plots and writes two of the CSVs. files: the run's `OutputFiles`
    (its run_scene on_stage: what it started during the run is committed with the rest). fork: False
    writes everything in this process, without a helper (one process per run: a sweep's case, where the
    other cores run other cases)."""
    from opl.io.trajectory_csv import write_execution_csv, write_trajectory_csv

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = result.robot
    program = not result.replayed  # a run writes the program it made; a replay was given it
    parallel = helper is not None and helper.parallel
    started = files is not None  # the CSVs are under way since their stages
    files = files if started else OutputFiles(out_dir, helper if parallel else Helper(), robot)
    try:
        if parallel:
            if recording and files.recording_started:
                files.finish_recording(result.film_frames)  # first: the helper's longest job
            elif recording:
                tmp = files.tmp("recording.rrd")
                files.add("recording.rrd", tmp, helper.submit(_write_recording_at, run_recording_data(result), tmp))
            if plots:  # the film plots need the final film only, not the snapshots; the picture is rendered here
                paths = {name: files.tmp(name) for name in PLOT_FILES}
                task = helper.submit(write_film_plots, result.scene, result.part,
                                     replace(result.coating, snapshots=None), out_dir,
                                     film_picture(result.coating, result.scene), paths=paths)
                for name, tmp in paths.items():
                    files.add(name, tmp, task)
            files.add("coating.csv", write_coating_csv(files.tmp("coating.csv"), result.coating))
            if not started:
                if program:
                    files.add("trajectory.csv", write_trajectory_csv(files.tmp("trajectory.csv"), robot,
                                                                     result.trajectory))
                files.add("executed.csv", write_execution_csv(files.tmp("executed.csv"), robot, result.execution))
        else:
            files.discard()  # a serial run's CSVs were not started: all are written below
            tmp = {name: files.tmp(name) for name in ("trajectory.csv", "coating.csv", "executed.csv", "recording.rrd")}
            # the child: the plots, coating.csv and trajectory.csv; here: executed.csv and the recording (about
            # even on the chair); first, as the child's share is the longer one to start
            child = [lambda: {"coating.csv": write_coating_csv(tmp["coating.csv"], result.coating)}]
            if program:
                child.append(lambda: {"trajectory.csv": write_trajectory_csv(tmp["trajectory.csv"], robot,
                                                                             result.trajectory)})
            if plots:
                paths = {name: files.tmp(name) for name in PLOT_FILES}
                child.append(lambda: write_film_plots(result.scene, result.part, result.coating, out_dir,
                                                      paths=paths))
            job = _ForkedWriters(child, fork=fork)
            written = {"executed.csv": write_execution_csv(tmp["executed.csv"], robot, result.execution)}
            if recording:
                written["recording.rrd"] = _write_recording_at(run_recording_data(result), tmp["recording.rrd"])
            written.update(job.join())
            for name, path in written.items():
                files.add(name, path)
        if program:  # the program's strokes and transitions, for `opl export` (opl.export.program)
            from opl.export.program import PROGRAM_FILE, build_program

            files.add(PROGRAM_FILE, write_json(files.tmp(PROGRAM_FILE), build_program(result)))
        report = report_of(result)
        report["outputs"] = sorted([*files.names, "report.json"])
        files.add("report.json", write_json(files.tmp("report.json"), report))
        return files.commit(), report
    except BaseException:
        files.discard()
        raise
