"""Patch order: the generalised TSP over patches (MODELS.md section 5).

Each patch i has two end points, `endpoints[i, 0]` (its raster's first gun position, "start") and
`endpoints[i, 1]` (its last, "end"), in mm. It is sprayed forward (enter at start, leave at end) or
reversed (enter at end, leave at start). A sequence picks an order and a direction for every patch.

Nodes. The 2n end points are numbered node `2 i` (start of patch i) and node `2 i + 1` (end of patch i);
when a home position is given it is node `2 n`. A cost matrix `C` over these nodes holds in `C[a, b]` the
cost of moving from the point where one patch is left (node a) to the point where the next is entered
(node b): a distance in mm by default (`distance_cost`), or a robot transition time in s computed
elsewhere. Entries between the two ends of one patch and on the diagonal are never used.

Tour shape. Without `home` the sequence is an open path whose first and last patch are free. With
`home` it starts at home, and with `return_home=True` it ends back at home (a closed tour). All three
are solved as one problem: a depot node joined to every end point, whose costs are 0 (no home) or the
home's row and column of `C`.

Methods (`sequence_patches(method=...)`):
- "aco": the paper's ant colony system (`ColonyParams`) with 2-opt (with direction flips) and or-opt
  local search on the ants' tours, and a final polish. The ants choose a patch and its direction in one
  move (they go to an entry node, and leave from its twin): the paper instead ties the two ends of a
  patch by a near-zero distance, which needs eta = 1/epsilon (huge values raised to beta) and pheromone
  on the tie edges, and lets a tour split a patch unless the tie always wins; choosing the entry node
  directly is the same model with neither problem.
- "exact": Held-Karp dynamic programme over (subset of patches, last patch, direction); at most
  `EXACT_MAX_PATCHES` patches.
- "greedy": nearest neighbour from the depot (unpolished unless `polish=True`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from opl.errors import ConfigError, GeometryError

METHODS = ("aco", "exact", "greedy")
LOCAL_SEARCH = ("none", "best", "all")  # which ants' tours the colony polishes in every iteration
EXACT_MAX_PATCHES = 12  # Held-Karp: 2^12 subsets x 24 end nodes; 13+ patches -> use "aco"
_ETA_FLOOR = 1e-6  # costs below this fraction of the mean positive cost count as this (eta = 1/d finite)
_IMPROVE_RTOL = 1e-12  # local search accepts a move only if it gains more than this fraction of the cost

CostFn = Callable[[np.ndarray, np.ndarray], float]


def distance_cost(exit_point: np.ndarray, entry_point: np.ndarray) -> float | np.ndarray:
    """Straight-line distance (mm) from `exit_point` to `entry_point`, (..., 3) each; broadcasts."""
    d = np.linalg.norm(np.asarray(entry_point, dtype=float) - np.asarray(exit_point, dtype=float), axis=-1)
    return float(d) if d.ndim == 0 else d


@dataclass(frozen=True)
class ColonyParams:
    """Ant colony system parameters (Dorigo & Gambardella 1997, as in the paper's code).

    ants, iterations: colony size and number of iterations (paper: 12, 30).
    alpha, beta: exponents of pheromone tau and visibility eta = 1/cost (paper: 1, 5).
    evaporation: rho, the pheromone decay rate of both updates (paper: 0.2).
    q: deposit scale Q of the global update tau = (1 - rho) tau + rho Q / C_bs (paper: 10).
    q0: pseudo-random proportional rule: with probability q0 an ant takes the best-scoring move
        (argmax tau^alpha eta^beta), otherwise it samples moves in proportion to the score. Not given by
        the paper; the ACS standard is 0.9, but with local search on every ant 0.5 measured better:
        tools/bench_sequencing.py, 60 instances of 8-12 patches, q0 = 0.5 within 1 % of the optimum on
        all (max 0.7 %), q0 = 0.9 on 90 % (max 9.9 %): too little exploration for 360 tours.
    xi: weight of tau0 in the local update tau = (1 - rho) tau + xi tau0, applied to each edge an ant
        takes. Not given by the paper; xi = rho (the default, 0.2) makes tau0 the update's fixed point,
        i.e. the classical ACS local rule with rate rho, so used edges fade back toward tau0 and the ants
        of one iteration diversify.
    local_search: "all" (default) polishes every ant's tour with 2-opt/or-opt before the global update
        (ACS with local search, as in Dorigo & Gambardella's ACS-3opt), "best" only the iteration's
        best, "none" the paper's plain colony. Same bench, mean / max gap to the optimum: "none" 5.2 % /
        25 % (2.1 % / 17 % after the final polish), "best" 1.3 % / 15 %, "all" 0.03 % / 0.7 %. "all"
        costs about 0.15-0.25 s for 8-12 patches, 1.4 s for 50, 3.5 s for 100; use "best" for speed.
    tau0 = 1 / (n_patches * C_nn), C_nn the greedy nearest-neighbour tour's cost.
    """

    ants: int = 12
    iterations: int = 30
    alpha: float = 1.0
    beta: float = 5.0
    evaporation: float = 0.2
    q: float = 10.0
    q0: float = 0.5
    xi: float = 0.2
    local_search: str = "all"

    def __post_init__(self) -> None:
        if self.local_search not in LOCAL_SEARCH:
            raise ConfigError(f"colony local_search = {self.local_search!r}: want one of {', '.join(LOCAL_SEARCH)}")
        for name in ("ants", "iterations"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"colony {name} = {v!r} must be an integer >= 1")
        for name, lo, hi in (("alpha", 0.0, np.inf), ("beta", 0.0, np.inf), ("q", 0.0, np.inf),
                             ("evaporation", 0.0, 1.0), ("q0", 0.0, 1.0), ("xi", 0.0, 1.0)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)
            if not ok or not np.isfinite(v) or not lo <= v <= hi or (name in ("q", "evaporation") and v == 0):
                bounds = f"in ({lo:g}, {hi:g}]" if name in ("q", "evaporation") else f"in [{lo:g}, {hi:g}]"
                raise ConfigError(f"colony {name} = {v!r} must be a finite number {bounds}")


# "paper": the seed paper's plain colony (its parameters, no local search; q0 and xi are ours).
# "default": the same parameters with local search on every ant (what sequence_patches uses).
COLONY_PRESETS = {"paper": ColonyParams(local_search="none"), "default": ColonyParams()}


@dataclass(frozen=True, eq=False)
class Sequence:
    """An order and direction for every patch.

    order: (n,) int patch ids in spray order. reversed: (n,) bool, True where the patch is entered at its
    end point and left at its start. transition_costs: the legs' costs in order: home -> first patch
    (only with home), between consecutive patches (n - 1), last patch -> home (only with return_home).
    total_cost: their sum (units of the cost: mm for distance_cost). method: "aco", "exact" or
    "greedy". history: (iterations,) best-so-far colony cost after each iteration (after the ants' local
    search; empty for other methods). unpolished_cost: the method's cost before the final 2-opt/or-opt
    polish (= total_cost if not polished, or if the colony's own local search left nothing to gain).
    Arrays are read-only; equality is identity (compare fields).
    """

    order: np.ndarray
    reversed: np.ndarray
    total_cost: float
    transition_costs: tuple[float, ...]
    method: str
    history: np.ndarray = field(default_factory=lambda: np.zeros(0))
    unpolished_cost: float = float("nan")

    def __post_init__(self) -> None:
        for name, dtype in (("order", int), ("reversed", bool), ("history", float)):
            a = np.array(getattr(self, name), dtype=dtype)
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def nodes(self) -> np.ndarray:
        """(n, 2) int: entry and exit node of each patch in order (node 2 i = start, 2 i + 1 = end)."""
        entry = 2 * self.order + self.reversed.astype(int)
        return np.stack([entry, entry ^ 1], axis=1)

    @property
    def converged_at(self) -> int:
        """First colony iteration (0-based) whose best-so-far cost equals the final one; -1 without history."""
        if len(self.history) == 0:
            return -1
        return int(np.flatnonzero(self.history <= self.history[-1])[0])


# ----------------------------------------------------------------------------------------------------
# Input


def _check_endpoints(endpoints) -> np.ndarray:
    try:
        p = np.asarray(endpoints, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"patch endpoints: not a numeric array ({exc})") from None
    if p.ndim != 3 or p.shape[1:] != (2, 3):
        raise GeometryError(f"patch endpoints: shape {p.shape}, want (n, 2, 3) start/end points in mm")
    if len(p) == 0:
        raise GeometryError("patch endpoints: no patches (n = 0)")
    bad = np.flatnonzero(~np.isfinite(p).all(axis=(1, 2)))
    if len(bad):
        i = int(bad[0])
        raise GeometryError(f"patch {i} endpoints: non-finite value in {p[i].tolist()} ({len(bad)} patch(es))")
    return p


def _check_home(home) -> np.ndarray | None:
    if home is None:
        return None
    h = np.asarray(home, dtype=float)
    if h.shape != (3,) or not np.isfinite(h).all():
        raise GeometryError(f"home = {np.asarray(home).tolist()}: want a finite (3,) point in mm")
    return h


def cost_matrix(endpoints, cost: CostFn | None = None, home=None) -> np.ndarray:
    """Transition costs over the end-point nodes: (2n, 2n), or (2n + 1, 2n + 1) with home as node 2n.

    endpoints: (n, 2, 3) mm. cost: `cost(exit_point, entry_point) -> float`, default `distance_cost`
    (vectorised); any other callable is called once per ordered pair of distinct nodes. Entry [a, b] is
    the cost of leaving a patch at node a and entering the next at node b; the diagonal is 0.
    """
    p = _check_endpoints(endpoints)
    h = _check_home(home)
    pts = p.reshape(-1, 3) if h is None else np.vstack([p.reshape(-1, 3), h])
    if cost is None or cost is distance_cost:
        return np.linalg.norm(pts[None, :, :] - pts[:, None, :], axis=-1)
    if not callable(cost):
        raise ConfigError(f"cost = {cost!r}: want a callable cost(exit_point, entry_point) or a matrix")
    m = len(pts)
    c = np.zeros((m, m))
    for a in range(m):
        for b in range(m):
            if a != b:
                c[a, b] = float(cost(pts[a], pts[b]))
    return c


def _full_matrix(c: np.ndarray, n: int, has_home: bool, return_home: bool) -> np.ndarray:
    """(2n + 1, 2n + 1) matrix with the depot as node 2n (zero legs where there is no home leg)."""
    full = np.zeros((2 * n + 1, 2 * n + 1))
    full[: 2 * n, : 2 * n] = c[: 2 * n, : 2 * n]
    i = np.arange(2 * n)
    full[i, i] = full[i, i ^ 1] = 0.0  # unused (a patch to itself), may hold anything in the user's matrix
    if has_home:
        full[2 * n, : 2 * n] = c[2 * n, : 2 * n]
        if return_home:
            full[: 2 * n, 2 * n] = c[: 2 * n, 2 * n]
    return full


def _check_matrix(cost, n: int, has_home: bool) -> np.ndarray:
    m = 2 * n + int(has_home)
    try:
        c = np.asarray(cost, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"cost matrix: not a numeric array ({exc})") from None
    if c.shape != (m, m):
        what = "2n + 1 with home as the last node" if has_home else "2n"
        raise ConfigError(f"cost matrix: shape {c.shape}, want ({m}, {m}) for n = {n} patches ({what})")
    off = ~np.eye(m, dtype=bool)
    for i in range(n):
        off[2 * i, 2 * i + 1] = off[2 * i + 1, 2 * i] = False  # the two ends of one patch: unused
    bad = off & ~(np.isfinite(c) & (c >= 0))
    if bad.any():
        a, b = (int(v) for v in np.argwhere(bad)[0])
        raise ConfigError(f"cost matrix: entry [{a}, {b}] = {c[a, b]!r} must be finite and >= 0")
    return c


# ----------------------------------------------------------------------------------------------------
# Tours on the full matrix: order (n,) patch ids, rev (n,) bool; the depot (node 2n) closes the cycle.


def _tour_nodes(order: np.ndarray, rev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    entry = 2 * order + rev.astype(int)
    return entry, entry ^ 1


def _tour_cost(full: np.ndarray, order: np.ndarray, rev: np.ndarray) -> float:
    d = len(full) - 1
    e, x = _tour_nodes(order, rev)
    return float(full[d, e[0]] + full[x[:-1], e[1:]].sum() + full[x[-1], d])


def _greedy(full: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbour from the depot; ties go to the lowest node."""
    free = np.ones(2 * n, dtype=bool)
    cur, order, rev = 2 * n, [], []
    for _ in range(n):
        row = np.where(free, full[cur, : 2 * n], np.inf)
        e = int(np.argmin(row))
        order.append(e // 2)
        rev.append(bool(e & 1))
        free[[e, e ^ 1]] = False
        cur = e ^ 1
    return np.array(order, dtype=int), np.array(rev, dtype=bool)


def _exact(full: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Held-Karp over (subset of patches, exit node of the last patch), layer by subset size."""
    m = 2 * n
    d = m
    c = full[:m, :m]
    size = 1 << n
    dp = np.full((size, m), np.inf)
    parent = np.full((size, m), -1, dtype=np.int64)  # previous exit node (-1: came from the depot)
    for e in range(m):
        dp[1 << (e // 2), e ^ 1] = full[d, e]
    popcount = np.array([bin(s).count("1") for s in range(size)])
    patch_of = np.arange(m) // 2
    for k in range(1, n):
        layer = np.flatnonzero(popcount == k)
        vals = dp[layer]  # (L, m) cost of reaching each exit node
        tot = vals[:, :, None] + c[None, :, :]  # (L, exit, entry)
        best_prev = np.argmin(tot, axis=1)  # (L, entry)
        best = np.take_along_axis(tot, best_prev[:, None, :], axis=1)[:, 0, :]
        for e in range(m):
            bit = 1 << int(patch_of[e])
            mask = (layer & bit) == 0
            if not mask.any():
                continue
            tgt = layer[mask] | bit
            cand = best[mask, e]
            better = cand < dp[tgt, e ^ 1]
            dp[tgt[better], e ^ 1] = cand[better]
            parent[tgt[better], e ^ 1] = best_prev[mask, e][better]
    final = dp[size - 1] + full[:m, d]
    x = int(np.argmin(final))
    s = size - 1
    exits = []
    while x >= 0:
        exits.append(x)
        prev = int(parent[s, x])
        s &= ~(1 << (x // 2))
        x = prev
    exits = np.array(exits[::-1], dtype=int)
    entries = exits ^ 1
    return entries // 2, (entries & 1).astype(bool)


def _colony(full: np.ndarray, n: int, params: ColonyParams, rng: np.random.Generator
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ant colony system; the ants choose a patch and its direction in one move (an entry node).

    Returns the best-so-far tour and the (iterations,) best-so-far cost after each iteration.
    """
    m = 2 * n
    d = m
    pos = full[full > 0]
    scale = float(pos.mean()) if len(pos) else 1.0
    eta_b = (scale / np.maximum(full, _ETA_FLOOR * scale)) ** params.beta  # dimensionless eta^beta
    g_order, g_rev = _greedy(full, n)
    c_nn = _tour_cost(full, g_order, g_rev)
    c_floor = _ETA_FLOOR * scale
    tau0 = 1.0 / (n * max(c_nn, c_floor))
    tau = np.full(full.shape, tau0)
    rho, xi = params.evaporation, params.xi
    best_order, best_rev, best_cost = g_order, g_rev, np.inf
    history = np.empty(params.iterations)
    ants = params.ants
    rows = np.arange(ants)
    for it in range(params.iterations):
        cur = np.full(ants, d)
        free = np.ones((ants, m), dtype=bool)
        entries = np.empty((ants, n), dtype=int)
        for step in range(n):
            score = (tau[cur, :m] ** params.alpha) * eta_b[cur, :m]
            score = np.where(free, score, 0.0)
            greedy_pick = np.argmax(np.where(free, score, -1.0), axis=1)  # free even if scores underflow
            cum = np.cumsum(score, axis=1)
            u = rng.random(ants) * cum[:, -1]
            sampled = np.minimum((cum <= u[:, None]).sum(axis=1), m - 1)
            # guard: the sampled column must be free (cum is flat over taken nodes)
            sampled = np.where(free[rows, sampled], sampled, greedy_pick)
            pick = np.where(rng.random(ants) < params.q0, greedy_pick, sampled)
            tau[cur, pick] = (1.0 - rho) * tau[cur, pick] + xi * tau0
            entries[:, step] = pick
            free[rows, pick] = False
            free[rows, pick ^ 1] = False
            cur = pick ^ 1
        tau[cur, d] = (1.0 - rho) * tau[cur, d] + xi * tau0
        exits = entries ^ 1
        costs = full[d, entries[:, 0]] + full[exits[:, :-1], entries[:, 1:]].sum(axis=1) + full[exits[:, -1], d]
        picked = {"none": [], "best": [int(np.argmin(costs))], "all": range(ants)}[params.local_search]
        for a in picked:
            o, r = _polish(full, entries[a] // 2, (entries[a] & 1).astype(bool))
            entries[a] = 2 * o + r
            costs[a] = _tour_cost(full, o, r)
        a = int(np.argmin(costs))
        if costs[a] < best_cost:
            best_cost = float(costs[a])
            best_order, best_rev = entries[a] // 2, (entries[a] & 1).astype(bool)
        # global update on the best-so-far tour
        e, x = _tour_nodes(best_order, best_rev)
        src = np.concatenate([[d], x])
        dst = np.concatenate([e, [d]])
        tau[src, dst] = (1.0 - rho) * tau[src, dst] + rho * params.q / max(best_cost, c_floor)
        history[it] = best_cost
    return best_order, best_rev, history


def _best_directions(full: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Optimal direction of every patch for a fixed order (a two-state Viterbi pass over the order)."""
    d = len(full) - 1
    n = len(order)
    ent = 2 * order[:, None] + np.array([0, 1])[None, :]  # (n, 2) entry node for forward / reversed
    ext = ent ^ 1
    acc = full[d, ent[0]].copy()  # (2,) best cost with position 0 in each direction
    back = np.zeros((n, 2), dtype=int)
    for k in range(1, n):
        tot = acc[:, None] + full[ext[k - 1][:, None], ent[k][None, :]]  # (prev dir, this dir)
        back[k] = np.argmin(tot, axis=0)
        acc = tot[back[k], [0, 1]]
    acc = acc + full[ext[-1], d]
    rev = np.zeros(n, dtype=bool)
    rev[-1] = bool(np.argmin(acc))
    for k in range(n - 1, 0, -1):
        rev[k - 1] = bool(back[k, int(rev[k])])
    return rev


def _best_move(full: np.ndarray, order: np.ndarray, rev: np.ndarray) -> tuple[float, tuple]:
    """The best 2-opt (reverse and flip positions i..j; i == j flips one patch) or or-opt move (positions
    s..t, 1-3 patches, moved into another gap, kept or flipped). Reversed stretches are re-costed, so
    asymmetric costs are handled. Returns (cost change, move)."""
    n = len(order)
    d = len(full) - 1
    e, x = _tour_nodes(order, rev)
    pe = np.concatenate([[d], x[:-1]])  # exit before each position
    ne = np.concatenate([e[1:], [d]])  # entry after each position
    F = np.cumsum(np.concatenate([[0.0], full[x[:-1], e[1:]]]))  # F[j] - F[i]: edges inside i..j
    R = np.cumsum(np.concatenate([[0.0], full[e[1:], x[:-1]]]))  # the same edges walked backwards
    i, j = np.triu_indices(n)
    delta = (full[pe[i], x[j]] + full[e[i], ne[j]] + (R[j] - R[i])
             - full[pe[i], e[i]] - full[x[j], ne[j]] - (F[j] - F[i]))
    k = int(np.argmin(delta))
    best = (float(delta[k]), ("2opt", int(i[k]), int(j[k]), 0, False))
    gap_exit = np.concatenate([[d], x])  # gap g (0..n) lies between positions g - 1 and g
    gap_entry = np.concatenate([e, [d]])
    g = np.arange(n + 1)
    a, b = gap_exit[None, :], gap_entry[None, :]
    for length in range(1, min(3, n - 1) + 1):
        s = np.arange(n - length + 1)
        t = s + length - 1
        removed = (full[pe[s], ne[t]] - full[pe[s], e[s]] - full[x[t], ne[t]])[:, None]
        invalid = (g[None, :] >= s[:, None]) & (g[None, :] <= t[:, None] + 1)
        inner = ((R[t] - R[s]) - (F[t] - F[s]))[:, None]
        es, xt = e[s][:, None], x[t][:, None]
        fwd = removed + full[a, es] + full[xt, b] - full[a, b]
        bwd = removed + full[a, xt] + full[es, b] - full[a, b] + inner
        for flip, dl in ((False, fwd), (True, bwd)):
            dl = np.where(invalid, np.inf, dl)
            q = int(np.argmin(dl))
            si, gi = divmod(q, n + 1)
            if dl[si, gi] < best[0]:
                best = (float(dl[si, gi]), ("oropt", int(s[si]), int(t[si]), int(gi), flip))
    return best


def _apply_move(order: np.ndarray, rev: np.ndarray, move: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The tour after a move from `_best_move` (new arrays)."""
    kind, s, t, gap, flip = move
    order, rev = order.copy(), rev.copy()
    if kind == "2opt":
        order[s: t + 1] = order[s: t + 1][::-1]
        rev[s: t + 1] = ~rev[s: t + 1][::-1]
        return order, rev
    seg_o, seg_r = order[s: t + 1], rev[s: t + 1]
    if flip:
        seg_o, seg_r = seg_o[::-1], ~seg_r[::-1]
    rest_o = np.concatenate([order[:s], order[t + 1:]])
    rest_r = np.concatenate([rev[:s], rev[t + 1:]])
    at = gap if gap < s else gap - (t - s + 1)
    return (np.concatenate([rest_o[:at], seg_o, rest_o[at:]]),
            np.concatenate([rest_r[:at], seg_r, rest_r[at:]]))


def _polish(full: np.ndarray, order: np.ndarray, rev: np.ndarray, max_moves: int = 10_000
            ) -> tuple[np.ndarray, np.ndarray]:
    """Best-improvement local search: 2-opt with direction flips and or-opt until neither improves, then
    the optimal directions for the order found; repeated until nothing improves."""
    order, rev = order.copy(), rev.copy()
    if len(order) < 2:
        return order, _best_directions(full, order)
    for _ in range(max_moves):
        cost = _tour_cost(full, order, rev)
        tol = _IMPROVE_RTOL * max(cost, 1e-300)
        dl, (kind, s, t, gap, flip) = _best_move(full, order, rev)
        if dl >= -tol:
            new_rev = _best_directions(full, order)
            if _tour_cost(full, order, new_rev) < cost - tol:
                rev = new_rev
                continue
            break
        order, rev = _apply_move(order, rev, (kind, s, t, gap, flip))
    return order, rev


# ----------------------------------------------------------------------------------------------------
# Entry point


def sequence_patches(endpoints, method: str = "aco", cost=None, home=None, return_home: bool = False,
                     seed: int = 0, colony: ColonyParams = ColonyParams(), polish: bool | None = None
                     ) -> Sequence:
    """Order and orient the patches to minimise the total transition cost.

    endpoints: (n, 2, 3) mm, each patch's start and end point. method: "aco" | "exact" | "greedy".
    cost: None (Euclidean distance), a callable `cost(exit_point, entry_point) -> float`, or a
    precomputed matrix over the nodes (see the module docstring): (2n, 2n), or (2n + 1, 2n + 1) with
    home as node 2n when `home` is given. home: optional (3,) mm start position; the path then starts
    there. return_home: end the tour back at home (needs home). seed: the colony's numpy Generator seed
    (same seed, same tour). colony: ColonyParams. polish: run 2-opt/or-opt on the result; default True
    for "aco", False for "greedy" (and a no-op for "exact").
    """
    p = _check_endpoints(endpoints)
    h = _check_home(home)
    n = len(p)
    if method not in METHODS:
        raise ConfigError(f"sequencing method = {method!r}: want one of {', '.join(METHODS)}")
    if return_home and h is None:
        raise ConfigError("sequencing return_home = True needs a home position (home = None)")
    if method == "exact" and n > EXACT_MAX_PATCHES:
        raise ConfigError(f"sequencing method = 'exact': {n} patches, at most {EXACT_MAX_PATCHES}; "
                          f"use method = 'aco'")
    if not isinstance(colony, ColonyParams):
        raise ConfigError(f"colony = {colony!r}: want a ColonyParams")
    if cost is None or callable(cost):
        c = cost_matrix(p, cost, h)
    else:
        c = cost
    c = _check_matrix(c, n, h is not None)
    full = _full_matrix(c, n, h is not None, return_home)

    history = np.zeros(0)
    if method == "exact":
        order, rev = _exact(full, n)
    elif method == "greedy":
        order, rev = _greedy(full, n)
    else:
        order, rev, history = _colony(full, n, colony, np.random.default_rng(seed))
    unpolished = _tour_cost(full, order, rev)
    if polish is None:
        polish = method == "aco"
    if polish and n > 1:
        order, rev = _polish(full, order, rev)

    e, x = _tour_nodes(order, rev)
    legs = list(full[x[:-1], e[1:]])
    if h is not None:
        legs.insert(0, full[2 * n, e[0]])
        if return_home:
            legs.append(full[x[-1], 2 * n])
    legs = tuple(float(v) for v in legs)
    return Sequence(order=order.astype(int), reversed=rev.astype(bool), total_cost=float(sum(legs)),
                    transition_costs=legs, method=method, history=history, unpolished_cost=unpolished)
