"""The film: the film engine's predicted film and paint balance (`CoatingMap`, from
`opl.coating.engine.simulate_coating`), its area-weighted statistics (`film_statistics`), and the film over
time: the run's cumulative film frames, kept as pieces until someone asks for their sum (`FilmFrames`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from opl.errors import ConfigError, GeometryError
from opl.geometry.samples import SurfaceSamples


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


@dataclass(frozen=True)
class FilmFrames:
    """The film over time: times_s (F,) and `thickness_mm` (F, n_samples), cumulative, its last frame
    final_mm (n_samples,), the film of the whole record. It is the sum of the snapshots of the record's
    pieces (`opl.coating.record.split_record`), each an (F, n_samples) array or a Task or `Kept` of a CoatingMap
    with snapshots (a piece the helper coated and keeps), added when first asked for: a run's recording, written
    by the helper, adds them there instead (`sum_snapshots`)."""

    times_s: np.ndarray
    final_mm: np.ndarray
    pieces: tuple = ()

    @cached_property
    def thickness_mm(self) -> np.ndarray:
        return sum_snapshots(self.final_mm, [p if isinstance(p, np.ndarray) else p.result().snapshots
                                             for p in self.pieces])


def sum_snapshots(final_mm: np.ndarray, pieces, into: int | None = None) -> np.ndarray:
    """(F, n) film frames: the pieces' (F, n) snapshots added in order, the last frame set to final_mm.
    into: the index of one of two pieces (a float array the caller owns) to add into, in place, instead
    of into a new array (the same values: adding two is commutative)."""
    if into is not None and len(pieces) == 2 and isinstance(pieces[into], np.ndarray) \
            and pieces[into].dtype == float and pieces[into].flags.writeable:
        snaps = pieces[into]
        snaps += pieces[1 - into]
    elif len(pieces) > 1:
        snaps = np.add(pieces[0], pieces[1])
    else:
        snaps = np.array(pieces[0], dtype=float)
    for p in pieces[2:]:
        snaps += p
    snaps[-1] = final_mm
    return snaps
