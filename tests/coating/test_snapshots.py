"""Film snapshots from one engine pass equal separate runs over the record up to each time."""

import numpy as np

from opl.coating.engine import simulate_coating
from opl.coating.record import SprayRecord
from opl.gun.models import GUN_PRESETS
from opl.geometry.samples import sample_surface

import trimesh


def test_snapshots_match_truncated_records():
    gun = GUN_PRESETS["gasparetto2010"]
    plate = trimesh.creation.box(extents=[600.0, 400.0, 2.0])
    samples = sample_surface(plate, 20.0)
    t = np.linspace(0.0, 8.0, 801)
    apex = np.column_stack([np.linspace(-250, 250, len(t)), np.zeros(len(t)), np.full(len(t), 201.0)])
    frame = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # long axis y, travel x, spray -z
    frames = np.repeat(frame[None], len(t), axis=0)
    on = np.ones(len(t), dtype=bool)
    full = simulate_coating(gun, samples, SprayRecord(t, apex, frames, on), snapshot_times_s=[0.0, 2.0, 5.0, 8.0])
    assert full.snapshots.shape == (4, len(samples.points_mm))
    np.testing.assert_array_equal(full.snapshots[0], 0.0)
    np.testing.assert_allclose(full.snapshots[-1], full.thickness_mm)
    peak = full.thickness_mm.max()
    for k, cut in ((1, 2.0), (2, 5.0)):
        n = int(np.searchsorted(t, cut)) + 1
        part = simulate_coating(gun, samples, SprayRecord(t[:n], apex[:n], frames[:n], on[:n]))
        # a snapshot holds the sub-steps that end by its time: at most one sub-step (0.075 s here) apart
        assert abs(full.snapshots[k] @ samples.areas_mm2 - part.deposited_mm3) < 0.04 * part.deposited_mm3  # 0.075 s of 2 s
        # ... and locally by at most what one sub-step lays down (peak rate x its duration)
        one_step = gun.qu_mm_s * 8.0 / full.quadrature_poses
        assert np.abs(full.snapshots[k] - part.thickness_mm).max() < 1.05 * one_step < 0.15 * peak
    vols = full.snapshots @ samples.areas_mm2
    assert np.all(np.diff(vols) >= 0)
