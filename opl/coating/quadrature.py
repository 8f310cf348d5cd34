"""Time quadrature of the film integral (`spray_quadrature`): the poses and weights at which the film
engine (`opl.coating.engine`) evaluates the deposition law over a `SprayRecord`'s gun-on time.

Poses between record samples are interpolated, positions linearly and orientations by slerp. Every
sprayed interval is cut into sub-steps whose footprint motion (|dp| + rotation angle x the
apex-to-footprint-rim distance) is at most step = step_fraction x the footprint's short semi-axis;
consecutive short sub-steps (a dense record, e.g. a 250 Hz simulation log) are merged while their motion
adds up to at most the step. Each group is evaluated once, at its time-averaged pose (mean position,
chordal mean of the frames), weighted by its duration: a one-point rule exact for linear variation within
the group whatever the speed profile (dwells included), so its error is second order in the step. Default
step_fraction 0.1 (4.7 mm for the default gun); the parabolic gun, whose footprint has a kink at the rim,
gets 0.05. Measured on raster tests (tests/coating), halving the step changes no sample's film by more
than 3e-4 of the peak film (1e-3 relative where the film exceeds 5 % of the peak) for the double-beta gun,
and 5e-4 (2e-3) for the parabolic gun.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from opl.errors import ConfigError
from opl.gun.models import GunModel, ParabolicGun
from opl.coating.record import SprayRecord

#: Sub-step motion bound, as a fraction of the footprint's short semi-axis (gun.half_length_mm). The
#: parabolic footprint has a kink at its rim, where the one-point rule converges only as step^2: it gets
#: half the step (`default_step_fraction`).
STEP_FRACTION = 0.1
STEP_FRACTION_KINKED = 0.05


@dataclass(frozen=True)
class SprayQuadrature:
    """Evaluation poses of the film integral: apex_mm (m, 3), frames (m, 3, 3), weights_s (m,) durations,
    run (m,) int id of the painted run (a stretch of consecutive gun-on intervals) each pose belongs to,
    step_mm the motion bound per pose; times_s (m,) the end of the time each pose stands for
    (non-decreasing), for film snapshots."""

    apex_mm: np.ndarray
    frames: np.ndarray
    weights_s: np.ndarray
    run: np.ndarray
    step_mm: float
    times_s: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.weights_s)



def _footprint_reach_mm(gun: GunModel) -> float:
    """Distance (mm) from the apex to the far edge of the footprint: a rotation by theta moves the
    footprint by at most theta times this."""
    return math.hypot(gun.standoff_mm, max(gun.half_width_mm, gun.half_length_mm))


def default_step_fraction(gun: GunModel) -> float:
    """STEP_FRACTION, or STEP_FRACTION_KINKED for a footprint that is not smooth at its rim."""
    return STEP_FRACTION_KINKED if isinstance(gun, ParabolicGun) else STEP_FRACTION


def spray_quadrature(gun: GunModel, record: SprayRecord, step_fraction: float | None = None) -> SprayQuadrature:
    """Evaluation poses and weights for the film integral over the record's gun-on time (module doc);
    step_fraction defaults to `default_step_fraction(gun)`."""
    if step_fraction is None:
        step_fraction = default_step_fraction(gun)
    if not (isinstance(step_fraction, (int, float)) and math.isfinite(step_fraction) and step_fraction > 0):
        raise ConfigError(f"step_fraction = {step_fraction!r} must be a finite number > 0")
    step = step_fraction * gun.half_length_mm
    empty = SprayQuadrature(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0, dtype=int), step,
                            np.zeros(0))
    t, p, on = record.times_s, record.apex_mm, record.gun_on
    if len(t) < 2:
        return empty
    dt = np.diff(t)
    sprayed = np.flatnonzero(on[:-1] & (dt > 0))
    if len(sprayed) == 0:
        return empty
    # the frames at both ends of each sprayed interval, orthonormalised where they are not to 1e-12
    at_end = np.zeros(len(t), dtype=bool)
    at_end[sprayed] = at_end[sprayed + 1] = True
    frames_in = _orthonormal(record.frames, np.flatnonzero(at_end))
    # rotation over each interval (zero where the frame is unchanged)
    turning = np.flatnonzero(np.any(frames_in[sprayed] != frames_in[sprayed + 1], axis=(1, 2)))
    rel = np.zeros((len(sprayed), 3))
    if len(turning):
        a = sprayed[turning]
        rel[turning] = _log_rotation(np.matmul(frames_in[a].transpose(0, 2, 1), frames_in[a + 1]))
    dp = p[sprayed + 1] - p[sprayed]
    motion = np.linalg.norm(dp, axis=1) + np.linalg.norm(rel, axis=1) * _footprint_reach_mm(gun)
    n_sub = np.maximum(1, np.ceil(motion / step * (1.0 - 1e-12))).astype(np.int64)

    # fine elements: n_sub equal sub-steps per interval, each at its midpoint
    interval = np.repeat(np.arange(len(sprayed)), n_sub)
    first = np.cumsum(n_sub) - n_sub
    u = (np.arange(len(interval)) - first[interval] + 0.5) / n_sub[interval]
    src = sprayed[interval]
    e_pos = p[src] + u[:, None] * dp[interval]
    # frames: the record's own where the frame holds still, slerped (R_a exp(u log(R_a^T R_b))) where it turns
    e_rot = frames_in[src]
    turns = np.zeros(len(sprayed), dtype=bool)
    turns[turning] = True
    moving = np.flatnonzero(turns[interval])
    if len(moving):
        e_rot[moving] = np.matmul(e_rot[moving], _exp_rotation(u[moving, None] * rel[interval[moving]]))
    e_w = dt[src] / n_sub[interval]
    e_motion = motion[interval] / n_sub[interval]
    # painted runs: consecutive sprayed intervals
    new_run = np.ones(len(sprayed), dtype=bool)
    new_run[1:] = sprayed[1:] != sprayed[:-1] + 1
    e_run = (np.cumsum(new_run) - 1)[interval]

    # greedy merge: each group is a maximal stretch of one run whose motion adds up to <= step
    c_end = np.cumsum(e_motion)
    c_start = c_end - e_motion
    run_change = np.flatnonzero(np.diff(e_run)) + 1
    run_end = np.append(run_change, len(e_run))[np.searchsorted(run_change, np.arange(len(e_run)), side="right")]
    total = len(e_run)
    slack = 1e-9 * step
    reach = np.searchsorted(c_end, c_start + step + slack, side="right")
    nxt = np.minimum(np.maximum(reach, np.arange(1, total + 1)), run_end).tolist()
    starts = []
    i = 0
    while i < total:
        starts.append(i)
        i = nxt[i]
    starts = np.asarray(starts, dtype=np.int64)

    w = np.add.reduceat(e_w, starts)
    apex = np.add.reduceat(e_w[:, None] * e_pos, starts) / w[:, None]
    mean_rot = np.add.reduceat(e_w[:, None, None] * e_rot, starts) / w[:, None, None]
    single = np.diff(np.append(starts, total)) == 1
    frames = np.where(single[:, None, None], e_rot[starts], _nearest_rotation(mean_rot))
    e_end = t[src] + (u + 0.5 / n_sub[interval]) * dt[src]  # end time of each fine element
    ends = np.append(starts[1:], total) - 1
    return SprayQuadrature(apex_mm=apex, frames=frames, weights_s=w, run=e_run[starts], step_mm=step,
                           times_s=e_end[ends])


def _nearest_rotation(m: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius) to each of (m, 3, 3) matrices: the polar factor, by Newton's iteration
    X <- (X + X^-T) / 2 (quadratic convergence; the means of nearby rotations start within 1e-3 of it),
    with an SVD for any matrix it leaves unconverged."""
    x = np.array(m, dtype=float)
    done = np.zeros(len(x), dtype=bool)
    for _ in range(8):
        c0, c1, c2 = x[:, :, 0], x[:, :, 1], x[:, :, 2]
        cof = np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=2)  # det(X) X^-T
        det = np.einsum("ki,ki->k", c0, cof[:, :, 0])
        ok = det > 0
        nxt = 0.5 * (x + cof / np.where(ok, det, 1.0)[:, None, None])
        change = np.abs(nxt - x).max(axis=(1, 2))
        x = np.where(ok[:, None, None], nxt, x)
        done = ok & (change <= 1e-15)
        if done.all():
            break
    bad = np.flatnonzero(~done)
    if len(bad):
        u, _, vt = np.linalg.svd(np.asarray(m, dtype=float)[bad])
        d = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= d[:, None]
        x[bad] = u @ vt
    return x


