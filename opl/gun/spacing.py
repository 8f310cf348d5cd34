"""Stroke spacing w (mm) and tool speed v (mm/s) for an even film (MODELS.md section 2).

Two methods:

- `seed_spacing`: the paper's procedure, exactly. Two neighbouring strokes at 0 and w; the film on [0, w]
  is T(x) + T(x - w); for each w the speed minimising E = sum_i (film(x_i) - target)^2 over 100 samples
  x_i on [0, w] has the closed form 1/v = target sum(p) / sum(p^2) (p = v T, independent of v); the
  spacing comes from golden-section search on [R, 2R], R = 130 mm.
- `periodic_spacing`: the infinite raster, with every stroke that overlaps a point, over the whole
  feasible range of w. For each w the speed centres the film band on the target, and the band's half
  width relative to the target is the ripple; the largest w whose ripple is within the tolerance wins
  (it also has the lowest speed: w v is nearly constant), provided that speed is at or under v_max.
  The ripple is not unimodal in w, so this scans a fine grid and refines the edge by bisection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from opl.errors import ConfigError
from opl.gun.models import GunModel

SEED_R_MM = 130.0
SEED_SAMPLES = 100
PERIOD_SAMPLES = 401
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class SpacingResult:
    """A stroke spacing and tool speed with the film figures they give.

    method: "seed" or "periodic"; target_mm: film target; w_mm: spacing; v_mm_s: tool speed;
    sse_mm2: the seed objective (two strokes, 100 samples on [0, w]) at (w, v); max_rel_dev:
    max |film/target - 1| over one period of the infinite raster at (w, v); band_rel: (min, max) of
    film/target - 1 over that period; strokes_per_m: 1000 / w; tolerance: the tolerance asked for (or nan).
    """

    method: str
    target_mm: float
    w_mm: float
    v_mm_s: float
    sse_mm2: float
    max_rel_dev: float
    band_rel: tuple[float, float]
    strokes_per_m: float
    tolerance: float = float("nan")

    def as_dict(self) -> dict:
        return {
            "method": self.method,
            "target_mm": self.target_mm,
            "w_mm": self.w_mm,
            "v_mm_s": self.v_mm_s,
            "sse_mm2": self.sse_mm2,
            "max_rel_dev": self.max_rel_dev,
            "band_min_rel": self.band_rel[0],
            "band_max_rel": self.band_rel[1],
            "strokes_per_m": self.strokes_per_m,
            "tolerance": None if math.isnan(self.tolerance) else self.tolerance,
        }


def _check_target(target_mm: float) -> None:
    if not (math.isfinite(target_mm) and target_mm > 0):
        raise ConfigError(f"target_mm = {target_mm!r} must be > 0")


def two_stroke_profile(gun: GunModel, w_mm: float, x_mm: np.ndarray) -> np.ndarray:
    """v-free film p(x) = v (T(x) + T(x - w)) of two strokes at 0 and w (mm^2/s)."""
    return gun.stroke_profile(x_mm, 1.0) + gun.stroke_profile(np.asarray(x_mm) - w_mm, 1.0)


def raster_profile(gun: GunModel, w_mm: float, x_mm: np.ndarray) -> np.ndarray:
    """v-free film of the infinite raster with strokes at k w, every overlapping k included (mm^2/s)."""
    x = np.mod(np.asarray(x_mm, dtype=float), w_mm)  # the film is w-periodic
    reach = int(math.ceil(gun.half_width_mm / w_mm)) + 1
    k = np.arange(-reach, reach + 2)
    return gun.stroke_profile(x[..., None] - k * w_mm, 1.0).sum(axis=-1)


def _seed_samples(w_mm: float) -> np.ndarray:
    return np.linspace(0.0, w_mm, SEED_SAMPLES)


def seed_sse(gun: GunModel, target_mm: float, w_mm: float, v_mm_s: float) -> float:
    """The paper's objective: sum over 100 samples on [0, w] of (two-stroke film - target)^2 (mm^2)."""
    film = two_stroke_profile(gun, w_mm, _seed_samples(w_mm)) / v_mm_s
    return float(np.sum((film - target_mm) ** 2))


def seed_best_speed(gun: GunModel, target_mm: float, w_mm: float) -> float:
    """Closed-form optimum of the seed objective in v: 1/v = target sum(p) / sum(p^2)."""
    p = two_stroke_profile(gun, w_mm, _seed_samples(w_mm))
    return float(np.sum(p**2) / (target_mm * np.sum(p)))


