"""Fitting a gun model to measured stripes: joint bounded least squares, errors, identifiability, AIC/BIC.

Residuals: fitted minus measured film at every reading of every stripe, each stripe's divided by its
peak reading, so that a thin stripe (a fast stroke, a far standoff) counts as much as a thick one (a
gauge's error grows with the film).

A gauge that cannot read below 0 turns its noise beside the stripe into a positive floor (about 0.4 sigma
on average), which a model with long tails would fit as film. Where a stripe's outer readings show it
(`clipped_noise_mm`: a mix of exact zeros and positive readings), the fitted reading is the expected
clipped one, E[max(0, T + e)] = T Phi(T / sigma) + sigma phi(T / sigma) with e ~ N(0, sigma^2), instead
of T itself; elsewhere it is T. `scipy.optimize.least_squares` (trust-region reflective) fits the
model's parameters within bounds from a start taken from the stripes' moments (`_moments`), and from a
few exponent starts for the beta models, keeping the best. Standard errors: s^2 (J^T J)^-1 from the
Jacobian at the optimum, s^2 the weighted residual variance. AIC = N ln(RSS/N) + 2k and
BIC = N ln(RSS/N) + k ln N on the weighted residuals (N readings, k fitted parameters).

Identifiability. Turning the gun only rescales one axis of the integral: stripes with the long axis
across the stroke (rotation 0) see the across-stroke shape and one product of the peak rate and the
along-stroke integral; stripes at 90 the along-stroke shape and the product with the across-stroke
width. `ModelSpec.across_only` / `along_only` name those products. When every stripe is at one of the
two rotations, the product's parameters are fitted as the product alone (the others held at a nominal
value, which leaves the product and every film unchanged) and reported as not separated: their values
come back as None, not as arbitrary numbers. Fixing all but one of them (`fixed`) separates them.
Parameters that the stripes do separate but only weakly (|correlation| > TRADE_OFF_CORRELATION) are listed
as trade-offs: judge them by the footprint they give together, not one by one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from scipy.optimize import least_squares
from scipy.special import beta as beta_fn
from scipy.special import ndtr

from opl.calibration.profile import film_across_stroke, is_across, is_along
from opl.calibration.stripes import Stripe, check_stripes, coverage_warnings
from opl.errors import ConfigError
from opl.gun.models import BetaGun, EllipticalBetaGun, GaussianGun, GunModel

#: |correlation| of two fitted parameters above which they are reported as trading off.
TRADE_OFF_CORRELATION = 0.95
#: The models `opl calibrate` fits, in the order `auto` lists them.
CALIBRATION_MODELS = ("elliptical_beta", "beta", "gaussian")
#: Bounds of the exponents b1, b2, beta (a larger exponent is a needle, not a spray).
EXPONENT_RANGE = (1.0, 60.0)
#: Bounds of the lengths (mm) at the reference standoff.
LENGTH_RANGE_MM = (0.1, 1e4)
#: BIC differences below this do not tell two models apart (Kass and Raftery's "not worth more than a
#: bare mention").
BIC_TIE = 2.0
#: The share of a stripe's readings at each end that `clipped_noise_mm` looks at.
TAIL_SHARE = 0.1
#: The share of exact zeros among them that says the gauge clipped noise about no film (about half).
CLIPPED_ZEROS = (0.2, 0.8)
#: The nominal aspect b / a (or sigma_y / sigma_x) used to start, and to hold an unseparated length at.
NOMINAL_ASPECT = 0.4


@dataclass(frozen=True)
class Unseparated:
    """Parameters that stripes at one rotation determine only as one product."""

    params: tuple[str, ...]
    combination: str
    unit: str
    value: Callable[[dict], float]


@dataclass(frozen=True)
class _Moments:
    """What the stripes say about the footprint at the reference standoff: film rate profiles
    P(u) = T v H / H0 at u = x H0 / H (mm^2/s), their variance across (u^2, mm^2) and peak."""

    var_across: float | None
    var_along: float | None
    peak_across: float | None
    peak_along: float | None
    var_any: float
    peak_any: float


@dataclass(frozen=True)
class ModelSpec:
    """One model `opl calibrate` fits: its [gun] keys, bounds, how to build the gun and where to start."""

    kind: str
    params: tuple[str, ...]
    build: Callable[[dict, float], GunModel]
    starts: Callable[[_Moments], list[dict]]
    across_only: Unseparated | None
    along_only: Unseparated | None
    exponents: tuple[str, ...] = ()

    def bounds(self, key: str) -> tuple[float, float]:
        if key in self.exponents:
            return EXPONENT_RANGE
        if key == "qu_mm_s":
            return (1e-12, np.inf)
        return LENGTH_RANGE_MM


def _starts_elliptical(m: _Moments) -> list[dict]:
    out = []
    for b1, b2 in ((2.5, 2.5), (1.5, 4.0), (4.0, 1.5)):
        if m.var_across is not None:
            a = math.sqrt(m.var_across * (2 * b1 + 2))
            b = math.sqrt(m.var_along * (2 * b2 + 2)) if m.var_along is not None else NOMINAL_ASPECT * a
        else:
            b = math.sqrt(m.var_along * (2 * b2 + 2))
            a = b / NOMINAL_ASPECT
        qu = (m.peak_across / (b * beta_fn(0.5, b2)) if m.peak_across is not None
              else m.peak_along / (a * beta_fn(0.5, b1)))
        out.append({"qu_mm_s": qu, "a_mm": a, "b_mm": b, "b1": b1, "b2": b2})
    return out


def _starts_beta(m: _Moments) -> list[dict]:
    out = []
    for beta in (1.5, 2.5, 4.0):
        r = math.sqrt(m.var_any * (2 * beta + 2))
        out.append({"qu_mm_s": m.peak_any / (r * beta_fn(0.5, beta)), "radius_mm": r, "beta": beta})
    return out


def _starts_gaussian(m: _Moments) -> list[dict]:
    if m.var_across is not None:
        sx = math.sqrt(m.var_across)
        sy = math.sqrt(m.var_along) if m.var_along is not None else NOMINAL_ASPECT * sx
    else:
        sy = math.sqrt(m.var_along)
        sx = sy / NOMINAL_ASPECT
    root = math.sqrt(2 * math.pi)
    qu = m.peak_across / (sy * root) if m.peak_across is not None else m.peak_along / (sx * root)
    return [{"qu_mm_s": qu, "sigma_x_mm": sx, "sigma_y_mm": sy}]


MODEL_SPECS: dict[str, ModelSpec] = {
    "elliptical_beta": ModelSpec(
        kind="elliptical_beta",
        params=("qu_mm_s", "a_mm", "b_mm", "b1", "b2"),
        build=lambda p, h: EllipticalBetaGun(standoff_mm=h, **p),
        starts=_starts_elliptical,
        across_only=Unseparated(("qu_mm_s", "b_mm", "b2"), "qu_mm_s * b_mm * B(1/2, b2)", "mm^2/s",
                                lambda p: p["qu_mm_s"] * p["b_mm"] * beta_fn(0.5, p["b2"])),
        # at 90 the profile is qu a F(x / b; b1, b2) with F(0) = B(1/2, b1): the product with a, whose
        # value at the centre is the film there times v; b1 shows only weakly in the shape
        along_only=Unseparated(("qu_mm_s", "a_mm"), "qu_mm_s * a_mm * B(1/2, b1)", "mm^2/s",
                               lambda p: p["qu_mm_s"] * p["a_mm"] * beta_fn(0.5, p["b1"])),
        exponents=("b1", "b2"),
    ),
    "beta": ModelSpec(
        kind="beta",
        params=("qu_mm_s", "radius_mm", "beta"),
        build=lambda p, h: BetaGun(standoff_mm=h, **p),
        starts=_starts_beta,
        across_only=None,  # round: every rotation sees the whole footprint
        along_only=None,
        exponents=("beta",),
    ),
    "gaussian": ModelSpec(
        kind="gaussian",
        params=("qu_mm_s", "sigma_x_mm", "sigma_y_mm"),
        build=lambda p, h: GaussianGun(standoff_mm=h, **p),
        starts=_starts_gaussian,
        across_only=Unseparated(("qu_mm_s", "sigma_y_mm"), "qu_mm_s * sigma_y_mm", "mm^2/s",
                                lambda p: p["qu_mm_s"] * p["sigma_y_mm"]),
        along_only=Unseparated(("qu_mm_s", "sigma_x_mm"), "qu_mm_s * sigma_x_mm", "mm^2/s",
                               lambda p: p["qu_mm_s"] * p["sigma_x_mm"]),
    ),
}


@dataclass(frozen=True)
class StripeFit:
    """One stripe's fit: film_mm (n,) the fitted gun's film at its readings, fitted_mm (n,) the reading
    expected there (`expected_reading`: the film itself unless noise_floor_mm, the clipped gauge noise
    `clipped_noise_mm` found, is > 0); rmse_mm, r2: of fitted_mm against the readings;
    transfer_efficiency: measured (film volume x speed / flow), transfer_efficiency_fit: the fitted
    footprint's flux / flow (None without a flow)."""

    stripe: Stripe
    fitted_mm: np.ndarray
    film_mm: np.ndarray
    noise_floor_mm: float
    rmse_mm: float
    r2: float
    transfer_efficiency: float | None
    transfer_efficiency_fit: float | None

    def as_dict(self) -> dict:
        s = self.stripe
        return {"stripe": s.name, "speed_mm_s": s.speed_mm_s, "standoff_mm": s.standoff_mm,
                "gun_rotation_deg": s.rotation_deg, "readings": s.count, "peak_mm": s.peak_mm,
                "flow_mm3_s": s.flow_mm3_s, "rmse_mm": self.rmse_mm, "r2": self.r2,
                "clipped_noise_mm": self.noise_floor_mm,
                "transfer_efficiency": self.transfer_efficiency,
                "transfer_efficiency_fit": self.transfer_efficiency_fit}


