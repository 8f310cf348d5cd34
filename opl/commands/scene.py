"""`opl scene new MESH [--out SCENE.toml]`: a minimal, commented scene for a mesh, which runs as it is."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from opl.errors import ConfigError
from opl.scene import CAD_SUFFIXES, MESH_SUFFIXES, STEP_ANGULAR_TOLERANCE_DEG, STEP_LINEAR_TOLERANCE_MM

#: What `opl scene new` takes: meshes, and CAD files that loading tessellates.
PART_SUFFIXES = MESH_SUFFIXES + CAD_SUFFIXES

#: A mesh whose largest extent is below this number is taken to be in metres: as millimetres it would be
#: a part smaller than the gun's footprint, and as metres it is what a paint robot paints.
METRES_BELOW = 20.0

TEMPLATE = """\
# A scene for {mesh_name}, written by `opl scene new`: a minimal scene that runs as it is
# (`opl run {scene_name}`). Every key of a scene is in the README's "Scenes" section.
name = "{name}"

[part]
mesh = "{mesh}"
{units}{degenerate}
position_mm = "auto"        # in front of the robot, where it reaches the most of the faces to paint;
                            # give [x, y, z] to place it yourself
# rotation_deg = [0.0, 0.0, 0.0]   # turn it first (extrinsic x, then y, then z)

[part.paint]
view_point_mm = [0.0, 0.0, 1200.0]   # paint the faces turned toward the robot (its shoulder)

[gun]
preset = "gasparetto2010"
standoff_mm = 200.0

[coating]
target_mm = 0.9
tolerance = 0.10

[robot]
urdf = "{urdf}"
"""


def add_parser(sub) -> None:
    p = sub.add_parser("scene", help="scene files: `opl scene new MESH` writes one for a mesh")
    verbs = p.add_subparsers(dest="verb", required=True)
    new = verbs.add_parser("new", help="write a minimal, commented scene for a mesh that runs as it is")
    new.add_argument("mesh", help=f"the part's mesh or CAD file ({', '.join(PART_SUFFIXES)})")
    new.add_argument("--out", help="scene file to write (default: the mesh's name with .toml, beside it)")
    new.add_argument("--force", action="store_true", help="overwrite an existing scene file")
    p.set_defaults(run=run)


def guess_units(largest_extent: float) -> tuple[str, str]:
    """("m" or "mm", why) from the mesh's largest extent in its own units."""
    if largest_extent < METRES_BELOW:
        return "m", (f"guessed: the largest extent is {largest_extent:.4g}, which as metres is "
                     f"{largest_extent * 1000:.0f} mm")
    return "mm", f"guessed: the largest extent is {largest_extent:.4g} (mm)"


def scene_text(mesh_path: Path, scene_path: Path) -> tuple[str, str]:
    """The scene file's text for the mesh and where the scene goes, and the units line's note."""
    from opl.geometry.part import degenerate_faces, read_mesh
    from opl.robot.model import URDF_PATH

    raw = read_mesh(mesh_path)
    extent = float(np.ptp(np.asarray(raw.vertices, dtype=float), axis=0).max()) if len(raw.vertices) else 0.0
    if not extent > 0:
        raise ConfigError(f"{mesh_path}: the mesh has no extent (no vertices, or all at one point)")
    if mesh_path.suffix.lower() in CAD_SUFFIXES:
        kind = mesh_path.suffix.lower()[1:].upper()
        why = f"from the {kind} file itself: {extent:.4g} mm largest extent"
        units = (f"# no units key: the {kind} file carries its own length unit, applied on loading\n"
                 f"# step_linear_tolerance_mm = {STEP_LINEAR_TOLERANCE_MM:g}    # tessellation: the largest distance "
                 f"from the surface\n"
                 f"# step_angular_tolerance_deg = {STEP_ANGULAR_TOLERANCE_DEG:g}  # and between neighbouring "
                 f"triangles' normals")
    else:
        unit, why = guess_units(extent)
        units = f'units = "{unit}"                # {why}'
    zero = int(degenerate_faces(raw.vertices, raw.faces).sum())
    # the default, written out where it acts so that the scene says what loading does to this mesh
    degenerate = (f"\ndrop_degenerate_faces = true   # the default: the mesh's {zero} zero-area face(s) are "
                  f"left out (false: reject the mesh)" if zero else "")
    base = scene_path.resolve().parent

    def where(path: Path) -> str:  # relative to the scene where that stays short, else absolute
        rel = Path(os.path.relpath(path.resolve(), base))
        return (rel if rel.parts[:3] != ("..", "..", "..") else path.resolve()).as_posix()

    text = TEMPLATE.format(
        mesh_name=mesh_path.name, scene_name=scene_path.name, name=mesh_path.stem,
        mesh=where(mesh_path), units=units, degenerate=degenerate,
        urdf=where(URDF_PATH))
    return text, why


def run(args) -> int:
    from opl.io.atomic import atomic_open

    mesh = Path(args.mesh)
    if mesh.suffix.lower() not in PART_SUFFIXES:
        raise ConfigError(f"{mesh}: not a mesh OPL reads (want one of {', '.join(PART_SUFFIXES)})")
    if not mesh.is_file():
        raise ConfigError(f"{mesh}: mesh file not found")
    out = Path(args.out) if args.out else mesh.with_suffix(".toml")
    if out.suffix.lower() != ".toml":
        raise ConfigError(f"--out {out}: a scene file ends in .toml")
    if out.exists() and not args.force:
        raise ConfigError(f"--out {out}: exists (pass --force to overwrite it)")
    text, why = scene_text(mesh, out)
    with atomic_open(out, "w") as fh:
        fh.write(text)
    print(f"opl scene new: wrote {out} (units {why}); run it with `opl run {out}`")
    return 0
