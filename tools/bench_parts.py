"""Benchmark of `opl run` on third-party meshes nobody on the project made: a planner change judged on
parts it was never tuned on.

    .venv/bin/python tools/bench_parts.py [--parts NAME ...] [--timeout S] [--keep DIR] [--jobs N]
                                          [--strict-degenerate-faces]

The corpus is meshes shipped in the pybullet package's data folder (`pybullet_data.getDataPath()`,
installed with pybullet in .venv/). They are pybullet's, under its zlib licence; none is copied into this
repository: the bench reads them where pybullet installed them.

| part | mesh inside pybullet_data | what it is |
|---|---|---|
| husky_top_plate | husky/meshes/top_plate.stl | Clearpath Husky rover: top plate |
| husky_base | husky/meshes/base_link.stl | Clearpath Husky rover: chassis |
| husky_wheel | husky/meshes/wheel.stl | Clearpath Husky rover: treaded tyre |
| tray | tray/tray_textured4.obj | open tray (bottom and four walls) |
| duck | duck.obj | the COLLADA rubber duck |
| torus | torus/torus_textured.obj | torus |
| lego | lego/lego.obj | 2x2 lego brick |
| diff_carrier | differential/diff_carrier.stl | differential casting: carrier |
| diff_carrier_cover | differential/diff_carrier_cover.stl | differential casting: carrier cover |
| soccerball | soccerball.obj | soccer ball |
| mug | objects/mug.obj | mug with a handle |
| shape_sorter | toys/shape_sorter.obj | toy box with shaped holes |
| iiwa_link0 | kuka_iiwa/meshes/link_0.stl | KUKA iiwa base link (a cast housing) |
| laikago_chassis | laikago/chassis_zup_lores.obj | Laikago quadruped body shell (low-res) |

What it measures. Each part gets a minimal scene, written at bench time into a temporary folder (or
--keep DIR): [part] mesh (absolute path), units = "m", and a `scale` that brings the part's largest
extent to TARGET_EXTENT_MM (kept within EXTENT_RANGE_MM); no position (OPL places the part in front of
the robot, "auto"); [part.paint] view_point_mm above the robot (the faces turned toward it); the
gasparetto2010 gun at 200 mm; a 0.9 mm +-10 % film; the IRB 52 of robots/irb52/. No [planning] table:
the planner's defaults. Each scene runs as `opl run SCENE --out DIR --no-progress --no-recording` in a
fresh process (from the repository root) under a wall-clock timeout; a run that fails or times out gets a
row with the last line of its stderr and the bench goes on.

Columns, from each run's report.json (and the scene):
- faces: the mesh's faces; area: the area to paint, m^2 (report `faces.to_paint_area_mm2`; where a report
  lacks it, the sum of coating.csv's `area_mm2`, marked `*`, which covers every surface sample).
- within / below / above: % of the area to paint within +-tolerance of the target, below, above.
- TE: transfer efficiency, %. cycle: the cycle time, s.
- cyc/bnd: the cycle over the mass-balance bound target x area / gun flux (the shortest gun-on time that
  could lay the target film on the area with every sprayed mm^3 landing on it). The flux is the preset's
  `flux_mm3_s()`; the report's paint.sprayed_mm3 / gun_on_time_s is the same number.
- unr: unreachable strokes. q/v/a: trajectory samples over the joint position / velocity / acceleration
  limits.
- contacts: collision contacts within the report's margin (the arm with the part, the cell and itself).
- track: the largest tracking error, mm. wall: the run's wall time, s (start-up and outputs included).

The summary gives the median and minimum of "within" over the parts that ran, how many reach
GOOD_WITHIN, and how many runs are clean: no sample over a joint limit, no contact, and a tracking error
of at most CLEAN_TRACKING_MM.

--strict-degenerate-faces adds `drop_degenerate_faces = false` to every scene, so that OPL rejects a
mesh with zero-area faces (by default it leaves them out and the scenes hold only the keys above).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: part name -> mesh path inside pybullet_data (the docstring's table)
CORPUS = {
    "husky_top_plate": "husky/meshes/top_plate.stl",
    "husky_base": "husky/meshes/base_link.stl",
    "husky_wheel": "husky/meshes/wheel.stl",
    "tray": "tray/tray_textured4.obj",
    "duck": "duck.obj",
    "torus": "torus/torus_textured.obj",
    "lego": "lego/lego.obj",
    "diff_carrier": "differential/diff_carrier.stl",
    "diff_carrier_cover": "differential/diff_carrier_cover.stl",
    "soccerball": "soccerball.obj",
    "mug": "objects/mug.obj",
    "shape_sorter": "toys/shape_sorter.obj",
    "iiwa_link0": "kuka_iiwa/meshes/link_0.stl",
    "laikago_chassis": "laikago/chassis_zup_lores.obj",
}

TARGET_EXTENT_MM = 600.0
EXTENT_RANGE_MM = (400.0, 1000.0)
VIEW_POINT_MM = (0.0, 0.0, 1200.0)
GUN_PRESET = "gasparetto2010"
STANDOFF_MM = 200.0
TARGET_MM = 0.9
TOLERANCE = 0.10
URDF = ROOT / "robots" / "irb52" / "irb52.urdf"
OPL = ROOT / ".venv" / "bin" / "opl"
DEFAULT_TIMEOUT_S = 300.0
GOOD_WITHIN = 0.85
CLEAN_TRACKING_MM = 1.0


@dataclass
class Outcome:
    name: str
    scale: float
    wall_s: float
    report: dict | None = None
    painted_mm2: float | None = None
    area_from_csv: bool = False
    error: str | None = None


# ------------------------------------------------------------------------------------------- scenes


def data_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def largest_extent_m(mesh: Path) -> float:
    """The largest extent of the vertices the faces use, in the file's units (as OPL measures it)."""
    import numpy as np

    from opl.geometry.part import read_mesh

    raw = read_mesh(mesh)
    used = raw.vertices[np.unique(raw.faces)]
    return float(np.ptp(used, axis=0).max())


