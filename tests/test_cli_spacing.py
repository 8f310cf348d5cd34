"""`opl spacing` end to end: JSON fields, the plot, one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

from opl.cli import main


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_json_has_the_promised_fields(capsys):
    code, out, err = run_cli(capsys, "spacing", "--json", "--method", "seed", "--target-mm", "0.8")
    assert code == 0 and err == ""
    data = json.loads(out)
    for key in ("method", "target_mm", "w_mm", "v_mm_s", "sse_mm2", "max_rel_dev"):
        assert key in data
    assert data["method"] == "seed" and data["target_mm"] == 0.8
    assert 130 <= data["w_mm"] <= 260


def test_plot_is_written(tmp_path, capsys):
    png = tmp_path / "film.png"
    code, out, _ = run_cli(capsys, "spacing", "--tolerance", "0.03", "--plot", str(png))
    assert code == 0 and "spacing w" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["film.png"]  # no temporary left behind


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--target-mm", "0"], "--target-mm"),
        (["--tolerance", "1.5"], "--tolerance"),
        (["--v-max-mm-s", "10"], "smallest v_max that works"),
        (["--gun", "airbrush"], "unknown gun preset 'airbrush'"),
        (["--method", "fast"], "--method 'fast'"),
        (["--target-mm", "abc"], "invalid float value"),
    ],
)
def test_nonsense_gives_one_line_and_exit_2(argv, needle, tmp_path):
    png = tmp_path / "x.png"
    proc = subprocess.run(
        [sys.executable, "-m", "opl", "spacing", "--plot", str(png), *argv], capture_output=True, text=True
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr
    assert not png.exists()
