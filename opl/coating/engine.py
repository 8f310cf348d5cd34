"""Film build-up: the paint film that an executed spray program leaves on a part (MODELS.md sections 2, 4).

Input: a gun model, the part's surface samples (`opl.geometry.samples`) and a `SprayRecord`
(`opl.coating.record`) of the gun as the simulated arm actually moved it: times (k,) s, apex positions
(k, 3) mm, frames (k, 3, 3) (columns: footprint long axis x, short axis y, spray direction z) and gun_on
(k,) bool. The trigger state is held from one record sample to the next: interval [t_i, t_i+1] sprays iff
gun_on[i]. Output: a `CoatingMap` (`opl.coating.film`).

Film at sample s: T_s = integral over the sprayed time of rate(pose(t), s) dt, with the rate law of
`opl.gun.deposition.deposition_rate` (flux-conserving transfer from the reference plane to any surface), and
zero while the segment from the apex to s is blocked by the part. Paint balance: sprayed = flux / the gun's
transfer efficiency (`GunModel.sprayed_mm3_s`, 1 unless a calibration measured it) x gun-on time, deposited = sum of film x area, transfer efficiency = deposited / sprayed. The integral is a sum
over the poses of the time quadrature (`opl.coating.quadrature.spray_quadrature`).

Culling. The samples sit in a tree (`opl.coating.culling`: leaves of LEAF_SIZE samples along a Morton
curve, BRANCHING children per node, each node with a bounding sphere and a normal cone). GROUP_SIZE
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

Occlusion. Samples on faces that no segment can be blocked to (`opl.coating.occluders.unoccludable_faces`:
faces on the convex hull) get no rays; that removes every ray on flat and convex parts. For the other
samples visibility is decided per block of poses, from one key pose to the next, key poses being at most
`occlusion_step_mm` of tool motion apart (half the footprint's short semi-axis by default) within a
painted run; with an occluder the culling groups are whole blocks. Certificates per (block, leaf) and rays
where they are uncertain decide it (the engine's occlusion stage, `opl.coating.occlusion`), the rays cast
by a backend of `opl.coating.occluders` (Embree by default).

Speed: tools/bench_coating.py times the engine (CPU time, one BLAS thread) against a loop over the same
quadrature poses that calls `deposition_rate` for every sample, plus an Embree ray per painted pair with
occlusion, and against a loop over the poses of the execution record; its output and the README give the
figures. The culling and the dense products make the engine much faster than either loop. With occlusion
no ray is cast on a flat or convex part (every face is on the hull); on a concave one (the bench's seat)
the certificates settle most (block, leaf) pairs, so far fewer rays are cast than there are painted pairs,
and the rest of the time goes to the certificates, the terrain pieces, the convex hull and Embree's scene.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from opl.errors import ConfigError
from opl.gun.models import BetaGun, EllipticalBetaGun, GaussianGun, GunModel, ParabolicGun
from opl.geometry.samples import SurfaceSamples
from opl.geometry.terrain import build_occluders
from opl.geometry.visibility import leaves_on_pieces
from opl.coating.culling import BRANCHING, LEAF_SIZE, _Level, _SampleTree
from opl.coating.film import CoatingMap
from opl.coating.occluders import OCCLUSION_BACKENDS, make_occluder, unoccludable_faces
from opl.coating.occlusion import _OcclusionStage
from opl.coating.quadrature import spray_quadrature
from opl.coating.record import SprayRecord

#: Key-pose spacing for occlusion, as a fraction of the footprint's short semi-axis.
OCCLUSION_STEP_FRACTION = 0.5
#: Floats held at once by the engine's batches (about 160 MB).
MAX_FLOATS = 20_000_000
#: Consecutive poses walked down the culling tree together.
GROUP_SIZE = 8
#: Relative margin on the footprint's cone for culling (the rate is exactly zero beyond the cone).
CONE_MARGIN = 1e-3
#: Floats the engine holds per candidate (pose, sample) pair, for the batch sizes.
_FLOATS_PER_PAIR = 40
#: Candidate pairs per deposition batch (arrays of this length stay in the CPU cache; measured best).
_BATCH_PAIRS = 32768

Progress = Callable[[float], None]


def _cone_tans(gun: GunModel) -> tuple[float, float, bool]:
    """tan of the footprint's half-angles along x and y (with margin), and whether the footprint is the
    ellipse (x / a)^2 + (y / b)^2 < 1 (else only the bounding rectangle is assumed)."""
    scale = (1.0 + CONE_MARGIN) / gun.standoff_mm
    elliptic = isinstance(gun, (EllipticalBetaGun, ParabolicGun, GaussianGun))
    return gun.half_width_mm * scale, gun.half_length_mm * scale, elliptic


class _Engine(_OcclusionStage):
    """One run of the film integral; see the module docstring (its occlusion methods: `_OcclusionStage`).
    Arrays are component-major where the hot loops use them: apex (3, m), frame entries (9, m) with
    f[3 i + j] = frames[:, i, j]."""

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

    # ---- occlusion: the methods of `_OcclusionStage` (opl.coating.occlusion) -----------------------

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
    if isinstance(gun, BetaGun):
        gun = gun.as_elliptical()  # the same footprint, through the inlined double-beta kernel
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
    sprayed = gun.sprayed_mm3_s() * record.gun_on_time_s  # the flux over the transfer efficiency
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
