"""The forked output writers: what the child writes is what the parent would, and a failure surfaces."""

import os

import pytest

from opl.run import outputs
from opl.io.atomic import atomic_open
from opl.errors import ConfigError


def _writer(path, text):
    def write():
        with atomic_open(path, "w") as fh:
            fh.write(text)
        return {path.name: path}

    return write


def test_child_writes_the_files_and_reports_them(tmp_path):
    job = outputs._ForkedWriters([_writer(tmp_path / "a.txt", "a"), _writer(tmp_path / "b.txt", "b")])
    if (os.cpu_count() or 1) > 1:
        assert job.process is not None
    got = job.join()
    assert got == {"a.txt": tmp_path / "a.txt", "b.txt": tmp_path / "b.txt"}
    assert (tmp_path / "a.txt").read_text() == "a" and (tmp_path / "b.txt").read_text() == "b"


def test_a_failing_writer_is_run_again_here_and_its_error_surfaces(tmp_path):
    calls = []

    def bad():
        calls.append(os.getpid())
        raise ConfigError("bad writer")

    job = outputs._ForkedWriters([_writer(tmp_path / "a.txt", "a"), bad])
    with pytest.raises(ConfigError, match="bad writer"):
        job.join()
    assert calls == [os.getpid()]  # the parent's own try (the child's is not seen here)


def test_a_run_failing_after_its_early_files_leaves_the_old_outputs(small_scene, tmp_path):
    """In a fresh process (with its helper), trajectory.csv is started once the motion is timed; the
    execution then fails: the earlier run's file stays as it was and no temporary file is left."""
    from .conftest import run_patched

    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory.csv").write_text("the earlier run's\n")
    marker = tmp_path / "started.txt"
    done = run_patched(small_scene, out, (
        "import opl.run.outputs as o\n"
        "from opl.errors import GeometryError\n"
        "from opl.robot import execution\n"
        "real = o._write_early\n"
        "def spy(writer, tmp, *args):\n"
        f"    open({str(marker)!r}, 'a').write(tmp.name + '\\n')\n"
        "    return real(writer, tmp, *args)\n"
        "import os, time\n"
        "def broken(*a, **k):  # once the helper has started the early file\n"
        f"    for _ in range(1000):\n"
        f"        if os.path.exists({str(marker)!r}): break\n"
        "        time.sleep(0.01)\n"
        "    raise GeometryError('simulated failure in the execution')\n"
        "o._write_early, execution.execute = spy, broken"))
    assert done.returncode == 2, done.stderr
    assert "simulated failure" in done.stderr and "Traceback" not in done.stderr
    started = marker.read_text().split()
    assert len(started) == 1 and started[0].startswith(".opl-") and started[0].endswith("-trajectory.csv"), \
        "the early file was started (by the helper)"
    assert sorted(os.listdir(out)) == ["trajectory.csv"]
    assert (out / "trajectory.csv").read_text() == "the earlier run's\n"


def test_vertex_film_is_the_area_weighted_mean_of_the_faces_around_each_vertex():
    """Two triangles sharing an edge (vertices 1 and 2), areas 1 and 3, and a lone vertex 4 in no face."""
    from types import SimpleNamespace

    import numpy as np

    samples = SimpleNamespace(vertices_mm=np.zeros((5, 3)), faces=np.array([[0, 1, 2], [1, 3, 2]]),
                              areas_mm2=np.array([1.0, 3.0]))
    frames = np.array([[2.0, 6.0], [0.0, 1.0], [5.0, 5.0]])  # (F, faces)
    got = outputs.vertex_film(samples, frames)
    shared = (frames[:, 0] * 1.0 + frames[:, 1] * 3.0) / 4.0
    want = np.stack([frames[:, 0], shared, shared, frames[:, 1], np.zeros(3)], axis=1)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert got.flags.c_contiguous and got.shape == (3, 5)
    np.testing.assert_allclose(outputs.vertex_film(samples, frames[0]), want[:1], rtol=1e-12)


def test_the_film_picture_looks_from_the_robot_and_from_behind():
    """The robot 1 m towards -x of the part: the first panel's eye is at azimuth 180 deg turned 30 deg
    round, the second opposite; a robot right above the part's centre gets the fixed iso pair."""
    from types import SimpleNamespace

    import numpy as np

    samples = SimpleNamespace(vertices_mm=np.array([[900.0, -100.0, 0.0], [1100.0, 100.0, 300.0]]))
    scene = SimpleNamespace(robot=SimpleNamespace(base_position_mm=(0.0, 0.0, 0.0)))
    robot, behind = outputs.film_view_points(scene, samples)
    assert robot == ("seen from the robot", outputs.PICTURE_ELEVATION_DEG, 180.0 - outputs.PICTURE_TURN_DEG)
    assert behind[0] == "from behind" and behind[2] == pytest.approx(robot[2] + 180.0)
    above = SimpleNamespace(robot=SimpleNamespace(base_position_mm=(1000.0, 0.0, 2000.0)))
    assert outputs.film_view_points(above, samples) == ("iso", "iso_back")


def test_a_new_run_removes_the_temporary_files_of_runs_killed_outright(tmp_path):
    import subprocess
    import sys

    from opl.workers import Helper

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".opl-{int(dead.stdout)}-coating.csv"
    mine = tmp_path / f".opl-{os.getpid()}-coating.csv"
    other = tmp_path / ".opl-notes.txt"
    for p in (stale, mine, other):
        p.write_text("x")
    outputs.OutputFiles(tmp_path, Helper(), robot=None)
    assert not stale.exists() and mine.exists() and other.exists()
