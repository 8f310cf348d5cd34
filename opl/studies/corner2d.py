"""The paper's corner model (MODELS.md section 6): continuous variable-tilt spraying near the edge of an
external corner, in the paper's own planar form, and the particle swarm that tunes it.

The paper's set-up, restated. One face of the corner, coordinates x (mm) towards the edge and y across;
the gun moves along x (strokes run towards the edge), neighbouring strokes at y = 0 and y = w. Along a
stroke the footprint centre z passes three zones:

- vertical, z < 0: gun normal to the face at the reference standoff H0 (only z in [-R, 0] reaches x >= 0);
- ramp, 0 <= z <= d1: ``i`` pieces, piece j at tilt (j / i) alpha_th and its own standoff H_j;
- constant tilt, d1 <= z <= d1 + d2 (the edge): ``n`` pieces at alpha_th, standoffs H_{i+1} .. H_{i+n}.

The tilted parabolic gun (the paper's formula, after its reference [6]) deposits, at a face point (X, Y)
relative to the footprint centre,

    f = A (R^2 - r_s^2) (H / H_s)^2 cos(alpha),   r_s = H sqrt(X^2 cos^2(alpha) + Y^2) / H_s,
    H_s = H + X sin(alpha)

(r_s is the point seen from the apex, scaled to the plane at distance H normal to the axis; the paper
writes sqrt(X^2 cos^2 + Y^2) as sin(beta) sqrt(X^2 + Y^2)). Against the exact law of `opl.gun.deposition`
the paper uses cos(alpha) where the solid-angle law has cos(eta) / cos(theta): they agree at the centre.
A piece's film is (1/v) times the integral of f over the centre positions z of the piece; for a fixed
point that is an integral over X = x - z of a rational function, done here in closed form (see
`_piece_antiderivative`). The objective is the squared deviation from the target Td over the corner region
0 <= x <= d1 + d2, 0 <= y <= w (the paper's E1 + E2), in um^2 mm^2.

What the paper leaves open and this module decides (each choice is a field of `PaperCornerCase`):

- A. The paper prints the growth 0.1 (R^2 - r^2) um/s (A = 1e-4 mm/s per mm^2), but with it the paper's own
  optimal vertical speed at w = 60.8 mm would be 2000 mm/s, not 323.2. The three figures Td = 8 um,
  w = 60.8 mm, v = 323.2 mm/s agree with each other (the two-stroke seed optimum of `opl.gun.spacing`) only for
  A = 1.60e-5 mm/s per mm^2 (growth 0.016 (R^2 - r^2) um/s). That is the default; `PAPER_PRINTED_A` is kept.
- R. The paper's 60.8 mm spacing, its footprint semi-axes 117.9 / 70.7 mm and its "H0 tan(phi/2) = 50 mm"
  all follow from R = 50 mm exactly (tan(phi/2) = 0.25, phi = 28.07 deg), not from phi = 28 deg
  (R = 49.87 mm). The default takes R = 50 mm.
- Standoff. The paper's code keeps R and A fixed whatever the standoff H_j ("paper": H_j only changes the
  perspective of a tilted footprint). A cone of fixed angle gives R_j = R H_j / H0 and A_j = A (H0/H_j)^4
  (flux conserved; "cone"). Both are offered; "paper" is the default.
- Tilt sign. The paper's H_s = H + X sin(alpha) with alpha_th > 0 and x towards the edge puts the far,
  long side of the footprint towards the edge ("paper"). A gun that turns towards the bisector of an
  external corner leans the other way: the short side faces the edge (``far_side_toward_edge=False``).
- Speeds. The paper says speeds could be optimised but reports heights only; its code uses 323.2 mm/s in
  the vertical zone and 363.2 mm/s in the ramp (no code is printed for the constant zone). Here one speed,
  323.2 mm/s, serves every piece unless `tilt_speed_mm_s` says otherwise.
- Formula over code. The paper's code computes sin(beta) from x instead of x - z and uses A = 0.001 (no
  unit); the text's formulas are followed. Its case split of T_S2 (whether the vertical zone reaches S2)
  is automatic here: every piece is summed, and one that cannot reach a point adds nothing.
- Deviation. The paper gives neither the grid nor the units of its E = 29.4667; here E is the trapezoid
  integral on `PaperCornerCase.grid` (see `grid_text`), film in um, so E is in um^2 mm^2, and the plain
  grid sum and the rms are reported beside it. The two numbers cannot be compared directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from opl.errors import ConfigError
from opl.gun.models import ParabolicGun

#: The paper's printed growth constant, 0.1 um/s per mm^2 (MODELS.md section 6), in mm/s per mm^2.
PAPER_PRINTED_A = 1e-4
#: The growth constant that makes the paper's Td = 8 um, w = 60.8 mm and v = 323.2 mm/s consistent.
PAPER_CONSISTENT_A = 1.6e-5
#: The paper's table 2 (H1..H12, mm) and its reported deviation (units not stated).
PAPER_HEIGHTS_MM = (192.15, 202.41, 187.90, 217.35, 249.96, 249.99, 150.90, 170.66, 193.42, 216.15, 226.57, 239.67)
PAPER_DEVIATION = 29.4667
#: The paper's particle-swarm settings (its MATLAB PSO toolbox options).
PSO_PARTICLES = 40
PSO_GENERATIONS = 50
PSO_COGNITIVE = 0.5
PSO_SOCIAL = 1.25
PSO_INERTIA = (0.9, 0.4)

STANDOFF_MODELS = ("paper", "cone")


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} = {value!r} must be a finite number > 0")


@dataclass(frozen=True)
class PaperCornerCase:
    """The paper's 90-degree corner case (section 6.4), one field per choice (see the module docstring).

    target_mm: Td; A_mm_s_per_mm2, radius_mm: the parabolic gun at reference_standoff_mm (R = H0 tan(phi/2));
    speed_mm_s: v0 (vertical zone); tilt_speed_mm_s: speed of every tilted piece (None: v0);
    spacing_mm: w; ramp_mm, constant_mm: d1, d2; tilt_rad: alpha_th; ramp_pieces, constant_pieces: i, n;
    standoff_bounds_mm: (H_min, H_max); standoff_model: "paper" or "cone"; far_side_toward_edge: the
    paper's tilt sign (True) or the external-corner lean (False); grid_step_mm, grid_ny: the deviation
    grid, x in [0, d1 + d2] at grid_step_mm and y in [0, w] at grid_ny points, trapezoid rule in both.
    """

    target_mm: float = 8e-3
    A_mm_s_per_mm2: float = PAPER_CONSISTENT_A
    reference_standoff_mm: float = 200.0
    radius_mm: float = 50.0
    speed_mm_s: float = 323.2
    tilt_speed_mm_s: float | None = None
    spacing_mm: float = 60.8
    ramp_mm: float = 200.0
    constant_mm: float = 170.0
    tilt_rad: float = math.pi / 4.0
    ramp_pieces: int = 6
    constant_pieces: int = 6
    standoff_bounds_mm: tuple[float, float] = (150.0, 250.0)
    standoff_model: str = "paper"
    far_side_toward_edge: bool = True
    grid_step_mm: float = 2.0
    grid_ny: int = 33

    def __post_init__(self) -> None:
        for key in ("target_mm", "A_mm_s_per_mm2", "reference_standoff_mm", "radius_mm", "speed_mm_s",
                    "spacing_mm", "ramp_mm", "constant_mm", "grid_step_mm"):
            _positive(key, getattr(self, key))
        if self.tilt_speed_mm_s is not None:
            _positive("tilt_speed_mm_s", self.tilt_speed_mm_s)
        if not (0.0 <= self.tilt_rad < math.pi / 2.0):
            raise ConfigError(f"tilt_rad = {self.tilt_rad!r} must be in [0, pi/2)")
        for key in ("ramp_pieces", "constant_pieces"):
            if not (isinstance(getattr(self, key), int) and getattr(self, key) >= 1):
                raise ConfigError(f"{key} = {getattr(self, key)!r} must be an integer >= 1")
        if not (isinstance(self.grid_ny, int) and self.grid_ny >= 3 and self.grid_ny % 2 == 1):
            raise ConfigError(f"grid_ny = {self.grid_ny!r} must be an odd integer >= 3")
        lo, hi = self.standoff_bounds_mm
        if not (0 < lo < hi):
            raise ConfigError(f"standoff_bounds_mm = {self.standoff_bounds_mm!r} must satisfy 0 < min < max")
        if self.standoff_model not in STANDOFF_MODELS:
            raise ConfigError(f"standoff_model = {self.standoff_model!r} not in {STANDOFF_MODELS}")
        # the footprint must stay an ellipse: H cos(alpha) > R_H sin(alpha) for every allowed standoff
        ratio = self.radius_mm / self.reference_standoff_mm if self.standoff_model == "cone" else self.radius_mm / lo
        if ratio * math.tan(self.tilt_rad) >= 1.0:
            raise ConfigError(f"tilt_rad = {self.tilt_rad:.4g} is too steep for the cone: the footprint is unbounded")

    @property
    def n_heights(self) -> int:
        return self.ramp_pieces + self.constant_pieces

    @property
    def edge_mm(self) -> float:
        """x of the edge, d1 + d2."""
        return self.ramp_mm + self.constant_mm

    @property
    def gun(self) -> ParabolicGun:
        """The vertical gun of the case as an `opl.gun.models.ParabolicGun`."""
        cone = 2.0 * math.atan(self.radius_mm / self.reference_standoff_mm)
        return ParabolicGun(self.A_mm_s_per_mm2, self.reference_standoff_mm, cone, name="paper_corner_case")

    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(x (nx,), y (ny,)) of the deviation grid, mm."""
        nx = int(round(self.edge_mm / self.grid_step_mm)) + 1
        return np.linspace(0.0, self.edge_mm, nx), np.linspace(0.0, self.spacing_mm, self.grid_ny)

    def grid_text(self) -> str:
        x, y = self.grid()
        return (f"x in [0, {self.edge_mm:g}] mm ({len(x)} points, {x[1] - x[0]:.3g} mm), "
                f"y in [0, {self.spacing_mm:g}] mm ({len(y)} points), trapezoid rule; film in um")

    def pieces(self) -> list[tuple[float, float, float, int]]:
        """[(z0_mm, z1_mm, tilt_rad, height_index)]: height_index -1 is the vertical zone at H0."""
        i, n, d1, d2 = self.ramp_pieces, self.constant_pieces, self.ramp_mm, self.constant_mm
        out = [(-self.radius_mm, 0.0, 0.0, -1)]  # the vertical zone at H0; earlier positions miss x >= 0
        out += [((j - 1) * d1 / i, j * d1 / i, j * self.tilt_rad / i, j - 1) for j in range(1, i + 1)]
        out += [(d1 + (m - 1) * d2 / n, d1 + m * d2 / n, self.tilt_rad, i + m - 1) for m in range(1, n + 1)]
        return out

    def gun_constants(self, standoff_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A, R) of the parabolic law for a gun at standoff H (mm), by the standoff model."""
        h = np.asarray(standoff_mm, dtype=float)
        if self.standoff_model == "paper":
            return np.full_like(h, self.A_mm_s_per_mm2), np.full_like(h, self.radius_mm)
        k = self.reference_standoff_mm / h
        return self.A_mm_s_per_mm2 * k**4, self.radius_mm / k


def tilted_rate(x_mm, y_mm, standoff_mm, tilt_rad, A_mm_s_per_mm2, radius_mm) -> np.ndarray:
    """The paper's tilted parabolic rate f (mm/s) at face points (X, Y) from the footprint centre.

    X along the tilt (H_s = H + X sin(alpha)), Y across it; all arguments broadcast together.
    """
    x, y, h, a = (np.asarray(v, dtype=float) for v in (x_mm, y_mm, standoff_mm, tilt_rad))
    u = h + x * np.sin(a)
    ok = u > 0
    u = np.where(ok, u, 1.0)
    rs2 = h**2 * (x**2 * np.cos(a) ** 2 + y**2) / u**2
    f = A_mm_s_per_mm2 * (radius_mm**2 - rs2) * (h / u) ** 2 * np.cos(a)
    return np.where(ok & (rs2 < radius_mm**2), f, 0.0)


def footprint_semi_axes(standoff_mm: float, tilt_rad: float, cone_tan: float) -> tuple[float, float]:
    """The paper's a1(H, alpha), a2(H, alpha): the footprint's long axis split at the aim point O (mm).

    a1 is the far side, a2 the near side (with alpha > 0); tan(phi/2) = cone_tan. Equal to the law of
    sines H sin(psi) / cos(alpha +- psi) with tan(psi) = cone_tan.
    """
    h, a, t = float(standoff_mm), float(tilt_rad), float(cone_tan)
    a1 = (h * t**2 * math.sin(a) - h * t * math.cos(a)) / (
        t * math.sin(2 * a) - 1 - t**2 * math.sin(a) ** 2 + math.sin(a) ** 2)
    a2 = (h * t**2 * math.sin(a) + h * t * math.cos(a)) / (
        t * math.sin(2 * a) + 1 + t**2 * math.sin(a) ** 2 - math.sin(a) ** 2)
    return a1, a2


def _footprint_interval(y, h, s, c, r):
    """X-interval [lo, hi] of the tilted footprint r_s <= R on the line Y = y; lo > hi where empty.

    r_s^2 = R^2  <=>  (H^2 c^2 - R^2 s^2) X^2 - 2 R^2 H s X + H^2 (Y^2 - R^2) = 0.
    """
    a = h**2 * c**2 - r**2 * s**2
    disc = r**4 * s**2 + a * (r**2 - y**2)
    root = np.sqrt(np.clip(disc, 0.0, None))
    lo = h * (r**2 * s - root) / a
    hi = h * (r**2 * s + root) / a
    empty = disc <= 0
    return np.where(empty, 1.0, lo), np.where(empty, -1.0, hi)


def _piece_antiderivative(x, y, h, s, c, r):
    """G(X) with dG/dX = R^2/u^2 - H^2 (c^2 X^2 + Y^2)/u^4, u = H + s X; regular at s = 0.

    Uses int u^-2 dX = X/(H u), int X^2 u^-4 dX = X^3/(3 H u^3), int u^-4 dX = X (u^2 + u H + H^2)/(3 H^3 u^3),
    written with q = X/u and k = H/u as q (R^2/H - H c^2 q^2 / 3 - Y^2 (1 + k + k^2) / (3 H)).
    """
    inv = 1.0 / (h + s * x)
    q = x * inv
    k = h * inv
    return q * (r**2 / h - (h * c**2 / 3.0) * q * q - (y**2 / (3.0 * h)) * (1.0 + k + k * k))


def piece_film(x_mm, y_mm, z0_mm, z1_mm, standoff_mm, tilt_rad, A_mm_s_per_mm2, radius_mm, speed_mm_s):
    """Film (mm) at face points (x, y) after the footprint centre sweeps z in [z0, z1] along x at speed v,
    with the gun at a fixed tilt and standoff: (1/v) int_{z0}^{z1} f(x - z, y) dz, in closed form.

    The stroke runs along y = 0; x, y, standoff, tilt, A, R broadcast together (arrays that do not
    depend on x are best given without an x axis: the footprint interval is computed on their shape).
    """
    x = np.asarray(x_mm, dtype=float)
    y, h, a, big_a, r = (np.asarray(v, dtype=float) for v in
                         (y_mm, standoff_mm, tilt_rad, A_mm_s_per_mm2, radius_mm))
    s, c = np.sin(a), np.cos(a)
    flo, fhi = _footprint_interval(y, h, s, c, r)
    lo = np.maximum(x - z1_mm, flo)
    hi = np.minimum(x - z0_mm, fhi)
    ok = hi > lo
    lo = np.where(ok, lo, 0.0)
    hi = np.where(ok, hi, 0.0)
    g = _piece_antiderivative(hi, y, h, s, c, r) - _piece_antiderivative(lo, y, h, s, c, r)
    return np.where(ok, (big_a * c * h**2 / speed_mm_s) * g, 0.0)


def _piece_reach(case: "PaperCornerCase", tilt: float) -> float:
    """An upper bound (mm) on |X| over the footprint of a piece at this tilt for any allowed standoff."""
    hs = np.linspace(*case.standoff_bounds_mm, 9)
    big_a, r = case.gun_constants(hs)
    lo, hi = _footprint_interval(0.0 * hs, hs, math.sin(tilt), math.cos(tilt), r)
    # the footprint ellipse has no X Y term, so its extremes in X lie on Y = 0
    return float(np.max(np.abs(np.concatenate([lo, hi])))) + 1.0


def paper_film_mm(case: PaperCornerCase, heights_mm) -> np.ndarray:
    """Film (mm) on the deviation grid for standoffs H1..H_{i+n}: (nx, ny), or (p, nx, ny) for (p, i+n)."""
    h = np.asarray(heights_mm, dtype=float)
    single = h.ndim == 1
    h = h.reshape(-1, case.n_heights)
    x, y = case.grid()
    sign = 1.0 if case.far_side_toward_edge else -1.0
    v_tilt = case.tilt_speed_mm_s or case.speed_mm_s
    ys = y[None, None, :]
    film = np.zeros((len(h), len(x), len(y)))
    for z0, z1, tilt, k in case.pieces():
        if k < 0:
            hk = np.full((len(h), 1, 1), case.reference_standoff_mm)
            big_a, r = case.A_mm_s_per_mm2, case.radius_mm
            v = case.speed_mm_s
        else:
            hk = h[:, k][:, None, None]
            big_a, r = case.gun_constants(hk)
            v = v_tilt
        reach = _piece_reach(case, tilt)  # only x within reach of the piece can get paint from it
        cols = (x >= z0 - reach) & (x <= z1 + reach)
        xs = x[cols][None, :, None]
        one = piece_film(xs, ys, z0, z1, hk, sign * tilt, big_a, r, v)  # stroke at y = 0
        film[:, cols, :] += one + one[:, :, ::-1]  # the neighbouring stroke at y = w: the y grid is symmetric
    return film[0] if single else film


def _trapezoid_weights(n: int, step: float) -> np.ndarray:
    w = np.full(n, step)
    w[0] = w[-1] = step / 2.0
    return w


def paper_deviation(case: PaperCornerCase, heights_mm) -> np.ndarray | float:
    """The paper's E = E1 + E2: int_0^w int_0^{d1+d2} (T - Td)^2 dx dy, film in um, area in mm^2.

    heights (i+n,) -> float; (p, i+n) -> (p,).
    """
    h = np.asarray(heights_mm, dtype=float)
    film = paper_film_mm(case, h.reshape(-1, case.n_heights))
    x, y = case.grid()
    wx = _trapezoid_weights(len(x), x[1] - x[0])
    wy = _trapezoid_weights(len(y), y[1] - y[0])
    dev = ((film - case.target_mm) * 1e3) ** 2
    e = np.einsum("pij,i,j->p", dev, wx, wy)
    return float(e[0]) if h.ndim == 1 else e


@dataclass(frozen=True)
class OptimumResult:
    """A minimiser's answer: x (d,), value, evaluations (function calls, counting each particle),
    history (best value after each generation), method."""

    x: np.ndarray
    value: float
    evaluations: int
    history: tuple[float, ...] = ()
    method: str = ""


def pso_minimise(
    fun: Callable[[np.ndarray], np.ndarray],
    lower,
    upper,
    rng: np.random.Generator,
    particles: int = PSO_PARTICLES,
    generations: int = PSO_GENERATIONS,
    cognitive: float = PSO_COGNITIVE,
    social: float = PSO_SOCIAL,
    inertia: tuple[float, float] = PSO_INERTIA,
) -> OptimumResult:
    """Global-best particle swarm on the box [lower, upper].

    fun maps a population (p, d) to values (p,). The swarm starts uniform in the box with velocities
    uniform in +-(upper - lower) / 4; each of `generations` evaluates the swarm once (the first one the
    start), so particles * generations calls in all. Velocity update
    v = w v + c1 r1 (pbest - x) + c2 r2 (gbest - x), inertia w falling linearly from inertia[0] to
    inertia[1], |v| capped at (upper - lower) / 2; a particle leaving the box is put back on its wall with
    that velocity component zeroed.
    """
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    if lo.shape != hi.shape or lo.ndim != 1 or not np.all(hi > lo):
        raise ConfigError(f"pso bounds lower={lo.tolist()} upper={hi.tolist()} must be 1-D with upper > lower")
    if particles < 2 or generations < 1:
        raise ConfigError(f"pso particles = {particles}, generations = {generations}: need >= 2 and >= 1")
    span = hi - lo
    x = lo + rng.random((particles, len(lo))) * span
    v = (rng.random((particles, len(lo))) - 0.5) * span / 2.0
    vmax = span / 2.0
    f = np.asarray(fun(x), dtype=float)
    pbest, pval = x.copy(), f.copy()
    g = int(np.argmin(pval))
    history = [float(pval[g])]
    for gen in range(1, generations):
        w = inertia[0] + (inertia[1] - inertia[0]) * (gen - 1) / max(generations - 2, 1)
        r1 = rng.random(x.shape)
        r2 = rng.random(x.shape)
        v = w * v + cognitive * r1 * (pbest - x) + social * r2 * (pbest[g] - x)
        v = np.clip(v, -vmax, vmax)
        x = x + v
        out = (x < lo) | (x > hi)
        x = np.clip(x, lo, hi)
        v = np.where(out, 0.0, v)
        f = np.asarray(fun(x), dtype=float)
        better = f < pval
        pbest[better], pval[better] = x[better], f[better]
        g = int(np.argmin(pval))
        history.append(float(pval[g]))
    return OptimumResult(pbest[g].copy(), float(pval[g]), particles * generations, tuple(history), "pso")


def de_minimise(fun: Callable[[np.ndarray], np.ndarray], lower, upper, seed: int, maxiter: int = 200,
                popsize: int = 15) -> OptimumResult:
    """scipy's differential_evolution (seeded, vectorised, polished) on the box, for cross-checks."""
    from scipy.optimize import differential_evolution

    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    calls = [0]

    def vec(xt: np.ndarray) -> np.ndarray:  # scipy passes (d, S) when vectorized
        xt = np.atleast_2d(np.asarray(xt, dtype=float).T) if np.ndim(xt) == 2 else np.asarray(xt)[None, :]
        calls[0] += len(xt)
        return np.asarray(fun(xt), dtype=float)

    res = differential_evolution(
        lambda xt: vec(xt), list(zip(lo, hi)), seed=seed, maxiter=maxiter, popsize=popsize, tol=1e-10,
        vectorized=True, updating="deferred", polish=False,
    )
    # polish inside the box with L-BFGS-B on the scalar objective
    from scipy.optimize import minimize

    pol = minimize(lambda z: float(vec(z)[0]), res.x, method="L-BFGS-B", bounds=list(zip(lo, hi)))
    best_x, best_v = (pol.x, float(pol.fun)) if pol.fun < res.fun else (res.x, float(res.fun))
    return OptimumResult(np.asarray(best_x), best_v, calls[0], (), "differential_evolution")


