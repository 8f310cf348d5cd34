"""The forward model: the film across one straight stroke on a flat plate normal to the gun.

A plate at standoff H normal to the spray axis gets the rate of the gun held at H
(`opl.scene.gun_at_standoff`: footprint x H/H0, same flux; on such a plate the deposition law's
cos(eta)/cos(theta) is 1, so this is `opl.gun.deposition` exactly). The stroke moves at speed v with the
footprint's long axis at angle theta from the across-stroke direction; the point at offset x across the
stroke collects T(x) = (1/v) int q(x cos theta + y sin theta, -x sin theta + y cos theta) dy.

At theta = 0 (and for a round footprint at any theta) that is the model's closed form `stroke_profile`.
Otherwise the integral runs over the chord of the footprint's ellipse (half_width_mm, half_length_mm) that
the line cuts, by Gauss-Legendre in phi with y = m + h sin(phi): the footprint meets zero at the rim like
a power of the distance to it, which the substitution smooths.
"""

from __future__ import annotations

import math

import numpy as np

from opl.gun.models import BetaGun, GunModel
from opl.scene import gun_at_standoff

#: Gauss-Legendre nodes along the chord for rotated footprints.
CHORD_NODES = 64
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(CHORD_NODES)


def is_across(rotation_rad: float) -> bool:
    """The long axis across the stroke (theta = 0 modulo pi)."""
    r = math.remainder(rotation_rad, math.pi)
    return abs(r) < 1e-9


def is_along(rotation_rad: float) -> bool:
    """The long axis along the stroke (theta = pi/2 modulo pi)."""
    r = math.remainder(rotation_rad - math.pi / 2, math.pi)
    return abs(r) < 1e-9


def film_across_stroke(gun: GunModel, x_mm: np.ndarray, speed_mm_s: float, standoff_mm: float,
                       rotation_rad: float = 0.0) -> np.ndarray:
    """Film (mm) at offsets x_mm (n,) across one stroke at speed_mm_s, at standoff_mm on a plate normal to
    the gun, the long footprint axis at rotation_rad from the across-stroke direction."""
    g = gun_at_standoff(gun, standoff_mm)
    x = np.asarray(x_mm, dtype=float)
    if is_across(rotation_rad) or isinstance(g, BetaGun):
        return g.stroke_profile(x, speed_mm_s)
    return _chord_integral(g, x, rotation_rad) / speed_mm_s


def _chord_integral(gun: GunModel, x: np.ndarray, rotation_rad: float) -> np.ndarray:
    """int q dy along the line at offset x (n,) across a stroke turned by rotation_rad (mm^2/s)."""
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    ia, ib = 1.0 / gun.half_width_mm**2, 1.0 / gun.half_length_mm**2
    # (x c + y s)^2 / A^2 + (-x s + y c)^2 / B^2 = 1: alpha y^2 + 2 beta y + gamma = 0
    alpha = s * s * ia + c * c * ib
    beta = x * c * s * (ia - ib)
    gamma = x * x * (c * c * ia + s * s * ib) - 1.0
    disc = beta * beta - alpha * gamma
    inside = disc > 0
    mid = -beta / alpha
    half = np.sqrt(np.where(inside, disc, 0.0)) / alpha
    phi = 0.5 * math.pi * _NODES
    y = mid[:, None] + half[:, None] * np.sin(phi)[None, :]
    xx = x[:, None]
    q = gun.rate_plane(xx * c + y * s, -xx * s + y * c)
    w = 0.5 * math.pi * _WEIGHTS * np.cos(phi)
    out = half * (q @ w)
    return np.where(inside, out, 0.0)
