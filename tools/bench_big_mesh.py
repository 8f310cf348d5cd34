"""Benchmark: the shipped chair at finer triangulations (13 k, 52 k, 210 k, 840 k faces: the same shape
subdivided 0-3 times, as fine as a CAD export), each run end to end as `opl run` in a fresh process.
Prints faces, wall time and its ratio to the 13 k chair's, the peak resident memory of all of the run's
processes together (sampled every 50 ms), the film within tolerance and the contacts.

    .venv/bin/python tools/bench_big_mesh.py [--levels 0 1 2 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
import trimesh

ROOT = Path(__file__).resolve().parents[1]


def subdivided_scene(folder: Path, level: int) -> tuple[Path, int]:
    """A copy of scenes/chair.toml whose mesh is the chair subdivided `level` times (groups kept; level 0
    is the shipped mesh itself)."""
    if level == 0:
        return ROOT / "scenes" / "chair.toml", len(trimesh.load(ROOT / "scenes" / "chair.obj", force="mesh").faces)
    mesh = trimesh.load(ROOT / "scenes" / "chair.obj", force="scene", split_object=True, group_material=False)
    parts = {}
    for name, geom in mesh.geometry.items():
        v, f = geom.vertices, geom.faces
        for _ in range(level):
            v, f = trimesh.remesh.subdivide(v, f)
        parts[name] = trimesh.Trimesh(v, f, process=False)
    path = folder / f"chair_{level}.obj"
    out = []
    offset = 1
    faces = 0
    for name, m in parts.items():
        out.append(f"o {name}")
        out.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in m.vertices)
        out.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in m.faces)
        offset += len(m.vertices)
        faces += len(m.faces)
    path.write_text("\n".join(out) + "\n")
    text = (ROOT / "scenes" / "chair.toml").read_text()
    text = text.replace('mesh = "chair.obj"', f'mesh = "{path.as_posix()}"')
    text = text.replace('urdf = "../robots/', f'urdf = "{(ROOT / "robots").as_posix()}/')
    scene = folder / f"chair_{level}.toml"
    scene.write_text(text)
    return scene, faces


def run_measured(scene: Path, out: Path) -> tuple[float, float, int]:
    """(wall s, peak RSS of the process tree in MB, exit code) of `opl run scene`."""
    start = time.perf_counter()
    proc = subprocess.Popen([str(ROOT / ".venv" / "bin" / "opl"), "run", str(scene), "--out", str(out),
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    top = psutil.Process(proc.pid)
    peak = 0
    while proc.poll() is None:
        try:
            tree = [top, *top.children(recursive=True)]
            peak = max(peak, sum(p.memory_info().rss for p in tree if p.is_running()))
        except psutil.Error:
            pass
        time.sleep(0.05)
    return time.perf_counter() - start, peak / 2**20, proc.returncode


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=int, nargs="+", default=[0, 1, 2, 3])
    args = parser.parse_args(argv)
    print(f"{'faces':>8} {'wall_s':>7} {'x_13k':>6} {'peak_MB':>8} {'within':>7} {'contacts':>8}")
    base = None
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for level in args.levels:
            scene, faces = subdivided_scene(folder, level)
            wall, peak, rc = run_measured(scene, folder / f"out_{level}")
            if rc != 0:
                print(f"{faces:>8} run failed (exit {rc})")
                continue
            report = json.loads((folder / f"out_{level}" / "report.json").read_text())
            base = wall if base is None and level == 0 else base
            ratio = f"{wall / base:.2f}" if base else "-"
            print(f"{faces:>8} {wall:7.1f} {ratio:>6} {peak:8.0f} "
                  f"{report['thickness']['within_tolerance_area_fraction']:7.1%} {report['collisions']['count']:>8}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
