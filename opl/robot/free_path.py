"""Joint-space paths clear of obstacles, for gun-off moves that no lifted route clears (opl.robot.gun_off).

`free_path` is RRT-Connect (Kuffner and LaValle, 2000) in the joint space: two trees grown from the two
ends towards random configurations and towards each other, every edge checked at CHECK_STEP_RAD, then
shortcut (random pairs of path points joined where the straight joint segment between them is clear).
The search is seeded, so the same inputs give the same path. Samples are drawn in the joint-limit box
narrowed to SAMPLE_MARGIN_RAD around the two ends first (a painting move should not swing the wrist
through full turns), then in the whole box.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

# Largest joint step (rad, any joint) between two checked configurations on an edge: about 10 mm at the
# gun for a 1 m lever, the collision margin's size.
CHECK_STEP_RAD = 0.01
# Longest tree edge (rad, largest joint change).
EXTEND_STEP_RAD = 0.25
# Tree nodes (both trees together) before a search gives up.
MAX_NODES = 1500
# The narrowed sampling box: this far (rad) beyond the range of the two ends, within the limits.
SAMPLE_MARGIN_RAD = 1.5
# Shortcut attempts on a found path.
SHORTCUT_ROUNDS = 80


def segment_clear(in_contact: Callable[[np.ndarray], bool], qa, qb, step_rad: float = CHECK_STEP_RAD,
                  include_ends: bool = False) -> bool:
    """Whether the straight joint segment qa -> qb keeps clear (`in_contact(q)` False) at points at most
    `step_rad` apart (any joint), midpoints first so that a blocked segment is found early; its ends are
    assumed clear unless `include_ends`."""
    qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
    n = max(1, int(math.ceil(float(np.max(np.abs(qb - qa))) / step_rad)))
    order = _bisection_order(n)
    if include_ends:
        order = [0, n] + order
    return not any(in_contact(qa + (qb - qa) * (i / n)) for i in order)


def _bisection_order(n: int) -> list[int]:
    """The interior indices 1..n-1 in coarse-to-fine order (midpoint, quarter points, ...)."""
    out, seen, stride = [], set(), n
    while stride > 1:
        stride = max(1, stride // 2)
        for i in range(stride, n, stride):
            if i not in seen:
                seen.add(i)
                out.append(i)
    return out


class _Tree:
    def __init__(self, root: np.ndarray):
        self.q = [root]
        self.parent = [-1]

    def nearest(self, q: np.ndarray) -> int:
        d = np.max(np.abs(np.asarray(self.q) - q), axis=1)
        return int(np.argmin(d))

    def add(self, q: np.ndarray, parent: int) -> int:
        self.q.append(q)
        self.parent.append(parent)
        return len(self.q) - 1

    def branch(self, i: int) -> list[np.ndarray]:
        """The configurations from the root to node i."""
        out = []
        while i >= 0:
            out.append(self.q[i])
            i = self.parent[i]
        return out[::-1]


def _steer(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    d = float(np.max(np.abs(b - a)))
    return b.copy() if d <= step else a + (b - a) * (step / d)


def _extend(tree: _Tree, target: np.ndarray, clear_edge) -> tuple[str, int]:
    """One step of `tree` towards `target`: ("reached" | "advanced" | "trapped", the new node or -1)."""
    near = tree.nearest(target)
    new = _steer(tree.q[near], target, EXTEND_STEP_RAD)
    if not clear_edge(tree.q[near], new, True):
        return "trapped", -1
    k = tree.add(new, near)
    return ("reached" if np.array_equal(new, target) else "advanced"), k


def _connect(tree: _Tree, target: np.ndarray, clear_edge) -> tuple[str, int]:
    """Steps of `tree` towards `target` until it is reached or blocked."""
    status, k = "advanced", -1
    while status == "advanced":
        status, got = _extend(tree, target, clear_edge)
        if got >= 0:
            k = got
    return status, k


def free_path(in_contact: Callable[[np.ndarray], bool], qa, qb, lower_rad, upper_rad, seed: int = 0,
              max_nodes: int | None = None) -> np.ndarray | None:
    """A joint path (m, 6) rad from qa to qb (both included, both clear) whose straight segments keep
    clear of contact, or None if the search finds none within `max_nodes` tree nodes (default MAX_NODES;
    module docstring). in_contact(q (6,)) -> bool is the obstacle test (e.g.
    opl.robot.collision.ClearanceChecker.in_contact)."""
    max_nodes = MAX_NODES if max_nodes is None else int(max_nodes)
    qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
    lower, upper = np.asarray(lower_rad, dtype=float), np.asarray(upper_rad, dtype=float)
    if in_contact(qa) or in_contact(qb):
        return None

    def clear_edge(a, b, check_end=False):
        return segment_clear(in_contact, a, b) and not (check_end and in_contact(b))

    if clear_edge(qa, qb):
        return np.array([qa, qb])
    rng = np.random.default_rng(seed)
    lo = np.maximum(lower, np.minimum(qa, qb) - SAMPLE_MARGIN_RAD)
    hi = np.minimum(upper, np.maximum(qa, qb) + SAMPLE_MARGIN_RAD)
    ta, tb = _Tree(qa), _Tree(qb)
    path = None
    for it in range(max_nodes):
        if len(ta.q) + len(tb.q) > max_nodes:
            break
        wide = it >= max_nodes // 2  # the whole box once the narrowed one has had half the budget
        sample = rng.uniform(lower, upper) if wide else rng.uniform(lo, hi)
        status, k = _extend(ta, sample, clear_edge)
        if k >= 0:
            status, j = _connect(tb, ta.q[k], clear_edge)
            if status == "reached":
                first, second = ta.branch(k), tb.branch(j)
                if ta.q[0] is not qa:  # the trees were swapped: ta grows from qb
                    first, second = second, first
                path = first + second[::-1][1:]
                break
        ta, tb = tb, ta
    if path is None:
        return None
    return shortcut(in_contact, np.array(path), rng)


def shortcut(in_contact: Callable[[np.ndarray], bool], path: np.ndarray, rng: np.random.Generator,
             rounds: int = SHORTCUT_ROUNDS) -> np.ndarray:
    """`path` (m, 6) with random pairs of its points joined straight where that segment is clear (the
    points between dropped): fewer, straighter legs for the jerk-limited moves."""
    pts = [np.asarray(p, dtype=float) for p in path]
    for _ in range(rounds):
        if len(pts) < 3:
            break
        i, j = sorted(rng.choice(len(pts), size=2, replace=False))
        if j - i < 2:
            continue
        if segment_clear(in_contact, pts[i], pts[j]):
            pts = pts[: i + 1] + pts[j:]
    return np.array(pts)


def densified(path: np.ndarray, step_rad: float) -> np.ndarray:
    """`path` (m, 6) with points inserted so that no two consecutive ones are more than `step_rad` apart
    (any joint): waypoints that hold a jerk-limited chain close to the clear straight segments."""
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / step_rad)))
        out += [a + (b - a) * (i / n) for i in range(1, n + 1)]
    return np.array(out)
