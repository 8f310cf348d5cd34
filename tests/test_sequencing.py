"""Patch order (opl.planning.sequencing): exact DP against brute force, colony against the exact optimum."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from opl.planning import sequencing as seq
from opl.errors import ConfigError, GeometryError, OplError
from opl.planning.sequencing import ColonyParams, Sequence, cost_matrix, distance_cost, sequence_patches


def random_patches(rng: np.random.Generator, n: int, kind: str = "uniform") -> np.ndarray:
    """(n, 2, 3) mm: independent uniform end points, or raster-like patches (ends either side of a centre)."""
    if kind == "uniform":
        return rng.uniform(0.0, 1000.0, (n, 2, 3))
    centre = np.c_[rng.uniform(0.0, 2000.0, (n, 2)), rng.uniform(0.0, 300.0, n)]
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    half = rng.uniform(50.0, 300.0, n)[:, None]
    return np.stack([centre - half * axis, centre + half * axis], axis=1)


def brute_force(full: np.ndarray, n: int) -> float:
    """Minimum over all orders (loop) and all 2^n directions (vectorised) on a depot-closed matrix."""
    d = 2 * n
    flips = ((np.arange(1 << n)[:, None] >> np.arange(n)[None, :]) & 1).astype(int)  # (2^n, n)
    best = np.inf
    for perm in itertools.permutations(range(n)):
        entry = 2 * np.array(perm)[None, :] + flips
        exit_ = entry ^ 1
        cost = full[d, entry[:, 0]] + full[exit_[:, :-1], entry[:, 1:]].sum(axis=1) + full[exit_[:, -1], d]
        best = min(best, float(cost.min()))
    return best


def recost(c: np.ndarray, s: Sequence, home: bool, return_home: bool) -> float:
    """A sequence's cost recomputed from its nodes and the user's matrix."""
    nodes = s.nodes
    total = float(c[nodes[:-1, 1], nodes[1:, 0]].sum())
    if home:
        total += c[-1, nodes[0, 0]]
        if return_home:
            total += c[nodes[-1, 1], -1]
    return total


CASES = [(None, False), ("home", False), ("home", True)]


# ---------------------------------------------------------------------------------------------------
# Exact solver against brute force


EXACT_CASES = [(n, home, back, asym) for n in range(1, 7) for home, back in CASES for asym in (False, True)]
EXACT_CASES += [(7, "home", False, True), (7, "home", True, False)]  # n = 7: 645,120 tours each


@pytest.mark.parametrize("n,home,return_home,asymmetric", EXACT_CASES)
def test_exact_matches_brute_force(n, home, return_home, asymmetric):
    rng = np.random.default_rng(100 * n + 10 * return_home + asymmetric)
    p = random_patches(rng, n)
    h = rng.uniform(0.0, 1000.0, 3) if home else None
    c = cost_matrix(p, home=h)
    if asymmetric:
        c = c * rng.uniform(0.3, 3.0, c.shape)
    s = sequence_patches(p, "exact", cost=c, home=h, return_home=return_home)
    full = seq._full_matrix(c, n, h is not None, return_home)
    assert s.total_cost == pytest.approx(brute_force(full, n), rel=1e-12, abs=1e-9)
    assert s.total_cost == pytest.approx(recost(c, s, h is not None, return_home), rel=1e-12)
    assert sorted(s.order.tolist()) == list(range(n))


def test_best_directions_is_optimal_for_its_order():
    rng = np.random.default_rng(3)
    for n in range(1, 8):
        full = rng.uniform(0.0, 10.0, (2 * n + 1, 2 * n + 1))
        order = rng.permutation(n)
        rev = seq._best_directions(full, order)
        best = min(seq._tour_cost(full, order, np.array(bits, dtype=bool))
                   for bits in itertools.product([0, 1], repeat=n))
        assert seq._tour_cost(full, order, rev) == pytest.approx(best, rel=1e-12)


def test_local_search_moves_change_the_cost_by_their_predicted_delta():
    """Every best move's predicted gain (2-opt with flips, or-opt, asymmetric costs) is the real one."""
    rng = np.random.default_rng(4)
    kinds = set()
    for trial in range(400):
        n = int(rng.integers(2, 10))
        full = rng.uniform(0.0, 10.0, (2 * n + 1, 2 * n + 1))
        if trial % 3 == 0:
            full[:, -1] = 0.0  # open end, as without return_home
        order, rev = rng.permutation(n), rng.random(n) < 0.5
        delta, move = seq._best_move(full, order, rev)
        new_order, new_rev = seq._apply_move(order, rev, move)
        kinds.add((move[0], move[4]))
        assert sorted(new_order.tolist()) == list(range(n))
        change = seq._tour_cost(full, new_order, new_rev) - seq._tour_cost(full, order, rev)
        assert change == pytest.approx(delta, abs=1e-9)
    assert kinds == {("2opt", False), ("oropt", False), ("oropt", True)}


