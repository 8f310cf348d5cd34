"""Free joint paths (opl.robot.free_path): found around obstacles in joint space, every segment clear when
checked far finer than the search does, the same path for the same seed, and None when the goal is walled in."""

import numpy as np
import pytest

from opl.robot.free_path import _bisection_order, densified, free_path, segment_clear

LOWER, UPPER = -np.pi * np.ones(6), np.pi * np.ones(6)


def _wall_with_window(q):
    """A slab 0.4 rad thick in joint 1 across the whole space, open only where joints 2 and 3 are both
    within 0.3 rad of 2.0 rad (a window the straight segment from -1.5 to 1.5 rad misses)."""
    in_slab = abs(q[0]) < 0.2
    in_window = abs(q[1] - 2.0) < 0.3 and abs(q[2] - 2.0) < 0.3
    return bool(in_slab and not in_window)


def _clear_fine(in_contact, path, step=1e-3):
    for a, b in zip(path[:-1], path[1:]):
        n = int(np.ceil(np.abs(b - a).max() / step))
        if any(in_contact(a + (b - a) * t) for t in np.linspace(0.0, 1.0, n + 1)):
            return False
    return True


def test_bisection_order_visits_every_interior_index_once():
    for n in (1, 2, 3, 7, 8, 33):
        order = _bisection_order(n)
        assert sorted(order) == list(range(1, n))
    assert _bisection_order(8)[0] == 4


def test_segment_clear_sees_a_thin_obstacle_in_the_middle():
    def thin(q):  # 0.012 rad wide: a check every 0.01 rad cannot step over it
        return abs(q[0]) < 0.006

    qa, qb = np.full(6, -1.0), np.full(6, 1.0)
    assert not segment_clear(thin, qa, qb, step_rad=0.01)
    assert segment_clear(thin, qa, np.full(6, -0.5), step_rad=0.01)


def test_a_path_through_the_window_is_found_and_clear():
    qa = np.array([-1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    qb = np.array([1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not segment_clear(_wall_with_window, qa, qb)
    path = free_path(_wall_with_window, qa, qb, LOWER, UPPER, seed=3, max_nodes=6000)
    assert path is not None
    np.testing.assert_array_equal(path[0], qa)
    np.testing.assert_array_equal(path[-1], qb)
    assert _clear_fine(_wall_with_window, path)
    # it crosses the slab through the window
    crossing = [p for p in densified(path, 0.01) if abs(p[0]) < 0.2]
    assert crossing and all(abs(p[1] - 2.0) < 0.3 and abs(p[2] - 2.0) < 0.3 for p in crossing)
    # the same seed, the same path
    again = free_path(_wall_with_window, qa, qb, LOWER, UPPER, seed=3, max_nodes=6000)
    np.testing.assert_array_equal(path, again)


def test_a_straight_clear_segment_is_the_path():
    qa, qb = np.zeros(6), np.full(6, 0.5)
    path = free_path(lambda q: False, qa, qb, LOWER, UPPER)
    np.testing.assert_array_equal(path, [qa, qb])


@pytest.mark.parametrize("blocked_end", ["goal walled in", "start in contact"])
def test_no_path_when_the_goal_cannot_be_reached(blocked_end):
    qa, qb = np.zeros(6), np.full(6, 1.0)
    if blocked_end == "goal walled in":  # a closed shell in joint space around qb
        def in_contact(q):
            return 0.2 < np.abs(q - qb).max() < 0.4
    else:
        def in_contact(q):
            return np.abs(q - qa).max() < 0.1
    assert free_path(in_contact, qa, qb, LOWER, UPPER, max_nodes=300) is None


def test_densified_spacing_and_corners():
    path = np.array([np.zeros(6), np.full(6, 1.0), np.array([1.0, 1.0, 1.0, 1.0, 1.0, -0.5])])
    d = densified(path, 0.1)
    assert np.abs(np.diff(d, axis=0)).max() <= 0.1 + 1e-12
    for corner in path:
        assert np.any(np.all(np.isclose(d, corner), axis=1))
    np.testing.assert_array_equal(d[0], path[0])
    np.testing.assert_array_equal(d[-1], path[-1])