@dataclass(frozen=True)
class CalibrationFit:
    """A model fitted to stripes. params: the [gun] parameters at standoff_mm, None where the stripes do
    not separate them (see `unseparated`); stderr likewise (None also for fixed ones); fixed: the values
    given, not fitted; unseparated: per product, its parameters, value and standard error; trade_offs:
    (p, q, correlation) of separated but strongly correlated parameters. gun: the fitted gun (with the
    measured transfer efficiency), None while some parameter is not separated. rmse_mm, r2: over every
    reading; aic, bic: see the module docstring; k: fitted parameters; warnings: about the data
    (`coverage_warnings`)."""

    model: str
    standoff_mm: float
    params: dict[str, float | None]
    stderr: dict[str, float | None]
    fixed: dict[str, float]
    unseparated: tuple[dict, ...]
    trade_offs: tuple[tuple[str, str, float], ...]
    rmse_mm: float
    r2: float
    aic: float
    bic: float
    k: int
    readings: int
    stripes: tuple[StripeFit, ...]
    transfer_efficiency: float | None
    gun: GunModel | None
    rotations: str = field(default="")
    warnings: tuple[str, ...] = ()

    @property
    def identified(self) -> bool:
        return self.gun is not None

    def as_dict(self) -> dict:
        return {
            "model": self.model,
            "standoff_mm": self.standoff_mm,
            "params": dict(self.params),
            "stderr": dict(self.stderr),
            "fixed": dict(self.fixed),
            "not_separated": [dict(u) for u in self.unseparated],
            "trade_offs": [{"params": [p, q], "correlation": c} for p, q, c in self.trade_offs],
            "rmse_mm": self.rmse_mm,
            "r2": self.r2,
            "aic": self.aic,
            "bic": self.bic,
            "fitted_parameters": self.k,
            "readings": self.readings,
            "transfer_efficiency": self.transfer_efficiency,
            "warnings": list(self.warnings),
            "stripes": [s.as_dict() for s in self.stripes],
        }


