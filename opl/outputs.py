"""Writing a run's outputs (the I/O edge of `opl run`): CSVs, report.json, the rerun recording, plots.

Everything is computed first and each file is written through a temporary file and renamed, so a failed
or interrupted run never leaves a truncated file, and an earlier run's files stay until replaced.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from .atomic import atomic_open
from .report import build_report
from .workers import Helper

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
    # (vertices x faces) incidence weighted by face area, rows normalised: one sparse product for all frames
    m = csr_matrix((weights, (faces.ravel(), np.repeat(np.arange(len(faces)), 3))), shape=(n, len(faces)))
    total = np.asarray(m.sum(axis=1)).ravel()
    return np.asarray((m @ film.T).T) / np.where(total > 0, total, 1.0)


def run_recording_data(result):
    """The `RecordingData` of an `opl run`: planned strokes by patch, unreachable strokes in red."""
    plan = result.plan
    strokes = plan.toolpath.strokes
    segs = plan.toolpath.segments
    unreachable = sorted({u.segment_index for u in result.joint_path.unreachable_strokes})
    return recording_data(
        result.scene, result.robot, result.execution, result.samples, result.film_frames,
        face_patch=plan.labels[result.samples.source_face],
        paint_faces=result.samples.mask_from_source_faces(plan.part.paint_mask),
        planned_paths=tuple(s.positions_mm for s in strokes),
        planned_path_patch=tuple(int(s.patch) for s in strokes),
        unreachable_paths=tuple(segs[i].positions_mm for i in unreachable),
    )


def recording_data(scene, robot, log, samples, film_frames, *, face_patch, planned_paths=(), planned_path_patch=(),
                   unreachable_paths=(), paint_faces=None):
    """`RecordingData` for an executed program: the sample mesh with film frames, the gun, the robot's
    links (at RECORDING_RATE_HZ), the paths and the time series; paint_faces (samples,) bool: the faces
    the film statistics are taken over (those to paint; None: all)."""
    from .recording_data import BoxShape, CylinderShape, LinkTrack, RecordingData
    from .robot.visuals import link_poses, link_visuals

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
        film_times_s=film_frames.times_s,
        film_thickness_mm=vertex_film(samples, film_frames.thickness_mm),
        face_film_mm=film_frames.thickness_mm,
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


def film_picture(coating, scene):
    """The film picture's rendered panels (`opl.plots.film_views`): numpy only, for `write_film_plots`."""
    from .plots import film_views

    s = coating.samples
    return film_views(s.vertices_mm, s.faces, coating.thickness_mm, scene.coating.target_mm, scene.coating.tolerance)


def write_film_plots(scene, part, coating, out_dir: Path, views=None) -> dict[str, Path]:
    """The film-thickness histogram (faces to be painted) and a picture of the part coloured by film
    (views: its panels from `film_picture`, if rendered already)."""
    from .plots import plot_part_film, plot_thickness_histogram

    samples = coating.samples
    mask = samples.mask_from_source_faces(part.paint_mask)
    target, tol = scene.coating.target_mm, scene.coating.tolerance
    return {
        "thickness_histogram.png": plot_thickness_histogram(
            coating.thickness_mm[mask], samples.areas_mm2[mask], target, tol, out_dir / "thickness_histogram.png"),
        "film.png": plot_part_film(samples.vertices_mm, samples.faces, coating.thickness_mm, target, tol,
                                   out_dir / "film.png", title=f"{scene.name}: film thickness", views=views),
    }


class _ForkedWriters:
    """Writers run in a forked child process while the parent writes the rest (on two cores, half the
    output time): `writers` is a list of callables, each writing its files and returning {name: path}.
    Where fork is not available, or the child fails, they run here instead on join (so an error surfaces
    as usual). Each writer writes atomically, so a failed child leaves no partial file."""

    def __init__(self, writers):
        import multiprocessing as mp

        self.writers = list(writers)
        self.process = None
        self.queue = None
        if self.writers and "fork" in mp.get_all_start_methods() and (os.cpu_count() or 1) > 1:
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


def _write_recording(data, path: Path) -> dict[str, Path]:
    from .recording import write_recording

    return {"recording.rrd": write_recording(data, path)}


def _write_early(writer, tmp: Path, *args) -> Path:
    return writer(tmp, *args)