def test_polish_never_worsens_and_reaches_a_local_optimum():
    rng = np.random.default_rng(5)
    for _ in range(30):
        n = int(rng.integers(2, 15))
        full = rng.uniform(0.0, 10.0, (2 * n + 1, 2 * n + 1))
        order, rev = rng.permutation(n), rng.random(n) < 0.5
        o, r = seq._polish(full, order, rev)
        assert seq._tour_cost(full, o, r) <= seq._tour_cost(full, order, rev) + 1e-12
        assert seq._best_move(full, o, r)[0] >= -1e-9


# ---------------------------------------------------------------------------------------------------
# The colony against the exact optimum


def test_colony_within_one_percent_of_exact_on_random_instances():
    rng = np.random.default_rng(2026)
    gaps = []
    for k in range(24):
        n = int(rng.integers(8, 13))
        p = random_patches(rng, n, "uniform" if k % 2 else "raster")
        h = rng.uniform(0.0, 1000.0, 3) if k % 3 else None
        back = h is not None and k % 4 == 1
        c = cost_matrix(p, home=h)
        if k % 5 == 4:
            c = c * rng.uniform(0.5, 2.0, c.shape)  # asymmetric
        exact = sequence_patches(p, "exact", cost=c, home=h, return_home=back)
        aco = sequence_patches(p, "aco", cost=c, home=h, return_home=back, seed=k)
        assert aco.total_cost >= exact.total_cost - 1e-9
        assert aco.total_cost == pytest.approx(recost(c, aco, h is not None, back), rel=1e-12)
        gaps.append(aco.total_cost / exact.total_cost - 1.0)
    assert max(gaps) < 0.01, gaps


def test_colony_beats_or_ties_greedy_and_history_is_monotone():
    rng = np.random.default_rng(7)
    p = random_patches(rng, 25, "raster")
    aco = sequence_patches(p, "aco", seed=1)
    greedy = sequence_patches(p, "greedy")
    assert aco.total_cost <= greedy.total_cost + 1e-9
    assert aco.history.shape == (ColonyParams().iterations,)
    assert np.all(np.diff(aco.history) <= 1e-12)
    assert aco.total_cost <= aco.history[-1] + 1e-9
    assert 0 <= aco.converged_at < len(aco.history)


def test_plain_colony_runs_without_local_search():
    rng = np.random.default_rng(8)
    p = random_patches(rng, 10)
    plain = seq.COLONY_PRESETS["paper"]
    s = sequence_patches(p, "aco", colony=plain, polish=False)
    assert s.total_cost == pytest.approx(s.unpolished_cost)
    assert s.total_cost == pytest.approx(s.history[-1])
    polished = sequence_patches(p, "aco", colony=plain)
    assert polished.total_cost <= s.total_cost + 1e-9


def test_same_seed_same_tour():
    rng = np.random.default_rng(9)
    p = random_patches(rng, 15)
    params = ColonyParams(local_search="best", q0=0.3)
    a = sequence_patches(p, "aco", seed=42, colony=params)
    b = sequence_patches(p, "aco", seed=42, colony=params)
    assert np.array_equal(a.order, b.order) and np.array_equal(a.reversed, b.reversed)
    assert np.array_equal(a.history, b.history) and a.total_cost == b.total_cost
    others = [sequence_patches(p, "aco", seed=s, colony=params).history.tolist() for s in range(5)]
    assert len({tuple(h) for h in others}) > 1  # the seed does reach the colony


# ---------------------------------------------------------------------------------------------------
# Costs


