"""Synthetic stripes from a known gun, and how near a fitted gun comes to it: for trying a measurement
plan (which speeds, standoffs, rotations; how noisy a gauge) before spraying plates, and for the tests.

A synthetic stripe is read every step_mm over `margin` x the footprint's extent across the stroke, with
Gaussian gauge noise of `noise` x the stripe's true peak, negative readings clipped to 0 (a gauge reads
no less than bare plate).
"""

from __future__ import annotations

import math

import numpy as np

from opl.calibration.profile import film_across_stroke, is_across
from opl.calibration.stripes import Stripe
from opl.gun.models import GunModel
from opl.scene import gun_at_standoff


def extent_mm(gun: GunModel, standoff_mm: float, rotation_deg: float) -> float:
    """Half the footprint's extent across the stroke at that standoff (mm), the long or the short
    semi-axis (the larger of the two for an oblique rotation)."""
    k = standoff_mm / gun.standoff_mm
    rot = math.radians(rotation_deg)
    if is_across(rot):
        return gun.half_width_mm * k
    if abs(math.remainder(rot - math.pi / 2, math.pi)) < 1e-9:
        return gun.half_length_mm * k
    return max(gun.half_width_mm, gun.half_length_mm) * k


def synthetic_stripe(gun: GunModel, name: str, speed_mm_s: float, standoff_mm: float, rotation_deg: float,
                     rng: np.random.Generator | None = None, noise: float = 0.03, step_mm: float = 1.0,
                     margin: float = 1.2, flow_mm3_s: float | None = None) -> Stripe:
    """One stripe of `gun` (module docstring); no noise without rng."""
    half = math.ceil(margin * extent_mm(gun, standoff_mm, rotation_deg) / step_mm) * step_mm
    x = np.arange(-half, half + 0.5 * step_mm, step_mm)
    t = film_across_stroke(gun, x, speed_mm_s, standoff_mm, math.radians(rotation_deg))
    if rng is not None and noise > 0:
        t = np.clip(t + rng.normal(0.0, noise * t.max(), t.shape), 0.0, None)
    return Stripe(name=name, x_mm=x, thickness_mm=t, speed_mm_s=speed_mm_s, standoff_mm=standoff_mm,
                  rotation_rad=math.radians(rotation_deg), flow_mm3_s=flow_mm3_s)


def rate_map_rms_error(fitted: GunModel, true: GunModel, step_mm: float = 1.0) -> float:
    """rms difference of the two guns' deposition-rate maps at the true gun's standoff, over the grid
    points inside either footprint (a rectangle 5 % larger than both, every step_mm), as a fraction of
    the true map's peak: how parameters that trade off are judged together."""
    f = gun_at_standoff(fitted, true.standoff_mm)
    a = 1.05 * max(true.half_width_mm, f.half_width_mm)
    b = 1.05 * max(true.half_length_mm, f.half_length_mm)
    x, y = np.meshgrid(np.arange(-a, a + step_mm, step_mm), np.arange(-b, b + step_mm, step_mm))
    qt, qf = true.rate_plane(x, y), f.rate_plane(x, y)
    inside = (qt > 0) | (qf > 0)
    return float(np.sqrt(np.mean((qf - qt)[inside] ** 2)) / qt.max())
