"""A timeline of a run, for finding where it waits: with OPL_TRACE=FILE in the environment, each stage
of this process and each call either process runs for the other (`opl.workers.Helper`) appends one line
to FILE: process id, start and end (s since the epoch, wall clock), and a label. `tools/trace.py FILE`
prints the lines as a timeline per process. Each `opl` command starts the file afresh (`start`). Without
OPL_TRACE nothing is written (one dictionary look-up per call)."""

from __future__ import annotations

import contextlib
import os
import time
from typing import Iterator

ENV = "OPL_TRACE"


def start() -> None:
    """Empty the trace file, if tracing, so that it holds one run (the `opl` command calls this first;
    a library caller's spans are appended to what is there)."""
    path = os.environ.get(ENV)
    if path:
        try:
            open(path, "w").close()
        except OSError as exc:
            from opl.errors import ConfigError

            raise ConfigError(f"{ENV}={path}: cannot write it ({exc.strerror})") from exc


def record(label: str, start_s: float, end_s: float | None = None) -> None:
    """Append one span (wall-clock seconds, `time.time()`) to the trace file, if tracing."""
    path = os.environ.get(ENV)
    if path:
        end_s = time.time() if end_s is None else end_s
        with open(path, "a") as fh:  # one short line per write: appends from both processes stay whole
            fh.write(f"{os.getpid()} {start_s:.4f} {end_s:.4f} {label}\n")


@contextlib.contextmanager
def span(label: str) -> Iterator[None]:
    """Trace the block as one span (also when it raises)."""
    if not os.environ.get(ENV):
        yield
        return
    start = time.time()
    try:
        yield
    finally:
        record(label, start)


def read(path: str) -> list[tuple[int, float, float, str]]:
    """The spans of a trace file: (pid, start s, end s, label), in start order; lines it cannot read are
    skipped (a run killed mid-write)."""
    spans = []
    with open(path) as fh:
        for line in fh:
            parts = line.rstrip("\n").split(" ", 3)
            try:
                spans.append((int(parts[0]), float(parts[1]), float(parts[2]), parts[3]))
            except (IndexError, ValueError):
                continue
    return sorted(spans, key=lambda s: s[1])