@dataclass(frozen=True)
class PaperCornerResult:
    """Optimised standoffs H1..H_{i+n} (mm) of the paper model and their figures.

    deviation_um2mm2: the paper's E at heights_mm; grid: how E was taken; rms_um: sqrt(E / area);
    sum_sq_um2: the plain sum over grid points of (T - Td)^2; film_range_um: (min, max) film on the grid;
    paper_deviation_um2mm2: E at the paper's table-2 heights under the same case; uniform_200_um2mm2: E
    with every H = 200 mm; optimum: the optimiser's record.
    """

    case: PaperCornerCase
    heights_mm: np.ndarray
    deviation_um2mm2: float
    rms_um: float
    sum_sq_um2: float
    film_range_um: tuple[float, float]
    paper_deviation_um2mm2: float
    uniform_200_um2mm2: float
    grid: str
    optimum: OptimumResult

    def as_dict(self) -> dict:
        c = self.case
        return {
            "method": self.optimum.method,
            "heights_mm": [round(float(v), 3) for v in self.heights_mm],
            "deviation_um2_mm2": self.deviation_um2mm2,
            "rms_deviation_um": self.rms_um,
            "grid_sum_sq_um2": self.sum_sq_um2,
            "film_min_um": self.film_range_um[0],
            "film_max_um": self.film_range_um[1],
            "grid": self.grid,
            "evaluations": self.optimum.evaluations,
            "paper_heights_mm": list(PAPER_HEIGHTS_MM),
            "paper_reported_deviation": PAPER_DEVIATION,
            "deviation_at_paper_heights_um2_mm2": self.paper_deviation_um2mm2,
            "deviation_all_200mm_um2_mm2": self.uniform_200_um2mm2,
            "target_um": c.target_mm * 1e3,
            "A_mm_s_per_mm2": c.A_mm_s_per_mm2,
            "radius_mm": c.radius_mm,
            "speed_mm_s": c.speed_mm_s,
            "tilt_speed_mm_s": c.tilt_speed_mm_s or c.speed_mm_s,
            "spacing_mm": c.spacing_mm,
            "ramp_mm": c.ramp_mm,
            "constant_mm": c.constant_mm,
            "tilt_deg": math.degrees(c.tilt_rad),
            "standoff_model": c.standoff_model,
            "far_side_toward_edge": c.far_side_toward_edge,
        }


