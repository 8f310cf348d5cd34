"""A record coated in pieces (`split_record`, `coating_sum`, as `opl run` does on two cores) gives the
whole record's film: exactly the same quadrature, so without occlusion the same film to rounding, and with
it within the occlusion key-pose interpolation; the paint balance adds up."""

import numpy as np
import pytest
import trimesh

from opl.coating.engine import simulate_coating
from opl.coating.record import SprayRecord, coating_sum, record_cuts, split_record
from opl.gun.models import GUN_PRESETS
from opl.geometry.samples import sample_surface

GUN = GUN_PRESETS["gasparetto2010"]


def three_strokes() -> SprayRecord:
    """Three strokes over a plate at y = -150, 0, 150 mm, the gun off between them (1 s each way)."""
    frame = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    t, apex, on = [], [], []
    clock = 0.0
    for y in (-150.0, 0.0, 150.0):
        xs = np.linspace(-250.0, 250.0, 201)
        t += list(clock + np.linspace(0.0, 2.5, 201))
        apex += [[x, y, 201.0] for x in xs]
        on += [True] * 200 + [False]  # off over the move to the next stroke
        clock = t[-1] + 1.0
    t, apex = np.array(t), np.array(apex)
    return SprayRecord(t, apex, np.repeat(frame[None], len(t), axis=0), np.array(on))


def test_pieces_cut_at_gun_off_samples_with_even_spray_time():
    record = three_strokes()
    pieces = split_record(record, 2)
    assert len(pieces) == 2
    assert pieces[0].times_s[-1] == pieces[1].times_s[0]  # the cut sample ends one and starts the next
    cut = len(pieces[0].times_s) - 1
    assert not record.gun_on[cut], "cut where the gun is off"
    assert sum(p.gun_on_time_s for p in pieces) == pytest.approx(record.gun_on_time_s, rel=1e-12)
    assert abs(pieces[0].gun_on_time_s - pieces[1].gun_on_time_s) <= 2.5 + 1e-9  # one stroke at most
    assert split_record(record, 1) == [record]
    always_on = SprayRecord(record.times_s, record.apex_mm, record.frames, np.ones(len(record.times_s), bool))
    assert len(split_record(always_on, 2)) == 1  # nowhere to cut


@pytest.mark.parametrize("occlusion", [None, "auto"])
def test_films_of_the_pieces_add_up_to_the_whole(occlusion):
    plate = trimesh.creation.box(extents=[600.0, 500.0, 2.0])
    samples = sample_surface(plate, 20.0)
    record = three_strokes()
    times = np.linspace(record.times_s[0], record.times_s[-1], 7)
    whole = simulate_coating(GUN, samples, record, occlusion=occlusion, snapshot_times_s=times)
    pieces = [simulate_coating(GUN, samples, r, occlusion=occlusion, snapshot_times_s=times)
              for r in split_record(record, 2)]
    summed = coating_sum(pieces)
    assert summed.quadrature_poses == whole.quadrature_poses
    assert summed.sprayed_mm3 == pytest.approx(whole.sprayed_mm3, rel=1e-12)
    assert summed.deposited_mm3 == pytest.approx(whole.deposited_mm3, rel=1e-9)
    scale = whole.thickness_mm.max()
    np.testing.assert_allclose(summed.thickness_mm, whole.thickness_mm, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(summed.snapshots, whole.snapshots, rtol=0, atol=1e-9 * scale)
    assert summed.transfer_efficiency == pytest.approx(whole.transfer_efficiency, rel=1e-9)


def test_cuts_at_given_shares_of_the_spray_time():
    record = three_strokes()  # 2.5 s strokes, off for 1 s after each
    t, on = record.times_s, record.gun_on
    assert record_cuts(t, on, (1 / 3, 2 / 3)) == [200, 401]  # after the first and the second stroke
    assert record_cuts(t, on, (0.6,)) == [401]  # 0.6 x 7.5 s = 4.5 s: nearer the end of the second
    assert record_cuts(t, on, (0.2, 0.3)) == [200]  # both nearest the same sample: one cut
    first, second = split_record(record, shares=(0.6,))
    assert first.gun_on_time_s == pytest.approx(5.0) and second.gun_on_time_s == pytest.approx(2.5)


def test_film_frames_of_two_pieces_are_the_whole_records_snapshots():
    """`opl.run.pipeline.film_over_time` coats the record in two pieces (the first by the helper where there
    is one) and keeps their snapshots apart; its frames, added up when asked for, are the whole record's
    snapshots, the last one its final film; a Task piece (the helper's) is fetched for that."""
    from opl.coating.film import FilmFrames, sum_snapshots
    from opl.run.pipeline import film_over_time
    from opl.workers import Helper

    samples = sample_surface(trimesh.creation.box((700.0, 600.0, 2.0)), 10.0)
    record = three_strokes()
    whole = simulate_coating(GUN, samples, record, occlusion=None,
                             snapshot_times_s=np.linspace(record.times_s[0], record.times_s[-1], 5))
    coating, frames = film_over_time(GUN, samples, record, 4, lambda f: None, None, Helper())
    assert isinstance(frames, FilmFrames) and len(frames.pieces) == 2 and coating.snapshots is None
    peak = whole.thickness_mm.max()
    np.testing.assert_allclose(frames.thickness_mm, whole.snapshots, rtol=0, atol=1e-9 * peak)
    np.testing.assert_array_equal(frames.thickness_mm[-1], coating.thickness_mm)
    np.testing.assert_allclose(coating.thickness_mm, whole.thickness_mm, rtol=0, atol=1e-9 * peak)
    a, b = np.ones((3, 4)), np.arange(12.0).reshape(3, 4)
    np.testing.assert_array_equal(sum_snapshots(np.full(4, 7.0), [a, b]), np.r_[a[:2] + b[:2], [[7.0] * 4]])
    np.testing.assert_array_equal(sum_snapshots(np.zeros(4), [a])[:2], a[:2])
    rng = np.random.default_rng(2)
    x, y = rng.random((5, 6)), rng.random((5, 6))
    fresh = sum_snapshots(np.ones(6), [x, y])
    kept = x.copy()
    into = sum_snapshots(np.ones(6), [kept, y.copy()], into=1)  # into the second, which the caller owns
    assert into.tobytes() == fresh.tobytes() and np.array_equal(kept, x), "the same bits; the other piece kept"
