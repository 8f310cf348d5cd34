#!/usr/bin/env python3
"""Benchmark the film engine (opl.coating.engine) against a straightforward per-pose numpy loop.

The loop evaluates `deposition_rate` for every sample at every quadrature pose (the engine's own
sub-steps, so both integrate the same sum) with no culling and no occlusion. Scenes:

- panel: a flat 1000 x 600 mm panel, zig-zag raster of 5 strokes at 120 mm spacing, 90 mm/s,
  100 mm overrun, gun off in the semicircular turns, a 250 Hz execution record (~67 s of spraying);
- seat: the paper's cushion (MODELS.md section 1, read in cm: 400 x 500 mm, ~60 mm of height) with a
  450 mm backrest tilted back 15 deg and curved in plan; one coat of 5 strokes at 110 mm spacing over the
  cushion and 4 at 110 mm over the backrest, the gun along the local normal at 200 mm standoff,
  90 mm/s, 250 Hz (~60 s of spraying). The backrest shadows the cushion, so rays are cast here.

Prints sample and pose counts, CPU and wall times (the engine's best of --repeat runs; CPU time is the
fairer figure on a shared machine), speed ratios, the largest film differences, the paint balance, and
ray-cast speeds (wall) for Embree (occlusion query), trimesh `intersects_first` and PyBullet. Also a loop
over every sprayed interval of the execution log (what a naive loop over the 250 Hz record does: it
evaluates ~13x more poses than the engine's merged quadrature).

Run: .venv/bin/python tools/bench_coating.py [--repeat N] [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

# one BLAS thread, as `opl` runs (opl.cli): OpenBLAS's threads on the engine's small batched products only
# add CPU time, which is what this bench compares
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from opl.coating.engine import simulate_coating  # noqa: E402
from opl.coating.occluders import BulletOccluder, EmbreeOccluder, TrimeshOccluder  # noqa: E402
from opl.coating.quadrature import spray_quadrature  # noqa: E402
from opl.coating.record import SprayRecord  # noqa: E402
from opl.gun.deposition import deposition_rate, gun_frame  # noqa: E402
from opl.gun.models import GUN_PRESETS  # noqa: E402
from opl.geometry.curvature import PAPER_CUSHION_PARAMS, rational_surface  # noqa: E402
from opl.geometry.samples import max_edge_for_gun, sample_surface  # noqa: E402

GUN = GUN_PRESETS["gasparetto2010"]
RATE_HZ = 250.0
SPEED = 90.0
STANDOFF = GUN.standoff_mm


# ------------------------------------------------------------------------------------------------ scenes


def grid_mesh(points: np.ndarray, outward: np.ndarray) -> trimesh.Trimesh:
    """Triangulate an (nu, nv, 3) grid of points; wind the faces so the mean normal is along `outward`."""
    nu, nv, _ = points.shape
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    mesh = trimesh.Trimesh(points.reshape(-1, 3), faces, process=False)
    if np.dot(mesh.face_normals.mean(axis=0), outward) < 0:
        mesh = trimesh.Trimesh(points.reshape(-1, 3), faces[:, ::-1], process=False)
    return mesh


def stroke_poses(points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apex positions and frames for a stroke through surface points (n, 3) with unit normals (n, 3):
    the gun at standoff along the normal, its y axis along the motion."""
    apex = points + STANDOFF * normals
    motion = np.gradient(apex, axis=0)
    frames = []
    for n, m in zip(normals, motion):
        z = -n
        y = m - np.dot(m, z) * z
        y /= np.linalg.norm(y)
        frames.append(np.column_stack([np.cross(y, z), y, z]))
    return apex, np.array(frames)


