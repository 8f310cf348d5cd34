"""Write a simulated painting run as a rerun recording (`.rrd`) to review in the rerun viewer.

Everything is logged in the package units (mm, s, rad) with `world` declared right-handed, z up; the 3D
view shows millimetres. Entity tree (static unless marked timed):

    world                          ViewCoordinates RIGHT_HAND_Z_UP
    world/part                     Mesh3D positions, triangles, normals; vertex colours timed (film)
    world/patches/<id>             Mesh3D of each patch's faces, one colour per patch id
    world/path/planned             LineStrips3D, one strip per planned polyline, coloured by patch
    world/path/executed            LineStrips3D, gun-on pieces bright, gun-off pieces thin grey
    world/unreachable              LineStrips3D in red
    world/robot/gun                Transform3D, timed (nozzle position, orientation)
    world/robot/gun/cone           Mesh3D spray cone along the gun's +z; colour timed (gun on/off)
    world/robot/gun/axis           Arrows3D along +z, length = standoff
    world/robot/links/<name>       Transform3D timed; Boxes3D or Cylinders3D static in the link frame
    plots/gun/on                   Scalars 0/1, timed
    plots/gun/speed_mm_s           Scalars, timed
    plots/joints/<joint>           Scalars, timed, one entity per joint
    plots/film/mean_thickness_mm   Scalars at the film frame times (area-weighted over the part)
    plots/film/within_tolerance    Scalars, area fraction with |t/target - 1| <= tolerance
    plots/film/target_mm           Scalars, the target as a reference line

One timeline, `sim_time` (a duration in seconds from the start of the run). The film colours are logged
at no more than `max_film_frames` times (evenly chosen among the given frames, the last one always kept);
the film statistics use every given frame.

The file is written atomically: to a temporary file in the target's folder, closed, then renamed over the
target, so a failed or interrupted write never leaves a partial `recording.rrd`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from opl.io.atomic import atomic_path
from opl.errors import ConfigError, GeometryError
from opl.review.plots import FilmColors
from opl.review.recording_data import BoxShape, CylinderShape, LinkTrack, RecordingData, _unit_quats  # noqa: F401 (re-exported)

TIMELINE = "sim_time"
DEFAULT_MAX_FILM_FRAMES = 200

_GREY = (150, 150, 150, 255)
_RED = (230, 30, 30, 255)
_ON = (255, 140, 0, 255)
_OFF_CONE = (120, 120, 120, 90)
_ON_CONE = (255, 140, 0, 110)


# ------------------------------------------------------------------------------------------ helpers


def pack_rgba(rgba: np.ndarray) -> np.ndarray:
    """(..., 4) uint8 RGBA -> (...,) uint32 0xRRGGBBAA, rerun's packed colour."""
    c = np.asarray(rgba, dtype=np.uint32)
    return (c[..., 0] << 24) | (c[..., 1] << 16) | (c[..., 2] << 8) | c[..., 3]


def patch_colors(ids) -> np.ndarray:
    """(m,) patch ids -> (m, 4) uint8 distinct colours (golden-ratio hues); id -1 is grey."""
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    h = (ids * 0.618033988749895 + 0.11) % 1.0
    s, v = 0.65, 0.95
    i = np.floor(h * 6).astype(int) % 6
    fr = h * 6 - np.floor(h * 6)
    p, q, t = v * (1 - s), v * (1 - s * fr), v * (1 - s * (1 - fr))
    table = np.stack(
        [
            np.stack([np.full_like(h, v), t, np.full_like(h, p)], -1),
            np.stack([q, np.full_like(h, v), np.full_like(h, p)], -1),
            np.stack([np.full_like(h, p), np.full_like(h, v), t], -1),
            np.stack([np.full_like(h, p), q, np.full_like(h, v)], -1),
            np.stack([t, np.full_like(h, p), np.full_like(h, v)], -1),
            np.stack([np.full_like(h, v), np.full_like(h, p), q], -1),
        ]
    )
    rgb = table[i, np.arange(len(ids))]
    out = np.empty((len(ids), 4), dtype=np.uint8)
    out[:, :3] = np.round(rgb * 255)
    out[:, 3] = 255
    out[ids < 0] = _GREY
    return out


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) mm^2: a third of the area of every face around each vertex (sums to the mesh area)."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    a = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return np.bincount(f.ravel(), weights=np.repeat(a / 3.0, 3), minlength=len(v))


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fi = f.astype(np.int64)
    fn = np.cross(v[fi[:, 1]] - v[fi[:, 0]], v[fi[:, 2]] - v[fi[:, 0]])  # area-weighted
    n = np.zeros_like(v)
    for c in range(3):
        np.add.at(n, fi[:, c], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.tile([0.0, 0.0, 1.0], (len(v), 1)), where=norm > 0)


