"""`run_sweep`: a sweep's cases through a backend, the finished ones reused, sweep.csv kept up to date.

The orchestrator of a sweep: it alone owns the backend's workers. It plans the cases (`plan_cases`),
takes those an earlier sweep finished as they are (`finished`), fails those whose scene does not
validate with their values at once (the scene loader's message), runs the rest with `run_case` on the
backend, and rewrites DIR/sweep.csv as each case ends, so a sweep stopped at any point (Ctrl-C, exit
code 130) leaves the CSV of what is done; DIR/pareto.png at the end, or at the stop.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from opl.errors import ConfigError, OplError
from opl.sweep.backends import BACKENDS, ray_module, run_local, run_ray
from opl.sweep.case import CaseOutcome, CaseTask, case_scene, finished, plan_cases, run_case
from opl.sweep.grid import Sweep
from opl.sweep.outputs import CSV_FILE, PARETO_FILE, plot_pareto, write_csv


@dataclass(frozen=True)
class SweepResult:
    """The cases in order, what each gave (by case id; those not done are missing), the files written."""

    tasks: tuple[CaseTask, ...]
    outcomes: dict[str, CaseOutcome]
    csv_path: Path
    pareto_path: Path

    def count(self, status: str, reused: bool | None = None) -> int:
        return sum(o.status == status and (reused is None or o.reused == reused) for o in self.outcomes.values())


def _lost(task: CaseTask, why: str) -> CaseOutcome:
    return CaseOutcome(task.case_id, "failed", why)


def _rejected(task: CaseTask) -> CaseOutcome | None:
    """The failed outcome of a case whose scene does not validate with its values (what `run_case`
    would say first), settled here without a worker; None for a valid one."""
    try:
        case_scene(task)
    except OplError as exc:
        return CaseOutcome(task.case_id, "failed", " ".join(str(exc).split()), wall_s=0.0)
    return None


class _Bar:
    """A tqdm bar over the cases with the finished / failed counts (nothing when disabled)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.ok = self.failed = 0
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="cases", unit="case", file=sys.stderr, ncols=80, dynamic_ncols=False,
                            bar_format="{desc} |{bar}| {n_fmt}/{total_fmt} {elapsed}<{remaining}{postfix}")

    def add(self, outcome: CaseOutcome) -> None:
        if outcome.status == "ok":
            self.ok += 1
        else:
            self.failed += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"finished {self.ok}, failed {self.failed}", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_sweep(sweep: Sweep, out_dir: str | os.PathLike, *, backend: str = "local", workers: int | None = None,
              address: str | None = None, recording: bool = False, show_progress: bool = True) -> SweepResult:
    """Run every case of the sweep not finished already into out_dir/cases/<case id>/ (module
    docstring). workers: processes (local; default one per core) or Ray tasks at once (ray; default as
    the cluster schedules); address: the Ray cluster (ray; default a Ray instance started here)."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend {backend!r}: unknown; known: {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: must be at least 1")
    if address is not None and backend != "ray":
        raise ConfigError(f"--address {address}: is for --backend ray")
    if backend == "ray":
        ray_module()  # installed, or say so before anything starts
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    tasks = plan_cases(sweep, out_dir, recording=recording)
    outcomes: dict[str, CaseOutcome] = {}
    for task in tasks:
        done = finished(task) or _rejected(task)
        if done is not None:
            outcomes[task.case_id] = done
    todo = [t for t in tasks if t.case_id not in outcomes]
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, pareto_path = out_dir / CSV_FILE, out_dir / PARETO_FILE
    bar = _Bar(len(tasks), show_progress)
    for outcome in outcomes.values():
        bar.add(outcome)
    if backend == "local":
        results = run_local(run_case, todo, workers or os.cpu_count() or 1, _lost)
    else:
        results = run_ray(run_case, todo, workers, _lost, address=address)
    try:
        write_csv(csv_path, sweep.keys, tasks, outcomes)
        with contextlib.closing(results):  # stopped early: the backend stops its workers
            for outcome in results:
                outcomes[outcome.case_id] = outcome
                bar.add(outcome)
                write_csv(csv_path, sweep.keys, tasks, outcomes)
    finally:  # at the end, or stopped: the CSV and the plot of what is done
        bar.close()
        write_csv(csv_path, sweep.keys, tasks, outcomes)
        plot_pareto(pareto_path, [outcomes[t.case_id] for t in tasks if t.case_id in outcomes],
                    title=Path(sweep.source).stem)
    return SweepResult(tuple(tasks), outcomes, csv_path, pareto_path)
