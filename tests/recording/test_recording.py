import os

import numpy as np
import pytest

import opl.review.recording as recording
from opl.errors import ConfigError, GeometryError
from opl.review.plots import film_rgba
from opl.review.recording import (
    BoxShape,
    CylinderShape,
    LinkTrack,
    film_statistics,
    frame_indices,
    pack_rgba,
    patch_colors,
    vertex_areas,
    write_recording,
)

from .conftest import make_data, panel
from .readback import column, num_rows, read_chunks, times_s

EXPECTED_TIMED = [
    "/world/part",
    "/world/robot/gun",
    "/world/robot/gun/cone",
    "/world/robot/links/base",
    "/world/robot/links/upper_arm",
    "/plots/gun/on",
    "/plots/gun/speed_mm_s",
    *[f"/plots/joints/q{j}_rad" for j in range(1, 7)],
    "/plots/film/mean_thickness_mm",
    "/plots/film/within_tolerance",
]
EXPECTED_STATIC = [
    "/world",
    "/world/part",
    "/world/patches/0",
    "/world/patches/1",
    "/world/patches/unassigned",
    "/world/path/planned",
    "/world/path/executed",
    "/world/unreachable",
    "/world/robot/gun/cone",
    "/world/robot/gun/axis",
    "/world/robot/links/base",
    "/world/robot/links/upper_arm",
]


@pytest.fixture
def written(tmp_path, data):
    path = write_recording(data, tmp_path / "recording.rrd")
    return path, read_chunks(path)


def test_entities_exist(written):
    _, chunks = written
    for e in EXPECTED_TIMED:
        assert (e, False) in chunks, e
    for e in EXPECTED_STATIC:
        assert (e, True) in chunks, e


def test_film_frames_logged_and_colours_match(written, data):
    _, chunks = written
    timed = chunks[("/world/part", False)]
    assert num_rows(timed) == len(data.film_times_s)
    np.testing.assert_allclose(times_s(timed), data.film_times_s, atol=1e-6)
    colours = column(timed, "Mesh3D:vertex_colors")
    assert all(len(c) == len(data.vertices_mm) for c in colours)
    want = film_rgba(data.film_thickness_mm[-1], data.target_mm, data.tolerance).astype(int)
    got = np.array(colours[-1], dtype=np.uint32)
    got = np.stack([(got >> s) & 0xFF for s in (24, 16, 8, 0)], axis=1).astype(int)
    assert np.abs(got - want).max() <= 1  # the recording's colours come from a table (FilmColors)


def test_static_mesh_has_no_colours(written, data):
    """A static vertex_colors would hide every timed colour update in the viewer."""
    _, chunks = written
    for b in chunks[("/world/part", True)]:
        assert "Mesh3D:vertex_colors" not in b.schema.names
    positions = column(chunks[("/world/part", True)], "Mesh3D:vertex_positions")[0]
    np.testing.assert_allclose(np.array(positions), data.vertices_mm, rtol=1e-6)
    triangles = column(chunks[("/world/part", True)], "Mesh3D:triangle_indices")[0]
    np.testing.assert_array_equal(np.array(triangles), data.faces)


def test_film_frames_are_bounded(tmp_path):
    data = make_data(frames=37)
    path = write_recording(data, tmp_path / "recording.rrd", max_film_frames=10)
    timed = read_chunks(path)[("/world/part", False)]
    assert num_rows(timed) == 10
    t = times_s(timed)
    assert t[0] == pytest.approx(data.film_times_s[0]) and t[-1] == pytest.approx(data.film_times_s[-1])
    # the statistics still use every frame
    assert num_rows(read_chunks(path)[("/plots/film/mean_thickness_mm", False)]) == 37


def test_poses_and_scalars(written, data):
    _, chunks = written
    gun = chunks[("/world/robot/gun", False)]
    assert num_rows(gun) == len(data.times_s)
    translations = np.array([r[0] for r in column(gun, "Transform3D:translation")])
    np.testing.assert_allclose(translations, data.gun_positions_mm, rtol=1e-6, atol=1e-3)
    link = chunks[("/world/robot/links/upper_arm", False)]
    translations = np.array([r[0] for r in column(link, "Transform3D:translation")])
    np.testing.assert_allclose(translations, data.links[1].positions_mm, rtol=1e-6, atol=1e-3)
    q3 = np.array([r[0] for r in column(chunks[("/plots/joints/q3_rad", False)], "Scalars:scalars")])
    np.testing.assert_allclose(q3, data.joint_positions_rad[:, 2])
    on = np.array([r[0] for r in column(chunks[("/plots/gun/on", False)], "Scalars:scalars")])
    np.testing.assert_array_equal(on, data.gun_on.astype(float))