def test_asymmetric_matrix_hidden_chain_is_found():
    """Only one direction of one chain is cheap: every method must follow it, never walk it backwards."""
    rng = np.random.default_rng(10)
    n = 9
    p = random_patches(rng, n)
    perm, flips = rng.permutation(n), rng.random(n) < 0.5
    entry = 2 * perm + flips
    c = np.full((2 * n, 2 * n), 100.0)
    c[entry[:-1] ^ 1, entry[1:]] = 1.0  # the chain, one way only
    for method in ("exact", "aco"):
        s = sequence_patches(p, method, cost=c)
        assert s.total_cost == pytest.approx(n - 1.0)
        assert np.array_equal(s.order, perm) and np.array_equal(s.reversed, flips)
    rev_path = sequence_patches(p, "exact", cost=c.T)
    assert np.array_equal(rev_path.order, perm[::-1]) and np.array_equal(rev_path.reversed, ~flips[::-1])


def test_unused_matrix_entries_are_ignored():
    """The diagonal and the pairs inside one patch are never legs: NaN or huge values there change nothing."""
    rng = np.random.default_rng(14)
    p = random_patches(rng, 9)
    c = cost_matrix(p)
    dirty = c.copy()
    i = np.arange(len(c))
    dirty[i, i] = np.nan
    dirty[i, i ^ 1] = 1e300
    for method in ("exact", "aco", "greedy"):
        a, b = sequence_patches(p, method, cost=c), sequence_patches(p, method, cost=dirty)
        assert a.total_cost == b.total_cost and np.array_equal(a.order, b.order)


def test_callable_cost_equals_its_matrix():
    """A weighted axis time (x slow, z fast) as a callable gives the same tour as its matrix."""
    def axis_time_s(a, b):
        return float(np.max(np.abs(b - a) / np.array([200.0, 500.0, 800.0])))

    rng = np.random.default_rng(11)
    p, h = random_patches(rng, 8), rng.uniform(0.0, 1000.0, 3)
    c = cost_matrix(p, axis_time_s, h)
    assert c[1, 2] == pytest.approx(axis_time_s(p[0, 1], p[1, 0]))
    a = sequence_patches(p, "exact", cost=axis_time_s, home=h, return_home=True)
    b = sequence_patches(p, "exact", cost=c, home=h, return_home=True)
    assert a.total_cost == pytest.approx(b.total_cost) and np.array_equal(a.order, b.order)
    d = sequence_patches(p, "exact", home=h, return_home=True)  # distance: another optimum
    assert recost(c, d, True, True) >= a.total_cost - 1e-12


def test_distance_cost_and_matrix_layout():
    p = np.array([[[0.0, 0, 0], [100, 0, 0]], [[100, 50, 0], [0, 50, 0]]])
    assert distance_cost(p[0, 1], p[1, 0]) == pytest.approx(50.0)
    assert distance_cost(p[:, 0], p[:, 1]).shape == (2,)
    c = cost_matrix(p, home=[0.0, 0.0, 100.0])
    assert c.shape == (5, 5)
    assert c[1, 2] == pytest.approx(50.0) and c[4, 0] == pytest.approx(100.0)


def test_known_serpentine_and_home_legs():
    """Four parallel strokes, home below the first one's start: the unique optimum is the serpentine."""
    p = np.array([[[0.0, 50 * k, 0], [200.0, 50 * k, 0]] for k in range(4)])
    p = p[[2, 0, 3, 1]]
    home = [0.0, -100.0, 0.0]
    for method in ("exact", "aco", "greedy"):
        s = sequence_patches(p, method, home=home)
        assert s.transition_costs == pytest.approx((100.0, 50.0, 50.0, 50.0))
        assert s.total_cost == pytest.approx(250.0)
        assert s.order.tolist() == [1, 3, 0, 2]
        assert s.reversed.tolist() == [False, True, False, True]
    open_path = sequence_patches(p, "exact")
    assert open_path.total_cost == pytest.approx(150.0) and len(open_path.transition_costs) == 3
    closed = sequence_patches(p, "exact", home=home, return_home=True)
    assert len(closed.transition_costs) == 5 and closed.total_cost == pytest.approx(500.0)
    assert closed.total_cost == pytest.approx(sum(closed.transition_costs))


