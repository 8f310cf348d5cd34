"""Timing of one spray stroke with toppra, at its commanded tool speed (Segment.speed_mm_s, or its speed
profile along the stroke).

Toppra parametrises the stroke's joint path with the tool speed as a first-order upper bound
(x = s_dot^2 <= 1 with the path parameter s = the time at the commanded speeds: arc length / speed, or the
integral of 1 / speed along a profile) plus the joint velocity and
acceleration limits, so the speed is exactly the commanded one wherever the limits allow and lower only
where they do not (reported as SpeedShortfall). toppra is imported here, and only here, behind
`_import_toppra`.

Limits used: TIMING_LIMIT_FRACTION of the model's velocity and acceleration limits, so that the
resampled trajectory stays inside the true limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import sys
import types

import numpy as np


class _Deferred(types.ModuleType):
    """Stands in for a module while toppra imports it; imports the real one on first attribute use."""

    def __getattr__(self, name: str):
        import importlib

        if name.startswith("__"):  # the import system's questions (__path__, ...) while it stands in
            raise AttributeError(name)
        return getattr(importlib.import_module(self.__name__), name)


def _import_toppra() -> None:
    """Import toppra without the matplotlib.pyplot it imports for its plotting helpers (a large share of `opl
    run`'s start-up; OPL never calls them, and draws its own plots in the helper process): toppra gets
    stand-ins that import the real modules if it ever uses them. Where matplotlib is loaded already,
    nothing changes; later imports of matplotlib get the real one."""
    hidden = [m for m in ("matplotlib", "matplotlib.pyplot") if m not in sys.modules]
    for m in hidden:
        sys.modules[m] = _Deferred(m)
    if len(hidden) == 2:
        sys.modules["matplotlib"].pyplot = sys.modules["matplotlib.pyplot"]
    try:
        import toppra.algorithm  # noqa: F401
        import toppra.constraint  # noqa: F401
    finally:
        for m in hidden:
            if isinstance(sys.modules.get(m), _Deferred):
                del sys.modules[m]


_import_toppra()
import toppra  # noqa: E402

from opl.errors import TimingError
from opl.robot.joint_path import SegmentJoints
from opl.robot.model import TIMING_LIMIT_FRACTION, RobotModel
from opl.robot.trajectory import SpeedShortfall
from opl.toolpath import commanded_time_s

# A stroke slower than this fraction of its commanded speed is reported as a shortfall.
SPEED_TOLERANCE = 0.01


class ToolSpeedConstraint(toppra.constraint.LinearConstraint):
    """x = s_dot^2 <= x_max everywhere: with s = arc length / speed, x_max = 1 caps the tool speed."""

    def __init__(self, dof: int, x_max: float = 1.0):
        super().__init__()
        self.dof = dof
        self.x_max = x_max

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        xbound = np.column_stack([np.zeros(len(gridpoints)), np.full(len(gridpoints), self.x_max)])
        return None, None, None, None, None, None, xbound


@dataclass(frozen=True)
class _StrokeTiming:
    """A timed stroke: path parameter s (seconds at nominal speed) at grid points, s_dot there, times."""

    seg: SegmentJoints
    spline: toppra.SplineInterpolator
    s: np.ndarray
    sd: np.ndarray
    t: np.ndarray
    sdd: np.ndarray  # (N,) constant within each grid interval

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd (m, 6) at times t (m,) from the stroke's start."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.t[-1])
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.sdd) - 1)
        return self.evaluate_in(i, t - self.t[i])

    def evaluate_in(self, i: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd (m, 6) at dt (m,) s into grid intervals i (m,), with each interval's own s_ddot (at a
        grid point, where s_ddot jumps, the interval before and the one after tell the two sides)."""
        u = self.sdd[i]
        s = np.minimum(self.s[i] + self.sd[i] * dt + 0.5 * u * dt * dt, self.s[-1])
        sd = self.sd[i] + u * dt
        d1, d2 = self.spline(s, 1), self.spline(s, 2)
        return self.spline(s), d1 * sd[:, None], d2 * (sd * sd)[:, None] + d1 * u[:, None]

    def state(self, at_end: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, qd, qdd = self.evaluate(np.array([self.t[-1] if at_end else 0.0]))
        return q[0], qd[0], qdd[0]


def nominal_time_s(seg: SegmentJoints) -> np.ndarray:
    """(m,) the time at each sample of a stroke flown at its commanded speeds (s): arc length / speed, or
    with a speed profile the integral of 1 / speed (linear between samples) along the arc."""
    return commanded_time_s(seg.arc_mm, seg.speed_mm_s, seg.profile_mm_s)


def _stroke_path(seg: SegmentJoints) -> toppra.SplineInterpolator:
    """The stroke's joint path as a cubic spline of s = the time at its commanded speeds (s, `nominal_time_s`),
    knots at the samples: s_dot = 1 is the commanded tool speed everywhere along it."""
    arc = seg.arc_mm
    keep = np.concatenate([[True], np.diff(arc) > 1e-6])
    s = nominal_time_s(seg)[keep]
    if len(s) < 2:
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: length {arc[-1]:.3g} mm is too short to time")
    return toppra.SplineInterpolator(s, seg.q[keep], bc_type="not-a-knot" if len(s) > 3 else "natural")


#: Where a timed stroke's joint velocity and acceleration are checked: this many points in every grid
#: interval (toppra keeps the limits at its grid points only, and the path bends between them).
CHECK_POINTS = 8
#: Rounds of halving the grid intervals where the check finds a limit broken, before the stroke is slowed.
REFINE_ROUNDS = 6
#: The check holds the stroke this far inside the true limits: its CHECK_POINTS can miss a peak between
#: them by a little (a j1 at 1.0008 x its acceleration limit in the 4 ms samples).
CHECK_MARGIN = 0.998


def time_stroke(robot: RobotModel, seg: SegmentJoints, start_fraction: float = 1.0,
                end_fraction: float = 1.0) -> _StrokeTiming:
    """Time one stroke at its commanded speed, slower only where the joint limits require it.

    start_fraction/end_fraction: the largest speed to enter/leave with, as a fraction of the commanded
    speed (0: from/to rest); the stroke enters and leaves as fast as that and the limits allow.
    The result keeps the limits everywhere along the stroke, not only at toppra's grid points: where the
    timed path breaks one between grid points (`limit_ratios`), the grid there is refined and the stroke
    timed again; what is still over after REFINE_ROUNDS is slowed as a whole (`slowed`), which scales joint
    velocity with the speed and acceleration with its square.
    """
    path = _stroke_path(seg)
    grid = path.ss_waypoints
    st = _toppra(robot, seg, path, grid, start_fraction, end_fraction)
    for _ in range(REFINE_ROUNDS):
        vr, ar = limit_ratios(robot, st)
        over = np.maximum(vr, ar) > CHECK_MARGIN
        if not over.any():
            return st
        # halve the intervals over the limit and their neighbours (the peak may move as the grid changes)
        near = over | np.r_[over[1:], False] | np.r_[False, over[:-1]]
        grid = np.sort(np.concatenate([grid, 0.5 * (grid[:-1] + grid[1:])[near]]))
        st = _toppra(robot, seg, path, grid, start_fraction, end_fraction)
    vr, ar = limit_ratios(robot, st)
    worst_v, worst_a = float(vr.max()), float(ar.max())
    if worst_v <= CHECK_MARGIN and worst_a <= CHECK_MARGIN:
        return st
    return slowed(st, (1.0 - 1e-9) * min(CHECK_MARGIN / worst_v, math.sqrt(CHECK_MARGIN / worst_a)))


def limit_ratios(robot: RobotModel, st: _StrokeTiming) -> tuple[np.ndarray, np.ndarray]:
    """The largest joint velocity and acceleration over the robot's limits (the true ones, not the timing
    fraction) in each grid interval of a timed stroke, at CHECK_POINTS points and both ends of each: (N-1,)
    each."""
    n = len(st.sdd)
    frac = np.linspace(0.0, 1.0, CHECK_POINTS + 1)
    i = np.repeat(np.arange(n), len(frac))
    dt = (np.diff(st.t)[:, None] * frac[None, :]).ravel()
    _, qd, qdd = st.evaluate_in(i, dt)
    vr = (np.abs(qd) / robot.velocity_rad_s).max(axis=1).reshape(n, -1).max(axis=1)
    ar = (np.abs(qdd) / robot.acceleration_rad_s2).max(axis=1).reshape(n, -1).max(axis=1)
    return vr, ar


def slowed(st: _StrokeTiming, k: float) -> _StrokeTiming:
    """The stroke timed k (0 < k <= 1) times as fast along the same path: s_dot x k, s_ddot x k^2."""
    return replace(st, sd=st.sd * k, sdd=st.sdd * (k * k), t=st.t / k)


def _toppra(robot: RobotModel, seg: SegmentJoints, path, s: np.ndarray, start_fraction: float,
            end_fraction: float) -> _StrokeTiming:
    """toppra's time-optimal timing of the stroke's path within the limits at the grid points s."""
    vlim = robot.velocity_rad_s * TIMING_LIMIT_FRACTION
    alim = robot.acceleration_rad_s2 * TIMING_LIMIT_FRACTION
    constraints = [
        toppra.constraint.JointVelocityConstraint(np.column_stack([-vlim, vlim])),
        toppra.constraint.JointAccelerationConstraint(np.column_stack([-alim, alim])),
        ToolSpeedConstraint(6),
    ]
    algo = toppra.algorithm.TOPPRA(constraints, path, gridpoints=s, solver_wrapper="seidel",
                                   parametrizer="ParametrizeConstAccel")
    x_feasible = algo.compute_feasible_sets()
    if np.isnan(x_feasible).any():
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: no feasible speed along the stroke")
    def attempt(sd_end: float):
        k = algo.compute_controllable_sets(sd_end, sd_end)
        if np.isnan(k).any():
            return None
        sd_start = math.sqrt(max(0.0, min(start_fraction ** 2, x_feasible[0, 1], k[0, 1])))
        _, sd, _ = algo.compute_parameterization(sd_start, sd_end)
        return None if sd is None or np.isnan(sd).any() else sd

    # The fastest end speed (up to the commanded one) from which the stroke can still be timed.
    hi = math.sqrt(max(0.0, min(end_fraction ** 2, x_feasible[-1, 1])))
    sd = attempt(hi)
    if sd is None:
        lo, sd = 0.0, attempt(0.0)
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            trial = attempt(mid)
            if trial is None:
                hi = mid
            else:
                lo, sd = mid, trial
    if sd is None:
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: toppra found no parametrisation")
    sd = np.maximum(np.asarray(sd, dtype=float), 0.0)
    ds = np.diff(s)
    vsum = sd[:-1] + sd[1:]
    if np.any(vsum <= 0):
        raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: the tool stops inside the stroke")
    t = np.concatenate([[0.0], np.cumsum(2.0 * ds / vsum)])
    sdd = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)
    return _StrokeTiming(seg, path, s, sd, t, sdd)


def _shortfalls(robot: RobotModel, st: _StrokeTiming) -> list[SpeedShortfall]:
    seg = st.seg
    slow = st.sd < 1.0 - SPEED_TOLERANCE
    if not slow.any():
        return []
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], slow.astype(int), [0]])))
    d1, d2 = st.spline(st.s, 1), st.spline(st.s, 2)
    sdd_node = np.concatenate([st.sdd, st.sdd[-1:]])
    vel = np.abs(d1 * st.sd[:, None]) / robot.velocity_rad_s
    acc = np.abs(d2 * (st.sd ** 2)[:, None] + d1 * sdd_node[:, None]) / robot.acceleration_rad_s2
    # arc length and commanded speed at the grid points (s: the time at the commanded speeds)
    s_knots, arc_knots = nominal_time_s(seg), seg.arc_mm
    arc = np.interp(st.s, s_knots, arc_knots)
    commanded = 1.0 / np.interp(arc, arc_knots, 1.0 / seg.speeds_mm_s)
    for a, b in zip(edges[::2], edges[1::2]):
        lo, hi = max(a - 1, 0), min(b, len(st.s) - 1)
        v_ratio, a_ratio = vel[lo:hi + 1].max(axis=0), acc[lo:hi + 1].max(axis=0)
        jv, ja = int(np.argmax(v_ratio)), int(np.argmax(a_ratio))
        limiting = (f"j{jv + 1} velocity" if v_ratio[jv] >= a_ratio[ja] else f"j{ja + 1} acceleration")
        k = a + int(np.argmin(st.sd[a:b]))
        out.append(SpeedShortfall(
            segment_index=seg.segment_index, patch=seg.patch, stroke=seg.stroke,
            start_mm=float(arc[a]), end_mm=float(arc[b - 1]), length_mm=float(arc_knots[-1]),
            min_speed_mm_s=float(st.sd[k] * commanded[k]), commanded_mm_s=float(commanded[k]), limiting=limiting))
    return out