def raster_band(gun: GunModel, w_mm: float) -> tuple[float, float]:
    """(min, max) of the v-free raster film over one period (mm^2/s)."""
    p = raster_profile(gun, w_mm, np.linspace(0.0, w_mm, PERIOD_SAMPLES))
    return float(p.min()), float(p.max())


def _result(gun, method, target_mm, w, v, tolerance=float("nan")) -> SpacingResult:
    pmin, pmax = raster_band(gun, w)
    band = (pmin / (v * target_mm) - 1.0, pmax / (v * target_mm) - 1.0)
    return SpacingResult(
        method=method,
        target_mm=float(target_mm),
        w_mm=float(w),
        v_mm_s=float(v),
        sse_mm2=seed_sse(gun, target_mm, w, v),
        max_rel_dev=float(max(abs(band[0]), abs(band[1]))),
        band_rel=band,
        strokes_per_m=float(1000.0 / w),
        tolerance=tolerance,
    )


def seed_spacing(gun: GunModel, target_mm: float, r_mm: float = SEED_R_MM, iterations: int = 60) -> SpacingResult:
    """The paper's two-stroke golden-section search for w on [R, 2R], with the closed-form speed."""
    _check_target(target_mm)

    def objective(w: float) -> float:
        return seed_sse(gun, target_mm, w, seed_best_speed(gun, target_mm, w))

    lo, hi = float(r_mm), 2.0 * float(r_mm)
    c, d = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
    fc, fd = objective(c), objective(d)
    for _ in range(iterations):
        if fc < fd:
            hi, d, fd = d, c, fc
            c = hi - GOLDEN * (hi - lo)
            fc = objective(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + GOLDEN * (hi - lo)
            fd = objective(d)
    w = 0.5 * (lo + hi)
    return _result(gun, "seed", target_mm, w, seed_best_speed(gun, target_mm, w))


def ripple(gun: GunModel, w_mm: float) -> float:
    """Relative half-width of the raster film band when the speed centres it on the target."""
    pmin, pmax = raster_band(gun, w_mm)
    return (pmax - pmin) / (pmax + pmin)


def periodic_spacing(
    gun: GunModel,
    target_mm: float,
    tolerance: float = 0.05,
    v_max_mm_s: float = math.inf,
    step_mm: float = 0.25,
) -> SpacingResult:
    """Largest spacing whose infinite-raster film stays within +-tolerance of target at speed <= v_max."""
    _check_target(target_mm)
    if not (math.isfinite(tolerance) and 0.0 < tolerance < 1.0):
        raise ConfigError(f"tolerance = {tolerance!r} must be in (0, 1)")
    if not (v_max_mm_s > 0):
        raise ConfigError(f"v_max_mm_s = {v_max_mm_s!r} must be > 0")
    w_hi = 2.0 * gun.half_width_mm
    grid = np.arange(step_mm, w_hi + step_mm, step_mm)
    ok = np.array([ripple(gun, w) <= tolerance for w in grid])
    if not ok.any():
        raise ConfigError(f"tolerance = {tolerance} is too tight: no stroke spacing keeps the film within it")
    i = int(np.flatnonzero(ok)[-1])
    lo, hi = grid[i], (grid[i + 1] if i + 1 < len(grid) else w_hi)
    for _ in range(40):  # refine the feasible edge between a feasible and an infeasible grid point
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ripple(gun, mid) <= tolerance else (lo, mid)
    w = lo
    pmin, pmax = raster_band(gun, w)
    v = (pmin + pmax) / (2.0 * target_mm)
    if v > v_max_mm_s:
        raise ConfigError(
            f"v_max_mm_s = {v_max_mm_s:g} is too low: film {target_mm:g} mm within +-{tolerance:g} needs a tool "
            f"speed of at least {v:.1f} mm/s (spacing {w:.1f} mm); the smallest v_max that works is {v:.1f} mm/s"
        )
    return _result(gun, "periodic", target_mm, w, v, tolerance)


def optimise_spacing(
    gun: GunModel,
    target_mm: float,
    method: str = "periodic",
    tolerance: float = 0.05,
    v_max_mm_s: float = math.inf,
) -> SpacingResult:
    """Dispatch to `seed_spacing` or `periodic_spacing`."""
    if method == "seed":
        result = seed_spacing(gun, target_mm)
        if result.v_mm_s > v_max_mm_s:
            raise ConfigError(
                f"v_max_mm_s = {v_max_mm_s:g} is too low for the seed method's speed {result.v_mm_s:.1f} mm/s"
            )
        return result
    if method == "periodic":
        return periodic_spacing(gun, target_mm, tolerance, v_max_mm_s)
    raise ConfigError(f"unknown spacing method {method!r} (known: seed, periodic)")