def film_statistics(thickness_mm: np.ndarray, weights: np.ndarray, target_mm: float, tolerance: float):
    """Per frame of (F, n) thickness: (mean (F,) mm, within-tolerance fraction (F,)), weighted by (n,)."""
    th = np.atleast_2d(np.asarray(thickness_mm, dtype=float))
    w = np.asarray(weights, dtype=float)
    total = w.sum()
    if total <= 0:
        raise GeometryError("film statistics: the part has zero area")
    mean = th @ w / total
    # frame by frame: on the whole (F, n) block the temporaries (and the bool matrix made float for the
    # product) cost more than the loop
    within = np.array([np.dot(np.abs(row / target_mm - 1.0) <= tolerance, w) for row in th]) / total
    return mean, within


def frame_indices(count: int, max_frames: int) -> np.ndarray:
    """Indices of at most `max_frames` of `count` frames, evenly spread, first and last kept."""
    if max_frames < 1:
        raise ConfigError(f"max_film_frames = {max_frames} must be >= 1")
    if count <= max_frames:
        return np.arange(count)
    if max_frames == 1:
        return np.array([count - 1])
    return np.unique(np.round(np.linspace(0, count - 1, max_frames)).astype(int))


def _cone_mesh(length: float, half_angle: float, segments: int = 32):
    r = length * np.tan(half_angle)
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    rim = np.stack([r * np.cos(a), r * np.sin(a), np.full_like(a, length)], 1)
    verts = np.vstack([[0.0, 0.0, 0.0], rim])
    i = np.arange(segments)
    tris = np.stack([np.zeros(segments, int), 1 + i, 1 + (i + 1) % segments], 1)
    return verts, tris.astype(np.uint32)


def _split_runs(mask: np.ndarray) -> list[tuple[int, int, bool]]:
    """[(start, stop, value)] of the runs of equal values in a bool array; stop exclusive."""
    if len(mask) == 0:
        return []
    edges = np.flatnonzero(mask[1:] != mask[:-1]) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [len(mask)]])
    return [(int(a), int(b), bool(mask[a])) for a, b in zip(starts, stops)]


# ------------------------------------------------------------------------------------------ logging


def _time(t: np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=float))


def log_part(rec: rr.RecordingStream, data: RecordingData) -> None:
    """The part mesh, static geometry (its film colours: `log_film`)."""
    v, f = data.vertices_mm, data.faces
    rec.log(
        "world/part",
        rr.Mesh3D(vertex_positions=v, triangle_indices=f, vertex_normals=_vertex_normals(v, f)),
        static=True,
    )


