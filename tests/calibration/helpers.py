"""The issue's synthetic stripes: the paper's gun as truth, read every 1 mm, 3 % gauge noise clipped at 0."""

from __future__ import annotations

import numpy as np

from opl.calibration.stripes import Stripe
from opl.calibration.synthetic import rate_map_rms_error as _rate_map_rms_error
from opl.calibration.synthetic import synthetic_stripe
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


def stripe(gun, name, speed, standoff, rotation_deg, rng=None, noise=0.03, flow=None) -> Stripe:
    return synthetic_stripe(gun, name, speed, standoff, rotation_deg, rng=rng, noise=noise, flow_mm3_s=flow)


def five_stripes(seed: int, gun=TRUE_GUN, noise=0.03, plan=FIVE) -> list[Stripe]:
    rng = np.random.default_rng(seed)
    return [stripe(gun, *p, rng=rng, noise=noise) for p in plan]


def rate_map_rms_error(fitted, true=TRUE_GUN) -> float:
    return _rate_map_rms_error(fitted, true)
