"""Property-based: over scene parameters the pipeline never crashes: it returns a result or an OplError."""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from opl.errors import OplError
from opl.run.pipeline import run_scene
from opl.planning.planner import plan
from opl.scene import load_scene

from .conftest import write_small_scene

finite = dict(allow_nan=False, allow_infinity=False)
def mostly(lo, hi, wild_lo, wild_hi):
    """Floats mostly in a working range [lo, hi], sometimes anywhere in [wild_lo, wild_hi]."""
    return st.one_of(st.floats(min_value=lo, max_value=hi, **finite),
                     st.floats(min_value=wild_lo, max_value=wild_hi, **finite))


PARAMS = dict(
    standoff=mostly(120, 300, -50, 5000),
    target=mostly(0.2, 2.0, -0.5, 50.0),
    tolerance=mostly(0.03, 0.3, -0.1, 1.2),
    patches=st.one_of(st.integers(min_value=-1, max_value=6), st.just('"auto"')),
    x=mostly(950, 1400, 0, 4000),
    z=mostly(700, 1500, -500, 3000),
    ry=mostly(-110, -70, -180, 180),
    # (not beyond 4x: a 300 x 400 mm panel at 20x is a 6 x 8 m wall whose plan alone takes minutes, which
    # says nothing about crashing and everything about the suite's time budget)
    scale=mostly(0.5, 1.8, -1, 4),
)


def scene_with(folder, standoff, target, tolerance, patches, x, z, ry, scale):
    return write_small_scene(folder, **{
        "standoff_mm = 200.0": f"standoff_mm = {standoff!r}",
        "target_mm = 0.9": f"target_mm = {target!r}",
        "tolerance = 0.1": f"tolerance = {tolerance!r}",
        "patches = 1": f"patches = {patches}",
        "position_mm = [1150.0, 0.0, 1150.0]": f"position_mm = [{x!r}, 0.0, {z!r}]\nscale = {scale!r}",
        "rotation_deg = [0.0, -90.0, 0.0]": f"rotation_deg = [0.0, {ry!r}, 0.0]",
    })


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(**PARAMS)
def test_planning_never_crashes(tmp_path_factory, standoff, target, tolerance, patches, x, z, ry, scale):
    folder = tmp_path_factory.mktemp("prop")
    try:
        p = plan(load_scene(scene_with(folder, standoff, target, tolerance, patches, x, z, ry, scale)))
    except OplError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert p.toolpath.strokes and all(math.isfinite(s.speed_mm_s) for s in p.toolpath.strokes)


@pytest.mark.slow
@settings(max_examples=5, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(**PARAMS)
def test_whole_run_never_crashes(tmp_path_factory, standoff, target, tolerance, patches, x, z, ry, scale):
    folder = tmp_path_factory.mktemp("prop")
    try:
        result = run_scene(load_scene(scene_with(folder, standoff, target, tolerance, patches, x, z, ry, scale)),
                           show_progress=False, film_frames=4)
    except OplError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert result.coating.deposited_mm3 <= result.coating.sprayed_mm3 * (1 + 1e-9)
