"""Where a sweep's cases run: `run_local` (a process pool on this machine) or `run_ray` (Ray tasks, on this
machine or a cluster). Both take the case function and the tasks, and yield each task's result as it
finishes (in any order), so the caller sees the same results from either; both stop their workers when
the caller stops iterating (Ctrl-C included).

Each worker runs one case at a time in one process with one BLAS thread: a sweep scales by its workers,
not by threads or a helper inside a case.
"""

from __future__ import annotations

import contextlib
import itertools
import os
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("local", "ray")

#: The environment of every worker, set before it imports numpy: one BLAS thread, no helper process,
#: matplotlib without a display.
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPL_HELPER": "0",
              "MPLBACKEND": "Agg"}


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """This process's environment with `values` set, for the processes started meanwhile; restored after."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


#: What a pool worker imports when it starts (`run_local`'s default): what every case runs, so that
#: a case's wall time is its own, not its worker's start-up's.
CASE_IMPORTS = ("pybullet", "opl.run.pipeline", "opl.run.outputs", "opl.robot.execution", "opl.robot.collision",
                "opl.review.plots")


def _init_local_worker(parent_pid: int, imports: tuple[str, ...]) -> None:
    """In a pool worker: die with the sweep (Linux), leave Ctrl-C to it, keep stdout quiet, and import
    `imports` once (PyBullet's banner on import goes nowhere)."""
    import importlib
    import signal

    from opl.workers import _die_with

    _die_with(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the sweep stops the pool and writes what is done
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)  # a case writes files, nothing on stdout
    saved = os.dup(2)
    os.dup2(null, 2)
    try:
        for name in imports:
            try:
                importlib.import_module(name)
            except ImportError:
                pass  # the case that needs it reports it
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def run_local(fn: Callable[[T], R], tasks: Iterable[T], workers: int, lost: Callable[[T, str], R],
              imports: tuple[str, ...] = CASE_IMPORTS) -> Iterator[R]:
    """fn(task) for each task in a pool of `workers` processes started with spawn (fresh interpreters,
    none of this process's threads or state), each set up with WORKER_ENV and importing `imports` as it
    starts; results as they finish.
    A worker that dies (a crash in a library, killed for memory) takes down the pool: the tasks it lost
    are run again, each alone, and the one that still dies gives lost(task, why)."""
    tasks = list(tasks)
    retry: list[T] = []
    yield from _pool_round(fn, tasks, workers, imports, retry)
    for task in retry:
        again: list[T] = []
        yield from _pool_round(fn, [task], 1, imports, again)
        if again:
            yield lost(task, "its worker process died (a crash or out of memory)")


def _pool_round(fn, tasks: list, workers: int, imports: tuple[str, ...], lost_tasks: list) -> Iterator:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    if not tasks:
        return
    with _environment(WORKER_ENV):  # what the spawned interpreters start with, before any import
        pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(tasks))), mp_context=mp.get_context("spawn"),
                                   initializer=_init_local_worker, initargs=(os.getpid(), tuple(imports)))
        futures = {pool.submit(fn, t): t for t in tasks}  # the workers start here, with that environment
    finished = False
    try:
        for future in as_completed(futures):
            try:
                result = future.result()
            except BrokenProcessPool:
                lost_tasks.append(futures[future])
                continue
            yield result
        finished = True
    finally:
        if not finished:  # stopped early (Ctrl-C, an error here): no case goes on in the background
            _stop_workers(pool)
        pool.shutdown(wait=finished, cancel_futures=True)


def _stop_workers(pool) -> None:
    """Kill a ProcessPoolExecutor's workers (Python 3.14's terminate_workers; before it, its processes)."""
    terminate = getattr(pool, "terminate_workers", None)
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.terminate()
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.join(timeout=5)


def ray_module():
    """The `ray` module, or a ConfigError saying how to install it (it is an optional extra)."""
    from opl.errors import ConfigError

    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray: Ray is not installed (pip install 'opl[ray]')") from None
    return ray


def start_ray(workers: int | None = None, address: str | None = None) -> bool:
    """Start Ray here (address None: a local instance with `workers` CPUs, default all) or connect to a
    cluster, unless this process has Ray started already; True if it started it (and so stops it)."""
    import logging

    from opl.errors import ConfigError

    ray = ray_module()
    if ray.is_initialized():
        return False
    options = dict(include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
    if address is None:  # Ray's processes, started here, inherit WORKER_ENV (and prestart workers with it)
        with _environment(WORKER_ENV):
            ray.init(num_cpus=workers or os.cpu_count() or 1, **options)
    else:  # a cluster's workers get it from the job's runtime environment
        try:
            ray.init(address=address, runtime_env={"env_vars": dict(WORKER_ENV)}, **options)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise ConfigError(f"--address {address}: cannot connect to a Ray cluster ({exc})") from None
    return True


def run_ray(fn: Callable[[T], R], tasks: Iterable[T], workers: int | None, lost: Callable[[T, str], R],
            address: str | None = None) -> Iterator[R]:
    """fn(task) for each task as a Ray task (one CPU each), at most `workers` at once (None: as many as
    the cluster schedules); results as they finish; lost(task, why) where a task's worker died.
    address None: a Ray instance started here for the sweep (with `workers` CPUs); else the cluster's
    ("auto", "ray://head:10001", "head:6379"), whose nodes need opl installed and the sweep's files at
    the same paths."""
    tasks = list(tasks)
    if not tasks:
        return
    ray = ray_module()
    started = start_ray(workers, address)
    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    limit = len(tasks) if workers is None else max(1, workers)
    pending = iter(tasks)
    running = {remote.remote(t): t for t in itertools.islice(pending, limit)}
    try:
        while running:
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                task = running.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError:
                    raise  # fn raised: a bug, raised here as the local pool raises it
                except ray.exceptions.RayError as exc:  # the worker or its node died, or ran out of memory
                    result = lost(task, " ".join(f"its Ray worker died ({type(exc).__name__})".split()))
                yield result
            running |= {remote.remote(t): t for t in itertools.islice(pending, len(done))}
    finally:
        for ref in running:  # stopped early: cancel what is still queued or running
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