def reference_standoff(stripes: list[Stripe]) -> float:
    """The standoff most readings were taken at (the smaller one on a tie): the gun file's standoff_mm."""
    counts: dict[float, int] = {}
    for s in stripes:
        counts[s.standoff_mm] = counts.get(s.standoff_mm, 0) + s.count
    return min(counts, key=lambda h: (-counts[h], h))


def _moments(stripes: list[Stripe], h0: float) -> _Moments:
    def profile(s):
        order = np.argsort(s.x_mm, kind="stable")
        u = s.x_mm[order] * h0 / s.standoff_mm
        p = s.thickness_mm[order] * s.speed_mm_s * s.standoff_mm / h0
        area = np.trapezoid(p, u)
        mean = np.trapezoid(u * p, u) / area
        return np.trapezoid((u - mean) ** 2 * p, u) / area, float(np.max(p))

    def pooled(group):
        if not group:
            return None, None
        vs, ps = zip(*(profile(s) for s in group))
        return float(np.mean(vs)), float(np.mean(ps))

    across = [s for s in stripes if is_across(s.rotation_rad)]
    along = [s for s in stripes if is_along(s.rotation_rad)]
    va, pa = pooled(across)
    vb, pb = pooled(along)
    vany, pany = pooled(list(stripes))
    if va is None and vb is None:  # only oblique stripes: start as if they were across
        va, pa = vany, pany
    return _Moments(va, vb, pa, pb, vany, pany)


