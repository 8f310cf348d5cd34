"""The particle swarm (written here) and the scipy cross-check on functions with known minima."""

import numpy as np
import pytest

from opl.studies.corner2d import de_minimise, pso_minimise
from opl.errors import ConfigError

CENTRE = np.array([1.5, -2.0, 0.25, 3.0])


def shifted_sphere(pop):
    return np.sum((np.atleast_2d(pop) - CENTRE) ** 2, axis=1)


def rosenbrock(pop):
    p = np.atleast_2d(pop)
    return (1 - p[:, 0]) ** 2 + 100 * (p[:, 1] - p[:, 0] ** 2) ** 2


def test_pso_finds_the_sphere_minimum_with_the_papers_settings():
    res = pso_minimise(shifted_sphere, np.full(4, -5.0), np.full(4, 5.0), np.random.default_rng(0))
    np.testing.assert_allclose(res.x, CENTRE, atol=1e-2)
    assert res.value < 1e-3
    assert res.evaluations == 40 * 50 and len(res.history) == 50
    assert all(b <= a for a, b in zip(res.history, res.history[1:]))  # the best never gets worse


def test_pso_finds_a_minimum_on_the_wall_of_the_box():
    res = pso_minimise(shifted_sphere, np.array([-1.0, -1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0, 1.0]),
                       np.random.default_rng(4))
    np.testing.assert_allclose(res.x, [1.0, -1.0, 0.25, 1.0], atol=1e-2)


def test_pso_rosenbrock_valley():
    res = pso_minimise(rosenbrock, [-2.0, -1.0], [2.0, 3.0], np.random.default_rng(1), generations=200)
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=0.05)


def test_pso_is_deterministic_for_a_seed_and_differs_between_seeds():
    a = pso_minimise(shifted_sphere, np.full(4, -5.0), np.full(4, 5.0), np.random.default_rng(7), generations=5)
    b = pso_minimise(shifted_sphere, np.full(4, -5.0), np.full(4, 5.0), np.random.default_rng(7), generations=5)
    c = pso_minimise(shifted_sphere, np.full(4, -5.0), np.full(4, 5.0), np.random.default_rng(8), generations=5)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.history == b.history
    assert not np.array_equal(a.x, c.x)


def test_de_cross_check_finds_the_same_minimum():
    res = de_minimise(shifted_sphere, np.full(4, -5.0), np.full(4, 5.0), seed=0, maxiter=50)
    np.testing.assert_allclose(res.x, CENTRE, atol=1e-6)
    again = de_minimise(shifted_sphere, np.full(4, -5.0), np.full(4, 5.0), seed=0, maxiter=50)
    np.testing.assert_array_equal(res.x, again.x)


def test_bad_bounds_are_config_errors():
    with pytest.raises(ConfigError, match="bounds"):
        pso_minimise(shifted_sphere, [0.0, 1.0], [1.0, 0.5], np.random.default_rng(0))
