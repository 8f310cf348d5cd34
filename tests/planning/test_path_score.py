"""The paper's G, checked by hand, and the selection rule."""

import numpy as np
import pytest

from opl.planning.score import PlanFigures, cycle_time_s, g_scores, move_time_s, plan_figures, select


def test_paper_g_ranking_on_two_hand_made_plans():
    """Two plans with dc = 13 / 15, ps = 12 / 14 and lm = 5461 / 4539 (any units: the column is normalised).

    By hand: 1/dc = 1/13, 1/15 -> normalised 15/28 = 0.5357, 13/28 = 0.4643; 1/ps = 1/12, 1/14 -> 7/13 =
    0.5385, 6/13 = 0.4615; lm -> 0.5461, 0.4539. G1 = 1.6203 (the paper's plan 1 exactly), G2 = 1.3797.
    The paper prints 0.4623 and G2 = 1.3777 for plan 2: its 1/dc column then sums to 0.998, not 1 (a typo).
    """
    s = g_scores([PlanFigures(13, 12, 5461.0), PlanFigures(15, 14, 4539.0)])
    assert s.columns.sum(axis=0) == pytest.approx([1, 1, 1])
    assert s.columns[:, 0] == pytest.approx([15 / 28, 13 / 28])
    assert s.columns[:, 1] == pytest.approx([7 / 13, 6 / 13])
    assert s.columns[:, 2] == pytest.approx([0.5461, 0.4539])
    assert round(float(s.g[0]), 4) == 1.6203  # the paper's plan 1
    assert s.g[1] == pytest.approx(13 / 28 + 6 / 13 + 0.4539)
    assert s.g[0] > s.g[1]
    assert select(s.g, np.array([10.0, 10.0])) == 0


def test_weights_and_zero_counts():
    s = g_scores([PlanFigures(0, 0, 100.0), PlanFigures(1, 2, 300.0)], weights=(2.0, 0.0, 1.0))
    # a zero count is counted as 0.5: 1/dc = 2 and 1 -> 2/3, 1/3
    assert s.columns[:, 0] == pytest.approx([2 / 3, 1 / 3])
    assert s.g == pytest.approx([2 * 2 / 3 + 0.25, 2 * 1 / 3 + 0.75])


def test_select_coverage_then_time_then_g():
    g = np.array([3.0, 2.0, 1.0, 5.0])
    t = np.array([100.0, 98.0, 90.0, 80.0])
    cov = np.array([1.0, 1.0, 1.0, 0.9])
    # plan 3 is fastest with the best G but misses 10 % of the patch; of the rest plan 2 is fastest (90 s),
    # and within 5 % of it (<= 94.5 s) only plan 2 remains
    assert select(g, t, 0.05, cov) == 2
    # with a 12 % slack plans 1 and 2 compete (<= 100.8 s: all three) and the largest G wins
    assert select(g, t, 0.12, cov) == 0
    assert select(g, t, 0.05) == 3  # no coverage figures: all plans compete


def test_plan_figures_of_a_zigzag_and_a_one_way_raster():
    a0, a1 = np.array([[0, 0, 0], [100, 0, 0.0]]), np.array([[100, 30, 0], [0, 30, 0.0]])
    turn = np.array([[100, 0, 0], [100, 30, 0.0]])
    z = plan_figures([a0, turn, a1], [np.array([1, 0, 0.0]), np.array([-1, 0, 0.0])])
    assert (z.dc, z.ps, z.lm_mm) == (1, 2, pytest.approx(30.0))
    b1 = np.array([[0, 30, 0], [100, 30, 0.0]])
    back = np.array([[100, 0, 0], [0, 30, 0.0]])
    o = plan_figures([a0, back, b1], [np.array([1, 0, 0.0]), np.array([1, 0, 0.0])])
    assert (o.dc, o.ps) == (0, 2) and o.lm_mm == pytest.approx(100.0)


def test_move_and_cycle_times():
    # triangular profile below v^2/a, trapezoidal above
    assert move_time_s(100.0, 500.0, 2000.0) == pytest.approx(2 * np.sqrt(100 / 2000))
    assert move_time_s(1000.0, 500.0, 2000.0) == pytest.approx(1000 / 500 + 500 / 2000)
    t = cycle_time_s([1000.0, 1000.0], 100.0, [100.0], 500.0, 2000.0)
    assert t == pytest.approx(20.0 + 2 * np.sqrt(100 / 2000) + 100 / 2000)