def part_scale(extent_m: float) -> float:
    """The scale that brings the largest extent to TARGET_EXTENT_MM, within EXTENT_RANGE_MM."""
    extent_mm = extent_m * 1000.0
    lo, hi = EXTENT_RANGE_MM
    scaled = min(max(TARGET_EXTENT_MM, lo), hi)
    return float(f"{scaled / extent_mm:.6g}")


def scene_text(name: str, mesh: Path, scale: float, strict_degenerate: bool) -> str:
    vx, vy, vz = VIEW_POINT_MM
    lines = [
        f'# bench_parts: {name}, pybullet_data mesh (zlib licence); written at bench time',
        f'name = "{name}"',
        "",
        "[part]",
        f'mesh = "{mesh}"',
        'units = "m"',
        f"scale = {scale!r}",
    ]
    if strict_degenerate:
        lines.append("drop_degenerate_faces = false")
    lines += [
        "",
        "[part.paint]",
        f"view_point_mm = [{vx!r}, {vy!r}, {vz!r}]",
        "",
        "[gun]",
        f'preset = "{GUN_PRESET}"',
        f"standoff_mm = {STANDOFF_MM!r}",
        "",
        "[coating]",
        f"target_mm = {TARGET_MM!r}",
        f"tolerance = {TOLERANCE:.2f}",
        "",
        "[robot]",
        f'urdf = "{URDF}"',
        "",
    ]
    return "\n".join(lines)


def write_scene(name: str, workdir: Path, strict_degenerate: bool) -> tuple[Path, float]:
    mesh = data_path() / CORPUS[name]
    scale = part_scale(largest_extent_m(mesh))
    path = workdir / f"{name}.toml"
    path.write_text(scene_text(name, mesh, scale, strict_degenerate))
    return path, scale


# ---------------------------------------------------------------------------------------------- runs


def last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1] if lines else "(no stderr)"