class EarlyFiles:
    """The CSVs a run can write before it ends: trajectory.csv once the motion is timed, executed.csv
    once it is executed; the helper writes them in its idle stretches meanwhile. Each goes to a hidden
    temporary file beside its target, renamed onto it by `commit` with the rest of the outputs, so a run
    that fails leaves no new file (`discard`) and the earlier run's files stay. Call it as run_scene's
    on_stage."""

    def __init__(self, out_dir: Path, helper: Helper, robot) -> None:
        self.out_dir, self.helper, self.robot = Path(out_dir), helper, robot
        self._tasks: dict[str, tuple] = {}

    def __call__(self, stage: str, value) -> None:
        from .robot.trajectory_csv import write_execution_csv, write_trajectory_csv

        writer = {"trajectory": ("trajectory.csv", write_trajectory_csv),
                  "execution": ("executed.csv", write_execution_csv)}.get(stage)
        if writer is None:
            return
        name, write = writer
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.out_dir / f".{name}.{os.getpid()}.early.tmp"
        self._tasks[name] = (self.helper.submit(_write_early, write, tmp, self.robot, value), tmp)

    def commit(self) -> dict[str, Path]:
        """Wait for the files and move them into place; returns {name: path}."""
        done = {}
        for name, (task, tmp) in self._tasks.items():
            task.result()
            os.replace(tmp, self.out_dir / name)
            done[name] = self.out_dir / name
        self._tasks = {}
        return done

    def discard(self) -> None:
        for _name, (task, tmp) in self._tasks.items():
            try:
                task.result()
            except Exception:  # noqa: BLE001 - the run's own error is the one to report
                pass
            Path(tmp).unlink(missing_ok=True)
        self._tasks = {}


def write_outputs(result, out_dir: Path, *, recording: bool = True, plots: bool = True,
                  helper: Helper | None = None, early: EarlyFiles | None = None) -> tuple[dict[str, Path], dict]:
    """Write every output of a run into out_dir; returns ({name: path}, the report). helper: an
    `opl.workers.Helper`; where it runs a process, that process draws the plots and writes the recording
    (it has imported matplotlib and rerun meanwhile) while this one writes the CSVs; else a child forked
    here draws the plots and writes two of the CSVs. early: the run's `EarlyFiles`, moved into place here."""
    from .robot.trajectory_csv import write_execution_csv, write_trajectory_csv

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = result.robot
    if helper is not None and helper.parallel:
        tasks = []
        if plots:  # the film plots need the final film only, not the 61 snapshots; the picture is rendered here
            tasks.append(helper.submit(write_film_plots, result.scene, result.plan.part,
                                       replace(result.coating, snapshots=None), out_dir,
                                       film_picture(result.coating, result.scene)))
        if recording:
            tasks.append(helper.submit(_write_recording, run_recording_data(result), out_dir / "recording.rrd"))
        written = {"coating.csv": write_coating_csv(out_dir / "coating.csv", result.coating)}
        if early is None:
            written["trajectory.csv"] = write_trajectory_csv(out_dir / "trajectory.csv", robot, result.trajectory)
            written["executed.csv"] = write_execution_csv(out_dir / "executed.csv", robot, result.execution)
        else:
            written.update(early.commit())
        for task in tasks:
            written.update(task.result())
    else:
        if early is not None:
            early.discard()  # written again below
        # the child: the plots, coating.csv and trajectory.csv; here: executed.csv and the recording (about
        # even on the chair); first, as the child's share is the longer one to start
        child = [
            lambda: {"trajectory.csv": write_trajectory_csv(out_dir / "trajectory.csv", robot, result.trajectory)},
            lambda: {"coating.csv": write_coating_csv(out_dir / "coating.csv", result.coating)},
        ]
        if plots:
            child.append(lambda: write_film_plots(result.scene, result.plan.part, result.coating, out_dir))
        job = _ForkedWriters(child)
        written = {"executed.csv": write_execution_csv(out_dir / "executed.csv", robot, result.execution)}
        if recording:
            written.update(_write_recording(run_recording_data(result), out_dir / "recording.rrd"))
        written.update(job.join())
    report = build_report(result)
    report["outputs"] = sorted(list(written) + ["report.json"])
    written["report.json"] = write_json(out_dir / "report.json", report)
    return written, report