def test_film_statistics_in_file(written, data):
    _, chunks = written
    within = np.array([r[0] for r in column(chunks[("/plots/film/within_tolerance", False)], "Scalars:scalars")])
    mean = np.array([r[0] for r in column(chunks[("/plots/film/mean_thickness_mm", False)], "Scalars:scalars")])
    assert within[0] == 0.0  # bare part
    assert 0.0 < within[-1] < 1.0
    assert mean[0] == 0.0 and np.all(np.diff(mean) > 0)  # the film only grows in the fixture


def test_blueprint_is_stored(written):
    from rerun.chunk import RrdReader

    path, _ = written
    assert len(RrdReader(path).blueprints()) == 1


def test_no_temp_file_remains(tmp_path, data):
    write_recording(data, tmp_path / "recording.rrd")
    write_recording(data, tmp_path / "recording.rrd")  # overwrite
    assert sorted(os.listdir(tmp_path)) == ["recording.rrd"]


def test_failed_write_leaves_no_partial_file(tmp_path, data, monkeypatch):
    def boom(rec, data):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(recording, "log_links", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_recording(data, tmp_path / "recording.rrd")
    assert os.listdir(tmp_path) == []


def test_failed_write_keeps_the_previous_file(tmp_path, data, monkeypatch):
    path = write_recording(data, tmp_path / "recording.rrd")
    before = path.read_bytes()
    monkeypatch.setattr(recording, "log_plots", lambda rec, data: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        write_recording(make_data(frames=3), path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["recording.rrd"]


def test_not_rrd_suffix(tmp_path, data):
    with pytest.raises(ConfigError, match="rec.txt"):
        write_recording(data, tmp_path / "rec.txt")
    assert os.listdir(tmp_path) == []


def test_optional_parts_may_be_empty(tmp_path):
    data = make_data(links=(), planned_paths=(), planned_path_patch=(), unreachable_paths=(), executed_path_mm=None)
    chunks = read_chunks(write_recording(data, tmp_path / "recording.rrd"))
    assert ("/world/path/executed", True) in chunks  # from the gun positions
    assert ("/world/unreachable", True) not in chunks
    assert not any(e.startswith("/world/robot/links") for e, _ in chunks)


@pytest.mark.parametrize(
    "override, error, words",
    [
        (dict(film_thickness_mm=np.zeros((3, 5))), ConfigError, "film_thickness_mm shape"),
        (dict(faces=np.array([[0, 1, 99999]])), GeometryError, "faces index"),
        (dict(gun_on=np.zeros(3, bool)), ConfigError, "gun_on shape"),
        (dict(joint_positions_rad=np.zeros((5, 6))), ConfigError, "joint_positions_rad"),
        (dict(tolerance=1.5), ConfigError, "tolerance"),
        (dict(planned_path_patch=(0,)), ConfigError, "planned_path_patch"),
        (dict(gun_quaternions_xyzw=np.zeros((400, 4))), ConfigError, "gun_quaternions_xyzw"),
        (dict(times_s=np.linspace(10, 0, 400)), ConfigError, "times_s"),
    ],
)
def test_bad_input_names_the_field(override, error, words):
    with pytest.raises(error, match=words):
        make_data(**override)


def test_bad_link_input():
    with pytest.raises(ConfigError, match="half_sizes_mm"):
        BoxShape([1.0, -1.0, 1.0])
    with pytest.raises(ConfigError, match="radius_mm"):
        CylinderShape(0.0, 10.0)
    with pytest.raises(ConfigError, match="link name"):
        LinkTrack("a/b", BoxShape([1, 1, 1]), np.zeros((400, 3)), np.tile([0, 0, 0, 1.0], (400, 1)))
    bad = LinkTrack("arm", BoxShape([1, 1, 1]), np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)))
    with pytest.raises(ConfigError, match="link 'arm'"):
        make_data(links=(bad,))


def test_vertex_areas_sum_to_mesh_area():
    v, f = panel(11, 6, size=(100.0, 50.0))
    v[:, 2] = 0.0  # flat: area is 100 x 50
    assert vertex_areas(v, f).sum() == pytest.approx(5000.0)


def test_film_statistics_closed_form():
    w = np.array([1.0, 1.0, 2.0])
    th = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.5, 1.05, 1.5]])
    mean, within = film_statistics(th, w, target_mm=1.0, tolerance=0.1)
    np.testing.assert_allclose(mean, [0.0, 1.0, (0.5 + 1.05 + 3.0) / 4])
    np.testing.assert_allclose(within, [0.0, 1.0, 0.25])