def run_opl(scene: Path, out: Path, timeout_s: float) -> tuple[int | None, str, float]:
    """(exit code or None on timeout, stderr, wall s) of `opl run` in its own process group."""
    cmd = [str(OPL), "run", str(scene), "--out", str(out), "--no-progress", "--no-recording"]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=timeout_s)
        return proc.returncode, err, time.perf_counter() - start
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # opl run's helper process too
        _, err = proc.communicate()
        return None, err, time.perf_counter() - start


def csv_area_mm2(out: Path) -> float:
    with open(out / "coating.csv", newline="") as fh:
        return sum(float(row["area_mm2"]) for row in csv.DictReader(fh))


def painted_area(report: dict, out: Path) -> tuple[float, bool]:
    """(area to paint mm^2, whether it came from coating.csv)."""
    area = report.get("faces", {}).get("to_paint_area_mm2")
    if area is None:
        area = report.get("thickness", {}).get("area_mm2")
    if area is not None:
        return float(area), False
    return csv_area_mm2(out), True


def bench_part(name: str, workdir: Path, timeout_s: float, strict_degenerate: bool) -> Outcome:
    try:
        scene, scale = write_scene(name, workdir, strict_degenerate)
    except Exception as exc:  # an unreadable mesh is a row, not the end of the bench
        return Outcome(name, float("nan"), 0.0, error=f"scene: {type(exc).__name__}: {exc}")
    out = workdir / name
    code, err, wall = run_opl(scene, out, timeout_s)
    if code is None:
        return Outcome(name, scale, wall, error=f"timeout after {timeout_s:g} s: {last_line(err)}")
    if code != 0:
        return Outcome(name, scale, wall, error=f"exit {code}: {last_line(err)}")
    try:
        report = json.loads((out / "report.json").read_text())
        area, from_csv = painted_area(report, out)
    except (OSError, ValueError, KeyError) as exc:
        return Outcome(name, scale, wall, error=f"report: {type(exc).__name__}: {exc}")
    return Outcome(name, scale, wall, report=report, painted_mm2=area, area_from_csv=from_csv)


# -------------------------------------------------------------------------------------------- figures


def gun_flux_mm3_s() -> float:
    from opl.gun.models import gun_preset

    return float(gun_preset(GUN_PRESET).flux_mm3_s())


def figures(o: Outcome, flux: float) -> dict:
    r = o.report
    th, sampled = r["thickness"], r["joints"]["sampled"]
    bound_s = TARGET_MM * o.painted_mm2 / flux
    return {
        "faces": r["faces"]["total"],
        "area_m2": o.painted_mm2 / 1e6,
        "within": th["within_tolerance_area_fraction"],
        "below": th["below_tolerance_area_fraction"],
        "above": th["above_tolerance_area_fraction"],
        "te": r["paint"]["transfer_efficiency"],
        "cycle_s": r["cycle_time_s"],
        "cycle_over_bound": r["cycle_time_s"] / bound_s if bound_s > 0 else float("nan"),
        "unreachable": len(r["unreachable_strokes"]),
        "over_v": sampled["samples_over_velocity_limit"],
        "over_a": sampled["samples_over_acceleration_limit"],
        "over_q": sampled.get("samples_over_position_limit", 0),
        "contacts": r["collisions"]["count"],
        "track_mm": r["tracking_error"]["max_mm"],
    }


HEADER = (f"{'part':<19} {'scale':>8} {'faces':>6} {'area m2':>8} {'within':>7} {'below':>6} {'above':>6} "
          f"{'TE':>5} {'cycle':>6} {'cyc/bnd':>7} {'unr':>4} {'q/v/a':>7} {'contacts':>8} {'track':>7} "
          f"{'wall':>6}")


def row_text(o: Outcome, f: dict) -> str:
    area = f"{f['area_m2']:.3f}" + ("*" if o.area_from_csv else " ")
    va = f"{f['over_q']}/{f['over_v']}/{f['over_a']}"
    return (f"{o.name:<19} {o.scale:>8.4g} {f['faces']:>6} {area:>8} {100 * f['within']:>6.1f}% "
            f"{100 * f['below']:>5.1f}% {100 * f['above']:>5.1f}% {100 * f['te']:>4.1f}% {f['cycle_s']:>6.1f} "
            f"{f['cycle_over_bound']:>7.2f} {f['unreachable']:>4} {va:>7} {f['contacts']:>8} "
            f"{f['track_mm']:>7.3f} {o.wall_s:>6.1f}")


