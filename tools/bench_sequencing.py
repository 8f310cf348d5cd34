"""Patch order: colony (and variants) against the exact optimum over random instances; times; scaling;
the colony on a 20-point, 10-patch instance like the paper's. Prints gaps (cost / exact - 1) and ratios.

    .venv/bin/python tools/bench_sequencing.py [--instances 60] [--seed 0] [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from opl.planning.sequencing import COLONY_PRESETS, ColonyParams, cost_matrix, sequence_patches


def patches(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    """(n, 2, 3) mm: 'uniform' independent end points in a 1 m cube, or 'raster' patches whose ends lie
    either side of a centre on a 2 m x 2 m x 0.3 m part (50-300 mm half-length, random axis)."""
    if kind == "uniform":
        return rng.uniform(0.0, 1000.0, (n, 2, 3))
    centre = np.c_[rng.uniform(0.0, 2000.0, (n, 2)), rng.uniform(0.0, 300.0, n)]
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    half = rng.uniform(50.0, 300.0, n)[:, None]
    return np.stack([centre - half * axis, centre + half * axis], axis=1)


def instances(rng: np.random.Generator, count: int) -> list[dict]:
    """Mixed instances of 8-12 patches: uniform / raster, open / from home / closed at home, and every
    fifth an asymmetric cost (distance times a random factor 0.5-2 per ordered pair)."""
    out = []
    for k in range(count):
        n = int(rng.integers(8, 13))
        p = patches(rng, n, "uniform" if k % 2 else "raster")
        home = rng.uniform(0.0, 1000.0, 3) if k % 3 else None
        back = home is not None and k % 4 == 1
        c = cost_matrix(p, home=home)
        if k % 5 == 4:
            c = c * rng.uniform(0.5, 2.0, c.shape)
        t = time.perf_counter()
        exact = sequence_patches(p, "exact", cost=c, home=home, return_home=back)
        out.append(dict(p=p, c=c, home=home, back=back, n=n, exact=exact.total_cost,
                        t_exact=time.perf_counter() - t))
    return out


def row(name: str, gaps: list[float], times: list[float], conv: list[int] | None = None) -> str:
    g = np.array(gaps)
    c = f" conv-iter {np.mean(conv):5.1f}" if conv else ""
    return (f"{name:34s} gap mean {100 * g.mean():6.3f} %  median {100 * np.median(g):6.3f} %  "
            f"max {100 * g.max():6.2f} %  optimal {np.mean(g < 1e-9):5.1%}  <1 % {np.mean(g < 0.01):5.1%}  "
            f"time {1000 * np.mean(times):7.1f} ms{c}")


def run(inst: list[dict], method: str, **kw) -> tuple[list[float], list[float], list[int]]:
    gaps, times, conv = [], [], []
    for k, it in enumerate(inst):
        t = time.perf_counter()
        s = sequence_patches(it["p"], method, cost=it["c"], home=it["home"], return_home=it["back"],
                             seed=k, **kw)
        times.append(time.perf_counter() - t)
        gaps.append(s.total_cost / it["exact"] - 1.0)
        conv.append(s.converged_at)
    return gaps, times, conv


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--instances", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="skip the q0 sweep and the 100-patch run")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    inst = instances(rng, args.instances)
    print(f"{len(inst)} instances of 8-12 patches; exact (Held-Karp) mean "
          f"{1000 * np.mean([i['t_exact'] for i in inst]):.1f} ms, "
          f"max {1000 * max(i['t_exact'] for i in inst):.1f} ms")
    plain = COLONY_PRESETS["paper"]
    variants = [
        ("greedy", "greedy", {}),
        ("greedy + polish", "greedy", dict(polish=True)),
        ("colony, paper (no local search)", "aco", dict(colony=plain, polish=False)),
        ("colony, paper + final polish", "aco", dict(colony=plain)),
        ("colony, LS on iteration best", "aco", dict(colony=ColonyParams(local_search="best"))),
        ("colony, LS on all ants (default)", "aco", {}),
    ]
    for name, method, kw in variants:
        g, t, c = run(inst, method, **kw)
        print(row(name, g, t, c if method == "aco" else None))

    if not args.quick:
        print("\nq0 sweep (default colony, LS on all ants):")
        for q0 in (0.0, 0.3, 0.5, 0.7, 0.9):
            g, t, c = run(inst, "aco", colony=ColonyParams(q0=q0))
            print(row(f"  q0 = {q0}", g, t, c))
        print("q0 sweep (paper colony, no local search, no polish):")
        for q0 in (0.0, 0.5, 0.9):
            g, t, c = run(inst, "aco", colony=ColonyParams(q0=q0, local_search="none"), polish=False)
            print(row(f"  q0 = {q0}", g, t, c))

    # Like the paper's example: 10 patches = 20 points; its data are not given (it reports 96.9172 and
    # convergence at iteration 13), so this is a stand-in: ten 2-8 unit strokes in a 30 x 30 plane.
    rng20 = np.random.default_rng(20)
    centre = np.c_[rng20.uniform(0, 30, (10, 2)), np.zeros(10)]
    ang = rng20.uniform(0, np.pi, 10)
    half = rng20.uniform(1, 4, 10)[:, None] * np.c_[np.cos(ang), np.sin(ang), np.zeros(10)]
    p20 = np.stack([centre - half, centre + half], axis=1)
    exact = sequence_patches(p20, "exact")
    print(f"\n20-point instance (10 patches, open path): exact {exact.total_cost:.4f}")
    for name, kw in (("paper colony", dict(colony=plain, polish=False)), ("paper colony + polish", dict(colony=plain)),
                     ("default colony", {})):
        costs, conv = [], []
        for s in range(10):
            r = sequence_patches(p20, "aco", seed=s, **kw)
            costs.append(r.total_cost)
            conv.append(r.converged_at)
        costs = np.array(costs)
        print(f"  {name:22s} over 10 seeds: cost mean {costs.mean():.4f} best {costs.min():.4f} worst "
              f"{costs.max():.4f} (gap max {100 * (costs.max() / exact.total_cost - 1):.2f} %), "
              f"converged at iteration {np.mean(conv):.1f} on average")

    print("\nscaling (raster patches, open path, seed 0):")
    for n in (20, 50) if args.quick else (20, 50, 100):
        p = patches(np.random.default_rng(n), n, "raster")
        line = [f"  n = {n:3d}:"]
        for name, method, kw in variants:
            t = time.perf_counter()
            s = sequence_patches(p, method, **kw)
            line.append(f"    {name:34s} {s.total_cost:8.0f} mm  {time.perf_counter() - t:7.3f} s")
        print("\n".join(line))


if __name__ == "__main__":
    main()
