"""Time writing a rerun recording: 50k vertices x 200 film frames, 20k poses, 6 links. Prints sizes.

    .venv/bin/python tools/bench_recording.py [--vertices 50000] [--frames 200] [--poses 20000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from opl.review.plots import plot_part_film, plot_thickness_histogram
from opl.review.recording import BoxShape, CylinderShape, LinkTrack, RecordingData, vertex_areas, write_recording


def grid(n_vertices: int):
    nx = ny = int(round(np.sqrt(n_vertices)))
    x, y = np.meshgrid(np.linspace(0, 1500, nx), np.linspace(0, 1000, ny), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), 80 * np.sin(np.pi * x.ravel() / 1500)], 1)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    f = np.concatenate([np.stack([a, a + ny, a + ny + 1], 1), np.stack([a, a + ny + 1, a + 1], 1)])
    return v, f


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vertices", type=int, default=50_000)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--poses", type=int, default=20_000)
    args = ap.parse_args()

    v, f = grid(args.vertices)
    k, F = args.poses, args.frames
    t = np.linspace(0, 120, k)
    s = t / t[-1]
    pos = np.stack([1500 * s, 500 + 450 * np.sin(40 * np.pi * s), np.full(k, 300.0)], 1)
    quat = np.tile([1.0, 0, 0, 0], (k, 1))
    final = 0.05 * (1 + 0.2 * np.sin(v[:, 0] / 90) * np.cos(v[:, 1] / 70))
    ft = np.linspace(0, 120, F)
    film = (ft / ft[-1])[:, None] * final[None, :]
    ident = np.tile([0, 0, 0, 1.0], (k, 1))
    links = tuple(
        LinkTrack(
            f"link{j}", BoxShape([50, 50, 200]) if j % 2 else CylinderShape(80, 300), pos - [0, 0, 300 + 100 * j], ident
        )
        for j in range(6)
    )
    face_patch = (v[f].mean(axis=1)[:, 0] // 300).astype(int)
    data = RecordingData(
        vertices_mm=v, faces=f, face_patch=face_patch, film_times_s=ft, film_thickness_mm=film, target_mm=0.05,
        tolerance=0.1, times_s=t, gun_positions_mm=pos, gun_quaternions_xyzw=quat,
        gun_on=np.sin(40 * np.pi * s) > -0.9,
        tool_speed_mm_s=np.full(k, 500.0), joint_positions_rad=np.sin(np.outer(s, np.arange(1, 7))), links=links,
        planned_paths=tuple(pos[i : i + 500] for i in range(0, k - 500, 500)),
        planned_path_patch=tuple(range(len(range(0, k - 500, 500)))),
    )
    print(f"part: {len(v)} vertices, {len(f)} faces; film: {F} frames; poses: {k}; links: {len(links)}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "recording.rrd"
        for run in range(2):
            start = time.perf_counter()
            write_recording(data, out, max_film_frames=F)
            elapsed = time.perf_counter() - start
            print(f"write_recording run {run + 1}: {elapsed:.2f} s, {out.stat().st_size / 1e6:.1f} MB")
        film_bytes = F * len(v) * 4
        print(f"raw film colours {film_bytes / 1e6:.1f} MB ({F} x {len(v)} x uint32)")

        face_th = film[-1][f].mean(axis=1)
        area = vertex_areas(v, f)
        start = time.perf_counter()
        plot_part_film(v, f, face_th, 0.05, 0.1, Path(tmp) / "film.png")
        print(f"plot_part_film ({len(f)} faces, 2 views): {time.perf_counter() - start:.2f} s")
        start = time.perf_counter()
        plot_thickness_histogram(film[-1], area, 0.05, 0.1, Path(tmp) / "hist.png")
        print(f"plot_thickness_histogram ({len(v)} values): {time.perf_counter() - start:.2f} s")


if __name__ == "__main__":
    main()
