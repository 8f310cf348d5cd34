"""The film engine's occlusion stage: which (pose, sample) pairs that get paint see the gun, decided per
block of poses from one occlusion key pose to the next (`_OcclusionStage`, a base of
`opl.coating.engine._Engine`, which sets up the key poses, the terrain pieces and the ray backend of
`opl.coating.occluders` that these methods use).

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
"""

from __future__ import annotations

import numpy as np

from opl.geometry.visibility import HIDDEN, UNCERTAIN, VISIBLE, certify

#: Margin (tan) of the fan of directions from a key pose within which leaves get visibility certificates.
FAN_MARGIN = 0.2


class _OcclusionStage:
    """The occlusion methods of `opl.coating.engine._Engine` (module docstring). They use the attributes
    the engine's __init__ sets: the gun and its cone tans, the quadrature, samples, tree, key poses (keys,
    ord0, ord1, at0, at1), culling groups, occluder, terrain pieces and leaves, the film and the ray count;
    and the chunk's tables (rows_table, row_index, ray_state, occ_base, pending, requests)."""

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
