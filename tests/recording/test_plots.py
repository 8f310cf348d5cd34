import os

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.review.plots import FilmColors, film_rgba, plot_part_film, plot_thickness_histogram, within_fraction

from .conftest import panel

PNG = b"\x89PNG\r\n\x1a\n"


def test_film_colours_blue_green_red():
    thin, ok, thick = film_rgba(np.array([0.2, 1.0, 1.6]), target_mm=1.0, tolerance=0.1).astype(int)
    assert thin[2] > max(thin[:2]) and ok[1] > max(ok[0], ok[2]) and thick[0] > max(thick[1:3])
    assert film_rgba(np.zeros((2, 3)), 1.0, 0.1).shape == (2, 3, 4)
    with pytest.raises(ConfigError, match="target_mm"):
        film_rgba([1.0], 0.0, 0.1)


def test_film_colours_at_the_ramp_ends():
    """Each ramp's end colours, on both sides of the band's edges (lower edge inside, upper edge inside)."""
    from opl.review.plots import _OK_0, _OK_1, _THICK_0, _THICK_1, _THIN_0, _THIN_1

    below, above = np.nextafter(0.9, 0.0), np.nextafter(1.1, 2.0)
    got = film_rgba(np.array([0.0, below, 0.9, 1.1, above, 2.0, 7.0]), 1.0, 0.1)[:, :3].astype(float)
    want = np.stack([_THIN_0, _THIN_1, _OK_0, _OK_1, _THICK_0, _THICK_1, _THICK_1])
    np.testing.assert_allclose(got, np.round(want), atol=0.51)
    mid = film_rgba(np.array([0.45, 1.0, 1.55]), 1.0, 0.1)[:, :3].astype(float)  # the ramps are linear
    np.testing.assert_allclose(mid, np.round((np.stack([_THIN_0, _OK_0, _THICK_0])
                                              + np.stack([_THIN_1, _OK_1, _THICK_1])) / 2), atol=0.51)


def test_packed_film_colours_within_one_level_of_the_map():
    rng = np.random.default_rng(4)
    t = np.concatenate([rng.uniform(0.0, 0.12, 20000), [0.0, 0.045, np.nextafter(0.045, 0), 0.055,
                                                         np.nextafter(0.055, 1), 0.1, 3.0]])
    packed = FilmColors(0.05, 0.1)(t)
    assert packed.dtype == np.uint32 and packed.shape == t.shape
    got = np.stack([(packed >> s) & 0xFF for s in (24, 16, 8, 0)], axis=1).astype(int)
    assert np.abs(got - film_rgba(t, 0.05, 0.1).astype(int)).max() <= 1
    out = np.empty(len(t), np.uint32)
    assert FilmColors(0.05, 0.1)(t, out=out) is out
    with pytest.raises(ConfigError, match="tolerance"):
        FilmColors(0.05, 1.5)


def test_within_fraction_closed_form():
    assert within_fraction([1.0, 1.2, 0.95], [2.0, 1.0, 1.0], 1.0, 0.1) == pytest.approx(0.75)


def test_histogram_png(tmp_path):
    rng = np.random.default_rng(1)
    t = rng.normal(0.05, 0.006, 5000)
    a = rng.uniform(1, 3, 5000)
    path = plot_thickness_histogram(t, a, 0.05, 0.1, tmp_path / "hist.png")
    assert path.read_bytes()[:8] == PNG
    assert os.listdir(tmp_path) == ["hist.png"]
    with pytest.raises(ConfigError, match="area_mm2"):
        plot_thickness_histogram(t, a[:10], 0.05, 0.1, tmp_path / "bad.png")
    assert os.listdir(tmp_path) == ["hist.png"]


def test_part_film_png_for_50k_faces(tmp_path):  # its speed: tools/bench_recording.py
    v, f = panel(160, 160)  # 50,562 faces
    assert len(f) > 50_000
    c = v[f].mean(axis=1)
    th = 0.05 * (1 + 0.4 * np.sin(c[:, 0] / 80) * np.cos(c[:, 1] / 60))
    path = plot_part_film(v, f, th, 0.05, 0.1, tmp_path / "film.png")
    assert path.read_bytes()[:8] == PNG
    assert os.listdir(tmp_path) == ["film.png"]


def test_part_film_views(tmp_path):
    v, f = panel(10, 8)
    th = np.full(len(f), 0.05)
    plot_part_film(v, f, th, 0.05, 0.1, tmp_path / "one.png", view="top")
    plot_part_film(v, f, th, 0.05, 0.1, tmp_path / "pair.png", view=(20, 45))
    plot_part_film(v, f, th, 0.05, 0.1, tmp_path / "named.png", view=[("seen from the robot", 30, 150), "top"])
    with pytest.raises(ConfigError, match="view 'sideways'"):
        plot_part_film(v, f, th, 0.05, 0.1, tmp_path / "bad.png", view="sideways")
    with pytest.raises(ConfigError, match="face_thickness_mm"):
        plot_part_film(v, f, th[:3], 0.05, 0.1, tmp_path / "bad.png")
    assert sorted(os.listdir(tmp_path)) == ["named.png", "one.png", "pair.png"]
    from opl.review.plots import film_views

    labels = [p[0] for p in film_views(v, f, th, 0.05, 0.1, [("seen from the robot", 30, 150), (20, 45)]).panels]
    assert labels == ["seen from the robot", "elev 20°, azim 45°"]
