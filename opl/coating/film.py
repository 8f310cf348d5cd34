"""The film over time: the run's cumulative film frames, kept as pieces until someone asks for their sum."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class FilmFrames:
    """The film over time: times_s (F,) and `thickness_mm` (F, n_samples), cumulative, its last frame
    final_mm (n_samples,), the film of the whole record. It is the sum of the snapshots of the record's
    pieces (`opl.coating.engine.split_record`), each an (F, n_samples) array or a Task or `Kept` of a CoatingMap
    with snapshots (a piece the helper coated and keeps), added when first asked for: a run's recording, written
    by the helper, adds them there instead (`sum_snapshots`)."""

    times_s: np.ndarray
    final_mm: np.ndarray
    pieces: tuple = ()

    @cached_property
    def thickness_mm(self) -> np.ndarray:
        return sum_snapshots(self.final_mm, [p if isinstance(p, np.ndarray) else p.result().snapshots
                                             for p in self.pieces])


def sum_snapshots(final_mm: np.ndarray, pieces, into: int | None = None) -> np.ndarray:
    """(F, n) film frames: the pieces' (F, n) snapshots added in order, the last frame set to final_mm.
    into: the index of one of two pieces (a float array the caller owns) to add into, in place, instead
    of into a new array (the same values: adding two is commutative)."""
    if into is not None and len(pieces) == 2 and isinstance(pieces[into], np.ndarray) \
            and pieces[into].dtype == float and pieces[into].flags.writeable:
        snaps = pieces[into]
        snaps += pieces[1 - into]
    elif len(pieces) > 1:
        snaps = np.add(pieces[0], pieces[1])
    else:
        snaps = np.array(pieces[0], dtype=float)
    for p in pieces[2:]:
        snaps += p
    snaps[-1] = final_mm
    return snaps
