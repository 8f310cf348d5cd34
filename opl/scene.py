"""Scene files: what to paint, with which gun, to which film, planned how (TOML, read with tomllib).

A scene is validated once, here, into a frozen `Scene` with every default filled in; nothing downstream
re-reads or re-checks the file. Units inside are mm, s, rad: keys carry their unit (`standoff_mm`,
`rotation_deg`), degrees are converted to radians on load, and an unknown key, a wrong type or an
out-of-range value is a `ConfigError` naming the file, the table and the key, e.g.
"seat.toml: [planning] patchs: unknown key (known: ...)".

`parse_scene(data, source, base_dir)` is pure (a dict from tomllib in, a Scene out); `load_scene(path)`
reads the file. Every key is documented in tests/planning/README-scenes.md (the README's scene section).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from opl.errors import ConfigError
from opl.gun.models import GUN_PRESETS, MODEL_KINDS, BetaGun, EllipticalBetaGun, GaussianGun, GunModel

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb")
#: CAD files, tessellated on load (opl.geometry.cad); they carry their own length unit.
CAD_SUFFIXES = (".step", ".stp", ".iges", ".igs")
#: The tessellation of a CAD part: at most this far from the surface (mm), and neighbouring triangles'
#: normals at most this far apart (deg). A spray footprint is hundreds of mm across and the gun's axis
#: is smoothed over it, so a finer mesh would only cost time; a coarser one would show in the film.
STEP_LINEAR_TOLERANCE_MM = 0.1
STEP_ANGULAR_TOLERANCE_DEG = 10.0
UNITS_MM = {"mm": 1.0, "m": 1000.0}
SEGMENTATION_METHODS = ("none", "smooth", "kmeans", "curvature-kmeans", "planar")
SEQUENCING_METHODS = ("aco", "exact", "greedy")
SEQUENCING_COSTS = ("distance", "time")
SPACING_METHODS = ("periodic", "seed")
PATTERNS = ("zigzag", "one-way")
PROJECTIONS = ("best-fit", "coordinate", "both")
DEFAULT_GUN_PRESET = "gasparetto2010"
DEFAULT_TARGET_MM = 0.9  # the paper's model value (MODELS.md section 2 lists its three inconsistent values)


# ---------------------------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class PaintSpec:
    """Which faces of the part get paint (all filters must pass; default: every face).

    groups: names of face groups to paint (OBJ `o` objects, GLB nodes; a single-mesh file is one group named
    after the file's stem); None = all. exclude_groups: groups never painted. facing: unit world direction;
    paint faces whose normal lies within max_angle_rad of it. view_point_mm: a world point (e.g. the robot's
    shoulder); paint faces whose normal lies within max_angle_rad of the direction to it (at most one of
    facing / view_point_mm). visible_only: also drop faces whose line of sight to view_point_mm is blocked
    by the part itself.
    """

    groups: tuple[str, ...] | None = None
    exclude_groups: tuple[str, ...] = ()
    facing: tuple[float, float, float] | None = None
    view_point_mm: tuple[float, float, float] | None = None
    max_angle_rad: float = math.pi / 2
    visible_only: bool = False


@dataclass(frozen=True)
class PartSpec:
    """Where the part's mesh is and how it sits in the world (the robot base frame, mm, z up).

    mesh_path: absolute path. units: "mm" or "m" (the mesh file's length unit). scale: extra factor.
    Placement: world = R(rotation_rad, extrinsic x-y-z) @ (mesh * unit * scale) + position_mm.
    position_mm None: "auto", to be chosen for the robot (`opl.planning.placement.place_part`), which
    sets it and keeps auto_position True. drop_degenerate_faces: drop zero-area faces (they carry no
    area to paint) instead of rejecting the mesh. step_linear_tolerance_mm, step_angular_tolerance_rad: the
    tessellation of a CAD file (CAD_SUFFIXES), whose vertices come in mm (units "mm"). orient_faces: make the winding consistent, closed bodies
    outward and open sheets toward the view point (opl.geometry.orientation) instead of keeping the file's.
    """

    mesh_path: Path
    units: str = "mm"
    scale: float = 1.0
    position_mm: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
    rotation_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    paint: PaintSpec = field(default_factory=PaintSpec)
    drop_degenerate_faces: bool = True
    orient_faces: bool = True
    step_linear_tolerance_mm: float = STEP_LINEAR_TOLERANCE_MM
    step_angular_tolerance_rad: float = math.radians(STEP_ANGULAR_TOLERANCE_DEG)
    auto_position: bool = False

    @property
    def unit_mm(self) -> float:
        return UNITS_MM[self.units]


@dataclass(frozen=True)
class CoatingSpec:
    """Film target (mm) and the relative tolerance the stroke spacing must keep (band +-tolerance)."""

    target_mm: float = DEFAULT_TARGET_MM
    tolerance: float = 0.05


@dataclass(frozen=True)
class PlanningSpec:
    """How the tool path is planned. Lengths mm, speeds mm/s, angles rad (degrees in the file).

    segmentation: "none" | "smooth" | "kmeans" | "curvature-kmeans" | "planar". patches: int K or "auto".
    max_patches, patch_cost_rad: the "auto" enumeration K = 1..max_patches minimising
    flatness (area-weighted mean normal deviation, rad) + patch_cost_rad * number of patches.
    curvature_weight_mm: A in Q_i = 1 + A |K_i + H_i|; normal_weight: weight of the normal term of the
    curvature-aware K-means (see opl.planning.segmentation). sequencing: "aco" | "exact" | "greedy";
    sequencing_cost: "distance" | "time" (time needs a cost injected by the caller). seed: RNG seed.
    spacing_method: "periodic" | "seed" (opl.gun.spacing); spacing_tolerance: the film ripple the periodic
    raster's spacing may have (relative, +-; None = half the coating tolerance, leaving the other half to
    edges, curvature and blending at borders); v_max_mm_s: tool speed cap (inf = none).
    step_mm: resampling step along strokes. direction_step_rad: sweep of raster directions over [0, pi)
    (the principal axes are always tried). patterns: connection patterns tried. projection: "best-fit"
    plane, the paper's largest "coordinate" plane, or "both". edge_overspray_along_mm /
    edge_overspray_across_mm: stroke extension past a free edge along / raster margin across ("auto":
    footprint half-length / effective half-width - spacing, see opl.planning.raster). sharp_edge_rad: a border between two patches
    whose faces meet at a larger angle is treated as a free edge. normal_smoothing_mm: radius of the
    gun-axis smoothing (None = footprint half-width). max_gun_tilt_rad: the cone about the planned gun axis
    within which a stroke that would bring the arm into the part leans first (opl.planning.reach; the
    tilts chosen on purpose, `reach_tilt`, edge and corner strokes, keep their own bounds). time_slack: candidates within this fraction of the
    fastest compete on G. score_weights: (w1, w2, w3) of G. home_mm: the gun's home point.
    approach_mm: retract distance along the spray axis for approach, retreat and transitions.
    travel_speed_mm_s, accel_mm_s2: gun-off speed and acceleration used for cycle-time estimates only.
    surface_spacing: space the raster lines w apart along the surface across the strokes (true) or
    along the projection plane (false, the paper's way). edge_strokes: spray the sharp external edges
    between painted faces (dihedral at most edge_dihedral_max_rad, at least edge_min_length_mm long) with
    opl.studies.edge_strokes' variable-tilt strokes (opl.planning.edges). speed_fit: fit each stroke's
    speed to the film target; speed_profiles: then let the speed vary along each stroke
    (opl.planning.speed_fit).
    """

    segmentation: str = "planar"
    patches: int | str = "auto"
    max_patches: int = 48
    patch_cost_rad: float = math.radians(1.0)
    curvature_weight_mm: float = 500.0
    normal_weight: float = 1.0
    sequencing: str = "aco"
    sequencing_cost: str = "distance"
    seed: int = 0
    spacing_method: str = "periodic"
    spacing_tolerance: float | None = None
    v_max_mm_s: float = math.inf
    step_mm: float = 8.0
    direction_step_rad: float = math.radians(15.0)
    patterns: tuple[str, ...] = PATTERNS
    projection: str = "best-fit"
    edge_overspray_along_mm: float | None = None
    edge_overspray_across_mm: float | None = None
    sharp_edge_rad: float = math.radians(30.0)
    normal_smoothing_mm: float | None = None
    max_gun_tilt_rad: float = math.radians(20.0)
    time_slack: float = 0.05
    score_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    home_mm: tuple[float, float, float] = (600.0, 0.0, 1100.0)
    approach_mm: float = 100.0
    travel_speed_mm_s: float = 500.0
    accel_mm_s2: float = 2000.0
    surface_spacing: bool = True
    speed_fit: bool = True
    speed_profiles: bool = True
    preferred_stroke_axis: tuple[float, float, float] | None = None
    min_nozzle_z_mm: float = -math.inf
    reach_tilt: bool = True
    tilt_search_lines: int = 1
    corner_strokes: bool = True
    edge_strokes: bool = False
    edge_dihedral_max_rad: float = math.radians(150.0)
    edge_min_length_mm: float = 100.0


#: The dihedral angles the edge strokes are modelled for (opl.studies.corner3d.DIHEDRAL_RANGE_DEG).
EDGE_DIHEDRAL_RANGE_DEG = (60.0, 150.0)


@dataclass(frozen=True)
class RobotSpec:
    """The robot cell: URDF (absolute path or None) and the robot base position in the world (mm)."""

    urdf: Path | None = None
    base_position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Scene:
    """A validated scene. source: the file name used in messages; base_dir: folder of relative paths.
    gun: the gun model at the planning standoff (`gun.standoff_mm`)."""

    name: str
    source: str
    part: PartSpec
    gun: GunModel
    coating: CoatingSpec
    planning: PlanningSpec
    robot: RobotSpec
    base_dir: Path = Path(".")

    @property
    def standoff_mm(self) -> float:
        return float(self.gun.standoff_mm)

    @property
    def spacing_tolerance(self) -> float:
        """The film ripple the raster spacing is chosen for ([planning] spacing_tolerance, by default half
        the coating tolerance)."""
        t = self.planning.spacing_tolerance
        return 0.5 * self.coating.tolerance if t is None else float(t)

    def with_planning(self, **changes) -> "Scene":
        """A copy with PlanningSpec fields replaced (validated like the file's values)."""
        data = {k: getattr(self.planning, k) for k in PlanningSpec.__dataclass_fields__}
        data.update(changes)
        return replace(self, planning=_check_planning_values(PlanningSpec(**data), self.source))


# ------------------------------------------------------------------------------------------- readers


class _Table:
    """Typed access to one TOML table that remembers which keys were read (the rest are unknown)."""

    def __init__(self, data: Any, source: str, name: str):
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: [{name}] must be a table, got {type(data).__name__}")
        self.data, self.source, self.name, self.known = data, source, name, set()

    def where(self, key: str) -> str:
        return f"{self.source}: [{self.name}] {key}" if self.name else f"{self.source}: {key}"

    def has(self, key: str) -> bool:
        self.known.add(key)
        return key in self.data

    def raw(self, key: str, default=None):
        self.known.add(key)
        return self.data.get(key, default)

    def fail(self, key: str, message: str) -> ConfigError:
        value = self.data.get(key)
        shown = f"{value!r}" if isinstance(value, str) else str(value).lower() if isinstance(value, bool) else value
        return ConfigError(f"{self.where(key)} = {shown} {message}")

    def number(self, key: str, default=None, *, lo=None, hi=None, lo_open=False, required=False) -> float:
        if not self.has(key):
            if required:
                raise ConfigError(f"{self.where(key)}: required key is missing")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(key, "must be a number")
        v = float(v)
        if math.isnan(v):
            raise self.fail(key, "must be a number, not nan")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise self.fail(key, f"must be {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and v > hi:
            raise self.fail(key, f"must be <= {hi:g}")
        if lo is not None and math.isinf(v) and v < 0:
            raise self.fail(key, "must be finite")
        return v

    def finite(self, key: str, default=None, **kw) -> float:
        v = self.number(key, default, **kw)
        if v is not None and key in self.data and not math.isfinite(v):
            raise self.fail(key, "must be finite")
        return v

    def integer(self, key: str, default=None, *, lo=None) -> int:
        if not self.has(key):
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, "must be an integer")
        if lo is not None and v < lo:
            raise self.fail(key, f"must be >= {lo}")
        return int(v)

    def string(self, key: str, default=None, *, choices=None, required=False) -> str:
        if not self.has(key):
            if required:
                raise ConfigError(f"{self.where(key)}: required key is missing")
            return default
        v = self.data[key]
        if not isinstance(v, str):
            raise self.fail(key, "must be a string")
        if choices is not None and v not in choices:
            raise self.fail(key, f"is not one of {', '.join(choices)}")
        return v

    def boolean(self, key: str, default=False) -> bool:
        if not self.has(key):
            return default
        v = self.data[key]
        if not isinstance(v, bool):
            raise self.fail(key, "must be true or false")
        return v

    def vector(self, key: str, default=None, n: int = 3) -> tuple[float, ...] | None:
        if not self.has(key):
            return default
        v = self.data[key]
        ok = isinstance(v, list) and len(v) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v
        )
        if not ok:
            raise self.fail(key, f"must be a list of {n} finite numbers")
        return tuple(float(x) for x in v)

    def strings(self, key: str, default=None, *, choices=None) -> tuple[str, ...] | None:
        if not self.has(key):
            return default
        v = self.data[key]
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            raise self.fail(key, "must be a list of strings")
        if choices is not None:
            bad = [x for x in v if x not in choices]
            if bad:
                raise self.fail(key, f"has {bad[0]!r}, not one of {', '.join(choices)}")
        return tuple(v)

    def table(self, key: str) -> "_Table":
        self.known.add(key)
        sub = self.data.get(key, {})
        name = f"{self.name}.{key}" if self.name else key
        return _Table(sub, self.source, name)

    def close(self) -> None:
        """Raise on the first key that was never read."""
        for key in self.data:
            if key not in self.known:
                known = ", ".join(sorted(self.known))
                raise ConfigError(f"{self.where(key)}: unknown key (known: {known})")


# --------------------------------------------------------------------------------------------- parse


def _auto_number(t: _Table, key: str, *, lo: float, lo_open: bool = False) -> float | None:
    """A number, or the string "auto" (returned as None)."""
    if t.has(key) and isinstance(t.data[key], str):
        if t.data[key] != "auto":
            raise t.fail(key, 'must be a number or "auto"')
        return None
    return t.finite(key, None, lo=lo, lo_open=lo_open)


def _parse_paint(t: _Table) -> PaintSpec:
    facing = t.vector("facing")
    view = t.vector("view_point_mm")
    if facing is not None and view is not None:
        raise ConfigError(f"{t.where('facing')}: give either facing or view_point_mm, not both")
    if facing is not None:
        norm = math.sqrt(sum(x * x for x in facing))
        if norm == 0:
            raise t.fail("facing", "must be a non-zero direction")
        facing = tuple(x / norm for x in facing)
    max_angle = t.finite("max_angle_deg", 90.0, lo=0.0, hi=180.0, lo_open=True)
    visible = t.boolean("visible_only", False)
    if visible and view is None:
        raise ConfigError(f"{t.where('visible_only')}: visible_only = true needs view_point_mm")
    groups = t.strings("groups")
    if groups is not None and len(groups) == 0:
        raise t.fail("groups", "must name at least one group (leave it out to paint every group)")
    spec = PaintSpec(
        groups=groups,
        exclude_groups=t.strings("exclude_groups", ()),
        facing=facing,
        view_point_mm=view,
        max_angle_rad=math.radians(max_angle),
        visible_only=visible,
    )
    t.close()
    return spec


def _parse_part(t: _Table, base_dir: Path) -> PartSpec:
    mesh = t.string("mesh", required=True)
    path = Path(mesh)
    if path.suffix.lower() not in MESH_SUFFIXES + CAD_SUFFIXES:
        raise t.fail("mesh", f"has an unsupported format (want one of {', '.join(MESH_SUFFIXES + CAD_SUFFIXES)})")
    if not path.is_absolute():
        path = (base_dir / path).resolve()
    cad = path.suffix.lower() in CAD_SUFFIXES
    if cad and t.has("units"):
        # the file says its unit and the reader applies it: a second statement could only disagree
        raise t.fail("units", f"is for mesh files: a {path.suffix.lower()[1:].upper()} file carries its own "
                              f"length unit, which loading applies (leave units out; scale still applies)")
    for key in ("step_linear_tolerance_mm", "step_angular_tolerance_deg"):
        if not cad and t.has(key):
            raise t.fail(key, f"applies to CAD parts only ({', '.join(CAD_SUFFIXES)}), not to {path.name}")
    # "auto" (the default): in front of the robot, where it reaches the most of the faces to paint
    auto = not t.has("position_mm") or t.data["position_mm"] == "auto"
    spec = PartSpec(
        mesh_path=path,
        units=t.string("units", "mm", choices=tuple(UNITS_MM)),
        scale=t.finite("scale", 1.0, lo=0.0, lo_open=True),
        position_mm=None if auto else t.vector("position_mm"),
        auto_position=auto,
        rotation_rad=tuple(math.radians(a) for a in t.vector("rotation_deg", (0.0, 0.0, 0.0))),
        paint=_parse_paint(t.table("paint")),
        drop_degenerate_faces=t.boolean("drop_degenerate_faces", True),
        orient_faces=t.boolean("orient_faces", True),
        step_linear_tolerance_mm=t.finite("step_linear_tolerance_mm", STEP_LINEAR_TOLERANCE_MM, lo=0.0,
                                          lo_open=True),
        step_angular_tolerance_rad=math.radians(t.finite("step_angular_tolerance_deg", STEP_ANGULAR_TOLERANCE_DEG,
                                                         lo=0.0, hi=90.0, lo_open=True)),
    )
    t.close()
    return spec


_GUN_PARAMS = {
    "elliptical_beta": ("qu_mm_s", "a_mm", "b_mm", "b1", "b2"),
    "parabolic": ("A_mm_s_per_mm2", "cone_angle_deg"),
    "beta": ("qu_mm_s", "radius_mm", "beta"),
    "gaussian": ("qu_mm_s", "sigma_x_mm", "sigma_y_mm"),
}
#: Exponents of the beta footprints: >= 1 (the other parameters are > 0).
_GUN_EXPONENTS = ("b1", "b2", "beta")
#: The tables a gun file (`[gun] file = "GUN.toml"`, as `opl calibrate` writes it) may hold; [fit] is
#: the calibration's record and is not read.
GUN_FILE_TABLES = ("gun", "fit")


#: Plausible working distances of a spray gun (mm); outside them the gun model is meaningless.
STANDOFF_RANGE_MM = (20.0, 2000.0)


def gun_at_standoff(gun: GunModel, standoff_mm: float) -> GunModel:
    """The same gun held at another standoff: the cone's geometry scales the footprint by H'/H and the
    flux is kept, so the peak rate scales by (H/H')^2 (elliptical, beta, Gaussian) or A by (H/H')^4
    (parabolic, whose R follows from the cone angle)."""
    k = standoff_mm / gun.standoff_mm
    if k == 1.0:
        return gun
    if isinstance(gun, EllipticalBetaGun):
        return replace(gun, qu_mm_s=gun.qu_mm_s / k**2, a_mm=gun.a_mm * k, b_mm=gun.b_mm * k, standoff_mm=standoff_mm)
    if isinstance(gun, BetaGun):
        return replace(gun, qu_mm_s=gun.qu_mm_s / k**2, radius_mm=gun.radius_mm * k, standoff_mm=standoff_mm)
    if isinstance(gun, GaussianGun):
        return replace(gun, qu_mm_s=gun.qu_mm_s / k**2, sigma_x_mm=gun.sigma_x_mm * k, sigma_y_mm=gun.sigma_y_mm * k,
                       standoff_mm=standoff_mm)
    return replace(gun, A_mm_s_per_mm2=gun.A_mm_s_per_mm2 / k**4, standoff_mm=standoff_mm)


def _load_gun_file(t: _Table, base_dir: Path) -> GunModel:
    """The gun of the gun file that `[gun] file` names (relative to the scene's folder)."""
    path = Path(t.string("file"))
    if not path.is_absolute():
        path = (base_dir / path).resolve()
    if path.suffix.lower() != ".toml":
        raise t.fail("file", "must name a gun file (.toml, as opl calibrate writes it)")
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except (FileNotFoundError, IsADirectoryError):
        raise t.fail("file", f"not found ({path})") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise t.fail("file", f"is not valid TOML ({exc})") from None
    top = _Table(data, path.name, "")
    if not top.has("gun"):
        raise ConfigError(f"{path.name}: [gun] table is missing (a gun file holds [gun] and, optionally, [fit])")
    for key in GUN_FILE_TABLES:
        top.has(key)
    top.close()
    gun = _parse_gun(top.table("gun"), base_dir=path.parent, allow_file=False)
    return replace(gun, name=path.stem) if gun.name == "custom" else gun


def _parse_gun(t: _Table, base_dir: Path = Path("."), allow_file: bool = True) -> GunModel:
    """[gun]: a preset, a gun file or a model with all its parameters; a preset's or a file's gun with
    some parameters replaced and, with standoff_mm, held at that standoff (`gun_at_standoff`)."""
    if t.has("file") and not allow_file:
        raise t.fail("file", "a gun file cannot name another gun file")
    preset = t.string("preset", None, choices=tuple(sorted(GUN_PRESETS)))
    if t.has("file") and preset is not None:
        raise ConfigError(f"{t.where('file')}: give either file or preset, not both")
    model = t.string("model", None, choices=tuple(MODEL_KINDS))
    if t.has("file"):
        base, what = _load_gun_file(t, base_dir), f"gun file {t.data['file']!r}"
    else:
        if preset is None and model is None:
            preset = DEFAULT_GUN_PRESET
        base, what = (GUN_PRESETS[preset] if preset is not None else None), f"preset {preset!r}"
    if base is not None and model is not None and not isinstance(base, MODEL_KINDS[model]):
        raise t.fail("model", f"does not match {what}")
    kind = model or next(k for k, cls in MODEL_KINDS.items() if isinstance(base, cls))
    standoff = t.finite("standoff_mm", None, lo=0.0, lo_open=True, required=base is None)
    if standoff is not None and not STANDOFF_RANGE_MM[0] <= standoff <= STANDOFF_RANGE_MM[1]:
        raise t.fail("standoff_mm", f"must be between {STANDOFF_RANGE_MM[0]:g} and "
                                    f"{STANDOFF_RANGE_MM[1]:g} mm (a spray gun's working distance)")
    values = {}
    for key in _GUN_PARAMS[kind]:
        lo = 1.0 if key in _GUN_EXPONENTS else 0.0
        v = t.finite(key, None, lo=lo, lo_open=key not in _GUN_EXPONENTS, required=base is None)
        if v is not None:
            values[key] = v
    te = t.finite("transfer_efficiency", None, lo=0.0, hi=1.0, lo_open=True)
    if te is not None:
        values["transfer_efficiency"] = te
    if "cone_angle_deg" in values:
        if values["cone_angle_deg"] >= 180.0:
            raise t.fail("cone_angle_deg", "must be < 180")
        values["cone_angle_rad"] = math.radians(values.pop("cone_angle_deg"))
    t.close()
    if base is None:
        gun = MODEL_KINDS[kind](standoff_mm=standoff, name="custom", **values)
        return gun
    gun = replace(base, **values) if values else base
    return gun_at_standoff(gun, standoff) if standoff is not None else gun


def _parse_coating(t: _Table) -> CoatingSpec:
    spec = CoatingSpec(
        target_mm=t.finite("target_mm", DEFAULT_TARGET_MM, lo=0.0, lo_open=True),
        tolerance=t.finite("tolerance", 0.05, lo=0.0, hi=0.99, lo_open=True),
    )
    t.close()
    return spec


def _parse_planning(t: _Table) -> PlanningSpec:
    if t.has("patches"):
        v = t.data["patches"]
        if v == "auto":
            patches: int | str = "auto"
        elif isinstance(v, int) and not isinstance(v, bool) and v >= 1:
            patches = int(v)
        else:
            raise t.fail("patches", 'must be an integer >= 1 or "auto"')
    else:
        patches = "auto"
    d = PlanningSpec()
    weights = t.vector("score_weights", d.score_weights)
    if any(w < 0 for w in weights) or sum(weights) == 0:
        raise t.fail("score_weights", "must be three numbers >= 0, not all zero")
    spec = PlanningSpec(
        segmentation=t.string("segmentation", d.segmentation, choices=SEGMENTATION_METHODS),
        patches=patches,
        max_patches=t.integer("max_patches", d.max_patches, lo=1),
        patch_cost_rad=math.radians(t.finite("patch_cost_deg", math.degrees(d.patch_cost_rad), lo=0.0)),
        curvature_weight_mm=t.finite("curvature_weight_mm", d.curvature_weight_mm, lo=0.0),
        normal_weight=t.finite("normal_weight", d.normal_weight, lo=0.0),
        sequencing=t.string("sequencing", d.sequencing, choices=SEQUENCING_METHODS),
        sequencing_cost=t.string("sequencing_cost", d.sequencing_cost, choices=SEQUENCING_COSTS),
        seed=t.integer("seed", d.seed, lo=0),
        spacing_method=t.string("spacing_method", d.spacing_method, choices=SPACING_METHODS),
        spacing_tolerance=_auto_number(t, "spacing_tolerance", lo=0.0, lo_open=True),
        v_max_mm_s=t.number("v_max_mm_s", d.v_max_mm_s, lo=0.0, lo_open=True),
        step_mm=t.finite("step_mm", d.step_mm, lo=0.0, lo_open=True),
        direction_step_rad=math.radians(
            t.finite("direction_step_deg", math.degrees(d.direction_step_rad), lo=0.0, hi=180.0, lo_open=True)
        ),
        patterns=t.strings("patterns", d.patterns, choices=PATTERNS),
        projection=t.string("projection", d.projection, choices=PROJECTIONS),
        edge_overspray_along_mm=_auto_number(t, "edge_overspray_along_mm", lo=0.0),
        edge_overspray_across_mm=_auto_number(t, "edge_overspray_across_mm", lo=0.0),
        sharp_edge_rad=math.radians(t.finite("sharp_edge_deg", math.degrees(d.sharp_edge_rad), lo=0.0, hi=180.0)),
        normal_smoothing_mm=_auto_number(t, "normal_smoothing_mm", lo=0.0, lo_open=True),
        max_gun_tilt_rad=math.radians(t.finite("max_gun_tilt_deg", math.degrees(d.max_gun_tilt_rad), lo=0.0,
                                               hi=60.0)),
        time_slack=t.finite("time_slack", d.time_slack, lo=0.0),
        score_weights=weights,
        home_mm=t.vector("home_mm", d.home_mm),
        approach_mm=t.finite("approach_mm", d.approach_mm, lo=0.0),
        travel_speed_mm_s=t.finite("travel_speed_mm_s", d.travel_speed_mm_s, lo=0.0, lo_open=True),
        accel_mm_s2=t.finite("accel_mm_s2", d.accel_mm_s2, lo=0.0, lo_open=True),
        surface_spacing=t.boolean("surface_spacing", d.surface_spacing),
        speed_fit=t.boolean("speed_fit", d.speed_fit),
        speed_profiles=t.boolean("speed_profiles", d.speed_profiles),
        preferred_stroke_axis=t.vector("preferred_stroke_axis", None),
        min_nozzle_z_mm=t.finite("min_nozzle_z_mm", d.min_nozzle_z_mm),
        reach_tilt=t.boolean("reach_tilt", d.reach_tilt),
        tilt_search_lines=t.integer("tilt_search_lines", d.tilt_search_lines, lo=0),
        corner_strokes=t.boolean("corner_strokes", d.corner_strokes),
        edge_strokes=t.boolean("edge_strokes", d.edge_strokes),
        edge_dihedral_max_rad=math.radians(t.finite("edge_dihedral_max_deg", math.degrees(d.edge_dihedral_max_rad),
                                                    lo=EDGE_DIHEDRAL_RANGE_DEG[0], hi=EDGE_DIHEDRAL_RANGE_DEG[1])),
        edge_min_length_mm=t.finite("edge_min_length_mm", d.edge_min_length_mm, lo=0.0, lo_open=True),
    )
    t.close()
    return _check_planning_values(spec, t.source)


def _check_planning_values(spec: PlanningSpec, source: str) -> PlanningSpec:
    """Cross-field checks shared by the file reader and `Scene.with_planning`."""
    if not spec.patterns:
        raise ConfigError(f"{source}: [planning] patterns = [] must list at least one of {', '.join(PATTERNS)}")
    if spec.segmentation not in SEGMENTATION_METHODS:
        raise ConfigError(f"{source}: [planning] segmentation = {spec.segmentation!r} is not one of "
                          f"{', '.join(SEGMENTATION_METHODS)}")
    if spec.sequencing not in SEQUENCING_METHODS:
        raise ConfigError(f"{source}: [planning] sequencing = {spec.sequencing!r} is not one of "
                          f"{', '.join(SEQUENCING_METHODS)}")
    if spec.preferred_stroke_axis is not None and not any(abs(x) > 0 for x in spec.preferred_stroke_axis):
        raise ConfigError(f"{source}: [planning] preferred_stroke_axis = {list(spec.preferred_stroke_axis)} "
                          f"must be a non-zero direction")
    if spec.spacing_tolerance is not None and not (0.0 < spec.spacing_tolerance < 1.0):
        raise ConfigError(f"{source}: [planning] spacing_tolerance = {spec.spacing_tolerance:g} must be in (0, 1)")
    lo, hi = (math.radians(v) for v in EDGE_DIHEDRAL_RANGE_DEG)
    if not (lo - 1e-12 <= spec.edge_dihedral_max_rad <= hi + 1e-12):
        raise ConfigError(f"{source}: [planning] edge_dihedral_max_deg = {math.degrees(spec.edge_dihedral_max_rad):g} "
                          f"must be in [{EDGE_DIHEDRAL_RANGE_DEG[0]:g}, {EDGE_DIHEDRAL_RANGE_DEG[1]:g}]")
    if not (math.isfinite(spec.edge_min_length_mm) and spec.edge_min_length_mm > 0):
        raise ConfigError(f"{source}: [planning] edge_min_length_mm = {spec.edge_min_length_mm:g} must be > 0")
    if spec.patches != "auto" and not (isinstance(spec.patches, int) and spec.patches >= 1):
        raise ConfigError(f"{source}: [planning] patches = {spec.patches!r} must be an integer >= 1 or \"auto\"")
    return spec


def _parse_robot(t: _Table, base_dir: Path) -> RobotSpec:
    urdf = t.string("urdf", None)
    path = None
    if urdf is not None:
        path = Path(urdf)
        if not path.is_absolute():
            path = (base_dir / path).resolve()
    spec = RobotSpec(urdf=path, base_position_mm=t.vector("base_position_mm", (0.0, 0.0, 0.0)))
    t.close()
    return spec


def parse_scene(data: dict, source: str = "scene.toml", base_dir: Path | str = ".") -> Scene:
    """Validate a scene dict (as tomllib returns it). source names the file in messages; relative paths
    (mesh, urdf) are resolved against base_dir."""
    base_dir = Path(base_dir)
    top = _Table(data, source, "")
    name = top.string("name", required=True)
    if not name.strip() or any(c in name for c in "/\\"):
        raise top.fail("name", "must be a non-empty name without slashes")
    if not top.has("part"):
        raise ConfigError(f"{source}: [part] table is missing (it names the mesh to paint)")
    scene = Scene(
        name=name,
        source=source,
        part=_parse_part(top.table("part"), base_dir),
        gun=_parse_gun(top.table("gun"), base_dir),
        coating=_parse_coating(top.table("coating")),
        planning=_parse_planning(top.table("planning")),
        robot=_parse_robot(top.table("robot"), base_dir),
        base_dir=base_dir,
    )
    top.close()
    return scene


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file (the only function here that touches the disk)."""
    path = Path(path)
    if path.suffix.lower() in MESH_SUFFIXES + CAD_SUFFIXES:
        raise ConfigError(f"{path}: a mesh, not a scene file: `opl scene new {path}` writes a scene for it "
                          f"({path.with_suffix('.toml').name}), which `opl run` takes")
    data = read_toml_file(path, "scene")
    return parse_scene(data, source=path.name, base_dir=path.resolve().parent)


def read_toml_file(path: Path, what: str) -> dict:
    """The TOML table of a `what` file ("scene", "sweep"), or a one-line ConfigError naming the file (not
    found, a folder, binary, not valid TOML)."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: a folder, not a {what} file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path.name}: not a {what} file (binary, not TOML text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path.name}: not valid TOML ({exc})") from None
