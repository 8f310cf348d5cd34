"""The forked output writers: what the child writes is what the parent would, and a failure surfaces."""

import os

import pytest

from opl import outputs
from opl.atomic import atomic_open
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


def test_a_run_failing_after_its_early_files_leaves_the_old_outputs(small_scene, tmp_path, monkeypatch):
    """trajectory.csv is started once the motion is timed; if the run then fails, the earlier run's file
    stays as it was and no temporary file is left."""
    from opl.cli import main
    from opl.errors import GeometryError
    from opl.robot import execution

    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory.csv").write_text("the earlier run's\n")

    def broken(*args, **kwargs):
        raise GeometryError("simulated failure in the execution")

    started = []
    real = outputs._write_early

    def spy(writer, tmp, *args):
        started.append(tmp.name)
        return real(writer, tmp, *args)

    monkeypatch.setattr(execution, "execute", broken)
    monkeypatch.setattr(outputs, "_write_early", spy)
    monkeypatch.setenv("OPL_HELPER", "0")  # the spy sees the calls made in this process
    assert main(["run", str(small_scene), "--out", str(out), "--no-progress"]) == 2
    assert started and started[0].startswith(".trajectory.csv."), "the early file was written"
    assert sorted(os.listdir(out)) == ["trajectory.csv"]
    assert (out / "trajectory.csv").read_text() == "the earlier run's\n"
