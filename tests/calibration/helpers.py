"""Synthetic stripes: the film of a known gun across test strokes, read every 1 mm, with gauge noise."""

from __future__ import annotations

import math

import numpy as np

from opl.calibration.profile import film_across_stroke
from opl.calibration.stripes import Stripe
from opl.gun.models import GUN_PRESETS

TRUE_GUN = GUN_PRESETS["gasparetto2010"]  # H0 = 200 mm
#: The issue's five stripes: (name, speed mm/s, standoff mm, rotation deg).
FIVE = (
    ("slow", 200.0, 200.0, 0.0),
    ("fast", 400.0, 200.0, 0.0),
    ("along", 300.0, 200.0, 90.0),
    ("far_across", 300.0, 250.0, 0.0),
    ("far_along", 300.0, 250.0, 90.0),
)
#: Held out: another speed and another standoff.
HELD_OUT = ("held_out", 250.0, 230.0, 0.0)


def extent_mm(gun, standoff_mm: float, rotation_deg: float) -> float:
    """Half the footprint's extent across the stroke at that standoff (mm)."""
    k = standoff_mm / gun.standoff_mm
    half = gun.half_width_mm if rotation_deg % 180 == 0 else gun.half_length_mm
    return half * k


def stripe(gun, name, speed, standoff, rotation_deg, rng=None, noise=0.03, flow=None) -> Stripe:
    """One stripe read every 1 mm over 1.2 x the footprint's extent; Gaussian noise of `noise` x the
    stripe's true peak, negative readings clipped to 0."""
    half = math.ceil(1.2 * extent_mm(gun, standoff, rotation_deg))
    x = np.arange(-half, half + 1, 1.0)
    t = film_across_stroke(gun, x, speed, standoff, math.radians(rotation_deg))
    if rng is not None and noise > 0:
        t = np.clip(t + rng.normal(0.0, noise * t.max(), t.shape), 0.0, None)
    return Stripe(name=name, x_mm=x, thickness_mm=t, speed_mm_s=speed, standoff_mm=standoff,
                  rotation_rad=math.radians(rotation_deg), flow_mm3_s=flow)


def five_stripes(seed: int, gun=TRUE_GUN, noise=0.03, plan=FIVE) -> list[Stripe]:
    rng = np.random.default_rng(seed)
    return [stripe(gun, *p, rng=rng, noise=noise) for p in plan]


def rate_map_rms_error(fitted, true=TRUE_GUN, step_mm: float = 1.0) -> float:
    """rms difference of the two guns' deposition-rate maps at the true gun's standoff, over a grid
    covering both footprints, as a fraction of the true map's peak."""
    from opl.scene import gun_at_standoff

    f = gun_at_standoff(fitted, true.standoff_mm)
    a = 1.05 * max(true.half_width_mm, f.half_width_mm)
    b = 1.05 * max(true.half_length_mm, f.half_length_mm)
    x, y = np.meshgrid(np.arange(-a, a + step_mm, step_mm), np.arange(-b, b + step_mm, step_mm))
    qt, qf = true.rate_plane(x, y), f.rate_plane(x, y)
    inside = (qt > 0) | (qf > 0)
    return float(np.sqrt(np.mean((qf - qt)[inside] ** 2)) / qt.max())