def log_film(rec: rr.RecordingStream, data: RecordingData, max_film_frames: int = DEFAULT_MAX_FILM_FRAMES) -> int:
    """The film as the part's timed vertex colours, and its statistics; returns the frame count."""
    if not data.has_film:
        raise ConfigError("the recording's data has no film to log (RecordingData.with_film)")
    idx = frame_indices(len(data.film_times_s), max_film_frames)
    n = len(data.vertices_mm)
    colors = np.empty((len(idx), n), dtype=np.uint32)
    film_colors = FilmColors(data.target_mm, data.tolerance)
    for row, i in enumerate(idx):
        film_colors(data.film_thickness_mm[i], out=colors[row])
    # the batch itself, not Mesh3D.columns, which first cuts it into one-colour rows (slow for many frames)
    column = rr.components.ColorBatch(colors.reshape(-1)).described(rr.Mesh3D.descriptor_vertex_colors())
    rec.send_columns("world/part", indexes=[_time(data.film_times_s[idx])],
                     columns=[column.partition(np.full(len(idx), n))])
    log_film_plots(rec, data)
    return len(idx)


def log_patches(rec: rr.RecordingStream, data: RecordingData) -> None:
    """One static mesh per patch id under world/patches/<id> (faces with id -1 under .../unassigned)."""
    v, f, fp = data.vertices_mm, data.faces, data.face_patch
    ids = np.unique(fp)
    colors = patch_colors(ids)
    for pid, color in zip(ids, colors):
        faces = f[fp == pid]
        used, inverse = np.unique(faces.ravel(), return_inverse=True)
        name = "unassigned" if pid < 0 else str(int(pid))
        rec.log(
            f"world/patches/{name}",
            rr.Mesh3D(
                vertex_positions=v[used],
                triangle_indices=inverse.reshape(-1, 3).astype(np.uint32),
                vertex_normals=_vertex_normals(v[used], inverse.reshape(-1, 3)),
                albedo_factor=pack_rgba(color),
            ),
            static=True,
        )


def log_paths(rec: rr.RecordingStream, data: RecordingData) -> None:
    """Planned (by patch colour), executed (gun on bright, off grey) and unreachable (red) polylines."""
    if data.planned_paths:
        rec.log(
            "world/path/planned",
            rr.LineStrips3D(
                list(data.planned_paths),
                colors=pack_rgba(patch_colors(data.planned_path_patch)),
                radii=1.0,
            ),
            static=True,
        )
    executed = data.gun_positions_mm if data.executed_path_mm is None else data.executed_path_mm
    strips, colors, radii = [], [], []
    if len(executed) == len(data.times_s):
        for a, b, on in _split_runs(data.gun_on):
            piece = executed[max(a - 1, 0) : b]  # overlap one point so the pieces join up
            if len(piece) >= 2:
                strips.append(piece)
                colors.append(_ON if on else _GREY)
                radii.append(1.5 if on else 0.6)
    elif len(executed) >= 2:
        strips, colors, radii = [executed], [_ON], [1.5]
    if strips:
        rec.log(
            "world/path/executed",
            rr.LineStrips3D(strips, colors=pack_rgba(np.array(colors)), radii=radii),
            static=True,
        )
    if data.unreachable_paths:
        rec.log(
            "world/unreachable",
            rr.LineStrips3D(list(data.unreachable_paths), colors=pack_rgba(np.array(_RED)), radii=3.0),
            static=True,
        )


def log_gun(rec: rr.RecordingStream, data: RecordingData) -> None:
    """The gun pose over time, a static spray cone and axis, the cone's colour switching with gun_on."""
    rec.send_columns(
        "world/robot/gun",
        indexes=[_time(data.times_s)],
        columns=rr.Transform3D.columns(translation=data.gun_positions_mm, quaternion=data.gun_quaternions_xyzw),
    )
    verts, tris = _cone_mesh(data.gun_standoff_mm, data.gun_half_angle_rad)
    rec.log(
        "world/robot/gun/cone",
        rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, face_rendering="DoubleSided"),
        static=True,
    )
    runs = _split_runs(data.gun_on)
    rec.send_columns(
        "world/robot/gun/cone",
        indexes=[_time(data.times_s[[a for a, _, _ in runs]])],
        columns=rr.Mesh3D.columns(
            albedo_factor=pack_rgba(np.array([_ON_CONE if on else _OFF_CONE for _, _, on in runs]))
        ),
    )
    rec.log(
        "world/robot/gun/axis",
        rr.Arrows3D(vectors=[[0.0, 0.0, data.gun_standoff_mm]], colors=pack_rgba(np.array(_ON)), radii=2.0),
        static=True,
    )


