"""Run named pipeline stages with a progress bar each, time them, and name the stage in its errors.

Like noether's pipeline: each stage is a callable from one value to the next; an `OplError` raised inside
is re-raised with the stage's name in front, so the user reads "coating: ..." rather than a bare message.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterator

from opl import trace
from opl.errors import OplError


@dataclass
class StageClock:
    """Wall time per stage, in run order (s), and how many processes shared the work (2 with a helper)."""

    seconds: dict[str, float] = field(default_factory=dict)
    processes: int = 1

    @property
    def total_s(self) -> float:
        return sum(self.seconds.values())


class Progress:
    """A tqdm bar on stderr for one stage (silent when `enabled` is False). `update(fraction)` in [0, 1]."""

    def __init__(self, label: str, enabled: bool = True) -> None:
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=1000, desc=f"{label:>10}", file=sys.stderr, leave=True, ncols=80,
                             bar_format="{desc} |{bar}| {percentage:3.0f}% {elapsed}")
        self._done = 0

    def __call__(self, fraction: float) -> None:
        if self._bar is None:
            return
        target = int(round(min(max(fraction, 0.0), 1.0) * 1000))
        if target > self._done:
            self._bar.update(target - self._done)
            self._done = target

    def close(self) -> None:
        if self._bar is not None:
            self(1.0)
            self._bar.close()


@contextmanager
def stage(name: str, clock: StageClock, show_progress: bool = True) -> Iterator[Callable[[float], None]]:
    """Context for one stage: yields a progress callback; records the time; prefixes OplErrors."""
    progress = Progress(name, show_progress)
    start = time.perf_counter()
    try:
        yield progress
    except OplError as exc:
        if not str(exc).startswith(f"{name}: "):
            raise type(exc)(f"{name}: {exc}") from exc
        raise
    finally:
        elapsed = time.perf_counter() - start
        clock.seconds[name] = clock.seconds.get(name, 0.0) + elapsed
        trace.record(f"stage {name}", time.time() - elapsed)
        progress.close()