def _orthonormal(frames: np.ndarray, index: np.ndarray) -> np.ndarray:
    """The frames (k, 3, 3), with those at `index` replaced by their nearest rotations (scipy) where
    |R^T R - I| > 1e-12; the others as given."""
    f = frames[index]
    c = [f[:, :, j] for j in range(3)]
    err = np.zeros(len(index))
    for i in range(3):
        for j in range(i, 3):
            dot = np.einsum("ki,ki->k", c[i], c[j])
            err = np.maximum(err, np.abs(dot - 1.0) if i == j else np.abs(dot))
    bad = index[err > 1e-12]
    if len(bad) == 0:
        return frames
    frames = frames.copy()
    frames[bad] = Rotation.from_matrix(frames[bad]).as_matrix()
    return frames


def _log_rotation(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (k, 3) of rotation matrices (k, 3, 3): angle atan2(|w|, (tr - 1) / 2) about w, the
    axial vector of the skew part (accurate for small angles); scipy near pi, where w vanishes."""
    w = 0.5 * np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], axis=1)
    sin = np.linalg.norm(w, axis=1)
    cos = 0.5 * (r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2] - 1.0)
    angle = np.arctan2(sin, cos)
    out = w * np.where(sin > 0, angle / np.where(sin > 0, sin, 1.0), 1.0)[:, None]
    wide = np.flatnonzero(angle > 3.0)
    if len(wide):
        out[wide] = Rotation.from_matrix(r[wide]).as_rotvec()
    return out


def _exp_rotation(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (k, 3, 3) of rotation vectors (k, 3): I + sin(t)/t V + (1 - cos(t))/t^2 V^2, written
    out by components (V^2 = v v^T - t^2 I)."""
    t = np.sqrt((v * v).sum(axis=1))
    a = np.sinc(t / np.pi)  # sin(t) / t
    b = 0.5 * np.sinc(t / (2 * np.pi)) ** 2  # (1 - cos(t)) / t^2 = 2 sin(t/2)^2 / t^2
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    bx, by, bz = b * x, b * y, b * z
    out = np.empty((len(v), 3, 3))
    out[:, 0, 0] = 1.0 - (by * y + bz * z)
    out[:, 1, 1] = 1.0 - (bx * x + bz * z)
    out[:, 2, 2] = 1.0 - (bx * x + by * y)
    out[:, 0, 1] = bx * y - a * z
    out[:, 1, 0] = bx * y + a * z
    out[:, 0, 2] = bx * z + a * y
    out[:, 2, 0] = bx * z - a * y
    out[:, 1, 2] = by * z - a * x
    out[:, 2, 1] = by * z + a * x
    return out