def rotation_classes(stripes: list[Stripe]) -> str:
    """"across", "along", "both" or "oblique" (some stripe at neither 0 nor 90 degrees)."""
    across = any(is_across(s.rotation_rad) for s in stripes)
    along = any(is_along(s.rotation_rad) for s in stripes)
    if any(not (is_across(s.rotation_rad) or is_along(s.rotation_rad)) for s in stripes):
        return "oblique"
    return "both" if across and along else "across" if across else "along"


def _film(gun: GunModel, stripes: list[Stripe]) -> list[np.ndarray]:
    return [film_across_stroke(gun, s.x_mm, s.speed_mm_s, s.standoff_mm, s.rotation_rad) for s in stripes]


def clipped_noise_mm(stripe: Stripe) -> float:
    """The noise (mm) of a gauge that clips its readings at 0, from the stripe's outermost readings
    (TAIL_SHARE at each end, at least 3): where they mix exact zeros and positive readings (a CLIPPED_ZEROS
    share of zeros), they are read as max(0, e) beside the film, e ~ N(0, sigma^2), and
    sigma = sqrt(2 mean(t^2)); otherwise 0 (no floor to allow for: exact zeros, or film out to the ends)."""
    t = stripe.thickness_mm[np.argsort(stripe.x_mm, kind="stable")]
    k = max(3, int(TAIL_SHARE * len(t)))
    if 2 * k > len(t):
        return 0.0
    tails = np.concatenate([t[:k], t[-k:]])
    zeros = float(np.mean(tails == 0.0))
    if not CLIPPED_ZEROS[0] <= zeros <= CLIPPED_ZEROS[1]:
        return 0.0
    return float(np.sqrt(2.0 * np.mean(tails**2)))


def expected_reading(film_mm: np.ndarray, noise_mm: float) -> np.ndarray:
    """E[max(0, T + e)], e ~ N(0, noise^2): the mean reading of a gauge that clips at 0 (T if noise = 0)."""
    if noise_mm <= 0:
        return film_mm
    z = film_mm / noise_mm
    return film_mm * ndtr(z) + noise_mm * np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def _readings(films: list[np.ndarray], noise: list[float]) -> np.ndarray:
    return np.concatenate([expected_reading(f, e) for f, e in zip(films, noise)])


