"""Spray-gun deposition models on their reference plane (MODELS.md sections 2 and 6).

A model gives the film growth rate q (mm/s) at a point (x, y) of the plane perpendicular to the spray axis
at the reference standoff H (mm), x along the footprint's long axis, y along its short axis; the gun moves
along y. Every model offers the rate on that plane, the total flux (mm^3/s, the paint volume per second
that the model deposits on the plane), and the closed-form stroke profile across the motion direction:
the film (mm) that one pass at speed v leaves at lateral offset x. The rate on arbitrary surfaces for an
arbitrary gun pose is in `opl.gun.deposition`.

Every model also carries a transfer efficiency (0 < TE <= 1, default 1): the share of the paint leaving
the gun that its footprint deposits on a plate catching the whole footprint (the rest bounces off or
drifts away). The footprint's flux is what lands; the gun sprays flux / TE (`sprayed_mm3_s`), which is
what a run's paint balance charges for. A calibration from measured stripes and flow rates gives it
(`opl.calibration`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import beta as beta_fn
from scipy.special import erf

from opl.errors import ConfigError


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(f"gun parameter {name} = {value!r} must be a finite number > 0")


def _check_transfer_efficiency(value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= 1):
        raise ConfigError(f"gun parameter transfer_efficiency = {value!r} must be a number in (0, 1]")


class _Sprayed:
    """What every gun model shares: the paint leaving the gun from its flux (the deposition law's
    integral) and its transfer efficiency."""

    def sprayed_mm3_s(self) -> float:
        """Paint leaving the gun (mm^3/s): the flux over the transfer efficiency."""
        return self.flux_mm3_s() / self.transfer_efficiency


@dataclass(frozen=True)
class EllipticalBetaGun(_Sprayed):
    """Elliptical double-beta footprint (Gasparetto et al. 2010):

    q(x, y) = qu (1 - x^2/a^2)^(b1-1) (1 - y^2 / (b^2 (1 - x^2/a^2)))^(b2-1) inside the ellipse, else 0.

    qu_mm_s: peak rate (mm/s); a_mm, b_mm: semi-axes (mm) at standoff_mm; b1, b2: exponents (>= 1);
    transfer_efficiency: see the module docstring.
    """

    qu_mm_s: float
    a_mm: float
    b_mm: float
    b1: float
    b2: float
    standoff_mm: float
    name: str = "custom"
    transfer_efficiency: float = 1.0

    def __post_init__(self) -> None:
        for key in ("qu_mm_s", "a_mm", "b_mm", "standoff_mm"):
            _check_positive(key, getattr(self, key))
        for key in ("b1", "b2"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 1):
                raise ConfigError(f"gun parameter {key} = {value!r} must be a finite number >= 1")
        _check_transfer_efficiency(self.transfer_efficiency)

    @property
    def half_width_mm(self) -> float:
        """Half the footprint's extent across the stroke (along x)."""
        return self.a_mm

    @property
    def half_length_mm(self) -> float:
        """Half the footprint's extent along the stroke (along y)."""
        return self.b_mm

    @property
    def cone_tan(self) -> float:
        """tan of the cone's widest half-angle (the footprint's circumscribing circle over H)."""
        return max(self.a_mm, self.b_mm) / self.standoff_mm

    def rate_plane(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Deposition rate (mm/s) at reference-plane coordinates x, y (mm), broadcast together."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        s = 1.0 - (x / self.a_mm) ** 2
        inside = s > 0
        s_safe = np.where(inside, s, 1.0)
        t = 1.0 - y**2 / (self.b_mm**2 * s_safe)
        inside &= t > 0
        q = self.qu_mm_s * s_safe ** (self.b1 - 1.0) * np.where(inside, t, 0.0) ** (self.b2 - 1.0)
        return np.where(inside, q, 0.0)

    def flux_mm3_s(self) -> float:
        """Total flux: the integral of q over the plane, qu a b B(1/2, b2) B(1/2, b1 + 1/2)."""
        return float(
            self.qu_mm_s * self.a_mm * self.b_mm * beta_fn(0.5, self.b2) * beta_fn(0.5, self.b1 + 0.5)
        )

    def stroke_profile(self, x: np.ndarray, v_mm_s: float) -> np.ndarray:
        """Film (mm) after one pass at speed v along y, at lateral offset x (mm).

        (1/v) int q dy = (qu b B(1/2, b2) / v) (1 - x^2/a^2)^(b1 - 1/2): substitute y = b sqrt(s) u.
        """
        x = np.asarray(x, dtype=float)
        s = 1.0 - (x / self.a_mm) ** 2
        scale = self.qu_mm_s * self.b_mm * beta_fn(0.5, self.b2)
        inside = s > 0  # the power only where it is not 0 (b1 >= 1): most of a raster's offsets lie outside
        out = np.zeros(np.shape(s))
        out[inside] = scale * s[inside] ** (self.b1 - 0.5) / v_mm_s
        return out if out.ndim else out[()]


@dataclass(frozen=True)
class ParabolicGun(_Sprayed):
    """Circular parabolic footprint (the paper's corner model): q(r) = A (R^2 - r^2) for r <= R.

    A_mm_s_per_mm2: A in mm/s per mm^2; standoff_mm: H; cone_angle_rad: the full opening angle phi, so that
    R = H tan(phi / 2).
    """

    A_mm_s_per_mm2: float
    standoff_mm: float
    cone_angle_rad: float
    name: str = "custom"
    transfer_efficiency: float = 1.0

    def __post_init__(self) -> None:
        for key in ("A_mm_s_per_mm2", "standoff_mm", "cone_angle_rad"):
            _check_positive(key, getattr(self, key))
        if self.cone_angle_rad >= math.pi:
            raise ConfigError(f"gun parameter cone_angle_rad = {self.cone_angle_rad!r} must be < pi")
        _check_transfer_efficiency(self.transfer_efficiency)

    @property
    def radius_mm(self) -> float:
        return self.standoff_mm * math.tan(self.cone_angle_rad / 2.0)

    @property
    def half_width_mm(self) -> float:
        return self.radius_mm

    @property
    def half_length_mm(self) -> float:
        return self.radius_mm

    @property
    def cone_tan(self) -> float:
        return math.tan(self.cone_angle_rad / 2.0)

    def rate_plane(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        r2 = np.asarray(x, dtype=float) ** 2 + np.asarray(y, dtype=float) ** 2
        return np.where(r2 < self.radius_mm**2, self.A_mm_s_per_mm2 * (self.radius_mm**2 - r2), 0.0)

    def flux_mm3_s(self) -> float:
        """int_0^R 2 pi r A (R^2 - r^2) dr = pi A R^4 / 2."""
        return math.pi * self.A_mm_s_per_mm2 * self.radius_mm**4 / 2.0

    def stroke_profile(self, x: np.ndarray, v_mm_s: float) -> np.ndarray:
        """(1/v) int A (R^2 - x^2 - y^2) dy over |y| <= sqrt(R^2 - x^2) = (4 A / 3 v) (R^2 - x^2)^(3/2)."""
        c = np.clip(self.radius_mm**2 - np.asarray(x, dtype=float) ** 2, 0.0, None)
        return 4.0 * self.A_mm_s_per_mm2 * c**1.5 / (3.0 * v_mm_s)


@dataclass(frozen=True)
class BetaGun(_Sprayed):
    """Circular beta footprint, the one-exponent beta-distribution model of the spray literature:

    q(r) = qu (1 - r^2 / R^2)^(beta - 1) for r < R, else 0.

    It is the elliptical double beta with a = b = R and b1 = b2 = beta (`as_elliptical`), which computes it.
    qu_mm_s: peak rate (mm/s); radius_mm: R at standoff_mm; beta >= 1.
    """

    qu_mm_s: float
    radius_mm: float
    beta: float
    standoff_mm: float
    name: str = "custom"
    transfer_efficiency: float = 1.0

    def __post_init__(self) -> None:
        for key in ("qu_mm_s", "radius_mm", "standoff_mm"):
            _check_positive(key, getattr(self, key))
        if not (isinstance(self.beta, (int, float)) and math.isfinite(self.beta) and self.beta >= 1):
            raise ConfigError(f"gun parameter beta = {self.beta!r} must be a finite number >= 1")
        _check_transfer_efficiency(self.transfer_efficiency)

    def as_elliptical(self) -> EllipticalBetaGun:
        """The same footprint as an `EllipticalBetaGun` (a = b = R, b1 = b2 = beta)."""
        return EllipticalBetaGun(qu_mm_s=self.qu_mm_s, a_mm=self.radius_mm, b_mm=self.radius_mm, b1=self.beta,
                                 b2=self.beta, standoff_mm=self.standoff_mm, name=self.name,
                                 transfer_efficiency=self.transfer_efficiency)

    @property
    def half_width_mm(self) -> float:
        return self.radius_mm

    @property
    def half_length_mm(self) -> float:
        return self.radius_mm

    @property
    def cone_tan(self) -> float:
        return self.radius_mm / self.standoff_mm

    def rate_plane(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.as_elliptical().rate_plane(x, y)

    def flux_mm3_s(self) -> float:
        """qu R^2 B(1/2, beta) B(1/2, beta + 1/2) = pi qu R^2 / beta."""
        return self.as_elliptical().flux_mm3_s()

    def stroke_profile(self, x: np.ndarray, v_mm_s: float) -> np.ndarray:
        """(qu R B(1/2, beta) / v) (1 - x^2/R^2)^(beta - 1/2)."""
        return self.as_elliptical().stroke_profile(x, v_mm_s)


#: The Gaussian footprint ends at this many standard deviations (an ellipse), where it is lowered to zero.
GAUSSIAN_CUTOFF_SIGMA = 3.0


@dataclass(frozen=True)
class GaussianGun(_Sprayed):
    """Elliptical Gaussian footprint, cut at the ellipse r = k (k = GAUSSIAN_CUTOFF_SIGMA) and lowered by
    its value there so that it meets zero continuously:

    q(x, y) = qu (exp(-r^2 / 2) - c) / (1 - c), r^2 = (x / sx)^2 + (y / sy)^2 < k^2, c = exp(-k^2 / 2).

    qu_mm_s: peak rate (mm/s); sigma_x_mm, sigma_y_mm: standard deviations (mm) along the footprint's
    long axis x (across the stroke) and y, at standoff_mm. A finite footprint keeps the film engine's
    culling exact; at k = 3 the cut and the shift move 1.1 % of the peak.
    """

    qu_mm_s: float
    sigma_x_mm: float
    sigma_y_mm: float
    standoff_mm: float
    name: str = "custom"
    transfer_efficiency: float = 1.0

    def __post_init__(self) -> None:
        for key in ("qu_mm_s", "sigma_x_mm", "sigma_y_mm", "standoff_mm"):
            _check_positive(key, getattr(self, key))
        _check_transfer_efficiency(self.transfer_efficiency)

    @property
    def half_width_mm(self) -> float:
        return GAUSSIAN_CUTOFF_SIGMA * self.sigma_x_mm

    @property
    def half_length_mm(self) -> float:
        return GAUSSIAN_CUTOFF_SIGMA * self.sigma_y_mm

    @property
    def cone_tan(self) -> float:
        return max(self.half_width_mm, self.half_length_mm) / self.standoff_mm

    @property
    def _rim(self) -> float:
        return math.exp(-0.5 * GAUSSIAN_CUTOFF_SIGMA**2)

    def rate_plane(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        r2 = (np.asarray(x, dtype=float) / self.sigma_x_mm) ** 2 + (np.asarray(y, dtype=float) / self.sigma_y_mm) ** 2
        c = self._rim
        return np.where(r2 < GAUSSIAN_CUTOFF_SIGMA**2, self.qu_mm_s * (np.exp(-0.5 * r2) - c) / (1.0 - c), 0.0)

    def flux_mm3_s(self) -> float:
        """qu sx sy (2 pi (1 - c) - pi k^2 c) / (1 - c): the Gaussian's mass inside r = k less the lowering."""
        c, k = self._rim, GAUSSIAN_CUTOFF_SIGMA
        return self.qu_mm_s * self.sigma_x_mm * self.sigma_y_mm * (2 * math.pi * (1 - c) - math.pi * k * k * c) / (1 - c)

    def stroke_profile(self, x: np.ndarray, v_mm_s: float) -> np.ndarray:
        """(qu / ((1 - c) v)) (exp(-u^2/2) sy sqrt(2 pi) erf(Y / (sy sqrt 2)) - 2 c Y), u = x / sx,
        Y = sy sqrt(k^2 - u^2): the integral over the chord |y| < Y."""
        u2 = (np.asarray(x, dtype=float) / self.sigma_x_mm) ** 2
        c, k = self._rim, GAUSSIAN_CUTOFF_SIGMA
        half = self.sigma_y_mm * np.sqrt(np.clip(k * k - u2, 0.0, None))
        sy = self.sigma_y_mm
        t = np.exp(-0.5 * u2) * sy * math.sqrt(2 * math.pi) * erf(half / (sy * math.sqrt(2.0))) - 2.0 * c * half
        return np.where(u2 < k * k, self.qu_mm_s * t / ((1.0 - c) * v_mm_s), 0.0)


GunModel = EllipticalBetaGun | ParabolicGun | BetaGun | GaussianGun

#: Named guns. `gasparetto2010`: the paper's double-beta parameters (MODELS.md section 2).
#: `paper_corner`: the paper's corner gun (section 6), H0 = 200 mm, phi = 28 deg. The paper prints the growth
#: as 0.1 (R^2 - r^2) um/s, but its own figures (Td = 8 um at spacing 60.8 mm and 323.2 mm/s) only agree
#: for A = 1.617e-5 mm/s per mm^2 (0.01617 (R^2 - r^2) um/s with r in mm): the value used here
#: (see opl/studies/corner2d.py and the README).
GUN_PRESETS: dict[str, GunModel] = {
    "gasparetto2010": EllipticalBetaGun(
        qu_mm_s=2.232, a_mm=121.99, b_mm=46.57, b1=2.47, b2=4.72, standoff_mm=200.0, name="gasparetto2010"
    ),
    "paper_corner": ParabolicGun(
        A_mm_s_per_mm2=1.617e-5, standoff_mm=200.0, cone_angle_rad=math.radians(28.0), name="paper_corner"
    ),
}

MODEL_KINDS = {"elliptical_beta": EllipticalBetaGun, "parabolic": ParabolicGun, "beta": BetaGun,
               "gaussian": GaussianGun}


def gun_preset(name: str) -> GunModel:
    """The named preset, or a ConfigError that lists the known names."""
    try:
        return GUN_PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown gun preset {name!r} (known: {', '.join(sorted(GUN_PRESETS))})") from None
