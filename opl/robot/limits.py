"""The joint limits checked on a sampled program, as a controller would run it.

The planner and toppra keep the limits where they look (toppra at its grid points); this check looks at
every sample of the final trajectory: the joint positions against the position limits, joint velocity
as the first differences of consecutive samples, acceleration as the central second differences, each
against the robot's limit. It needs nothing but
the time stamps and joint angles, so it checks a CSV as well as a trajectory just made.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from opl.errors import TimingError

#: A sample is over a limit when it exceeds the limit by more than this fraction (float noise).
LIMIT_SLACK = 1e-6
#: ... or a position limit by more than this (rad).
POSITION_SLACK_RAD = 1e-9


@dataclass(frozen=True)
class LimitCheck:
    """Position, velocity and acceleration of a sampled joint program against the limits.

    position_over: (6,) how many samples lie outside the joint's position range by more than
    POSITION_SLACK_RAD; velocity_fraction, acceleration_fraction: (6,) the largest |difference| per joint over its limit;
    velocity_over, acceleration_over: (6,) how many samples exceed the limit x (1 + LIMIT_SLACK);
    worst_*_time_s: where the largest fraction over all joints occurs (s)."""

    velocity_fraction: np.ndarray
    acceleration_fraction: np.ndarray
    velocity_over: np.ndarray
    acceleration_over: np.ndarray
    worst_velocity_time_s: float
    worst_acceleration_time_s: float
    position_over: np.ndarray = field(default_factory=lambda: np.zeros(6, dtype=int))

    @property
    def ok(self) -> bool:
        return not (self.velocity_over.any() or self.acceleration_over.any() or self.position_over.any())

    @property
    def samples_over(self) -> int:
        return int(self.velocity_over.sum() + self.acceleration_over.sum() + self.position_over.sum())


def finite_differences(time_s, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(velocity (n-1, 6) at the interval midpoints and their times, acceleration (n-2, 6) at the inner
    samples and their times) of the samples q (n, 6) rad at time_s (n,) s, strictly increasing."""
    t = np.asarray(time_s, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.ndim != 1 or q.shape != (len(t), 6):
        raise TimingError(f"joint samples: time {t.shape} and q {q.shape} must be (n,) and (n, 6)")
    h = np.diff(t)
    if len(t) and not (np.all(np.isfinite(t)) and np.all(h > 0)):
        raise TimingError("joint samples: time_s must be finite and strictly increasing")
    vel = np.diff(q, axis=0) / h[:, None]
    # central second difference on a possibly uneven grid: the change of slope over the mean step
    acc = 2.0 * np.diff(vel, axis=0) / (h[:-1] + h[1:])[:, None]
    return vel, 0.5 * (t[:-1] + t[1:]), acc, t[1:-1]


def check_limits(robot, time_s, q) -> LimitCheck:
    """Check the sampled program (time_s (n,), q (n, 6) rad) against robot's position, velocity and
    acceleration limits (rad, rad/s, rad/s^2) at every sample."""
    vel, tv, acc, ta = finite_differences(time_s, q)
    vlim = np.asarray(robot.velocity_rad_s, dtype=float)
    alim = np.asarray(robot.acceleration_rad_s2, dtype=float)
    vf = np.abs(vel) / vlim if len(vel) else np.zeros((0, 6))
    af = np.abs(acc) / alim if len(acc) else np.zeros((0, 6))

    def worst(frac, times):
        if not len(frac):
            return np.zeros(6), float("nan")
        i = int(np.argmax(frac.max(axis=1)))
        return frac.max(axis=0), float(times[i])

    vmax, tvw = worst(vf, tv)
    amax, taw = worst(af, ta)
    qa = np.asarray(q, dtype=float)
    outside = (qa < np.asarray(robot.lower_rad) - POSITION_SLACK_RAD) | (qa > np.asarray(robot.upper_rad) + POSITION_SLACK_RAD)
    return LimitCheck(vmax, amax, (vf > 1.0 + LIMIT_SLACK).sum(axis=0), (af > 1.0 + LIMIT_SLACK).sum(axis=0),
                      tvw, taw, outside.sum(axis=0))