def fit_stripes(stripes: list[Stripe], model: str, standoff_mm: float | None = None,
                fixed: dict[str, float] | None = None) -> CalibrationFit:
    """Fit `model` (one of CALIBRATION_MODELS) to every stripe at once; parameters at standoff_mm
    (default `reference_standoff`); fixed: parameters held at given values."""
    check_stripes(stripes)
    if model not in MODEL_SPECS:
        raise ConfigError(f"model {model!r} unknown (known: {', '.join(CALIBRATION_MODELS)}, auto)")
    spec = MODEL_SPECS[model]
    fixed = dict(fixed or {})
    for key, value in fixed.items():
        if key not in spec.params:
            raise ConfigError(f"fixed parameter {key} is not a parameter of model {model} "
                              f"({', '.join(spec.params)})")
        lo, hi = spec.bounds(key)
        if not (math.isfinite(value) and lo <= value <= hi and value > 0):
            raise ConfigError(f"fixed parameter {key} = {value:g} must be in [{lo:g}, {hi:g}]")
    h0 = reference_standoff(stripes) if standoff_mm is None else float(standoff_mm)
    rotations = rotation_classes(stripes)
    group = {"across": spec.across_only, "along": spec.along_only}.get(rotations)
    held: tuple[str, ...] = ()  # not separated: held at each start's value, which leaves every film alone
    unsep_params: tuple[str, ...] = ()
    if group is not None:
        loose = [p for p in group.params if p not in fixed]
        if len(loose) > 1:
            unsep_params = tuple(loose)
            keep = "qu_mm_s" if "qu_mm_s" in loose else loose[0]
            held = tuple(p for p in loose if p != keep)
    free = [p for p in spec.params if p not in fixed and p not in held]
    n = sum(s.count for s in stripes)
    if n <= len(free):
        raise ConfigError(f"{n} readings cannot fit {len(free)} parameters")
    measured = np.concatenate([s.thickness_mm for s in stripes])
    noise = [clipped_noise_mm(s) for s in stripes]
    weight = np.concatenate([np.full(s.count, 1.0 / s.peak_mm) for s in stripes])
    moments = _moments(stripes, h0)

    best = None
    for start in spec.starts(moments):
        start = {**start, **fixed}
        hold = {p: start[p] for p in held}
        lo = np.array([spec.bounds(p)[0] for p in free])
        hi = np.array([spec.bounds(p)[1] for p in free])
        x0 = np.clip(np.array([start[p] for p in free]), lo, hi)

        def values(x, hold=hold):
            return {**fixed, **hold, **dict(zip(free, x))}

        def residuals(x, values=values):
            try:
                gun = spec.build(values(x), h0)
            except ConfigError:
                return np.full(n, 1e6)
            return (_readings(_film(gun, stripes), noise) - measured) * weight

        res = least_squares(residuals, x0, bounds=(lo, hi), x_scale=np.abs(x0), method="trf",
                            xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=400 * (len(free) + 1))
        if best is None or res.cost < best[0].cost:
            best = (res, values)
    res, values = best
    p_fit = values(res.x)
    gun_all = spec.build(p_fit, h0)
    films = _film(gun_all, stripes)
    rss_w = float(np.sum(res.fun**2))
    k = len(free)
    dof = max(n - k, 1)
    jac = res.jac
    cov = (rss_w / dof) * np.linalg.pinv(jac.T @ jac)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    stderr: dict[str, float | None] = {p: None for p in spec.params}
    for p, e in zip(free, se):
        stderr[p] = float(e)
    trade_offs = []
    for i in range(k):
        for j in range(i + 1, k):
            denom = se[i] * se[j]
            corr = cov[i, j] / denom if denom > 0 else 0.0
            if abs(corr) > TRADE_OFF_CORRELATION:
                trade_offs.append((free[i], free[j], float(corr)))
    unseparated = []
    if unsep_params:
        value = float(group.value(p_fit))
        grad = np.zeros(k)  # delta method through the free parameters
        for i in range(k):
            step = 1e-6 * max(abs(res.x[i]), 1e-12)
            xs = res.x.copy()
            xs[i] += step
            grad[i] = (group.value(values(xs)) - value) / step
        unseparated.append({"params": list(unsep_params), "combination": group.combination, "unit": group.unit,
                            "value": value, "stderr": float(math.sqrt(max(grad @ cov @ grad, 0.0)))})
    params: dict[str, float | None] = {p: (None if p in unsep_params else float(p_fit[p])) for p in spec.params}
    for p in unsep_params:
        stderr[p] = None
    all_t = measured
    resid = _readings(films, noise) - all_t
    ss_tot = float(np.sum((all_t - all_t.mean()) ** 2))
    flux = gun_all.flux_mm3_s()
    stripe_fits = []
    for s, f, e in zip(stripes, films, noise):
        fitted = expected_reading(f, e)
        r = fitted - s.thickness_mm
        tot = float(np.sum((s.thickness_mm - s.thickness_mm.mean()) ** 2))
        stripe_fits.append(StripeFit(
            stripe=s, fitted_mm=fitted, film_mm=f, noise_floor_mm=e, rmse_mm=float(np.sqrt(np.mean(r**2))),
            r2=float(1 - np.sum(r**2) / tot) if tot > 1e-18 * s.count * s.peak_mm**2 else float("nan"),
            transfer_efficiency=s.transfer_efficiency(),
            transfer_efficiency_fit=None if s.flow_mm3_s is None else flux / s.flow_mm3_s))
    te = transfer_efficiency(stripes)
    gun = None
    if not unsep_params:
        gun = gun_all if te is None else replace(gun_all, transfer_efficiency=te)
    return CalibrationFit(
        model=model, standoff_mm=h0, params=params, stderr=stderr, fixed=fixed, unseparated=tuple(unseparated),
        trade_offs=tuple(trade_offs), rmse_mm=float(np.sqrt(np.mean(resid**2))),
        r2=float(1 - np.sum(resid**2) / ss_tot) if ss_tot > 0 else float("nan"),
        aic=n * math.log(rss_w / n) + 2 * k if rss_w > 0 else -math.inf,
        bic=n * math.log(rss_w / n) + k * math.log(n) if rss_w > 0 else -math.inf,
        k=k, readings=n, stripes=tuple(stripe_fits), transfer_efficiency=te, gun=gun, rotations=rotations,
        warnings=tuple(coverage_warnings(stripes) + _assumption_warnings(spec, rotations)))


