"""What a rerun recording of a painting run shows (`RecordingData` and the link shapes), checked on
construction; `opl.review.recording` writes it. Kept apart from rerun, so that a run computes its recording's data
without importing rerun (the helper process that writes the file has it loaded already)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from opl.errors import ConfigError, GeometryError


# ----------------------------------------------------------------------------------------------- inputs


def _vec(value, n: int, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} = {value!r}: want {n} finite numbers")
    return a


@dataclass(frozen=True)
class BoxShape:
    """A box link visual: half sizes (3,) mm along its visual frame's axes.

    origin_mm (3,) and origin_quat_xyzw (4,) place the visual frame in the link frame (URDF `<origin>`).
    color: RGBA uint8.
    """

    half_sizes_mm: np.ndarray
    origin_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    origin_quat_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    color: tuple[int, int, int, int] = (200, 200, 210, 255)

    def __post_init__(self) -> None:
        h = _vec(self.half_sizes_mm, 3, "box half_sizes_mm")
        if np.any(h <= 0):
            raise ConfigError(f"box half_sizes_mm = {h.tolist()} must be > 0")
        object.__setattr__(self, "half_sizes_mm", h)
        object.__setattr__(self, "origin_mm", _vec(self.origin_mm, 3, "box origin_mm"))
        object.__setattr__(self, "origin_quat_xyzw", _unit_quat(self.origin_quat_xyzw, "box origin_quat_xyzw"))


@dataclass(frozen=True)
class CylinderShape:
    """A cylinder link visual: radius and length in mm, its axis along its visual frame's z (URDF).

    origin_mm (3,) and origin_quat_xyzw (4,) place the visual frame (the cylinder's centre) in the link
    frame. color: RGBA uint8.
    """

    radius_mm: float
    length_mm: float
    origin_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    origin_quat_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    color: tuple[int, int, int, int] = (200, 200, 210, 255)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius_mm) and self.radius_mm > 0):
            raise ConfigError(f"cylinder radius_mm = {self.radius_mm!r} must be > 0")
        if not (np.isfinite(self.length_mm) and self.length_mm > 0):
            raise ConfigError(f"cylinder length_mm = {self.length_mm!r} must be > 0")
        object.__setattr__(self, "origin_mm", _vec(self.origin_mm, 3, "cylinder origin_mm"))
        object.__setattr__(
            self, "origin_quat_xyzw", _unit_quat(self.origin_quat_xyzw, "cylinder origin_quat_xyzw")
        )


@dataclass(frozen=True)
class LinkTrack:
    """One robot link over the run.

    name: a path-safe name (letters, digits, `_`, `-`). shape: its visual. positions_mm (k, 3) and
    quaternions_xyzw (k, 4): the link frame in the world at `RecordingData.times_s`.
    """

    name: str
    shape: BoxShape | CylinderShape
    positions_mm: np.ndarray
    quaternions_xyzw: np.ndarray

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ConfigError(f"link name {self.name!r}: use letters, digits, '_' or '-'")
        object.__setattr__(self, "positions_mm", np.asarray(self.positions_mm, dtype=float))
        object.__setattr__(self, "quaternions_xyzw", np.asarray(self.quaternions_xyzw, dtype=float))


@dataclass(frozen=True, kw_only=True)
class RecordingData:
    """Everything a recording shows. n vertices, f faces, F film frames, k motion samples.

    Part:
      vertices_mm (n, 3) float; faces (f, 3) int vertex indices; face_patch (f,) int patch id per face
      (-1: no patch).
    Film:
      film_times_s (F,) increasing; film_thickness_mm (F, n) per-vertex thickness at those times (both
      None: no film yet, as a recording of a run that is still coating starts out; `with_film` adds it);
      target_mm > 0 and tolerance in (0, 1), relative: a vertex is within tolerance when
      |t / target - 1| <= tolerance. Colours: blue thin, green within tolerance, red thick.
      paint_faces: (f,) bool, the faces to paint; the film statistics (mean, area within tolerance) are
      over them, like the run's report. None: over the whole part, unpainted faces included.
      face_film_mm: (F, f) per-face thickness at film_times_s, what the film engine computed (the colours
      show its per-vertex average); where given, the film statistics are taken from it, area-weighted, so
      the last frame's equal the report's. None: from the per-vertex film.
    Motion (all at times_s (k,), increasing):
      gun_positions_mm (k, 3) nozzle positions; gun_quaternions_xyzw (k, 4) gun orientations (spray along
      the gun's +z); gun_on (k,) bool; tool_speed_mm_s (k,); joint_positions_rad (k, J), J joints
      (usually 6) named by joint_names (default q1..qJ, logged as `<name>_rad`).
    Robot:
      links: one LinkTrack per link, sampled at times_s.
    Paths:
      planned_paths: polylines, each (m, 3) mm; planned_path_patch: their patch ids (same length).
      executed_path_mm: (k, 3) the tool path as executed, at times_s (None: the gun positions).
      unreachable_paths: polylines (m, 3) mm of strokes the robot could not reach.
    Looks:
      gun_standoff_mm: length of the drawn spray cone; gun_half_angle_rad: its half angle.
      name: the recording's name in the viewer.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    face_patch: np.ndarray
    film_times_s: np.ndarray | None = None
    film_thickness_mm: np.ndarray | None = None
    target_mm: float
    tolerance: float
    times_s: np.ndarray
    gun_positions_mm: np.ndarray
    gun_quaternions_xyzw: np.ndarray
    gun_on: np.ndarray
    tool_speed_mm_s: np.ndarray
    joint_positions_rad: np.ndarray
    links: tuple[LinkTrack, ...] = ()
    planned_paths: tuple[np.ndarray, ...] = ()
    planned_path_patch: tuple[int, ...] = ()
    executed_path_mm: np.ndarray | None = None
    unreachable_paths: tuple[np.ndarray, ...] = ()
    joint_names: tuple[str, ...] | None = None
    paint_faces: np.ndarray | None = None
    face_film_mm: np.ndarray | None = None
    gun_standoff_mm: float = 200.0
    gun_half_angle_rad: float = 0.35
    name: str = "opl"

    def __post_init__(self) -> None:
        s = object.__setattr__
        v = np.asarray(self.vertices_mm, dtype=float)
        f = np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.all(np.isfinite(v)):
            raise GeometryError(f"vertices_mm shape {v.shape}: want (n, 3) finite, n > 0")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
            raise GeometryError(f"faces shape {f.shape} dtype {f.dtype}: want (f, 3) int, f > 0")
        if f.min() < 0 or f.max() >= len(v):
            raise GeometryError(f"faces index vertices {f.min()}..{f.max()}: want 0..{len(v) - 1}")
        fp = np.asarray(self.face_patch)
        if fp.shape != (len(f),) or not np.issubdtype(fp.dtype, np.integer):
            raise GeometryError(f"face_patch shape {fp.shape} dtype {fp.dtype}: want ({len(f)},) int")
        s(self, "vertices_mm", v)
        s(self, "faces", f.astype(np.uint32, copy=False))
        s(self, "face_patch", fp.astype(np.int64, copy=False))
        if self.paint_faces is not None:
            pf = np.asarray(self.paint_faces)
            if pf.shape != (len(f),) or pf.dtype != bool or not pf.any():
                raise GeometryError(
                    f"paint_faces shape {pf.shape} dtype {pf.dtype}: want ({len(f)},) bool with a face to paint"
                )
            s(self, "paint_faces", pf)

        if (self.film_times_s is None) != (self.film_thickness_mm is None):
            raise ConfigError("film_times_s and film_thickness_mm: give both or neither")
        if self.film_times_s is None and self.face_film_mm is not None:
            raise ConfigError("face_film_mm without film_times_s and film_thickness_mm")
        if self.film_times_s is not None:
            ft = np.asarray(self.film_times_s, dtype=float).reshape(-1)
            th = np.asarray(self.film_thickness_mm, dtype=float)
            if th.shape != (len(ft), len(v)):
                raise ConfigError(f"film_thickness_mm shape {th.shape}: want (F, n) = ({len(ft)}, {len(v)})")
            _check_times(ft, "film_times_s")
            if not np.all(np.isfinite(th)):
                raise ConfigError("film_thickness_mm has non-finite values")
            if self.face_film_mm is not None:
                ff = np.asarray(self.face_film_mm, dtype=float)
                if ff.shape != (len(ft), len(f)) or not np.all(np.isfinite(ff)):
                    raise ConfigError(f"face_film_mm shape {ff.shape}: want (F, f) = ({len(ft)}, {len(f)}), finite")
                s(self, "face_film_mm", ff)
            s(self, "film_times_s", ft)
            s(self, "film_thickness_mm", th)
        if not (np.isfinite(self.target_mm) and self.target_mm > 0):
            raise ConfigError(f"target_mm = {self.target_mm!r} must be > 0")
        if not (np.isfinite(self.tolerance) and 0 < self.tolerance < 1):
            raise ConfigError(f"tolerance = {self.tolerance!r} must be in (0, 1)")

        t = np.asarray(self.times_s, dtype=float).reshape(-1)
        k = len(t)
        _check_times(t, "times_s")
        s(self, "times_s", t)
        for name, shape in (
            ("gun_positions_mm", (k, 3)),
            ("gun_quaternions_xyzw", (k, 4)),
            ("tool_speed_mm_s", (k,)),
        ):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != shape:
                raise ConfigError(f"{name} shape {a.shape}: want {shape} (k = len(times_s))")
            s(self, name, a)
        s(self, "gun_quaternions_xyzw", _unit_quats(self.gun_quaternions_xyzw, "gun_quaternions_xyzw"))
        on = np.asarray(self.gun_on)
        if on.shape != (k,):
            raise ConfigError(f"gun_on shape {on.shape}: want ({k},)")
        s(self, "gun_on", on.astype(bool))
        q = np.asarray(self.joint_positions_rad, dtype=float)
        if q.ndim != 2 or len(q) != k:
            raise ConfigError(f"joint_positions_rad shape {q.shape}: want (k, J) with k = {k}")
        s(self, "joint_positions_rad", q)
        names = self.joint_names or tuple(f"q{i + 1}" for i in range(q.shape[1]))
        if len(names) != q.shape[1]:
            raise ConfigError(f"joint_names {names}: want {q.shape[1]} names")
        s(self, "joint_names", tuple(names))

        links = tuple(self.links)
        seen = set()
        for link in links:
            if link.name in seen:
                raise ConfigError(f"link name {link.name!r} appears twice")
            seen.add(link.name)
            if link.positions_mm.shape != (k, 3) or link.quaternions_xyzw.shape != (k, 4):
                raise ConfigError(
                    f"link {link.name!r}: positions {link.positions_mm.shape}, quaternions "
                    f"{link.quaternions_xyzw.shape}: want ({k}, 3) and ({k}, 4)"
                )
        s(self, "links", links)

        planned = tuple(_polyline(p, f"planned_paths[{i}]") for i, p in enumerate(self.planned_paths))
        patch_ids = tuple(int(i) for i in self.planned_path_patch)
        if len(patch_ids) != len(planned):
            raise ConfigError(f"planned_path_patch has {len(patch_ids)} ids for {len(planned)} planned paths")
        s(self, "planned_paths", planned)
        s(self, "planned_path_patch", patch_ids)
        if self.executed_path_mm is not None:
            s(self, "executed_path_mm", _polyline(self.executed_path_mm, "executed_path_mm"))
        s(
            self,
            "unreachable_paths",
            tuple(_polyline(p, f"unreachable_paths[{i}]") for i, p in enumerate(self.unreachable_paths)),
        )


    @property
    def has_film(self) -> bool:
        return self.film_times_s is not None

    def with_film(self, film_times_s, film_thickness_mm, face_film_mm=None) -> "RecordingData":
        """This data with its film (the fields as in the class docstring), checked."""
        return replace(self, film_times_s=film_times_s, film_thickness_mm=film_thickness_mm,
                       face_film_mm=face_film_mm)


def _check_times(t: np.ndarray, name: str) -> None:
    if len(t) == 0 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ConfigError(f"{name}: want a non-empty, finite, non-decreasing array of seconds")


def _polyline(p, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} shape {a.shape}: want (m, 3) finite mm")
    return a


def _unit_quat(q, name: str) -> np.ndarray:
    return _unit_quats(np.asarray(q, dtype=float).reshape(1, 4), name)[0]


def _unit_quats(q: np.ndarray, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(norm < 1e-9):
        raise ConfigError(f"{name}: quaternions must be finite and non-zero")
    return q / norm