def log_links(rec: rr.RecordingStream, data: RecordingData) -> None:
    """Each link: a static box or cylinder in its frame, the frame's world pose on the timeline."""
    for link in data.links:
        path = f"world/robot/links/{link.name}"
        shape = link.shape
        color = pack_rgba(np.array(shape.color))
        if isinstance(shape, BoxShape):
            visual = rr.Boxes3D(
                half_sizes=[shape.half_sizes_mm],
                centers=[shape.origin_mm],
                quaternions=[rr.Quaternion(xyzw=shape.origin_quat_xyzw)],
                colors=color,
                fill_mode="Solid",
            )
        elif isinstance(shape, CylinderShape):
            visual = rr.Cylinders3D(
                lengths=[shape.length_mm],
                radii=[shape.radius_mm],
                centers=[shape.origin_mm],
                quaternions=[rr.Quaternion(xyzw=shape.origin_quat_xyzw)],
                colors=color,
                fill_mode="Solid",
            )
        else:
            raise ConfigError(f"link {link.name!r}: shape {type(shape).__name__} is not a box or cylinder")
        rec.log(path, visual, static=True)
        rec.send_columns(
            path,
            indexes=[_time(data.times_s)],
            columns=rr.Transform3D.columns(
                translation=link.positions_mm,
                quaternion=_unit_quats(link.quaternions_xyzw, f"link {link.name} quaternions_xyzw"),
            ),
        )


def _scalars(rec: rr.RecordingStream, path: str, times: np.ndarray, values: np.ndarray, name: str, **style):
    rec.log(path, rr.SeriesLines(names=name, **style), static=True)
    rec.send_columns(path, indexes=[_time(times)], columns=rr.Scalars.columns(scalars=np.asarray(values, float)))


def film_weights(data: RecordingData) -> np.ndarray:
    """(n,) mm^2 per vertex for the film statistics: over the faces to paint, else over the whole part."""
    faces = data.faces if data.paint_faces is None else data.faces[data.paint_faces]
    return vertex_areas(data.vertices_mm, faces)


