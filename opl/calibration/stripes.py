"""Measured stripes: the film across one test stroke, and the checks that a set of them can be fitted."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from opl.errors import ConfigError

#: The fewest readings a stripe's profile is fitted from.
MIN_READINGS = 3


@dataclass(frozen=True)
class Stripe:
    """One measured stripe. name: its id in the CSV; x_mm (n,): offsets across the stroke from its centre
    line; thickness_mm (n,): the film there; speed_mm_s, standoff_mm: the stroke's; rotation_rad: the
    angle of the gun's long footprint axis from the across-stroke direction (0: across, pi/2: along);
    flow_mm3_s: the paint flow leaving the gun (mm^3/s), or None if not measured."""

    name: str
    x_mm: np.ndarray
    thickness_mm: np.ndarray
    speed_mm_s: float
    standoff_mm: float
    rotation_rad: float
    flow_mm3_s: float | None = None

    @property
    def count(self) -> int:
        return len(self.x_mm)

    @property
    def peak_mm(self) -> float:
        return float(np.max(self.thickness_mm))

    @property
    def rotation_deg(self) -> float:
        return math.degrees(self.rotation_rad)

    def deposited_mm3_s(self) -> float:
        """Film volume laid per second: the film's area across the stroke (mm^2, trapezoids over the
        readings in x order) times the speed (mm/s)."""
        order = np.argsort(self.x_mm, kind="stable")
        return float(np.trapezoid(self.thickness_mm[order], self.x_mm[order]) * self.speed_mm_s)

    def transfer_efficiency(self) -> float | None:
        """Measured transfer efficiency: deposited film volume per second / flow (None without a flow)."""
        return None if self.flow_mm3_s is None else self.deposited_mm3_s() / self.flow_mm3_s


#: A stripe whose readings end above this fraction of its peak has not been read out to its edges.
EDGE_FRACTION = 0.1


def coverage_warnings(stripes: list[Stripe]) -> list[str]:
    """One line per stripe whose readings stop before the film falls to EDGE_FRACTION of its peak at
    either end: its width, and so the footprint's, rests on an extrapolation."""
    out = []
    for s in stripes:
        order = np.argsort(s.x_mm, kind="stable")
        t = s.thickness_mm[order]
        ends = [name for name, v in (("low", t[0]), ("high", t[-1])) if v > EDGE_FRACTION * s.peak_mm]
        if ends:
            out.append(f"stripe {s.name}: the film at the {' and '.join(ends)} x_mm end of the readings is over "
                       f"{EDGE_FRACTION:.0%} of its peak: read further out to measure the footprint's edge")
    return out


def check_stripes(stripes: list[Stripe], source: str = "stripes") -> None:
    """Raise a one-line ConfigError if the stripes cannot be fitted (too few readings, no film)."""
    if not stripes:
        raise ConfigError(f"{source}: no stripes")
    for s in stripes:
        if s.count < MIN_READINGS:
            raise ConfigError(f"{source}: stripe {s.name}: {s.count} reading{'s' if s.count != 1 else ''}; a "
                              f"stripe's profile needs at least {MIN_READINGS}")
        if len(np.unique(s.x_mm)) < MIN_READINGS:
            raise ConfigError(f"{source}: stripe {s.name}: readings at {len(np.unique(s.x_mm))} distinct x_mm; a "
                              f"stripe's profile needs at least {MIN_READINGS}")
        if s.peak_mm <= 0:
            raise ConfigError(f"{source}: stripe {s.name}: every thickness_mm is 0 (no film to fit)")
