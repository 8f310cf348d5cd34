"""Spray records: the gun as the simulated arm actually moved it (`SprayRecord`), the film engine's input
(`opl.coating.engine.simulate_coating`), and its cutting into consecutive pieces coated separately
(`record_cuts`, `split_record`) whose films add up again (`coating_sum`).

A record holds times (k,) s, apex positions (k, 3) mm, frames (k, 3, 3) (columns: footprint long axis x,
short axis y, spray direction z) and gun_on (k,) bool. The trigger state is held from one record sample to
the next: interval [t_i, t_i+1] sprays iff gun_on[i].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opl.errors import GeometryError
from opl.coating.film import CoatingMap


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