def _film_series(data: RecordingData) -> tuple[np.ndarray, np.ndarray]:
    """(mean (F,) mm, within-tolerance area fraction (F,)) per film frame: from the per-face film where
    the data has it (as the report), else from the per-vertex film."""
    if data.face_film_mm is None:
        return film_statistics(data.film_thickness_mm, film_weights(data), data.target_mm, data.tolerance)
    tri = data.vertices_mm[data.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if data.paint_faces is not None:
        area = np.where(data.paint_faces, area, 0.0)
    return film_statistics(data.face_film_mm, area, data.target_mm, data.tolerance)


def _scope(data: RecordingData) -> str:
    return "whole part" if data.paint_faces is None else "faces to paint"


def log_plots(rec: rr.RecordingStream, data: RecordingData) -> None:
    """Gun on/off, tool speed and joint positions as time series under plots/ (the film's: `log_film_plots`).

    Each series is named with its unit, as its plot shows it in the legend and on hover.
    """
    t = data.times_s
    _scalars(
        rec, "plots/gun/on", t, data.gun_on.astype(float), "gun on (0/1)", interpolation_mode="StepAfter",
        aggregation_policy="Max",  # zoomed out, on if on at all within the pixel (the average draws 0.5 steps)
    )
    _scalars(rec, "plots/gun/speed_mm_s", t, data.tool_speed_mm_s, "tool speed (mm/s)")
    for j, name in enumerate(data.joint_names):
        _scalars(rec, f"plots/joints/{name}_rad", t, data.joint_positions_rad[:, j], f"{name} (rad)")


def log_film_plots(rec: rr.RecordingStream, data: RecordingData) -> None:
    """The film's mean thickness, the target and the area within tolerance, at the film frame times."""
    mean, within = _film_series(data)
    ft = data.film_times_s
    scope = _scope(data)
    _scalars(rec, "plots/film/mean_thickness_mm", ft, mean, f"mean film, {scope} (mm)")
    _scalars(rec, "plots/film/target_mm", ft[[0, -1]], [data.target_mm] * 2, "target (mm)", colors=[0x808080FF])
    _scalars(
        rec, "plots/film/within_tolerance", ft, within, f"area within ±{data.tolerance:.0%}, {scope} (fraction)"
    )


#: Where the 3D view's eye starts, seen from the part: towards the robot, to the side, up (weights), and
#: how far, in units of the extent of the part and the robot together.
_EYE_DIRECTION = (0.25, -0.9, 0.5)
_EYE_DISTANCE = 1.4


def default_eye(data: RecordingData) -> tuple[np.ndarray, np.ndarray]:
    """(eye position, look target) in mm for the 3D view: the part and the robot in view, the painted side.

    The target is the middle of the part's box, pulled a third of the way toward the robot base (the first
    link's first position; without links the mean gun position); the eye looks at it from the robot's
    side of the part, off to one side and from above, far enough back to see both.
    """
    lo, hi = data.vertices_mm.min(axis=0), data.vertices_mm.max(axis=0)
    centre = (lo + hi) / 2
    base = data.links[0].positions_mm[0] if data.links else data.gun_positions_mm.mean(axis=0)
    target = centre + (base - centre) / 3
    target[2] = centre[2]
    toward = base - centre
    toward[2] = 0.0
    norm = np.linalg.norm(toward)
    toward = toward / norm if norm > 1e-6 else np.array([-1.0, 0.0, 0.0])
    side = np.cross([0.0, 0.0, 1.0], toward)
    a, b, c = _EYE_DIRECTION
    direction = a * toward + b * side + c * np.array([0.0, 0.0, 1.0])
    direction /= np.linalg.norm(direction)
    extent = np.linalg.norm(np.ptp(np.stack([lo, hi, base]), axis=0))  # the box of the part and the base
    return target + _EYE_DISTANCE * extent * direction, target


def blueprint(data: RecordingData | None = None) -> rrb.Blueprint:
    """A 3D view (film tab, patches tab) beside the plots (gun, speed, joints, film), stacked on one time axis.

    With `data` the 3D eye starts on the part and the robot (`default_eye`). Every plot's time axis spans the
    whole run (without it, rerun 0.41 shows a window of about a minute around the cursor; a time axis linked
    to the global one does the same, so the axes are not linked).
    The side panels (blueprint tree, selection) start collapsed and the time panel as its bar, so the
    views get the window; each can be opened from the viewer's top bar.
    """
    eye = None
    if data is not None:
        position, target = default_eye(data)
        eye = rrb.EyeControls3D(kind="Orbital", position=position, look_target=target, eye_up=[0.0, 0.0, 1.0])
    whole_run = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    axis_x = rrb.TimeAxis(link="Independent", view_range=whole_run)
    film = rrb.Spatial3DView(
        name="Film", origin="world", contents=["+ world/**", "- world/patches/**"], eye_controls=eye
    )
    patches = rrb.Spatial3DView(
        name="Patches", origin="world", contents=["+ world/**", "- world/part/**"], eye_controls=eye
    )
    tol = f"±{data.tolerance:.0%}" if data is not None else "tolerance"
    scope = f", {_scope(data)}" if data is not None else ""
    hidden = rrb.PlotLegend(visible=False)  # one series: the plot's name says what it is
    plots = rrb.Vertical(
        rrb.TimeSeriesView(
            name="Gun on (0/1)", origin="plots/gun/on", axis_x=axis_x, plot_legend=hidden,
            axis_y=rrb.ScalarAxis(range=(-0.1, 1.1), zoom_lock=True),
        ),
        rrb.TimeSeriesView(
            name="Tool speed (mm/s)", origin="plots/gun/speed_mm_s", axis_x=axis_x, plot_legend=hidden
        ),
        rrb.TimeSeriesView(name="Joints (rad)", origin="plots/joints", axis_x=axis_x),
        rrb.TimeSeriesView(
            name=f"Film thickness{scope} (mm)",
            contents=["+ plots/film/mean_thickness_mm", "+ plots/film/target_mm"],
            axis_x=axis_x,
        ),
        rrb.TimeSeriesView(
            name=f"Area within {tol}{scope} (fraction)", origin="plots/film/within_tolerance", axis_x=axis_x,
            plot_legend=hidden, axis_y=rrb.ScalarAxis(range=(0.0, 1.0), zoom_lock=True),
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Tabs(film, patches), plots, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
        collapse_panels=False,
    )


def log_motion(rec: rr.RecordingStream, data: RecordingData) -> None:
    """Log all of `data` but its film: the part, patches, paths, gun, robot links and motion plots."""
    rec.send_recording_name(data.name)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    log_part(rec, data)
    log_patches(rec, data)
    log_paths(rec, data)
    log_gun(rec, data)
    log_links(rec, data)
    log_plots(rec, data)


def log_recording(
    rec: rr.RecordingStream, data: RecordingData, max_film_frames: int = DEFAULT_MAX_FILM_FRAMES
) -> int:
    """Log all of `data` through `rec`; returns the number of film frames logged."""
    log_motion(rec, data)
    return log_film(rec, data, max_film_frames)


class RecordingWriter:
    """A recording written in two steps: everything but the film when made (a run can do that as soon as
    its motion is executed), the film by `finish`. It streams into `path` as it goes, so `path` should be
    a temporary file that the caller renames when `finish` returns (`write_recording` does both);
    `discard` stops it and removes the file. The blueprint (a 3D view beside the plots) is stored in the
    file as the default layout."""

    def __init__(self, path: str | os.PathLike, data: RecordingData,
                 max_film_frames: int = DEFAULT_MAX_FILM_FRAMES) -> None:
        frame_indices(1, max_film_frames)  # check the parameter before any output
        self.path, self.data, self.max_film_frames = Path(path), data, max_film_frames
        self._rec = rr.RecordingStream("opl")
        try:
            self._rec.save(self.path, default_blueprint=blueprint(data))
            log_motion(self._rec, data)
        except BaseException:
            self.discard()
            raise

    def finish(self, film_times_s=None, film_thickness_mm=None, face_film_mm=None) -> Path:
        """Log the film (the data's own where none is given; see `RecordingData`), close the file and
        return its path; on failure the file is removed."""
        try:
            data = self.data if film_times_s is None else self.data.with_film(film_times_s, film_thickness_mm,
                                                                              face_film_mm)
            log_film(self._rec, data, self.max_film_frames)
            self._rec.flush()
        except BaseException:
            self.discard()
            raise
        self._rec.disconnect()  # closes the file and writes its footer
        return self.path

    def discard(self) -> None:
        self._rec.disconnect()
        self.path.unlink(missing_ok=True)


def write_recording(
    data: RecordingData, path: str | os.PathLike, *, max_film_frames: int = DEFAULT_MAX_FILM_FRAMES
) -> Path:
    """Write `data` as a rerun recording at `path` (usually `recording.rrd`), atomically; returns the path."""
    path = Path(path)
    if path.suffix != ".rrd":
        raise ConfigError(f"{path}: a rerun recording must end in .rrd")
    if not data.has_film:
        raise ConfigError(f"{path}: the recording's data has no film")
    frame_indices(len(data.film_times_s), max_film_frames)  # check the parameter before any output
    with atomic_path(path) as tmp:
        RecordingWriter(tmp, data, max_film_frames).finish()
    return path