def test_frame_indices():
    assert frame_indices(5, 200).tolist() == [0, 1, 2, 3, 4]
    idx = frame_indices(1000, 200)
    assert len(idx) == 200 and idx[0] == 0 and idx[-1] == 999 and np.all(np.diff(idx) > 0)
    assert frame_indices(1000, 1).tolist() == [999]
    with pytest.raises(ConfigError):
        frame_indices(10, 0)


def test_pack_and_patch_colours():
    assert int(pack_rgba(np.array([0x12, 0x34, 0x56, 0x78], dtype=np.uint8))) == 0x12345678
    c = patch_colors(np.arange(20))
    assert len({tuple(x) for x in c}) == 20
    assert tuple(patch_colors([-1])[0]) == (150, 150, 150, 255)


def test_rerun_cli_verifies_the_file(written):
    """The rerun CLI's own loader accepts the file (an independent reader of the format)."""
    import subprocess

    from opl.commands.view import rerun_command

    path, _ = written
    result = subprocess.run([*rerun_command(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def _chunk_summary(path):
    """{(entity, static): rows} and the film's colour rows of a recording, to compare two files."""
    chunks = read_chunks(path)
    return ({key: num_rows(b) for key, b in chunks.items()},
            np.array(column(chunks[("/world/part", False)], "Mesh3D:vertex_colors"), dtype=np.uint32))


def test_two_step_writer_gives_the_recording_of_one_call(tmp_path, data):
    """A recording started without its film (as `opl run`'s helper does once the motion is executed) and
    finished with it holds what write_recording writes."""
    from dataclasses import replace

    whole = write_recording(data, tmp_path / "whole.rrd")
    bare = replace(data, film_times_s=None, film_thickness_mm=None)
    assert not bare.has_film and data.has_film
    writer = recording.RecordingWriter(tmp_path / "steps.rrd", bare)
    assert (tmp_path / "steps.rrd").exists()  # streaming into the caller's (temporary) file
    path = writer.finish(data.film_times_s, data.film_thickness_mm)
    rows, colours = _chunk_summary(path)
    want_rows, want_colours = _chunk_summary(whole)
    assert rows == want_rows
    np.testing.assert_array_equal(colours, want_colours)


def test_writer_discard_removes_its_file_and_a_bare_recording_cannot_be_written(tmp_path, data):
    from dataclasses import replace

    bare = replace(data, film_times_s=None, film_thickness_mm=None)
    writer = recording.RecordingWriter(tmp_path / "a.rrd.tmp", bare)
    writer.discard()
    assert os.listdir(tmp_path) == []
    with pytest.raises(ConfigError, match="no film"):
        write_recording(bare, tmp_path / "recording.rrd")
    failing = recording.RecordingWriter(tmp_path / "b.rrd.tmp", bare)
    with pytest.raises(ConfigError, match="film_thickness_mm shape"):
        failing.finish(data.film_times_s, data.film_thickness_mm[:, :5])
    assert os.listdir(tmp_path) == [], "a failed finish removes the file"


@pytest.mark.parametrize(
    "override, words",
    [
        (dict(film_thickness_mm=None), "give both or neither"),
        (dict(film_times_s=None, film_thickness_mm=None, face_film_mm=np.zeros((12, 1102))), "face_film_mm without"),
    ],
)
def test_film_comes_whole_or_not_at_all(override, words):
    with pytest.raises(ConfigError, match=words):
        make_data(**override)
