"""Sweeps: many scenes and settings at once, each case a normal run, on a local process pool or Ray.

- `grid`: the sweep file's values, its cases, their ids and the Pareto front (pure functions);
- `case`: the cases on disk, and `run_case`, the one function every backend runs;
- `backends`: `run_local` (a spawn process pool) and `run_ray` (Ray tasks, here or on a cluster);
- `outputs`: sweep.csv and pareto.png;
- `runner`: `run_sweep`, the orchestrator (`opl sweep`).
"""
