"""Shared fixtures for the robot tests: one reachable panel raster, solved and timed once per session."""

import numpy as np
import pytest

from opl.robot.joint_path import solve_toolpath
from opl.robot.model import irb52
from opl.robot.synthetic import raster_toolpath
from opl.robot.timing import time_joint_path

# The panel used throughout: 600 x 400 mm, gun plane at x = 1100 mm, centre z = 1200 mm, gun spraying +x.
PANEL = dict(centre_mm=(1100.0, 0.0, 1200.0), width_mm=600.0, height_mm=400.0, spacing_mm=100.0,
             speed_mm_s=500.0)


@pytest.fixture(scope="session")
def robot():
    return irb52()


@pytest.fixture(scope="session")
def panel_toolpath():
    return raster_toolpath([PANEL])


@pytest.fixture(scope="session")
def panel_joint_path(robot, panel_toolpath):
    return solve_toolpath(robot, panel_toolpath)


@pytest.fixture(scope="session")
def panel_trajectory(robot, panel_joint_path):
    return time_joint_path(robot, panel_joint_path)


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


@pytest.fixture
def panel():
    """Keyword arguments of `panel_raster` for the test panel (a fresh copy)."""
    return dict(PANEL)


@pytest.fixture
def random_q():
    def draw(robot, rng, n, margin_rad=0.05):
        """(n, 6) joint vectors uniformly inside the limits (less a margin)."""
        lo, hi = robot.lower_rad + margin_rad, robot.upper_rad - margin_rad
        return lo + (hi - lo) * rng.random((n, 6))

    return draw