def failed_text(o: Outcome) -> str:
    return f"{o.name:<19} {o.scale:>8.4g} FAILED after {o.wall_s:.1f} s: {o.error}"


def is_clean(f: dict) -> bool:
    return f["over_q"] == 0 and f["over_v"] == 0 and f["over_a"] == 0 and f["contacts"] == 0 and f["track_mm"] <= CLEAN_TRACKING_MM


def summary_lines(ran: list[dict], failed: int) -> list[str]:
    lines = [f"parts: {len(ran) + failed} ({len(ran)} ran, {failed} failed)"]
    if not ran:
        return lines
    within = [f["within"] for f in ran]
    good = sum(w >= GOOD_WITHIN for w in within)
    clean = sum(is_clean(f) for f in ran)
    lines += [
        f"within +-{TOLERANCE:.0%}: median {100 * statistics.median(within):.1f} %, "
        f"minimum {100 * min(within):.1f} %",
        f"parts at >= {GOOD_WITHIN:.0%} within: {good} of {len(ran)}",
        f"clean runs (0 samples over joint limits, 0 contacts, tracking error <= {CLEAN_TRACKING_MM:g} mm): "
        f"{clean} of {len(ran)}",
    ]
    return lines


def print_table(outcomes: list[Outcome], flux: float) -> None:
    print(HEADER)
    ran, failed, csv_marked = [], 0, False
    for o in outcomes:
        if o.report is None:
            failed += 1
            print(failed_text(o))
            continue
        f = figures(o, flux)
        ran.append(f)
        csv_marked |= o.area_from_csv
        print(row_text(o, f))
    if csv_marked:
        print("* area from coating.csv (sum of area_mm2 over every surface sample)")
    print(f"gun {GUN_PRESET}: flux {flux:.1f} mm^3/s; target {TARGET_MM:g} mm +-{TOLERANCE:.0%}")
    print("\n".join(summary_lines(ran, failed)))


# ---------------------------------------------------------------------------------------------- main


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="bench_parts", description=__doc__.split("\n")[0])
    parser.add_argument("--parts", nargs="+", metavar="NAME", help=f"a subset (default all: {' '.join(CORPUS)})")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help=f"wall-clock limit per part, s (default {DEFAULT_TIMEOUT_S:g})")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the scenes and outputs in DIR")
    parser.add_argument("--jobs", type=int, default=1, metavar="N", help="parts run at once (default 1)")
    parser.add_argument("--strict-degenerate-faces", action="store_true",
                        help="add drop_degenerate_faces = false to every scene (reject zero-area faces)")
    args = parser.parse_args(argv)
    unknown = [p for p in args.parts or () if p not in CORPUS]
    if unknown:
        parser.error(f"unknown part {unknown[0]!r} (known: {', '.join(CORPUS)})")
    if args.jobs < 1 or args.timeout <= 0:
        parser.error("--jobs and --timeout must be positive")
    return args


def run_all(names: list[str], workdir: Path, args: argparse.Namespace) -> list[Outcome]:
    def one(name: str) -> Outcome:
        o = bench_part(name, workdir, args.timeout, args.strict_degenerate_faces)
        state = "ok" if o.error is None else "FAILED"
        print(f"  {name}: {state} in {o.wall_s:.1f} s", file=sys.stderr, flush=True)
        return o

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        return list(pool.map(one, names))


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    names = args.parts or list(CORPUS)
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        workdir = args.keep.resolve()
    else:
        workdir = Path(tempfile.mkdtemp(prefix="bench_parts_"))
    try:
        outcomes = run_all(names, workdir, args)
        print_table(outcomes, gun_flux_mm3_s())
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
