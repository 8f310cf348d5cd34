"""opl.review.render: the z-buffered triangle rasteriser behind the film pictures, against exact pixel counts."""

import numpy as np
import pytest
import trimesh

from opl.review import render
from opl.errors import GeometryError

RED, BLUE = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)


def square(x0, y0, x1, y1, z=0.0):
    a, b, c, d = (x0, y0), (x1, y0), (x1, y1), (x0, y1)
    return np.array([[a, b, c], [a, c, d]], dtype=float), np.full((2, 3), z)


def test_a_square_fills_exactly_the_pixels_whose_centres_it_covers():
    xy, z = square(10.0, 20.0, 30.0, 50.0)  # centres 10.5..29.5 x 20.5..49.5: 20 x 30 pixels
    img = render.rasterize(xy, z, np.array([RED, RED]), 64, 64)
    covered = img[..., 3] > 0
    assert covered.sum() == 600  # the shared diagonal leaves no crack and counts once
    assert covered[20:50, 10:30].all()
    np.testing.assert_array_equal(img[covered][:, :3], np.tile(RED, (600, 1)))


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_the_nearer_face_wins_whatever_the_drawing_order(order):
    far, zf = square(0.0, 0.0, 40.0, 40.0, z=-5.0)
    near, zn = square(20.0, 20.0, 60.0, 60.0, z=+5.0)
    parts = [(far, zf, [RED] * 2), (near, zn, [BLUE] * 2)]
    xy = np.concatenate([parts[i][0] for i in order])
    z = np.concatenate([parts[i][1] for i in order])
    col = np.array([c for i in order for c in parts[i][2]])
    img = render.rasterize(xy, z, col, 64, 64)
    np.testing.assert_array_equal(img[30, 30, :3], BLUE)  # the overlap
    np.testing.assert_array_equal(img[10, 10, :3], RED)
    assert img[62, 62, 3] == 0.0  # background


def test_a_closed_sphere_covers_its_disc_without_holes():
    r = 40.0
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=r)
    tri = mesh.vertices[mesh.faces] + [50.0, 50.0, 0.0]
    img = render.rasterize(tri[:, :, :2], tri[:, :, 2], np.tile(RED, (len(tri), 1)), 100, 100)
    covered = img[..., 3] > 0
    # the polyhedron's silhouette is a polygon inside the circle: area within 1 % of pi r^2
    assert covered.sum() == pytest.approx(np.pi * r * r, rel=0.01)
    yy, xx = np.mgrid[0:100, 0:100] + 0.5
    inner = (xx - 50) ** 2 + (yy - 50) ** 2 < (r - 1.0) ** 2
    assert covered[inner].all()


def test_chunking_does_not_change_the_image(monkeypatch):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    tri = mesh.vertices[mesh.faces] + [40.0, 40.0, 0.0]
    col = np.random.default_rng(0).uniform(size=(len(tri), 3))
    whole = render.rasterize(tri[:, :, :2], tri[:, :, 2], col, 80, 80)
    monkeypatch.setattr(render, "CHUNK_CANDIDATES", 500)
    np.testing.assert_array_equal(render.rasterize(tri[:, :, :2], tri[:, :, 2], col, 80, 80), whole)


def test_downsample_weights_colour_by_coverage():
    img = np.zeros((2, 2, 4))
    img[0, 0] = (1.0, 0.0, 0.0, 1.0)  # one red pixel, three background (transparent white-ish)
    img[0, 1] = img[1, 0] = img[1, 1] = (1.0, 1.0, 1.0, 0.0)
    out = render.downsample(img, 2)
    np.testing.assert_allclose(out[0, 0], (1.0, 0.0, 0.0, 0.25))


def test_bad_input():
    with pytest.raises(GeometryError, match="rasterize"):
        render.rasterize(np.zeros((2, 3, 3)), np.zeros((2, 3)), np.zeros((2, 3)), 10, 10)
    with pytest.raises(GeometryError, match="image 0 x 10"):
        render.rasterize(np.zeros((1, 3, 2)), np.zeros((1, 3)), np.zeros((1, 3)), 0, 10)
