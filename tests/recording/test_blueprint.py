"""What the viewer opens with: the blueprint stored in the file, read back; the series names; the statistics' scope.

These follow from looking at the chair's recording in the web viewer (tools/screenshot_recording.py): the
plots showed a one-minute window around the cursor, the gun-on plot averaged to 0.5 steps when zoomed out,
the side panels took a third of the window, and the film statistics (over the whole part, legs included)
did not match the report's (over the faces to paint).
"""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader

from opl.errors import ConfigError, GeometryError
from opl.review.recording import default_eye, film_statistics, film_weights, vertex_areas, write_recording

from .conftest import make_data
from .readback import column, read_chunks

PANEL_COLLAPSED = 2
LINK_INDEPENDENT = 1


def blueprint_rows(path) -> dict[str, dict]:
    """{entity path: {component: last value}} of the file's blueprint store."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    out: dict[str, dict] = {}
    for chunk in reader.stream(store=store):
        b = chunk.to_record_batch()
        row = out.setdefault(chunk.entity_path, {})
        for name in b.schema.names:
            if ":" in name:
                row[name] = b.column(name).to_pylist()[-1]
    return out


def views(rows) -> dict[str, str]:
    """{display name: view entity path}."""
    return {
        r["ViewBlueprint:display_name"][0]: path for path, r in rows.items() if "ViewBlueprint:display_name" in r
    }


@pytest.fixture
def written(tmp_path, data):
    path = write_recording(data, tmp_path / "recording.rrd")
    return path, blueprint_rows(path)


def test_views_beside_each_other_with_units(written):
    _, rows = written
    names = views(rows)
    assert {"Film", "Patches", "Gun on (0/1)", "Tool speed (mm/s)", "Joints (rad)"} <= set(names)
    assert any(n.startswith("Film thickness") and n.endswith("(mm)") for n in names)
    assert any(n.startswith("Area within ±10%") and n.endswith("(fraction)") for n in names)
    root = [r for r in rows.values() if r.get("ContainerBlueprint:col_shares")]
    assert root and root[0]["ContainerBlueprint:col_shares"] == [3.0, 2.0]  # 3D tabs | plots


def test_plots_span_the_whole_run_on_their_own_axes(written):
    """A view range of infinite..infinite, not linked: the viewer shows the whole run, not a window."""
    _, rows = written
    plots = [p for n, p in views(rows).items() if rows[p]["ViewBlueprint:class_identifier"] == ["TimeSeries"]]
    assert len(plots) == 5
    for p in plots:
        axis = rows[f"{p}/TimeAxis"]
        assert axis["TimeAxis:link"] == [LINK_INDEPENDENT]
        assert axis["TimeAxis:view_range"] == [{"start": None, "end": None}]


def test_side_panels_start_collapsed(written):
    _, rows = written
    assert rows["/blueprint_panel"]["PanelBlueprint:state"] == [PANEL_COLLAPSED]
    assert rows["/selection_panel"]["PanelBlueprint:state"] == [PANEL_COLLAPSED]
    assert rows["/time_panel"]["TimePanelBlueprint:state"] == [PANEL_COLLAPSED]
    assert rows["/time_panel"]["TimePanelBlueprint:timeline"] == ["sim_time"]


def test_eye_looks_at_the_part_and_the_robot(written, data):
    _, rows = written
    names = views(rows)
    position, target = default_eye(data)
    for name in ("Film", "Patches"):
        eye = rows[f"{names[name]}/EyeControls3D"]
        np.testing.assert_allclose(eye["EyeControls3D:position"][0], position, rtol=1e-5)
        np.testing.assert_allclose(eye["EyeControls3D:look_target"][0], target, rtol=1e-5)
        assert eye["EyeControls3D:eye_up"] == [[0.0, 0.0, 1.0]]
    # the target lies between the part and the robot base; the eye is above, outside the part's box
    lo, hi = data.vertices_mm.min(0), data.vertices_mm.max(0)
    base = data.links[0].positions_mm[0]
    assert np.all(target >= np.minimum(lo, base) - 1e-9) and np.all(target <= np.maximum(hi, base) + 1e-9)
    assert position[2] > hi[2] and not np.all((position >= lo) & (position <= hi))
    # both the part's centre and the base are within 35 degrees of the view direction
    view = (target - position) / np.linalg.norm(target - position)
    for p in ((lo + hi) / 2, base):
        d = (p - position) / np.linalg.norm(p - position)
        assert np.degrees(np.arccos(np.clip(d @ view, -1, 1))) < 35


def test_eye_without_links_uses_the_gun(tmp_path):
    data = make_data(links=())
    position, target = default_eye(data)
    assert np.all(np.isfinite(position)) and np.all(np.isfinite(target))
    write_recording(data, tmp_path / "recording.rrd")


def test_series_names_carry_units(tmp_path, data):
    chunks = read_chunks(write_recording(data, tmp_path / "recording.rrd"))
    names = {
        e: column(chunks[(e, True)], "SeriesLines:names")[0][0]
        for e, static in chunks
        if static and e.startswith("/plots/")
    }
    assert names["/plots/gun/on"] == "gun on (0/1)"
    assert names["/plots/gun/speed_mm_s"] == "tool speed (mm/s)"
    assert names["/plots/joints/q1_rad"] == "q1 (rad)"
    assert names["/plots/film/mean_thickness_mm"] == "mean film, whole part (mm)"
    assert names["/plots/film/within_tolerance"].endswith("whole part (fraction)")
    for name in names.values():
        assert name.endswith(")"), name


def test_gun_on_is_not_averaged_when_zoomed_out(tmp_path, data):
    chunks = read_chunks(write_recording(data, tmp_path / "recording.rrd"))
    policy = column(chunks[("/plots/gun/on", True)], "SeriesLines:aggregation_policy")[0]
    assert policy == [3]  # Max: on when on anywhere within the pixel (Average drew 0.5 steps)


def test_statistics_over_the_faces_to_paint(tmp_path):
    """With paint_faces, the mean and the area within tolerance are over those faces, like the report."""
    base = make_data()
    paint = base.vertices_mm[base.faces].mean(axis=1)[:, 0] < 300  # the left half is to be painted
    data = make_data(paint_faces=paint)
    w = film_weights(data)
    assert w.sum() == pytest.approx(vertex_areas(data.vertices_mm, data.faces[paint]).sum())
    mean, within = film_statistics(data.film_thickness_mm, w, data.target_mm, data.tolerance)
    whole_mean, _ = film_statistics(
        data.film_thickness_mm, vertex_areas(data.vertices_mm, data.faces), data.target_mm, data.tolerance
    )
    assert not np.allclose(mean, whole_mean)
    chunks = read_chunks(write_recording(data, tmp_path / "recording.rrd"))
    logged = np.array([r[0] for r in column(chunks[("/plots/film/mean_thickness_mm", False)], "Scalars:scalars")])
    np.testing.assert_allclose(logged, mean)
    logged = np.array([r[0] for r in column(chunks[("/plots/film/within_tolerance", False)], "Scalars:scalars")])
    np.testing.assert_allclose(logged, within)
    name = column(chunks[("/plots/film/mean_thickness_mm", True)], "SeriesLines:names")[0][0]
    assert name == "mean film, faces to paint (mm)"
    assert "Film thickness, faces to paint (mm)" in views(blueprint_rows(tmp_path / "recording.rrd"))


@pytest.mark.parametrize("kind", ["wrong length", "none to paint", "ints"])
def test_bad_paint_faces(kind):
    n = len(make_data().faces)
    paint = {"wrong length": np.ones(5, bool), "none to paint": np.zeros(n, bool), "ints": np.ones(n, int)}[kind]
    with pytest.raises(GeometryError, match="paint_faces"):
        make_data(paint_faces=paint)


def test_statistics_from_the_face_film(tmp_path):
    """With face_film_mm, the statistics are the report's: area-weighted over the faces (to paint), computed
    here independently from the triangle areas; the per-vertex colours are not used for them."""
    base = make_data()
    rng = np.random.default_rng(7)
    f = len(base.faces)
    face_film = rng.uniform(0.5, 1.5, (len(base.film_times_s), f)) * base.target_mm
    paint = base.vertices_mm[base.faces].mean(axis=1)[:, 0] < 300
    data = make_data(paint_faces=paint, face_film_mm=face_film)
    tri = data.vertices_mm[data.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) * paint
    want_mean = face_film @ area / area.sum()
    want_within = (np.abs(face_film / data.target_mm - 1) <= data.tolerance) @ area / area.sum()
    chunks = read_chunks(write_recording(data, tmp_path / "recording.rrd"))
    logged = np.array([r[0] for r in column(chunks[("/plots/film/mean_thickness_mm", False)], "Scalars:scalars")])
    np.testing.assert_allclose(logged, want_mean)
    logged = np.array([r[0] for r in column(chunks[("/plots/film/within_tolerance", False)], "Scalars:scalars")])
    np.testing.assert_allclose(logged, want_within)
    with pytest.raises(ConfigError, match="face_film_mm"):
        make_data(face_film_mm=face_film[:, :-1])