def _assumption_warnings(spec: ModelSpec, rotations: str) -> list[str]:
    """What a model assumes that stripes at one rotation cannot check."""
    if spec.across_only is None and rotations in ("across", "along"):
        return [f"the {spec.kind} model assumes a round footprint; stripes at one rotation ({rotations} the "
                f"stroke) cannot check that: add a stripe at the other rotation"]
    return []


def transfer_efficiency(stripes: list[Stripe]) -> float | None:
    """Measured transfer efficiency over the stripes with a flow: sum of film volume rates / sum of flows;
    None if no stripe has a flow; a ConfigError if it exceeds 1 (more film than paint)."""
    with_flow = [s for s in stripes if s.flow_mm3_s is not None]
    if not with_flow:
        return None
    te = sum(s.deposited_mm3_s() for s in with_flow) / sum(s.flow_mm3_s for s in with_flow)
    if te > 1.0:
        raise ConfigError(f"measured transfer efficiency {te:.3f} > 1: the stripes hold more film than "
                          f"flow_mm3_s says the gun sprayed (flow in mm^3/s, film in mm?)")
    return float(te)


@dataclass(frozen=True)
class ModelComparison:
    """Every candidate's fit and the chosen one: the lowest BIC, except that among fits within
    BIC_TIE of it the first in CALIBRATION_MODELS (the most general) wins. Such a tie means the stripes
    cannot tell the models apart (stripes at one rotation fit the round beta exactly as well as the
    double beta): the general model then says what it cannot separate, where the narrower one would
    pass its assumption off as a measurement."""

    fits: tuple[CalibrationFit, ...]
    chosen: CalibrationFit
    criterion: str = "bic"

    def as_dict(self) -> list[dict]:
        best_aic = min(f.aic for f in self.fits)
        best_bic = min(f.bic for f in self.fits)
        return [{"model": f.model, "fitted_parameters": f.k, "rmse_mm": f.rmse_mm, "r2": f.r2, "aic": f.aic,
                 "bic": f.bic, "delta_aic": f.aic - best_aic, "delta_bic": f.bic - best_bic,
                 "separated": f.identified} for f in self.fits]


def compare_models(stripes: list[Stripe], models=CALIBRATION_MODELS, standoff_mm: float | None = None,
                   fixed: dict[str, float] | None = None) -> ModelComparison:
    """Fit each model and choose by BIC. fixed: applied to each model that has the parameter."""
    fixed = dict(fixed or {})
    for key in fixed:
        if not any(key in MODEL_SPECS[m].params for m in models):
            raise ConfigError(f"fixed parameter {key} belongs to none of the models {', '.join(models)}")
    fits = tuple(fit_stripes(stripes, m, standoff_mm,
                             {k: v for k, v in fixed.items() if k in MODEL_SPECS[m].params}) for m in models)
    best = min(f.bic for f in fits)
    chosen = next(f for f in fits if f.bic <= best + BIC_TIE)
    return ModelComparison(fits=fits, chosen=chosen)