def solve_paper_corner(case: PaperCornerCase | None = None, method: str = "pso", seed: int = 0,
                       **options) -> PaperCornerResult:
    """Minimise the paper's E over H1..H_{i+n} in the standoff bounds: method "pso" (the paper's swarm,
    40 x 50, seeded) or "de" (scipy differential_evolution, seeded). options go to the minimiser."""
    case = case or PaperCornerCase()
    lo = np.full(case.n_heights, case.standoff_bounds_mm[0])
    hi = np.full(case.n_heights, case.standoff_bounds_mm[1])

    def objective(pop: np.ndarray) -> np.ndarray:
        return paper_deviation(case, pop)

    if method == "pso":
        opt = pso_minimise(objective, lo, hi, np.random.default_rng(seed), **options)
    elif method == "de":
        opt = de_minimise(objective, lo, hi, seed=seed, **options)
    else:
        raise ConfigError(f"unknown optimiser {method!r} (known: pso, de)")
    return summarise_paper(case, opt)


def summarise_paper(case: PaperCornerCase, opt: OptimumResult) -> PaperCornerResult:
    film_um = paper_film_mm(case, opt.x) * 1e3
    e = paper_deviation(case, opt.x)
    area = case.edge_mm * case.spacing_mm
    paper_h = np.clip(np.asarray(PAPER_HEIGHTS_MM[: case.n_heights]), *case.standoff_bounds_mm)
    return PaperCornerResult(
        case=case,
        heights_mm=np.asarray(opt.x, dtype=float),
        deviation_um2mm2=e,
        rms_um=math.sqrt(e / area),
        sum_sq_um2=float(np.sum((film_um - case.target_mm * 1e3) ** 2)),
        film_range_um=(float(film_um.min()), float(film_um.max())),
        paper_deviation_um2mm2=(paper_deviation(case, paper_h) if case.n_heights == len(PAPER_HEIGHTS_MM)
                                else float("nan")),
        uniform_200_um2mm2=paper_deviation(case, np.full(case.n_heights, 200.0)),
        grid=case.grid_text(),
        optimum=opt,
    )


def paper_variants() -> dict[str, PaperCornerCase]:
    """The case as the paper states it and the variants its open choices allow (module docstring)."""
    base = PaperCornerCase()
    return {
        "paper": base,
        "paper_external_lean": replace(base, far_side_toward_edge=False),
        "cone": replace(base, standoff_model="cone"),
        "cone_external_lean": replace(base, standoff_model="cone", far_side_toward_edge=False),
    }
