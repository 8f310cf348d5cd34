"""`opl export` on bad input: one line on stderr, exit 2, nothing written."""

import shutil
import subprocess
import sys

import pytest

from opl.cli import main


def _fails(capsys, argv, match):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.count("\n") == 1 and match in err, err
    return err


def test_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("hello")
    _fails(capsys, ["export", str(tmp_path), "--out", str(tmp_path / "o")], "no program.json or trajectory.csv")
    _fails(capsys, ["export", str(tmp_path / "missing")], "not a folder")
    assert not (tmp_path / "o").exists()


def test_a_play_folder_has_no_program(small_run_dir, tmp_path, capsys):
    play = tmp_path / "play"
    play.mkdir()
    shutil.copy(small_run_dir / "trajectory.csv", play / "trajectory.csv")  # as an `opl play` input, no program
    _fails(capsys, ["export", str(play)], "no program.json: not the output folder of an `opl run`")
    assert sorted(p.name for p in play.iterdir()) == ["trajectory.csv"]


def test_an_unknown_format_or_option(small_run_dir, tmp_path, capsys):
    _fails(capsys, ["export", str(small_run_dir), "--format", "krl", "--out", str(tmp_path)], "--format 'krl': unknown")
    run = ["export", str(small_run_dir), "--out", str(tmp_path)]
    _fails(capsys, [*run, "--gun-style", "spray"], "--gun-style 'spray'")
    _fails(capsys, [*run, "--gun-signal", "1bad"], "--gun-signal '1bad'")
    assert list(tmp_path.iterdir()) == []


def test_program_and_trajectory_of_different_runs(small_run_dir, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(small_run_dir, run)
    lines = (run / "trajectory.csv").read_text().splitlines(keepends=True)
    (run / "trajectory.csv").write_text("".join(lines[:-5]))
    _fails(capsys, ["export", str(run), "--out", str(tmp_path / "o")], "program.json: rows = ")
    (run / "program.json").write_text("{not json")
    _fails(capsys, ["export", str(run), "--out", str(tmp_path / "o")], "program.json: not JSON")
    assert not (tmp_path / "o").exists()


def test_export_writes_the_module_into_the_run_folder_by_default(small_run_dir, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(small_run_dir, run)
    written_by_run = (run / "small.mod").read_bytes()  # opl run --export rapid
    (run / "small.mod").unlink()
    done = subprocess.run([sys.executable, "-m", "opl", "export", str(run)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (run / "small.mod").read_text().startswith("MODULE small\n")
    assert (run / "small.mod").read_bytes() == written_by_run
    assert sorted(p.name for p in run.iterdir() if p.name.startswith(".")) == []


def test_a_program_json_missing_a_key_or_with_a_bad_value(small_run_dir, tmp_path, capsys):
    import json

    run = tmp_path / "run"
    shutil.copytree(small_run_dir, run)
    data = json.loads((run / "program.json").read_text())
    del data["strokes"][0]["speed_mm_s"]
    (run / "program.json").write_text(json.dumps(data))
    _fails(capsys, ["export", str(run), "--out", str(tmp_path / "o")], "strokes[0]: key 'speed_mm_s' missing")
    data["strokes"][0]["speed_mm_s"] = 300.0
    data["strokes"][1]["waypoints"][2]["quaternion_wxyz"] = [1.0, 1.0, 0.0, 0.0]
    (run / "program.json").write_text(json.dumps(data))
    _fails(capsys, ["export", str(run), "--out", str(tmp_path / "o")], "strokes[1]: quaternion_wxyz at row")
    assert not (tmp_path / "o").exists()