def resample(path: np.ndarray, speed: float) -> np.ndarray:
    """Parameters in [0, 1] of points spaced speed / RATE_HZ along a densely sampled path (n, 3)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(math.ceil(s[-1] / (speed / RATE_HZ))) + 1)
    return np.interp(np.linspace(0, s[-1], n), s, np.linspace(0.0, 1.0, len(path)))


def assemble(strokes: list[tuple[np.ndarray, np.ndarray]], turns: list | None = None) -> SprayRecord:
    """Chain strokes (apex (n, 3), frames (n, 3, 3)) at SPEED with the gun on; between strokes the gun is
    off and moves along `turns[i]` (apex points) or straight, at SPEED, keeping the last frame."""
    t, p, r, on = [], [], [], []
    clock = 0.0
    dt = 1.0 / RATE_HZ
    for i, (apex, frames) in enumerate(strokes):
        for a, f in zip(apex, frames):
            t.append(clock), p.append(a), r.append(f), on.append(True)
            clock += dt
        on[-1] = False
        if i + 1 < len(strokes):
            path = turns[i] if turns else np.linspace(apex[-1], strokes[i + 1][0][0], 50)
            u = resample(path, SPEED)[1:-1]
            k = np.linspace(0.0, 1.0, len(path))
            for a in np.stack([np.interp(u, k, path[:, j]) for j in range(3)], axis=1):
                t.append(clock), p.append(a), r.append(frames[-1]), on.append(False)
                clock += dt
    return SprayRecord(np.array(t), np.array(p), np.array(r), np.array(on))


def panel_scene():
    mesh = trimesh.Trimesh([[0, 0, 0], [1000, 0, 0], [1000, 600, 0], [0, 600, 0]], [[0, 1, 2], [0, 2, 3]])
    strokes, turns = [], []
    ys = np.arange(60.0, 600.0, 120.0)
    for i, y in enumerate(ys):
        x = np.arange(-100.0, 1100.0 + 1e-9, SPEED / RATE_HZ)
        if i % 2:
            x = x[::-1]
        pts = np.column_stack([x, np.full_like(x, y), np.zeros_like(x)])
        strokes.append(stroke_poses(pts, np.tile([0.0, 0.0, 1.0], (len(x), 1))))
        if i + 1 < len(ys):
            end = strokes[-1][0][-1]
            ang = np.linspace(0, np.pi, 200)
            side = 1.0 if i % 2 == 0 else -1.0
            turns.append(end + np.column_stack([side * 60 * np.sin(ang), 60 - 60 * np.cos(ang), 0 * ang]))
    return mesh, assemble(strokes, turns)


def cushion(x_mm, y_mm):
    return 10.0 * rational_surface(PAPER_CUSHION_PARAMS, x_mm / 10.0, y_mm / 10.0) - 330.0


def cushion_normal(x, y, h=0.01):
    fx = (cushion(x + h, y) - cushion(x - h, y)) / (2 * h)
    fy = (cushion(x, y + h) - cushion(x, y - h)) / (2 * h)
    n = np.stack([-fx, -fy, np.ones_like(fx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


BACK_TILT = math.radians(15.0)


def backrest(x, s):
    """Backrest point at lateral x and height s along it: tilted back, dished by 30 mm in plan."""
    dish = 30.0 * (1.0 - ((x - 250.0) / 200.0) ** 2)
    return np.stack([x, 560.0 + s * math.sin(BACK_TILT) + dish, 20.0 + s * math.cos(BACK_TILT)], axis=-1)


def backrest_normal(x, s, h=0.01):
    du = (backrest(x + h, s) - backrest(x - h, s)) / (2 * h)
    dv = (backrest(x, s + h) - backrest(x, s - h)) / (2 * h)
    n = np.cross(dv, du)  # faces -y (towards the seat)
    n = n * np.sign(-n[..., 1:2])
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def seat_scene():
    x, y = np.meshgrid(np.linspace(50, 450, 41), np.linspace(50, 550, 51), indexing="ij")
    seat = grid_mesh(np.stack([x, y, cushion(x, y)], axis=-1), np.array([0.0, 0.0, 1.0]))
    x, s = np.meshgrid(np.linspace(50, 450, 41), np.linspace(0, 450, 46), indexing="ij")
    back = grid_mesh(backrest(x, s), np.array([0.0, -1.0, 0.3]))
    mesh = trimesh.util.concatenate([seat, back])
    strokes = []
    for i, yy in enumerate(np.arange(100.0, 550.0, 110.0)):  # cushion: strokes along x
        xs = np.linspace(-50, 550, 601)
        ys = np.full_like(xs, yy)
        pts = np.stack([xs, ys, cushion(xs, ys)], axis=-1)
        u = resample(pts + STANDOFF * cushion_normal(xs, ys), SPEED)
        xs = -50 + 600 * u
        if i % 2:
            xs = xs[::-1]
        ys = np.full_like(xs, yy)
        strokes.append(stroke_poses(np.stack([xs, ys, cushion(xs, ys)], -1), cushion_normal(xs, ys)))
    for i, ss in enumerate(np.arange(60.0, 450.0, 110.0)):  # backrest: horizontal strokes
        xs = np.linspace(-50, 550, 601)
        pts = backrest(xs, np.full_like(xs, ss))
        u = resample(pts + STANDOFF * backrest_normal(xs, np.full_like(xs, ss)), SPEED)
        xs = -50 + 600 * u
        if i % 2 == 0:
            xs = xs[::-1]
        sv = np.full_like(xs, ss)
        strokes.append(stroke_poses(backrest(xs, sv), backrest_normal(xs, sv)))
    return mesh, assemble(strokes)


# ------------------------------------------------------------------------------------------------ runs


def baseline(gun, samples, record, occluder=None):
    """The straightforward loop over the engine's quadrature poses; with an occluder, a ray for every
    (pose, sample) with paint. Returns (film, rays cast)."""
    quad = spray_quadrature(gun, record)
    film = np.zeros(samples.count)
    rays = 0
    for j in range(quad.count):
        rate = deposition_rate(gun, quad.apex_mm[j], quad.frames[j], samples.points_mm, samples.normals)
        if occluder is not None:
            hit = np.flatnonzero(rate > 0)
            rays += len(hit)
            rate[hit[occluder.blocked(np.repeat(quad.apex_mm[j][None], len(hit), 0), samples.points_mm[hit])]] = 0.0
        film += rate * quad.weights_s[j]
    return film, rays


def log_loop(gun, samples, record):
    """The straightforward loop over the execution log: one pose per gun-on interval, at its midpoint."""
    rot = Rotation.from_matrix(record.frames)
    film = np.zeros(samples.count)
    t, p = record.times_s, record.apex_mm
    for i in np.flatnonzero(record.gun_on[:-1] & (np.diff(t) > 0)):
        frame = (rot[i] * Rotation.from_rotvec(0.5 * (rot[i].inv() * rot[i + 1]).as_rotvec())).as_matrix()
        apex = 0.5 * (p[i] + p[i + 1])
        film += deposition_rate(gun, apex, frame, samples.points_mm, samples.normals) * (t[i + 1] - t[i])
    return film


def timed(fn, repeat=1):
    """(best CPU time, best wall time, result) over repeat runs."""
    cpu = wall = math.inf
    out = None
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        cpu, wall = min(cpu, time.process_time() - c0), min(wall, time.perf_counter() - w0)
    return cpu, wall, out


def bench_scene(name, mesh, record, repeat, with_log_loop):
    samples = sample_surface(mesh, max_edge_for_gun(GUN))
    quad = spray_quadrature(GUN, record)
    on = int(record.gun_on[:-1].sum())
    print(f"\n== {name}: {len(mesh.faces)} faces -> {samples.count} samples ({samples.max_edge_mm:.2f} mm edges); "
          f"record {len(record.times_s)} samples at {RATE_HZ:.0f} Hz, {on} sprayed intervals, "
          f"{record.gun_on_time_s:.1f} s sprayed; {quad.count} quadrature poses (step {quad.step_mm:.2f} mm)")
    cpu_b, wall_b, (ref, _) = timed(lambda: baseline(GUN, samples, record))
    occ = EmbreeOccluder(mesh.vertices, mesh.faces)
    cpu_bo, wall_bo, (ref_occ, loop_rays) = timed(lambda: baseline(GUN, samples, record, occ))
    cpu_f, wall_f, fast = timed(lambda: simulate_coating(GUN, samples, record, occlusion=None), repeat)
    cpu_o, wall_o, full = timed(lambda: simulate_coating(GUN, samples, record), repeat)
    exact = simulate_coating(GUN, samples, record, occlusion_step_mm=0.0)
    peak = ref.max()

    def diff(a, b):
        d = np.abs(a - b).max()
        return f"max |film difference| {d:.1e} mm ({d / peak:.1e} of the peak {peak:.3f} mm)"

    print("CPU s (wall s); best of the runs")
    print(f"  loop over quadrature poses, no occlusion     {cpu_b:7.3f} ({wall_b:7.3f})")
    print(f"  engine, no occlusion                         {cpu_f:7.3f} ({wall_f:7.3f})  speed ratio {cpu_b / cpu_f:5.1f}x  "
          f"{diff(fast.thickness_mm, ref)}")
    print(f"  loop over quadrature poses + a ray per paint {cpu_bo:7.3f} ({wall_bo:7.3f})  "
          f"rays cast {loop_rays}")
    print(f"  engine with occlusion (embree)               {cpu_o:7.3f} ({wall_o:7.3f})  speed ratio {cpu_bo / cpu_o:5.1f}x  "
          f"{diff(full.thickness_mm, ref_occ)}; rays cast {full.rays_cast} "
          f"(every pose: {exact.rays_cast}, {diff(exact.thickness_mm, ref_occ)})")
    print(f"  shadows remove {1 - full.deposited_mm3 / fast.deposited_mm3:.2%} of the deposited paint")
    if with_log_loop:
        cpu_l, wall_l, logf = timed(lambda: log_loop(GUN, samples, record))
        print(f"  loop over every sprayed log interval         {cpu_l:7.3f} ({wall_l:7.3f})  ratio to the engine: "
              f"{cpu_l / cpu_f:5.1f}x without occlusion, {cpu_l / cpu_o:5.1f}x with; {diff(fast.thickness_mm, logf)}")
    print(f"  paint balance: sprayed {full.sprayed_mm3:.0f} mm^3, deposited {full.deposited_mm3:.0f} mm^3, "
          f"transfer efficiency {full.transfer_efficiency:.3f}; mean film {full.statistics().mean_mm * 1000:.0f} um")
    return samples, quad


def bench_balance():
    samples = sample_surface(
        trimesh.Trimesh([[-800, -800, 0], [800, -800, 0], [800, 800, 0], [-800, 800, 0]], [[0, 1, 2], [0, 2, 3]]),
        max_edge_for_gun(GUN),
    )
    t = np.linspace(0.0, 4.0, 201)
    apex = np.column_stack([np.zeros_like(t), -180 + 90 * t, np.full_like(t, STANDOFF)])
    tilt = math.radians(25.0)
    frame = gun_frame(np.array([0.0, math.sin(tilt), -math.cos(tilt)]))
    rec = SprayRecord(t, apex, np.repeat(frame[None], len(t), 0), np.ones(len(t), dtype=bool))
    c = simulate_coating(GUN, samples, rec)
    print(f"\n== balance: a 25 deg tilted stroke over a 1600 x 1600 mm plane that catches the whole cone: "
          f"deposited / sprayed - 1 = {c.deposited_mm3 / c.sprayed_mm3 - 1:+.2e}")


def bench_rays(samples, quad, mesh, n_rays=200_000):
    rng = np.random.default_rng(1)
    apex = quad.apex_mm[rng.integers(0, quad.count, n_rays)]
    target = samples.points_mm[rng.integers(0, samples.count, n_rays)]
    print(f"\n== ray casts: {n_rays} segments apex -> sample on the seat ({len(mesh.faces)} triangles)")
    results = {}
    for name, make in (
        ("embree occlusion query (embreex)", lambda: EmbreeOccluder(mesh.vertices, mesh.faces)),
        ("trimesh intersects_first + hit distance", lambda: TrimeshOccluder(mesh.vertices, mesh.faces)),
        ("pybullet rayTestBatch, 1 thread", lambda: BulletOccluder(mesh.vertices, mesh.faces, threads=1)),
        ("pybullet rayTestBatch, 2 threads", lambda: BulletOccluder(mesh.vertices, mesh.faces, threads=2)),
    ):
        occ = make()
        occ.blocked(apex[:1000], target[:1000])  # build acceleration structures
        _, t, blocked = timed(lambda: occ.blocked(apex, target), 3)
        occ.close()
        results[name] = blocked
        print(f"{name:42s} {n_rays / t / 1e6:6.2f} M rays/s   blocked {blocked.mean():.1%}")
    ref = results["embree occlusion query (embreex)"]
    for name, b in results.items():
        print(f"  disagreement with embree: {name:42s} {(b != ref).mean():.2e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="engine runs per scene (best counts)")
    parser.add_argument("--quick", action="store_true", help="one engine run each, no log-interval loop")
    args = parser.parse_args()
    repeat = 1 if args.quick else args.repeat
    mesh, record = panel_scene()
    bench_scene("panel 1000 x 600 mm", mesh, record, repeat, not args.quick)
    mesh, record = seat_scene()
    samples, quad = bench_scene("seat (cushion + backrest)", mesh, record, repeat, not args.quick)
    bench_balance()
    bench_rays(samples, quad, mesh)


if __name__ == "__main__":
    main()
