"""CAD parts (STEP, IGES) tessellated by OpenCASCADE through cascadio, read back as a trimesh scene.

cascadio turns the B-rep into a GLB in memory; trimesh reads the GLB. The file's own length unit is
applied by OpenCASCADE's reader (a part drawn in inches comes out its true size) and a GLB is in metres,
so the scene's vertices are metres whatever the file said. The tessellation tolerances are OpenCASCADE's:
the largest distance between a triangle and the surface (in mm: the reader works in millimetres) and the
largest angle between the normals of neighbouring triangles. It is run single-threaded: the result does
not depend on the thread count, and no thread pool outlives the call in a process that forks later.
"""

from __future__ import annotations

import io
import os
import re
import sys
import tempfile
from pathlib import Path

import trimesh

from opl.errors import GeometryError

#: File suffix -> cascadio's file type.
CAD_TYPES = {".step": "step", ".stp": "step", ".iges": "iges", ".igs": "iges"}
#: The GLB's length unit in mm.
GLB_UNIT_MM = 1000.0
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _quietly(call):
    """(call(), text): run call with the process's stdout and stderr (the C++ library prints its
    diagnostics there) going to a temporary file, and return what it printed."""
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as sink:
        saved = os.dup(1), os.dup(2)
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            result = call()
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        sink.seek(0)
        text = _ANSI.sub("", sink.read().decode("utf-8", errors="replace"))
    return result, text


def read_cad(path: Path, linear_tolerance_mm: float, angular_tolerance_rad: float) -> trimesh.Scene:
    """The CAD file tessellated (module docstring) as a trimesh Scene in metres, unprocessed. A file
    OpenCASCADE cannot read, or one without a surface, is a GeometryError naming it."""
    kind = CAD_TYPES[path.suffix.lower()]
    try:
        import cascadio
    except ImportError:
        raise GeometryError(f"{path.name}: reading {kind.upper()} files needs cascadio "
                            f"(pip install cascadio)") from None
    data = path.read_bytes()
    glb, said = _quietly(lambda: cascadio.load(data, file_type=kind, tol_linear=float(linear_tolerance_mm),
                                               tol_angular=float(angular_tolerance_rad), tol_relative=False,
                                               merge_primitives=True, use_parallel=False))
    if not glb:
        lines = [ln.strip(" *") for ln in said.splitlines() if ln.strip(" *")]
        why = f" (OpenCASCADE: {lines[0]})" if lines else ""
        raise GeometryError(f"{path.name}: cannot read the {kind.upper()} file{why}")
    try:
        scene = trimesh.load(io.BytesIO(glb), file_type="glb", force="scene", process=False)
    except Exception as exc:  # a GLB cascadio wrote but trimesh cannot parse: still the file's problem
        raise GeometryError(f"{path.name}: cannot read the tessellated {kind.upper()} file "
                            f"({type(exc).__name__}: {exc})") from None
    return scene
