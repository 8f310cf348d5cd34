"""Judging raster plans (MODELS.md section 3): the paper's G, a cycle-time estimate, and the rule that
picks one plan out of several.

G = w1 (1/dc) + w2 (1/ps) + w3 lm, where dc is the number of spray-direction changes, ps the number of
turning points and lm the shortest segment length. As in the paper, each of the three columns (1/dc, 1/ps,
lm) is normalised across the plans being compared so that it sums to 1, then weighted and summed; a
larger G is better. A count of zero (a plan that never changes direction) is counted as ZERO_COUNT = 0.5
so that 1/dc stays finite and still beats any plan with one change or more.

The paper ranks hand-made plans by G alone. Here G is the last of three criteria: first coverage (the
area fraction of the patch within reach of a stroke; plans within COVERAGE_SLACK of the best stay in),
then time (those within `time_slack`, a fraction, of the fastest of them stay in), then the largest G;
ties go to the faster plan, then to the earlier candidate. Two optional criteria sit between time and
G: a preferred subset (e.g. strokes along a preferred axis), and a quality score the caller computes
for the plans still in (opl.planning.raster: the predicted area fraction of film within tolerance); plans within
QUALITY_SLACK of the best stay in. Coverage only differs between plans where
the nozzle could not fly part of some strokes (they were trimmed where it would be inside or right
behind the part). Time comes first because it is what a plan costs
on the line; G then prefers, among nearly equally fast plans, the one with fewer direction changes and
turning points and no short segments, which the robot follows more evenly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ZERO_COUNT = 0.5
#: Plans covering within this fraction (of the patch area) of the best-covering plan compete on time and G.
COVERAGE_SLACK = 0.01
#: Plans whose quality score is within this of the best compete on G.
QUALITY_SLACK = 0.005
#: Turning angle above which a vertex of a plan's polyline counts as a turning point (ps).
TURN_ANGLE_RAD = math.radians(30.0)


@dataclass(frozen=True)
class PlanFigures:
    """The paper's three figures for one plan: dc, ps (counts) and lm_mm (shortest segment, mm)."""

    dc: int
    ps: int
    lm_mm: float


@dataclass(frozen=True)
class GScores:
    """columns: (n, 3) normalised 1/dc, 1/ps, lm (each column sums to 1); g: (n,) weighted sums."""

    columns: np.ndarray
    g: np.ndarray
    weights: tuple[float, float, float]


def g_scores(figures: list[PlanFigures], weights: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> GScores:
    """The paper's G for plans compared together (see the module docstring)."""
    if not figures:
        return GScores(np.zeros((0, 3)), np.zeros(0), tuple(weights))
    dc = np.array([max(f.dc, ZERO_COUNT) for f in figures], dtype=float)
    ps = np.array([max(f.ps, ZERO_COUNT) for f in figures], dtype=float)
    lm = np.array([max(f.lm_mm, 0.0) for f in figures], dtype=float)
    raw = np.column_stack([1.0 / dc, 1.0 / ps, lm])
    sums = raw.sum(axis=0)
    cols = np.where(sums > 0, raw / np.where(sums > 0, sums, 1.0), 1.0 / len(figures))
    g = cols @ np.asarray(weights, dtype=float)
    return GScores(cols, g, tuple(float(w) for w in weights))


def select(g: np.ndarray, time_s: np.ndarray, time_slack: float = 0.05, coverage: np.ndarray | None = None,
           coverage_slack: float = COVERAGE_SLACK, preferred: np.ndarray | None = None,
           quality=None, quality_slack: float = QUALITY_SLACK) -> int:
    """Index of the chosen plan: among the plans whose coverage is within coverage_slack of the best
    coverage (all plans when coverage is None), those within (1 + time_slack) x the fastest time of
    them; of these the preferred ones if any are (`preferred`, (n,) bool, e.g. strokes along a
    preferred axis); of these, where `quality` is given (a callable from an index array to (k,) scores,
    e.g. the predicted area fraction of film within tolerance; it is asked only about these), those
    within quality_slack of the best; then the largest G, then the fastest, then the first."""
    g = np.asarray(g, dtype=float)
    t = np.asarray(time_s, dtype=float)
    if len(g) == 0:
        raise ValueError("select: no plans")
    pool = np.ones(len(g), dtype=bool)
    if coverage is not None:
        c = np.asarray(coverage, dtype=float)
        pool = c >= c.max() - coverage_slack
    ok = pool & (t <= t[pool].min() * (1.0 + time_slack) + 1e-9)
    if preferred is not None and (ok & np.asarray(preferred, dtype=bool)).any():
        ok &= np.asarray(preferred, dtype=bool)
    idx = np.flatnonzero(ok)
    if quality is not None and len(idx) > 1:
        q = np.asarray(quality(idx), dtype=float)
        idx = idx[q >= q.max() - quality_slack]
    order = np.lexsort((idx, t[idx], -g[idx]))  # G desc, then time asc, then index
    return int(idx[order[0]])


def plan_figures(polyline_legs: list[np.ndarray], directions: list[np.ndarray]) -> PlanFigures:
    """Figures of a plan given its legs in order (each an (n, 3) polyline: strokes and the moves between
    them) and the travel direction (3,) of each stroke in order.

    dc: consecutive strokes whose travel directions point against each other (dot < 0). ps: vertices of
    the chain of leg end points (start of each leg, and the last end) where the path turns by more than
    TURN_ANGLE_RAD. lm: the shortest leg (its polyline length), ignoring zero-length legs.
    """
    dc = sum(1 for a, b in zip(directions[:-1], directions[1:]) if float(np.dot(a, b)) < 0)
    pts = [leg[0] for leg in polyline_legs] + ([polyline_legs[-1][-1]] if polyline_legs else [])
    ps = 0
    for i in range(1, len(pts) - 1):
        a, b = pts[i] - pts[i - 1], pts[i + 1] - pts[i]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na > 1e-9 and nb > 1e-9 and np.arccos(np.clip(np.dot(a, b) / (na * nb), -1, 1)) > TURN_ANGLE_RAD:
            ps += 1
    lengths = [float(np.linalg.norm(np.diff(leg, axis=0), axis=1).sum()) for leg in polyline_legs]
    lengths = [x for x in lengths if x > 1e-6]
    return PlanFigures(dc=int(dc), ps=int(ps), lm_mm=min(lengths) if lengths else 0.0)


def move_time_s(length_mm: float, speed_mm_s: float, accel_mm_s2: float) -> float:
    """Rest-to-rest time of a straight move with a trapezoidal (or triangular) speed profile."""
    if length_mm <= 0:
        return 0.0
    if length_mm < speed_mm_s**2 / accel_mm_s2:
        return 2.0 * math.sqrt(length_mm / accel_mm_s2)
    return length_mm / speed_mm_s + speed_mm_s / accel_mm_s2


def cycle_time_s(stroke_lengths_mm, stroke_speed_mm_s: float, connect_lengths_mm, travel_speed_mm_s: float,
                 accel_mm_s2: float) -> float:
    """Estimated time of one raster: strokes at their speed, plus per connecting move the rest-to-rest move
    at the travel speed and a stop and restart of the stroke speed (2 x v / (2 a)). The robot's timing
    replaces this estimate once the path is timed."""
    t = float(np.sum(stroke_lengths_mm)) / stroke_speed_mm_s
    for length in connect_lengths_mm:
        t += move_time_s(float(length), travel_speed_mm_s, accel_mm_s2) + stroke_speed_mm_s / accel_mm_s2
    return t
