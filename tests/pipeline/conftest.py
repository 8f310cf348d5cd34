"""A small panel scene (400 x 300 mm) in a temporary folder, run once per test session."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from opl.cli import main

SCENE = """name = "small"

[part]
mesh = "small.obj"
units = "mm"
position_mm = [1150.0, 0.0, 1150.0]
rotation_deg = [0.0, -90.0, 0.0]

[gun]
preset = "gasparetto2010"
standoff_mm = 200.0

[coating]
target_mm = 0.9
tolerance = 0.1

[planning]
segmentation = "planar"
patches = 1
seed = 3
home_mm = [750.0, 0.0, 1150.0]

[robot]
urdf = "{urdf}"
"""


def write_small_scene(folder: Path, **replace) -> Path:
    """A 300 x 400 mm flat panel (10 mm grid) facing the robot, and its scene file."""
    folder.mkdir(parents=True, exist_ok=True)
    u, v = np.meshgrid(np.linspace(-150, 150, 31), np.linspace(-200, 200, 41), indexing="ij")
    verts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    i, j = np.meshgrid(np.arange(30), np.arange(40), indexing="ij")
    a = (i * 41 + j).ravel()
    faces = np.concatenate([np.column_stack([a, a + 41, a + 42]), np.column_stack([a, a + 42, a + 1])])
    trimesh.Trimesh(verts, faces, process=False).export(folder / "small.obj")
    urdf = Path(__file__).resolve().parents[2] / "robots" / "irb52" / "irb52.urdf"
    text = SCENE.format(urdf=urdf)
    for old, new in replace.items():
        text = text.replace(old, new)
    path = folder / "small.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="session")
def small_scene(tmp_path_factory) -> Path:
    return write_small_scene(tmp_path_factory.mktemp("scene"))


@pytest.fixture(scope="session")
def small_run(small_scene, tmp_path_factory) -> Path:
    """Output folder of `opl run` on the small scene."""
    out = tmp_path_factory.mktemp("run") / "out"
    assert main(["run", str(small_scene), "--out", str(out), "--no-progress"]) == 0
    return out


def run_patched(scene: Path, out: Path, patch: str):
    """`opl run scene --out out` in a fresh process (so with its helper, whatever OPL_HELPER says here),
    after the Python lines `patch` (which break or spy on a piece); returns the CompletedProcess."""
    import os
    import subprocess
    import sys

    script = (f"{patch}\nimport sys\nfrom opl.cli import main\n"
              f"sys.exit(main(['run', {str(scene)!r}, '--out', {str(out)!r}, '--no-progress']))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPL_HELPER"}
    return subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
