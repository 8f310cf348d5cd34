"""Connection patterns of a raster (opl.planning.raster, step 6): the spray order and orientation of its
strokes and the gun-off moves between them. "zigzag" reverses every other line (short turns); "one-way"
sprays every line the same way and flies back with the gun off over a lifted midpoint. A later stage that
changes a chosen candidate's strokes (corner and edge strokes, reach tilts, fitted speeds) reconnects
them with the candidate's pattern (`with_strokes`).

Everything here is in the world frame, mm.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from opl.planning.strokes import PatchRaster, Stroke


def _lifted(a: np.ndarray, b: np.ndarray, up: np.ndarray, lift: float) -> np.ndarray:
    return np.vstack([a, 0.5 * (a + b) + lift * up, b])


def order_strokes(strokes: list[Stroke], pattern: str, plane_normal: np.ndarray, lift_mm: float
                  ) -> tuple[list[Stroke], list[np.ndarray]]:
    """Spray order and orientation of the strokes (given along +d, sorted by line then s) for a pattern,
    and the gun-off connections between consecutive strokes."""
    by_line: dict[int, list[Stroke]] = {}
    for s in strokes:
        by_line.setdefault(s.line, []).append(s)
    ordered = []
    for i, line in enumerate(sorted(by_line)):
        pieces = by_line[line]
        if pattern == "zigzag" and i % 2 == 1:
            pieces = [p.reversed() for p in pieces[::-1]]
        ordered.extend(pieces)
    return ordered, connections(ordered, pattern, plane_normal, lift_mm)


def connections(ordered: list[Stroke], pattern: str, plane_normal: np.ndarray, lift_mm: float) -> list[np.ndarray]:
    """The gun-off moves between consecutive strokes in spray order: straight in the gun plane, or over
    a lifted midpoint between lines of a one-way raster."""
    conns = []
    for a, b in zip(ordered[:-1], ordered[1:]):
        if pattern == "one-way" and a.line != b.line:
            conns.append(_lifted(a.end_mm, b.start_mm, plane_normal, lift_mm))
        else:
            conns.append(np.vstack([a.end_mm, b.start_mm]))
    return conns


def with_strokes(raster: PatchRaster, strokes: list[Stroke], approach_mm: float) -> PatchRaster:
    """The raster with its chosen candidate's strokes replaced by `strokes` (in spray order) and the
    connections between them rebuilt with the candidate's pattern (`connections`, lifted by approach_mm)."""
    best = raster.best
    conns = connections(strokes, best.pattern, best.plane.normal, approach_mm)
    cands = list(raster.candidates)
    cands[raster.chosen] = replace(best, strokes=tuple(strokes), connections=tuple(conns))
    return replace(raster, candidates=tuple(cands))
