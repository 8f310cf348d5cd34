"""Film build-up: the paint film that an executed spray program leaves on a part (MODELS.md sections 2, 4).

Input: a gun model, the part's surface samples (`opl.geometry.samples`) and a `SprayRecord` of the gun
as the simulated arm actually moved it: times (k,) s, apex positions (k, 3) mm, frames (k, 3, 3) (columns:
footprint long axis x, short axis y, spray direction z) and gun_on (k,) bool. The trigger state is held
from one record sample to the next: interval [t_i, t_i+1] sprays iff gun_on[i].

Film at sample s: T_s = integral over the sprayed time of rate(pose(t), s) dt, with the rate law of
`opl.gun.deposition.deposition_rate` (flux-conserving transfer from the reference plane to any surface), and
zero while the segment from the apex to s is blocked by the part. Paint balance: sprayed = flux x gun-on
time, deposited = sum of film x area, transfer efficiency = deposited / sprayed.

Time quadrature (`spray_quadrature`). Poses between record samples are interpolated, positions linearly
and orientations by slerp. Every sprayed interval is cut into sub-steps whose footprint motion
(|dp| + rotation angle x the apex-to-footprint-rim distance) is at most step = step_fraction x the
footprint's short semi-axis; consecutive short sub-steps (a dense record, e.g. a 250 Hz simulation log)
are merged while their motion adds up to at most the step. Each group is evaluated once, at its
time-averaged pose (mean position, chordal mean of the frames), weighted by its duration: a one-point rule
exact for linear variation within the group whatever the speed profile (dwells included), so its error is
second order in the step. Default step_fraction 0.1 (4.7 mm for the default gun); the parabolic gun,
whose footprint has a kink at the rim, gets 0.05. Measured on raster tests (tests/coating), halving the
step changes no sample's film by more than 3e-4 of the peak film (1e-3 relative where the film exceeds
5 % of the peak) for the double-beta gun, and 5e-4 (2e-3) for the parabolic gun.

Culling. Samples are sorted along a Morton curve inside six normal-direction classes and grouped into a
tree: leaves of LEAF_SIZE consecutive samples (a jump of LEAF_JUMP sample edges along the curve starts a
new leaf, so no leaf spans two distant stretches), BRANCHING children per node, each node with a bounding
sphere and a normal cone (exact per leaf; a parent's bound the child spheres and cones). GROUP_SIZE
consecutive poses walk the tree together (their middle pose, the spheres grown by the group's apex spread
and rotation), dropping nodes that miss the footprint's cone (elliptic, with a CONE_MARGIN margin;
rectangular for an unknown gun type) or whose samples all face away. A level whose expansion would
exceed max_floats / 40 pairs is expanded in halves. Exact test: every pose of a group meets every sample
of the group's surviving leaves in one dense matrix product (4 P, 8) @ (8, leaves x LEAF_SIZE), which
maps each sample's (point, 1, normal, n . s) to the gun-frame x, y, h (pre-scaled so the cone test is
x^2 + y^2 <= h^2) and g' = w (apex - s) . n, w the pose's weight (rotation-invariant: facing iff g' > 0);
the rows come out component-major, x of every pose, then y, h, g', and padding samples never face. About
a third of the candidates are hits, and one product per group was cheaper than a per-pose leaf test
with a gather per (pose, leaf) pair. The pairs behind the gun, outside the cone or facing away are
dropped and the rest get the law of `opl.gun.deposition.rate_in_gun_frame` in the form
q(x H / h, y H / h) H^2 g / h^3 straight from the scaled values (the double-beta footprint inlined, its
two powers as one exp of logs): the law is invariant under rigid motion, so this equals the per-pose
call (the tests compare with the public law to 1e-13 and with a per-pose loop to 1e-12). Each batch of
about _BATCH_PAIRS pairs (cache-sized) adds its film per column, then per sample.

Occlusion. A sample on a face whose plane has the whole occluding mesh on or behind it (a face on the
convex hull) cannot be occluded: the open segment from a gun in front of the plane lies strictly in front
of it. That removes every ray on flat and convex parts. For the other samples visibility is decided per
block of poses, from one key pose to the next, key poses being at most `occlusion_step_mm` of tool motion
apart (half the footprint's short semi-axis by default) within a painted run; with an occluder the culling
groups are whole blocks.

First a certificate (`opl.geometry.visibility`) for each (block, leaf) the chunk's groups may ask about, for every
segment from a point of the ball holding the block's apexes to a sample of the leaf: the occluder is cut
into terrain pieces (graphs over a plane); a piece under the leaf does not block if every face of it the
segments may meet faces the gun and their part inside its slab stays over its convex inner region, and
another piece is passed on one side of its slab or beside it, or crossed from one side to the other,
which hides the leaf. A certified (block, leaf) is visible (hidden) from every pose of the block, exactly;
a batch reads its states in one indexing and clears the hidden columns of the dense cone mask before the
deposition law. The hits of uncertain (block, leaf) pairs wait for the end of the chunk, with the key-pose
rays they need asked once per (block, sample); then one batch of Embree rays at the first key poses, one
at the second ones (a block's second is the next block's first, so those are known), and the key poses'
verdicts decide: a key pose its own, another pose visible (hidden) if both key poses see (do not see) the
sample, and where they disagree (a shadow edge passes) a ray from the pose itself. The only approximation
left is a shadow that crosses a sample and leaves again between two key poses of an uncertain block;
measured against a ray for every (pose, sample): identical film on the tests' plate scene, 1e-8 of the
peak film on the bench's seat.

Segments are cast with Embree's occlusion query with a segment length, shortened by RAY_END_MARGIN_MM
(`embreex`, the binding that `trimesh.ray.ray_pyembree` wraps); measured with tools/bench_coating.py (200 k
segments on the seat): Embree 2.9-6.0 M rays/s, trimesh `intersects_first` plus the hit distance 1.3-2.5 M
rays/s, PyBullet `rayTestBatch` 0.22-0.32 M rays/s (16383 rays a call at most), agreeing on all but 5e-6
of the segments (grazing ones). So Embree is the default and PyBullet the fallback without embreex.

Speed (tools/bench_coating.py --repeat 5, CPU time, 2-core machine, one BLAS thread, against a loop over
the same quadrature poses that calls `deposition_rate` for every sample, plus an Embree ray per painted
pair with occlusion; the loops are timed once, so the ratios move by 10 % between runs): panel 0.072 s,
32-33x without occlusion and 35-38x with (no rays: every face is on the hull); seat 0.101 s, 22-25x
without (4.2 M candidates, 1.5 M painted), 0.19 s, 12-13x with: 41 k (block, leaf) certificates (27 k
visible, 9 k hidden; 26 ms), 41 k rays instead of 0.42 M, the terrain pieces (14 ms), the convex hull
(3 ms) and Embree's scene (5 ms). Against a loop over the 250 Hz execution record's poses: 410x on the
panel, 230x / 120x on the seat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from opl.gun.deposition import deposition_rate, rate_in_gun_frame
from opl.errors import ConfigError, GeometryError
from opl.gun.models import EllipticalBetaGun, GunModel, ParabolicGun
from opl.geometry.samples import SurfaceSamples
from opl.geometry.visibility import HIDDEN, UNCERTAIN, VISIBLE, build_occluders, certify, leaves_on_pieces

#: Sub-step motion bound, as a fraction of the footprint's short semi-axis (gun.half_length_mm). The
#: parabolic footprint has a kink at its rim, where the one-point rule converges only as step^2: it gets
#: half the step (`default_step_fraction`).
STEP_FRACTION = 0.1
STEP_FRACTION_KINKED = 0.05
#: Key-pose spacing for occlusion, as a fraction of the footprint's short semi-axis.
OCCLUSION_STEP_FRACTION = 0.5
#: Floats held at once by the engine's batches (about 160 MB).
MAX_FLOATS = 20_000_000
#: Samples per culling-tree leaf, and children per node.
LEAF_SIZE = 16
BRANCHING = 8
#: A jump of more than this x the sample edge between consecutive samples on the Morton curve starts a
#: new culling-tree leaf (no giant leaves spanning the jump).
LEAF_JUMP = 4.0
#: Margin (tan) of the fan of directions from a key pose within which leaves get visibility certificates.
FAN_MARGIN = 0.2
#: Consecutive poses walked down the culling tree together.
GROUP_SIZE = 8
#: Relative margin on the footprint's cone for culling (the rate is exactly zero beyond the cone).
CONE_MARGIN = 1e-3
#: A segment counts as blocked only if the hit is more than this far (mm) before the sample.
RAY_END_MARGIN_MM = 0.05
#: Relative slack of the convex-hull test for faces that cannot be occluded (x the occluder's size).
HULL_TOLERANCE = 1e-9
#: Floats the engine holds per candidate (pose, sample) pair, for the batch sizes.
_FLOATS_PER_PAIR = 40
#: Candidate pairs per deposition batch (arrays of this length stay in the CPU cache; measured best).
_BATCH_PAIRS = 32768

OCCLUSION_BACKENDS = ("auto", "embree", "trimesh", "pybullet")

Progress = Callable[[float], None]


# --------------------------------------------------------------------------------------------------
# input and output values


@dataclass(frozen=True)
class SprayRecord:
    """The gun as executed: times_s (k,) non-decreasing s; apex_mm (k, 3) nozzle positions; frames (k, 3, 3)
    rotation matrices (columns x, y, z = long axis, short axis, spray direction); gun_on (k,) bool, held
    over [t_i, t_i+1]."""

    times_s: np.ndarray
    apex_mm: np.ndarray
    frames: np.ndarray
    gun_on: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=float)
        p = np.asarray(self.apex_mm, dtype=float)
        r = np.asarray(self.frames, dtype=float)
        on = np.asarray(self.gun_on)
        k = len(t)
        if t.ndim != 1 or p.shape != (k, 3) or r.shape != (k, 3, 3) or on.shape != (k,):
            raise GeometryError(
                f"spray record shapes times {t.shape}, apex {p.shape}, frames {r.shape}, gun_on {on.shape}: "
                "want (k,), (k, 3), (k, 3, 3), (k,)"
            )
        if on.dtype != bool:
            if not np.isin(on, (0, 1)).all():
                raise GeometryError("spray record gun_on must be bool (or 0/1)")
            on = on.astype(bool)
        for name, value in (("times_s", t), ("apex_mm", p), ("frames", r)):
            if not np.isfinite(value).all():
                bad = int(np.argwhere(~np.isfinite(value.reshape(k, -1)).all(axis=1))[0, 0]) if k else 0
                raise GeometryError(f"spray record {name}[{bad}] is not finite")
        if k > 1 and (np.diff(t) < 0).any():
            bad = int(np.argmax(np.diff(t) < 0))
            raise GeometryError(f"spray record times_s decrease at index {bad + 1}: {t[bad]} -> {t[bad + 1]}")
        if k:
            err = np.abs(np.einsum("kji,kjl->kil", r, r) - np.eye(3)).max(axis=(1, 2))
            det = np.linalg.det(r)
            bad = np.flatnonzero((err > 1e-4) | (det <= 0))
            if len(bad):
                raise GeometryError(
                    f"spray record frames[{bad[0]}] is not a rotation (|R^T R - I| = {err[bad[0]]:.2e}, "
                    f"det = {det[bad[0]]:.3f})"
                )
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "apex_mm", p)
        object.__setattr__(self, "frames", r)
        object.__setattr__(self, "gun_on", on)

    @classmethod
    def from_execution_log(cls, log) -> "SprayRecord":
        """The record of an `opl.robot.execution.ExecutionLog` (its actual tcp = the gun apex)."""
        return cls(log.time_s, log.tcp_position_mm, log.tcp_rotation, log.gun_on)

    @property
    def gun_on_time_s(self) -> float:
        """Total time (s) with the gun on."""
        if len(self.times_s) < 2:
            return 0.0
        return float(np.diff(self.times_s)[self.gun_on[:-1]].sum())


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


@dataclass(frozen=True)
class FilmStatistics:
    """Area-weighted film statistics over a set of samples (mm, mm^2); within/below/above_fraction are
    area fractions in, under and over [target - tolerance, target + tolerance] (nan without a target)."""

    area_mm2: float
    mean_mm: float
    std_mm: float
    min_mm: float
    max_mm: float
    target_mm: float
    tolerance_mm: float
    within_fraction: float
    below_fraction: float
    above_fraction: float


@dataclass(frozen=True)
class CoatingMap:
    """Predicted film: thickness_mm (n,) per sample of `samples`; sprayed_mm3 = flux x gun-on time;
    deposited_mm3 = sum of film x area; transfer_efficiency = deposited / sprayed (nan if nothing was
    sprayed), the rest being overspray. gun_on_time_s: the record's spraying time; quadrature_poses and
    rays_cast: work figures for reports; snapshots: (F, n) cumulative film at the snapshot times asked
    of `simulate_coating`, or None."""

    thickness_mm: np.ndarray
    samples: SurfaceSamples
    sprayed_mm3: float
    deposited_mm3: float
    transfer_efficiency: float
    gun_on_time_s: float
    quadrature_poses: int = 0
    rays_cast: int = 0
    snapshots: np.ndarray | None = None

    @property
    def overspray_mm3(self) -> float:
        return self.sprayed_mm3 - self.deposited_mm3

    def statistics(
        self,
        face_mask: np.ndarray | None = None,
        *,
        target_mm: float | None = None,
        tolerance_mm: float | None = None,
    ) -> FilmStatistics:
        """`film_statistics` over the samples of the original faces in face_mask (all if None)."""
        mask = None if face_mask is None else self.samples.mask_from_source_faces(face_mask)
        return film_statistics(self.thickness_mm, self.samples.areas_mm2, mask, target_mm, tolerance_mm)


def film_statistics(
    thickness_mm: np.ndarray,
    areas_mm2: np.ndarray,
    sample_mask: np.ndarray | None = None,
    target_mm: float | None = None,
    tolerance_mm: float | None = None,
) -> FilmStatistics:
    """Area-weighted mean, std, min, max of the film (n,) over the masked samples, and the area fractions
    within, below and above target +- tolerance."""
    film = np.asarray(thickness_mm, dtype=float)
    area = np.asarray(areas_mm2, dtype=float)
    if film.shape != area.shape or film.ndim != 1:
        raise GeometryError(f"film {film.shape} and areas {area.shape} must be equal (n,) arrays")
    if sample_mask is not None:
        sample_mask = np.asarray(sample_mask, dtype=bool)
        if sample_mask.shape != film.shape:
            raise GeometryError(f"sample mask has shape {sample_mask.shape}, want {film.shape}")
        film, area = film[sample_mask], area[sample_mask]
    total = float(area.sum())
    if len(film) == 0 or total <= 0:
        raise GeometryError("film statistics over an empty set of samples (mask selects no area)")
    mean = float(np.dot(area, film) / total)
    std = float(math.sqrt(max(np.dot(area, (film - mean) ** 2) / total, 0.0)))
    nan = float("nan")
    within = below = above = nan
    target = nan if target_mm is None else float(target_mm)
    tol = nan if tolerance_mm is None else float(tolerance_mm)
    if target_mm is not None:
        if tolerance_mm is None or not (math.isfinite(tol) and tol >= 0):
            raise ConfigError(f"tolerance_mm = {tolerance_mm!r} must be a finite number >= 0 with a target")
        below = float(area[film < target - tol].sum() / total)
        above = float(area[film > target + tol].sum() / total)
        within = 1.0 - below - above
    return FilmStatistics(
        area_mm2=total,
        mean_mm=mean,
        std_mm=std,
        min_mm=float(film.min()),
        max_mm=float(film.max()),
        target_mm=target,
        tolerance_mm=tol,
        within_fraction=within,
        below_fraction=below,
        above_fraction=above,
    )


# --------------------------------------------------------------------------------------------------
# time quadrature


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


# --------------------------------------------------------------------------------------------------
# culling tree


def _morton_keys(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Sort key: normal class (dominant axis and sign, 6 classes) then a 20-bit-per-axis Morton code."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    q = np.clip(((points - lo) / span * (2**20 - 1)).astype(np.uint64), 0, 2**20 - 1)

    def spread(v: np.ndarray) -> np.ndarray:
        v = v & np.uint64(0x1FFFFF)
        v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
        v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
        v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
        v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
        return v

    code = spread(q[:, 0]) | (spread(q[:, 1]) << np.uint64(1)) | (spread(q[:, 2]) << np.uint64(2))
    axis = np.argmax(np.abs(normals), axis=1)
    sign = normals[np.arange(len(normals)), axis] < 0
    normal_class = (2 * axis + sign).astype(np.uint64)
    return (normal_class << np.uint64(60)) | code


@dataclass(frozen=True)
class _Level:
    """One level of the culling tree, component-major: centre (3, k) mm, radius (k,) mm, mean unit normal
    (3, k) (zero where undefined), cos/sin of the widest angle between a member's normal and the mean."""

    center: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    cos_spread: np.ndarray
    sin_spread: np.ndarray
    total: np.ndarray  # (k, 3) sum of the members' normals

    @classmethod
    def of(cls, center, radius, mean, cos_spread, total) -> "_Level":
        """From row-major centres (k, 3) and mean normals (k, 3); the radii padded for rounding."""
        return cls(
            center=np.ascontiguousarray(center.T),
            radius=radius * (1 + 1e-9) + 1e-9,
            normal=np.ascontiguousarray(mean.T),
            cos_spread=cos_spread,
            sin_spread=np.sqrt(1 - cos_spread**2),
            total=total,
        )