def test_coincident_ends_chain_at_zero_cost():
    """Patches whose ends touch (zero distance, eta = 1/0 clamped) chain into a zero-cost path."""
    pts = np.array([[k * 10.0, 0.0, 0.0] for k in range(11)])
    p = np.stack([pts[:-1], pts[1:]], axis=1)[[4, 7, 0, 9, 2, 5, 1, 8, 3, 6]]
    for method in ("exact", "aco"):
        s = sequence_patches(p, method)
        assert s.total_cost == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("method", ["aco", "exact", "greedy"])
def test_one_and_two_patches(method):
    one = sequence_patches([[[0, 0, 0], [10, 0, 0]]], method, home=[12, 0, 0])
    assert one.order.tolist() == [0] and one.reversed.tolist() == [True]
    assert one.transition_costs == pytest.approx((2.0,))
    two = sequence_patches([[[0, 0, 0], [10, 0, 0]], [[30, 0, 0], [20, 0, 0]]], method)
    assert two.total_cost == pytest.approx(10.0)


def test_sequence_is_frozen_and_nodes_follow_the_directions():
    s = sequence_patches(random_patches(np.random.default_rng(12), 5), "exact")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.total_cost = 0.0
    with pytest.raises(ValueError):
        s.order[0] = 3
    assert np.array_equal(s.nodes[:, 0], 2 * s.order + s.reversed)
    assert np.array_equal(s.nodes[:, 1] ^ 1, s.nodes[:, 0])
    assert s.history.shape == (0,) and s.converged_at == -1


# ---------------------------------------------------------------------------------------------------
# Bad input: one-line errors that name the item and its value


GOOD = np.random.default_rng(13).uniform(0.0, 100.0, (3, 2, 3))
NAN = GOOD.copy()
NAN[1, 0, 2] = np.nan


@pytest.mark.parametrize("kwargs,error,words", [
    (dict(endpoints=np.zeros((0, 2, 3))), GeometryError, "n = 0"),
    (dict(endpoints=NAN), GeometryError, "patch 1"),
    (dict(endpoints=np.zeros((3, 3))), GeometryError, "(3, 3)"),
    (dict(endpoints=np.zeros((3, 3, 3))), GeometryError, "(n, 2, 3)"),
    (dict(endpoints="abc"), GeometryError, "endpoints"),
    (dict(endpoints=GOOD, method="tabu"), ConfigError, "'tabu'"),
    (dict(endpoints=GOOD, home=[0, 0]), GeometryError, "home"),
    (dict(endpoints=GOOD, home=[0, np.inf, 0]), GeometryError, "home"),
    (dict(endpoints=GOOD, return_home=True), ConfigError, "return_home"),
    (dict(endpoints=GOOD, cost=np.ones((5, 5))), ConfigError, "(6, 6)"),
    (dict(endpoints=GOOD, cost=np.ones((6, 6)), home=[0, 0, 0]), ConfigError, "(7, 7)"),
    (dict(endpoints=GOOD, cost=-np.ones((6, 6))), ConfigError, "-1.0"),
    (dict(endpoints=GOOD, cost=lambda a, b: float("nan")), ConfigError, "nan"),
    (dict(endpoints=GOOD, cost="fast"), ConfigError, "cost matrix"),
    (dict(endpoints=np.zeros((13, 2, 3)), method="exact"), ConfigError, "13 patches"),
    (dict(endpoints=GOOD, colony="paper"), ConfigError, "ColonyParams"),
])
def test_bad_input_raises_one_line_error(kwargs, error, words):
    with pytest.raises(error) as info:
        sequence_patches(**kwargs)
    message = str(info.value)
    assert words in message and "\n" not in message
    assert isinstance(info.value, OplError)


@pytest.mark.parametrize("field,value", [
    ("ants", 0), ("iterations", 2.5), ("alpha", -1.0), ("beta", float("nan")), ("evaporation", 0.0),
    ("evaporation", 1.5), ("q", 0.0), ("q0", 1.2), ("xi", -0.1), ("local_search", "some"), ("ants", True),
])
def test_bad_colony_params(field, value):
    with pytest.raises(ConfigError, match=field):
        ColonyParams(**{field: value})


def test_presets_hold_the_papers_parameters():
    for p in (seq.COLONY_PRESETS["paper"], seq.COLONY_PRESETS["default"], ColonyParams()):
        assert (p.ants, p.iterations, p.alpha, p.beta, p.evaporation, p.q) == (12, 30, 1.0, 5.0, 0.2, 10.0)
    assert seq.COLONY_PRESETS["paper"].local_search == "none"
