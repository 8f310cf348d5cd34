"""The film engine's culling tree of surface samples (`_SampleTree`).

Samples are sorted along a Morton curve inside six normal-direction classes and grouped into a tree:
leaves of LEAF_SIZE consecutive samples (a jump of LEAF_JUMP sample edges along the curve starts a new
leaf, so no leaf spans two distant stretches), BRANCHING children per node, each node with a bounding
sphere and a normal cone (exact per leaf; a parent's bound the child spheres and cones). The engine
(`opl.coating.engine`) walks it with groups of poses and meets the surviving leaves' samples in one dense
matrix product, whose operand each leaf carries (`_SampleTree.operand_t`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opl.geometry.samples import SurfaceSamples

#: Samples per culling-tree leaf, and children per node.
LEAF_SIZE = 16
BRANCHING = 8
#: A jump of more than this x the sample edge between consecutive samples on the Morton curve starts a
#: new culling-tree leaf (no giant leaves spanning the jump).
LEAF_JUMP = 4.0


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