def _normal_cone(total: np.ndarray, min_cos, members: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean unit normal from the normal sums (k, 3) (zero where they cancel) and the cosine of the
    widest member angle about it (min_cos(mean)), less a margin; -1 where undefined."""
    norm = np.linalg.norm(total, axis=1)
    ok = norm > 1e-9 * members
    mean = np.where(ok[:, None], total / np.where(ok, norm, 1.0)[:, None], 0.0)
    cos_spread = np.where(ok, np.clip(min_cos(mean) - 1e-9, -1.0, 1.0), -1.0)
    return cos_spread, mean


class _SampleTree:
    """Samples in Morton order, in runs padded to whole leaves of `leaf_size` (padding repeats the run's
    last sample and maps to the dummy id n); levels from the top (at most `branching` nodes) down to the
    leaves. Children of node i at one level are nodes i*B .. i*B+B-1 at the next. operand_t (8, leaves x
    L): the exact test's operand per leaf sample; sample_id (leaves, L) and sample_flat their ids."""

    def __init__(self, samples: SurfaceSamples, leaf_size: int, branching: int):
        n = samples.count
        keys = _morton_keys(samples.points_mm, samples.normals)
        order = np.argsort(keys, kind="stable")
        # runs of the curve without jumps (a new normal class, or LEAF_JUMP x the sample edge between
        # consecutive samples); each run fills whole leaves, padding repeats its last sample
        p = samples.points_mm[order]
        step = np.sqrt(((p[1:] - p[:-1]) ** 2).sum(axis=1))
        cut = (step > LEAF_JUMP * samples.max_edge_mm) | ((keys[order][1:] >> np.uint64(60)) != (keys[order][:-1] >> np.uint64(60)))
        start = np.r_[0, np.flatnonzero(cut) + 1]
        length = np.diff(np.r_[start, n])
        per_run = -(-length // leaf_size)
        n_leaves = int(per_run.sum())
        rank = np.arange(n) - np.repeat(start, length)
        slot = (np.repeat(np.cumsum(per_run) - per_run, length)) * leaf_size + rank
        idx = np.repeat(order[start + length - 1], per_run * leaf_size)  # padding: the run's last sample
        ids = np.full(n_leaves * leaf_size, n)
        idx[slot] = order
        ids[slot] = order
        self.sample_id = ids.reshape(n_leaves, leaf_size)
        self.sample_flat = ids
        # per leaf sample, the operand of the exact test's one matrix product (_Engine.pose_rows), one column
        # per leaf sample (8, leaves x L): the point, 1, the normal and n . s (facing needs only
        # (apex - s) . n, which is rotation-invariant); padding gets a zero normal and n . s = 1, so g < 0
        pts = samples.points_mm[idx].T  # (3, leaves x L)
        nrm = samples.normals[idx].T
        operand = np.empty((8, n_leaves * leaf_size))
        operand[:3] = pts
        operand[3] = 1.0
        operand[4:7] = nrm
        operand[7] = (nrm * pts).sum(axis=0)
        pad = ids == n
        operand[4:7, pad] = 0.0
        operand[7, pad] = 1.0
        self.operand_t = operand
        self.leaf_size = leaf_size
        self.branching = branching
        levels = [self._leaf_bounds(pts.reshape(3, n_leaves, leaf_size), nrm.reshape(3, n_leaves, leaf_size))]
        while len(levels[-1].radius) > branching:
            levels.append(self._parent_bounds(levels[-1], branching))
        self.levels = levels[::-1]

    @staticmethod
    def _leaf_bounds(pts: np.ndarray, nrm: np.ndarray) -> _Level:
        """Exact bounds of each leaf's samples, pts and nrm (3, leaves, L) component-major."""
        center = 0.5 * (pts.min(axis=2) + pts.max(axis=2))  # (3, leaves)
        d = pts - center[:, :, None]
        radius = np.sqrt((d[0] ** 2 + d[1] ** 2 + d[2] ** 2).max(axis=1))
        total = nrm.sum(axis=2).T  # (leaves, 3)

        def min_cos(m):
            return (nrm[0] * m[:, 0, None] + nrm[1] * m[:, 1, None] + nrm[2] * m[:, 2, None]).min(axis=1)

        cos_spread, mean = _normal_cone(total, min_cos, pts.shape[2])
        return _Level.of(center.T, radius, mean, cos_spread, total)

    @staticmethod
    def _parent_bounds(child: _Level, branching: int) -> _Level:
        """Bounds of nodes of `branching` consecutive child nodes, from the children's spheres and cones
        (conservative: a sphere around the child spheres' box, the widest child cone about the mean)."""
        k = len(child.radius)
        count = -(-k // branching)
        pad = np.minimum(np.arange(count * branching), k - 1)  # repeat the last child
        c = child.center.T[pad].reshape(count, branching, 3)
        r = child.radius[pad].reshape(count, branching)
        center = 0.5 * ((c - r[:, :, None]).min(axis=1) + (c + r[:, :, None]).max(axis=1))
        radius = (np.sqrt(((c - center[:, None, :]) ** 2).sum(axis=2)) + r).max(axis=1)
        weight = (np.arange(count * branching) < k).reshape(count, branching)
        total = (child.total[pad].reshape(count, branching, 3) * weight[:, :, None]).sum(axis=1)
        n = child.normal.T[pad].reshape(count, branching, 3)
        spread = np.arccos(np.clip(child.cos_spread[pad], -1.0, 1.0)).reshape(count, branching)
        defined = (child.cos_spread[pad] > -1.0).reshape(count, branching)

        def widest(mean):
            ang = np.arccos(np.clip(np.einsum("ckj,cj->ck", n, mean), -1.0, 1.0)) + spread
            ang = np.where(defined, ang, np.pi)
            return np.cos(np.minimum(ang.max(axis=1), np.pi))

        cos_spread, mean = _normal_cone(total, widest, branching * 16)
        return _Level.of(center, radius, mean, cos_spread, total)

# --------------------------------------------------------------------------------------------------
# occlusion


class EmbreeOccluder:
    """Segment occlusion against a triangle mesh with Embree's occlusion query (embreex). Coordinates are
    shifted to the mesh's centre before the float32 conversion."""

    def __init__(self, vertices_mm: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        vertices = np.asarray(vertices_mm, dtype=float)
        self._origin = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(
            scene=self._scene,
            vertices=(vertices - self._origin).astype(np.float32),
            indices=np.asarray(faces).astype(np.int32),
        )

    def blocked(self, origins_mm: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
        """(r,) bool: the segment from each origin to its target (r, 3) hits the mesh more than
        RAY_END_MARGIN_MM before the target."""
        o = np.asarray(origins_mm, dtype=float) - self._origin
        d = np.asarray(targets_mm, dtype=float) - self._origin - o
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        far = length - RAY_END_MARGIN_MM
        out = np.zeros(len(o), dtype=bool)
        live = far > 0
        if not live.all():
            o, d, length, far = o[live], d[live], length[live], far[live]
        if len(o):
            d /= length[:, None]
            res = self._scene.run(
                o.astype(np.float32), d.astype(np.float32), dists=far.astype(np.float32), query="OCCLUDED"
            )
            out[live] = np.asarray(res) != -1
        return out

    def close(self) -> None:
        pass


class TrimeshOccluder:
    """Segment occlusion with trimesh's `intersects_first` (Embree when installed, else trimesh's own
    triangle test) and the hit distance computed in double precision from the hit triangle's plane."""

    def __init__(self, vertices_mm: np.ndarray, faces: np.ndarray):
        import trimesh

        self._mesh = trimesh.Trimesh(np.asarray(vertices_mm, dtype=float), np.asarray(faces), process=False)
        self._v0 = self._mesh.triangles[:, 0]
        self._n = self._mesh.face_normals

    def blocked(self, origins_mm: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
        o = np.asarray(origins_mm, dtype=float)
        d = np.asarray(targets_mm, dtype=float) - o
        length = np.linalg.norm(d, axis=1)
        u = d / np.where(length > 0, length, 1.0)[:, None]
        tri = self._mesh.ray.intersects_first(o, u)
        hit = tri >= 0
        t = np.full(len(o), np.inf)
        if hit.any():
            k = tri[hit]
            den = (u[hit] * self._n[k]).sum(axis=1)
            num = ((self._v0[k] - o[hit]) * self._n[k]).sum(axis=1)
            t[hit] = np.where(np.abs(den) > 1e-12, num / np.where(np.abs(den) > 1e-12, den, 1.0), 0.0)
        return t < length - RAY_END_MARGIN_MM

    def close(self) -> None:
        pass


class BulletOccluder:
    """Segment occlusion with PyBullet's rayTestBatch on a concave static mesh (in metres, in its own
    DIRECT client). Batches of at most 16383 rays (larger calls lose results)."""

    BATCH = 16383

    def __init__(self, vertices_mm: np.ndarray, faces: np.ndarray, threads: int = 1):
        import pybullet

        self._p = pybullet
        self._threads = threads
        self._client = pybullet.connect(pybullet.DIRECT)
        shape = pybullet.createCollisionShape(
            pybullet.GEOM_MESH,
            vertices=(np.asarray(vertices_mm, dtype=float) * 1e-3).tolist(),
            indices=np.asarray(faces, dtype=int).ravel().tolist(),
            physicsClientId=self._client,
        )
        pybullet.createMultiBody(0, shape, physicsClientId=self._client)

    def blocked(self, origins_mm: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
        o = np.asarray(origins_mm, dtype=float)
        d = np.asarray(targets_mm, dtype=float) - o
        length = np.linalg.norm(d, axis=1)
        live = length > RAY_END_MARGIN_MM
        end = o + d * np.where(live, 1.0 - RAY_END_MARGIN_MM / np.where(live, length, 1.0), 0.0)[:, None]
        out = np.zeros(len(o), dtype=bool)
        idx = np.flatnonzero(live)
        for a in range(0, len(idx), self.BATCH):
            sel = idx[a : a + self.BATCH]
            res = self._p.rayTestBatch(
                (o[sel] * 1e-3).tolist(),
                (end[sel] * 1e-3).tolist(),
                numThreads=self._threads,
                physicsClientId=self._client,
            )
            out[sel] = np.fromiter((r[0] != -1 for r in res), dtype=bool, count=len(sel))
        return out

    def close(self) -> None:
        if self._client is not None:
            self._p.disconnect(physicsClientId=self._client)
            self._client = None


def make_occluder(vertices_mm: np.ndarray, faces: np.ndarray, backend: str = "auto"):
    """An occluder over the mesh: backend "embree" (default when embreex imports), "trimesh" or
    "pybullet" (the fallback)."""
    if backend not in OCCLUSION_BACKENDS:
        raise ConfigError(f"occlusion backend {backend!r} not in {OCCLUSION_BACKENDS}")
    if backend == "auto":
        try:
            import embreex  # noqa: F401

            backend = "embree"
        except ImportError:
            backend = "pybullet"
    cls = {"embree": EmbreeOccluder, "trimesh": TrimeshOccluder, "pybullet": BulletOccluder}[backend]
    return cls(vertices_mm, faces)


def unoccludable_faces(
    vertices_mm: np.ndarray, faces: np.ndarray, occluder_vertices_mm: np.ndarray, chunk: int = 4096
) -> np.ndarray:
    """(F,) bool: faces whose plane has every occluder vertex on or behind it (up to HULL_TOLERANCE x the
    occluder's size). A segment from any point in front of such a face to a point on it meets no occluder."""
    occ = np.asarray(occluder_vertices_mm, dtype=float)
    centre = 0.5 * (occ.min(axis=0) + occ.max(axis=0))
    occ = occ - centre
    try:
        hull = occ[ConvexHull(occ).vertices]
    except (QhullError, ValueError):
        try:
            hull = occ[ConvexHull(occ, qhull_options="QJ").vertices]
        except (QhullError, ValueError):
            hull = occ
    size = float(np.linalg.norm(occ.max(axis=0) - occ.min(axis=0)))
    tri = np.asarray(vertices_mm, dtype=float)[np.asarray(faces)] - centre
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    ok = norm > 0
    normal = normal / np.where(ok, norm, 1.0)[:, None]
    limit = HULL_TOLERANCE * size + 1e-9
    offset = (tri[:, 0] * normal).sum(axis=1)
    # a few hull vertices first (extreme along 26 directions): most faces of a non-convex part fail there
    dirs = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if i or j or k], float)
    probe = hull[np.unique(np.argmax(hull @ dirs.T, axis=0))]
    cand = np.flatnonzero(ok & ((probe @ normal.T).max(axis=0) - offset <= limit))
    out = np.zeros(len(tri), dtype=bool)
    step = max(1, chunk * 256 // max(len(hull), 1))
    for a in range(0, len(cand), step):
        c = cand[a : a + step]
        out[c] = (hull @ normal[c].T).max(axis=0) - offset[c] <= limit  # (h, c) heights over the planes
    return out


# --------------------------------------------------------------------------------------------------
# the engine


def _cone_tans(gun: GunModel) -> tuple[float, float, bool]:
    """tan of the footprint's half-angles along x and y (with margin), and whether the footprint is the
    ellipse (x / a)^2 + (y / b)^2 < 1 (else only the bounding rectangle is assumed)."""
    scale = (1.0 + CONE_MARGIN) / gun.standoff_mm
    elliptic = isinstance(gun, (EllipticalBetaGun, ParabolicGun))
    return gun.half_width_mm * scale, gun.half_length_mm * scale, elliptic


class _Engine:
    """One run of the film integral; see the module docstring. Arrays are component-major where the hot
    loops use them: apex (3, m), frame entries (9, m) with f[3 i + j] = frames[:, i, j]."""

    def __init__(self, gun, samples, quad, occluder, unoccludable, occlusion_stride, max_floats, split_poses=None,
                 pieces=None, sample_face=None):
        self.gun = gun
        self.samples = samples
        self.quad = quad
        self.tree = _SampleTree(samples, LEAF_SIZE, BRANCHING)
        self.ta, self.tb, self.elliptic = _cone_tans(gun)
        self.apex = np.ascontiguousarray(quad.apex_mm.T)
        self.f = np.ascontiguousarray(quad.frames.reshape(-1, 9).T)
        # per pose, rows giving x, y, h (gun frame) and g = (apex - s) . n from the leaf operand
        # (point, 1, normal, n . s): [F^T, -F^T apex, 0] and [0, 0, apex, -1]
        m = quad.count
        rows = np.zeros((m, 4, 8))
        rows[:, :3, :3] = quad.frames.transpose(0, 2, 1)
        rows[:, :3, 3] = -np.einsum("mi,mij->mj", quad.apex_mm, quad.frames)
        rows[:, 3, 4:7] = quad.apex_mm
        rows[:, 3, 7] = -1.0
        # rows scaled so that the cone test needs no further products: elliptic x'^2 + y'^2 <= h'^2 with
        # x' = x tb, y' = y ta, h' = h ta tb; rectangular |x'|, |y'| <= h' with x' = x / ta, y' = y / tb
        self.row_scale = (np.array([self.tb, self.ta, self.ta * self.tb]) if self.elliptic
                          else np.array([1.0 / self.ta, 1.0 / self.tb, 1.0]))
        rows[:, :3] *= self.row_scale[None, :, None]
        rows[:, 3] *= quad.weights_s[:, None]  # g' = w g: the rate comes out times the pose's weight
        self.pose_rows = np.ascontiguousarray(rows.transpose(1, 0, 2))  # (4, m, 8): x, y, h, g' rows
        self.beta = isinstance(gun, EllipticalBetaGun)
        self.occluder = occluder
        needs = np.zeros(samples.count + 1, dtype=bool)  # per sample (+ dummy): needs ray casts
        if occluder is not None:
            needs[:-1] = ~unoccludable[samples.source_face]
        self.needs_ray = needs
        self.max_pairs = max(self.tree.leaf_size * 4, int(max_floats) // _FLOATS_PER_PAIR)
        self.batch_pairs = min(self.max_pairs, _BATCH_PAIRS)
        self._slot = np.arange(self.tree.leaf_size)
        self.film = np.zeros(samples.count + 1)
        self.rays = 0
        # occlusion key poses: every `stride` poses within a run, and each run's last pose
        self.stride = occlusion_stride
        m = quad.count
        run = quad.run
        first = np.ones(m, dtype=bool)
        first[1:] = run[1:] != run[:-1]
        run_start = np.maximum.accumulate(np.where(first, np.arange(m), 0))
        last = np.ones(m, dtype=bool)
        last[:-1] = run[1:] != run[:-1]
        run_last = np.minimum.accumulate(np.where(last, np.arange(m), m)[::-1])[::-1]
        self.key0 = run_start + ((np.arange(m) - run_start) // occlusion_stride) * occlusion_stride
        self.key1 = np.minimum(self.key0 + occlusion_stride, run_last)
        keys = np.unique(np.concatenate([self.key0, self.key1]))
        self.keys = keys
        key_ordinal = np.zeros(m, dtype=np.int64)
        key_ordinal[keys] = np.arange(len(keys))
        self.ord0, self.ord1 = key_ordinal[self.key0], key_ordinal[self.key1]
        pose = np.arange(m)
        self.at0 = pose == self.key0  # the pose is its block's first key pose
        self.at1 = (pose == self.key1) & ~self.at0  # ... its second (a run's last pose)
        # per chunk of groups (`_prepare_occlusion`): certificates and ray verdicts per key ordinal
        self.pieces = pieces if occluder is not None else None
        self.occ_base = 0
        self.rows_table = self.row_index = self.ray_state = None
        self.pending, self.pending_count = [], 0  # uncertain pairs of the chunk (`_occlude`)
        self.requests = []  # their key-pose rays: flat (key ordinal - occ_base, sample) codes, first, second
        if self.pieces is not None:
            lv = self.tree.levels[-1]
            self.leaves = leaves_on_pieces(self.pieces, lv.center.T, lv.radius, lv.normal.T, lv.cos_spread,
                                           sample_face, self.tree.sample_id, samples.points_mm)
        self.leaf_needs = needs[self.tree.sample_id].any(axis=1)
        # culling groups: GROUP_SIZE consecutive poses of one run, walked together down the tree; with an
        # occluder, whole blocks between key poses (GROUP_SIZE // stride of them, at least one)
        if occluder is not None:
            per = max(1, GROUP_SIZE // occlusion_stride)
            block = (np.arange(m) - run_start) // occlusion_stride
            starts = np.flatnonzero(first | ((np.arange(m) == self.key0) & (block % per == 0)))
            self.group_size = per * occlusion_stride
        else:
            starts = np.flatnonzero(first | ((np.arange(m) - run_start) % GROUP_SIZE == 0))
            self.group_size = GROUP_SIZE
        if split_poses is not None:  # film snapshots need group boundaries at these pose counts
            split = np.asarray(split_poses, dtype=np.int64)
            starts = np.union1d(starts, split[(split > 0) & (split < m)])
        self.group_start = starts
        self.group_stop = np.append(starts[1:], m)
        self.group_mid = (self.group_start + self.group_stop - 1) // 2
        if m:
            g = np.repeat(np.arange(len(starts)), self.group_stop - self.group_start)
            mid = self.group_mid[g]
            shift = np.linalg.norm(quad.apex_mm - quad.apex_mm[mid], axis=1)
            cos_turn = (np.einsum("kij,kij->k", quad.frames, quad.frames[mid]) - 1.0) / 2.0
            turn = np.arccos(np.clip(cos_turn, -1.0, 1.0))
            self.group_shift = np.maximum.reduceat(shift, starts) * (1 + 1e-9) + 1e-9
            self.group_turn = np.maximum.reduceat(turn, starts) * (1 + 1e-9) + 1e-12
        else:
            self.group_shift = self.group_turn = np.zeros(0)

    def _to_gun(self, pose, x, y, z, offset: bool):
        """Gun-frame components of world vectors (x, y, z arrays shaped (q, ...)), for poses (q,); with
        offset, the vectors are points and the apex is subtracted first."""
        extra = (slice(None),) + (None,) * (x.ndim - 1)
        if offset:
            x = x - self.apex[0, pose][extra]
            y = y - self.apex[1, pose][extra]
            z = z - self.apex[2, pose][extra]
        f = self.f[:, pose]
        out = []
        for j in range(3):
            out.append(x * f[j][extra] + y * f[3 + j][extra] + z * f[6 + j][extra])
        return (x, y, z), out

    def _inside(self, lx, ly, h):
        ta, tb = self.ta * h, self.tb * h
        if self.elliptic:
            return (lx * tb) ** 2 + (ly * ta) ** 2 <= (ta * tb) ** 2
        return (np.abs(lx) <= ta) & (np.abs(ly) <= tb)

    # ---- culling ------------------------------------------------------------------------------------

    def _node_test(
        self, level: _Level, pose: np.ndarray, node: np.ndarray, shift=0.0, turn=0.0
    ) -> np.ndarray:
        """Conservative: may the (pose, node) pairs hold a sample that gets paint? With shift (mm) and turn
        (rad), per pair: for any pose whose apex is within `shift` of this pose's and whose frame is
        within `turn` of its frame (the sphere is grown by shift + turn x its distance from the apex)."""
        c = level.center[:, node]
        (dx, dy, dz), (lx, ly, lz) = self._to_gun(pose, c[0], c[1], c[2], offset=True)
        dist = np.sqrt(dx * dx + dy * dy + dz * dz)
        r = level.radius[node] + shift + turn * dist
        h = lz + r
        inside = (h > 0) & self._inside(np.maximum(np.abs(lx) - r, 0.0), np.maximum(np.abs(ly) - r, 0.0), h)
        # normal cone: every member faces away if angle(mean, apex - c) exceeds spread + 90 deg (margin r)
        nrm = level.normal[:, node]
        cos_phi = -(nrm[0] * dx + nrm[1] * dy + nrm[2] * dz) / np.where(dist > 0, dist, 1.0)
        sin_phi = np.sqrt(np.clip(1.0 - cos_phi**2, 0.0, None))
        cs, ss = level.cos_spread[node], level.sin_spread[node]
        away = (cos_phi < cs) & (dist * (cos_phi * cs + sin_phi * ss) + r < 0)
        return inside & ~away

    def _leaf_pairs(self, groups: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(group, its leaves) that survive the tree walk for the given pose groups, in group order. The
        walk runs per group (its middle pose, the sphere grown by the group's spread) down to the leaves;
        a level whose expansion would hold more than max_pairs / L pairs is expanded in halves."""
        top = len(self.tree.levels[0].radius)
        out: list[tuple[np.ndarray, np.ndarray]] = []
        self._descend(0, np.repeat(groups, top), np.tile(np.arange(top), len(groups)), out)
        return out

    def _descend(self, depth: int, group: np.ndarray, node: np.ndarray, out: list) -> None:
        """Test the (group, node) pairs at `depth` and expand the survivors (module docstring)."""
        levels = self.tree.levels
        keep = self._node_test(levels[depth], self.group_mid[group], node, self.group_shift[group],
                               self.group_turn[group])
        group, node = group[keep], node[keep]
        self._expand(depth, group, node, out)

    def _expand(self, depth: int, group: np.ndarray, node: np.ndarray, out: list) -> None:
        levels = self.tree.levels
        last = depth + 1 == len(levels)
        limit = max(1, self.max_pairs // self.tree.leaf_size)
        if len(node) > 1 and len(node) * (self.group_size if last else self.tree.branching) > limit:
            half = len(node) // 2
            self._expand(depth, group[:half], node[:half], out)
            self._expand(depth, group[half:], node[half:], out)
            return
        if not last:
            b = self.tree.branching
            child = (node[:, None] * b + np.arange(b)).ravel()
            group = np.repeat(group, b)
            ok = child < len(levels[depth + 1].radius)
            self._descend(depth + 1, group[ok], child[ok], out)
            return
        # the leaves each group reached, in group order: every pose of the group meets every one of them
        # in one dense product (`_deposit_group`; cheaper than a per-pose leaf test and a gather per pair)
        cut = np.flatnonzero(np.diff(group)) + 1
        for g, leaves in zip(group[np.r_[0, cut]] if len(group) else (), np.split(node, cut)):
            out.append((int(g), leaves))

    # ---- deposition --------------------------------------------------------------------------------

    def _deposit_group(self, group: int, leaves: np.ndarray) -> None:
        """Add the film of every pose of a group at the samples of its leaves, in slices of about
        batch_pairs (pose, leaf) pairs: one matrix product (4 P, 8) @ (8, leaves x L) gives every pair's
        gun-frame x, y, h (scaled, `row_scale`) and g' = w (apex - s) . n (w the pose's weight); the exact
        cull, then the deposition law on the surviving (pose, sample) pairs, each in its own gun frame
        (apex 0, identity frame)."""
        a, b = int(self.group_start[group]), int(self.group_stop[group])
        rows = self.pose_rows[:, a:b].reshape(-1, 8)  # (4 P, 8): the x rows of the P poses, then y, h, g'
        step = max(1, self.batch_pairs // (b - a))
        for i in range(0, len(leaves), step):
            self._deposit(a, b - a, rows, leaves[i:i + step])

    def _deposit(self, first_pose: int, poses: int, rows: np.ndarray, leaves: np.ndarray) -> None:
        tree = self.tree
        L = tree.leaf_size
        cols = (leaves[:, None] * L + self._slot).ravel()
        width = len(cols)
        res = rows @ tree.operand_t[:, cols]  # (4 P, width): x, y, h (scaled, row_scale) and g' blocks
        x, y, h, g = res[:poses], res[poses:2 * poses], res[2 * poses:3 * poses], res[3 * poses:]
        if self.elliptic:
            r2 = x * x
            t = y * y
            r2 += t
            np.multiply(h, h, out=t)
            cone = r2 <= t
        else:
            cone = (np.abs(x) <= h) & (np.abs(y) <= h)
        cone &= h > 1e-9 * self.row_scale[2]
        cone &= g > 0
        pending = self._occlude(first_pose, leaves, cols, cone) if self.occluder is not None else None
        hit = np.flatnonzero(cone)
        if len(hit) == 0:
            return
        rate = self._rate_scaled(x.reshape(-1)[hit], y.reshape(-1)[hit], h.reshape(-1)[hit], g.reshape(-1)[hit])
        if pending is not None:  # their deposits wait for the key poses' verdicts (`_resolve_pending`)
            at = np.searchsorted(hit, pending)
            self.pending[-1] += (rate[at],)
            rate[at] = 0.0
        col = hit % width
        self.film[tree.sample_flat[cols]] += np.bincount(col, weights=rate, minlength=width)

    def _rate(self, x, y, h, g):
        """`rate_in_gun_frame` for points in front of the gun (h > 0) and facing it (g = (apex - s) . n
        > 0): q(x H / h, y H / h) (H / h)^2 cos(eta) / cos(theta) = q (H / h)^2 g / h (mm/s)."""
        return self._rate_scaled(x, y, h, g, (1.0, 1.0, 1.0))

    def _rate_scaled(self, x, y, h, g, scale=None):
        """`_rate` from the scaled gun-frame coordinates of the dense product (x / h = kx x' / h', y / h = ky
        y' / h', 1 / h = kh / h', scale = (kx, ky, kh), default the engine's) and g' (g times the pose's
        weight: the result is too). The double-beta footprint inlined (EllipticalBetaGun.rate_plane) as
        qu exp((b1 - b2) ln s + (b2 - 1) ln(s - (Y / b)^2)), s = 1 - (X / a)^2, where both logs exist."""
        gun = self.gun
        kx, ky, kh = (self.ta, self.tb, self.row_scale[2]) if scale is None else scale
        inv_h = 1.0 / h
        if self.beta:
            u = x * inv_h
            u *= kx * gun.standoff_mm / gun.a_mm
            u *= u
            s = np.subtract(1.0, u, out=u)  # 1 - (X / a)^2
            v = y * inv_h
            v *= ky * gun.standoff_mm / gun.b_mm
            v *= v
            np.subtract(s, v, out=v)  # s t = s - (Y / b)^2
            inside = v > 0
            if not inside.all():
                s[~inside] = 1.0
                v[~inside] = 1.0
            np.log(s, out=s)
            np.log(v, out=v)
            s *= gun.b1 - gun.b2
            v *= gun.b2 - 1.0
            s += v
            q = np.exp(s, out=s)
            q *= gun.qu_mm_s * gun.standoff_mm**2 * kh**3
            if not inside.all():
                q[~inside] = 0.0
        else:
            q = gun.rate_plane(x * (inv_h * kx * gun.standoff_mm), y * (inv_h * ky * gun.standoff_mm))
            q *= gun.standoff_mm**2 * kh**3
        q *= inv_h
        q *= inv_h
        q *= g
        q *= inv_h
        return q

    # ---- occlusion ---------------------------------------------------------------------------------

    def _cast(self, pose: np.ndarray, sid: np.ndarray) -> np.ndarray:
        """(q,) bool: sample sid visible from pose, by a ray each."""
        self.rays += len(pose)
        return ~self.occluder.blocked(self.quad.apex_mm[pose], self.samples.points_mm[sid])

    def _occlude(self, first_pose: int, leaves: np.ndarray, cols: np.ndarray, cone: np.ndarray):
        """Apply occlusion to the dense (poses, columns) mask `cone` of one batch, in place (module
        docstring): each (pose, leaf) takes the chunk's row state (a key pose its own certificate, another
        pose its block's: both key poses certify it visible, or hidden); the hits of uncertain ones that
        need a ray go to `pending` (pose, sample; `_deposit` adds their rates), resolved at the end of the
        chunk (`_resolve_pending`), and their flat indices into (poses, width) (sorted) are returned."""
        poses, width = cone.shape
        L = self.tree.leaf_size
        index = self.row_index[first_pose:first_pose + poses]
        if index[0] == index[-1]:  # one block (groups follow blocks): one row of states for every pose
            state = self.rows_table[index[0], leaves]
            if (state == VISIBLE).all():
                return
            cone3 = cone.reshape(poses, len(leaves), L)
            hidden = np.flatnonzero(state == HIDDEN)
            if len(hidden):
                cone3[:, hidden] = False
            unsure_leaf = np.flatnonzero(state == UNCERTAIN)
            if len(unsure_leaf) == 0:
                return
            unsure = (np.arange(poses)[:, None] * len(leaves) + unsure_leaf[None, :]).reshape(-1)
        else:
            state = self.rows_table[index[:, None], leaves[None, :]].reshape(-1)
            hidden = np.flatnonzero(state == HIDDEN)
            if len(hidden):
                cone.reshape(-1, L)[hidden] = False
            unsure = np.flatnonzero(state == UNCERTAIN)
            if len(unsure) == 0:
                return
        cone3 = cone.reshape(-1, L)
        lc = unsure % len(leaves)
        need = cone3[unsure] & self.needs_ray[self.tree.sample_id[leaves[lc]]]  # (entries, L)
        sub = np.flatnonzero(need.reshape(-1))
        if len(sub) == 0:
            return
        entry = unsure[sub // L]
        at = entry * L + sub % L  # flat index into (poses, width)
        row = entry // len(leaves)
        col = at - row * width
        pose = first_pose + row
        self.pending.append((pose, self.tree.sample_flat[cols[col]]))
        self.pending_count += len(at)
        # the key-pose rays these pairs need, once per (block, sample): the first key pose for every pose but
        # a block's second key pose itself, the second for every pose but the first
        base = self.occ_base
        n1 = self.samples.count + 1
        if index[0] == index[-1]:  # one block: per sample, any pose of the block that needs each key pose
            need = need.reshape(poses, -1, L)
            ids = self.tree.sample_id[leaves[unsure_leaf]]
            p = np.arange(first_pose, first_pose + poses)
            for rows, o in ((~self.at1[p], self.ord0[first_pose]), (~self.at0[p], self.ord1[first_pose])):
                self.requests.append((o - base) * n1 + ids[need[rows].any(axis=0)])
            return at
        sid = self.pending[-1][1]
        for mask, ords in ((~self.at1[pose], self.ord0), (~self.at0[pose], self.ord1)):
            self.requests.append(np.unique((ords[pose[mask]] - base) * n1 + sid[mask]))
        return at

    def _resolve_pending(self) -> None:
        """Deposit the pending (pose, sample) pairs that are visible: the key poses' verdicts from the
        certificate or a ray (one batch of rays for the chunk), a key pose its own, another pose visible
        if both its key poses see the sample, hidden if neither does, and its own ray where they disagree
        (a shadow edge passes; a second batch)."""
        if not self.pending:
            return
        pose = np.concatenate([p[0] for p in self.pending])
        sid = np.concatenate([p[1] for p in self.pending])
        rate = np.concatenate([p[2] for p in self.pending])
        requests = self.requests
        self.pending, self.pending_count, self.requests = [], 0, []
        n1 = self.ray_state.shape[1]
        flat = self.ray_state.reshape(-1)
        for code in (np.concatenate(requests[0::2]), np.concatenate(requests[1::2])):  # first, then second keys
            code = code[flat[code] == 0]  # a block's second key pose is the next block's first
            if len(code):
                flat[code] = np.where(self._cast(self.keys[code // n1 + self.occ_base], code % n1), VISIBLE, HIDDEN)
        base = self.occ_base
        v0 = flat[(self.ord0[pose] - base) * n1 + sid] != HIDDEN  # unknown only where not asked: at1 rows
        v1 = flat[(self.ord1[pose] - base) * n1 + sid] != HIDDEN
        at0, at1 = self.at0[pose], self.at1[pose]
        keep = np.where(at0, v0, np.where(at1, v1, v0 & v1))
        split = np.flatnonzero(~at0 & ~at1 & (v0 != v1))
        if len(split):
            keep[split] = self._cast(pose[split], sid[split])
        use = np.flatnonzero(keep)
        if len(use):
            self.film += np.bincount(sid[use], weights=rate[use], minlength=len(self.film))

    def _prepare_occlusion(self, pairs: list) -> None:
        """Per chunk of groups: certificates (opl.geometry.visibility) for every (block, leaf) its groups' leaves
        may ask about, a block being the poses from one key pose to the next (held in an apex ball), so a
        certificate holds for each of its poses; each pose's row (its block's key ordinal) in that table;
        and the ray verdicts per (key pose, sample) (0 unknown), kept across chunks for the key poses
        they share."""
        group = np.array([g for g, _ in pairs], dtype=np.int64)
        lo = self.ord0[self.group_start[group]]
        hi = self.ord0[self.group_stop[group] - 1]
        base = int(lo.min())
        top = int(self.ord1[self.group_stop[group] - 1].max())
        count = top - base + 1
        n_leaves = len(self.leaf_needs)
        cert = np.full((count, n_leaves), UNCERTAIN, dtype=np.int8)
        if self.pieces is not None:
            mark = np.zeros((count, n_leaves), dtype=bool)
            for (_, leaves), a, b in zip(pairs, lo.tolist(), hi.tolist()):
                mark[a - base:b - base + 1, leaves[self.leaf_needs[leaves]]] = True
            row, leaf = np.nonzero(mark)
            if len(row):
                rows, at = np.unique(row, return_inverse=True)
                centre, rho, frames, caps = self._block_balls(rows + base)
                cert[row, leaf] = certify(self.pieces, self.leaves, centre, rho, frames, caps, at, leaf)
        self.rows_table = cert
        p0, p1 = int(self.group_start[group.min()]), int(self.group_stop[group.max()])
        index = np.full(self.quad.count, -1, dtype=np.int64)
        index[p0:p1] = self.ord0[p0:p1] - base
        self.row_index = index
        rays = np.zeros((count, self.samples.count + 1), dtype=np.int8)
        old = self.ray_state
        if old is not None:  # key poses shared with the previous chunk keep their verdicts
            a, b = max(base, self.occ_base), min(top, self.occ_base + len(old) - 1)
            if a <= b:
                rays[a - base:b - base + 1] = old[a - self.occ_base:b - self.occ_base + 1]
        self.ray_state, self.occ_base = rays, base

    def _block_balls(self, ordinal: np.ndarray):
        """For the blocks starting at key ordinals `ordinal` (sorted): the ball holding their poses' apexes
        (centre (k, 3), radius (k,) mm), the gun frame of the middle pose (k, 3, 3), and the fan's |x / h|,
        |y / h| bounds (k, 2): the footprint's half-angles plus the ball's radius over the standoff, the
        block's rotation and FAN_MARGIN (a leaf outside the fan only gets rays)."""
        first = self.keys[ordinal]
        stop = np.searchsorted(self.ord0, ordinal, side="right")  # poses of a block: key0 == its key pose
        sizes = stop - first
        starts = np.cumsum(sizes) - sizes
        pose = np.repeat(first - starts, sizes) + np.arange(int(sizes.sum()))
        apex = self.quad.apex_mm[pose]
        lo = np.minimum.reduceat(apex, starts)
        hi = np.maximum.reduceat(apex, starts)
        centre = 0.5 * (lo + hi)
        rho = np.sqrt(np.maximum.reduceat(((apex - np.repeat(centre, sizes, axis=0)) ** 2).sum(axis=1), starts))
        rho = rho * (1 + 1e-9) + 1e-9
        frames = self.quad.frames[first + (sizes - 1) // 2]
        cos_turn = (np.einsum("kij,kij->k", self.quad.frames[pose], np.repeat(frames, sizes, axis=0)) - 1.0) / 2.0
        turn = np.maximum.reduceat(np.arccos(np.clip(cos_turn, -1.0, 1.0)), starts)
        grow = rho / self.gun.standoff_mm + turn + FAN_MARGIN
        return centre, rho, frames, np.column_stack([self.ta + grow, self.tb + grow])

    def run(self, progress: Progress | None, group_chunk: int, cuts: np.ndarray | None = None) -> list[np.ndarray]:
        """Deposit every group of poses in order; returns the film after each group count in `cuts`."""
        n_groups = len(self.group_start)
        cuts = np.zeros(0, dtype=np.int64) if cuts is None else np.clip(np.asarray(cuts, dtype=np.int64), 0, n_groups)
        bounds = np.unique(np.concatenate([np.arange(0, n_groups, group_chunk), cuts, [n_groups]]))
        snaps: dict[int, np.ndarray] = {}
        if 0 in cuts:
            snaps[0] = self.film[:-1].copy()
        for a, b in zip(bounds[:-1], bounds[1:]):
            groups = np.arange(a, b)
            pairs = self._leaf_pairs(groups)
            if self.occluder is not None and pairs:
                self._prepare_occlusion(pairs)
            for group, leaves in pairs:
                if len(leaves):
                    self._deposit_group(group, leaves)
                if self.pending_count > self.max_pairs // 4:
                    self._resolve_pending()
            self._resolve_pending()
            if b in cuts:
                snaps[int(b)] = self.film[:-1].copy()
            if progress is not None:
                progress(float(self.group_stop[groups[-1]]) / self.quad.count)
        return [snaps[int(c)] for c in cuts]


def _occluder_faces(samples: SurfaceSamples, vertices_mm: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) the occluder face each sample lies on: its source face where the occluder's first faces are
    the samples' source mesh (the same triangles), else -1 (no sample is known to lie on the occluder)."""
    src = samples.source_vertices_mm[samples.source_faces]
    if len(faces) >= len(src) and np.array_equal(np.asarray(vertices_mm, dtype=float)[faces[:len(src)]], src):
        return samples.source_face
    return np.full(samples.count, -1, dtype=np.int64)


def simulate_coating(
    gun: GunModel,
    samples: SurfaceSamples,
    record: SprayRecord,
    *,
    occlusion: str | None = "auto",
    occluder_mesh=None,
    step_fraction: float | None = None,
    occlusion_step_mm: float | None = None,
    max_floats: int = MAX_FLOATS,
    progress: Progress | None = None,
    snapshot_times_s: np.ndarray | None = None,
) -> CoatingMap:
    """Film (mm) on every sample after the recorded spraying, and the paint balance.

    occlusion: ray backend ("auto", "embree", "trimesh", "pybullet"), or None to ignore occlusion.
    occluder_mesh: a Trimesh or (vertices (V, 3) mm, faces (F, 3)) of everything that can block paint
    (the part, fixtures, the conveyor); default the part itself (the samples' original mesh). step_fraction: sub-step motion / the footprint's short semi-axis
    (default `default_step_fraction(gun)`).
    occlusion_step_mm: tool motion between occlusion key poses (default OCCLUSION_STEP_FRACTION x the short
    semi-axis; 0 casts at every pose). max_floats: bound on the floats held by one batch.
    progress: called with the fraction done (0..1] after each chunk of poses.
    snapshot_times_s: (F,) times at which to keep the cumulative film as well (`CoatingMap.snapshots`,
    (F, n)); a snapshot holds the quadrature poses that end by its time (so it lags its time by less than
    one sub-step of tool motion).
    """
    if not isinstance(samples, SurfaceSamples):
        raise ConfigError(f"samples must be SurfaceSamples, not {type(samples).__name__}")
    if not isinstance(record, SprayRecord):
        raise ConfigError(f"record must be a SprayRecord, not {type(record).__name__}")
    if not (isinstance(max_floats, (int, float)) and max_floats >= 1000):
        raise ConfigError(f"max_floats = {max_floats!r} must be >= 1000")
    if occlusion is not None and occlusion not in OCCLUSION_BACKENDS:
        raise ConfigError(f"occlusion backend {occlusion!r} not in {OCCLUSION_BACKENDS} (or None)")
    quad = spray_quadrature(gun, record, step_fraction)
    if occlusion_step_mm is None:
        occlusion_step_mm = OCCLUSION_STEP_FRACTION * gun.half_length_mm
    if not (math.isfinite(occlusion_step_mm) and occlusion_step_mm >= 0):
        raise ConfigError(f"occlusion_step_mm = {occlusion_step_mm!r} must be a finite number >= 0")
    stride = max(1, int(occlusion_step_mm // quad.step_mm)) if quad.step_mm > 0 else 1

    occluder = None
    unoccludable = None
    pieces = sample_face = None
    if occlusion is not None and quad.count:
        if occluder_mesh is None:
            verts, faces = samples.source_vertices_mm, samples.source_faces
        elif hasattr(occluder_mesh, "vertices") and hasattr(occluder_mesh, "faces"):
            verts, faces = occluder_mesh.vertices, occluder_mesh.faces
        else:
            verts, faces = occluder_mesh
        verts = np.asarray(verts, dtype=float)
        faces = np.asarray(faces)
        unoccludable = unoccludable_faces(samples.source_vertices_mm, samples.source_faces, verts)
        if not unoccludable[samples.source_face].all():
            occluder = make_occluder(verts, faces, occlusion)
            pieces = build_occluders(verts, faces)
            sample_face = _occluder_faces(samples, verts, faces)
    done_poses = None
    if snapshot_times_s is not None:
        times = np.asarray(snapshot_times_s, dtype=float).reshape(-1)
        if not np.isfinite(times).all():
            raise ConfigError("snapshot_times_s must be finite")
        done_poses = np.searchsorted(quad.times_s, times, side="right")
    engine = _Engine(gun, samples, quad, occluder, unoccludable, stride, max_floats, done_poses, pieces, sample_face)
    top = len(engine.tree.levels[0].radius)
    group_chunk = max(1, min(1024, engine.max_pairs // (engine.tree.leaf_size * top * BRANCHING)))
    if occluder is not None:  # a chunk's tables hold a byte per (key pose, sample): at most max_floats bytes
        keys_per_group = -(-engine.group_size // stride) + 1
        group_chunk = max(1, min(group_chunk, int(max_floats) // (keys_per_group * (samples.count + 1))))
    cuts = None if done_poses is None else np.searchsorted(engine.group_stop, done_poses, side="right")
    try:
        snaps = engine.run(progress, group_chunk, cuts)
    finally:
        if occluder is not None:
            occluder.close()
    if progress is not None and quad.count == 0:
        progress(1.0)

    film = engine.film[:-1]
    sprayed = gun.flux_mm3_s() * record.gun_on_time_s
    deposited = float(np.dot(film, samples.areas_mm2))
    return CoatingMap(
        thickness_mm=film,
        samples=samples,
        sprayed_mm3=sprayed,
        deposited_mm3=deposited,
        transfer_efficiency=deposited / sprayed if sprayed > 0 else float("nan"),
        gun_on_time_s=record.gun_on_time_s,
        quadrature_poses=quad.count,
        rays_cast=engine.rays,
        snapshots=None if cuts is None else (np.stack(snaps) if snaps else np.zeros((0, len(film)))),
    )


def record_cuts(times_s: np.ndarray, gun_on: np.ndarray, shares) -> list[int]:
    """For each share (in (0, 1), increasing) of the gun-on time, the index of the sample nearest it that
    starts a gun-off interval inside the record; strictly increasing (a share whose sample is taken
    already is skipped), empty where the gun is never off inside the record."""
    t, on = np.asarray(times_s, dtype=float), np.asarray(gun_on, dtype=bool)
    if len(t) < 3:
        return []
    sprayed = np.concatenate([[0.0], np.cumsum(np.where(on[:-1], np.diff(t), 0.0))])  # gun-on time up to i
    off = np.flatnonzero(~on[:-1])  # samples i whose interval [t_i, t_i+1] is gun-off
    off = off[(off > 0) & (off < len(t) - 1)]
    cuts: list[int] = []
    if len(off) == 0 or sprayed[-1] <= 0:
        return cuts
    for share in shares:
        i = int(off[np.argmin(np.abs(sprayed[off] - share * sprayed[-1]))])
        if not cuts or i > cuts[-1]:
            cuts.append(i)
    return cuts


def split_record(record: SprayRecord, pieces: int = 2, shares=None) -> list[SprayRecord]:
    """The record cut into consecutive records at `record_cuts` (default shares: `pieces` of about equal
    gun-on time); the cut sample ends one piece and starts the next. The pieces' quadratures are the
    record's own, split by painted run, so their films add up to the whole record's (up to which poses
    are occlusion key poses; a piece starts its own keys)."""
    if shares is None:
        shares = [k / pieces for k in range(1, pieces)]
    t, on = record.times_s, record.gun_on
    bounds = [0, *record_cuts(t, on, shares), len(t) - 1]
    if len(bounds) == 2:
        return [record]
    return [SprayRecord(t[a:b + 1], record.apex_mm[a:b + 1], record.frames[a:b + 1], on[a:b + 1])
            for a, b in zip(bounds[:-1], bounds[1:])]


def coating_sum(maps: list[CoatingMap]) -> CoatingMap:
    """One CoatingMap of pieces of a record coated separately on the same samples (`split_record`):
    films, snapshots, volumes and work figures add up, in the order given."""
    first = maps[0]
    film = first.thickness_mm.copy()
    snaps = None if first.snapshots is None else first.snapshots.copy()
    for m in maps[1:]:
        film += m.thickness_mm
        if snaps is not None:
            snaps += m.snapshots
    sprayed = sum(m.sprayed_mm3 for m in maps)
    deposited = float(np.dot(film, first.samples.areas_mm2))
    return CoatingMap(
        thickness_mm=film,
        samples=first.samples,
        sprayed_mm3=sprayed,
        deposited_mm3=deposited,
        transfer_efficiency=deposited / sprayed if sprayed > 0 else float("nan"),
        gun_on_time_s=sum(m.gun_on_time_s for m in maps),
        quadrature_poses=sum(m.quadrature_poses for m in maps),
        rays_cast=sum(m.rays_cast for m in maps),
        snapshots=snaps,
    )
