import subprocess
import sys

import pytest

from opl.cli import main
from opl.commands import view
from opl.errors import ConfigError


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="nothere.rrd"):
        view.viewer_command(tmp_path / "nothere.rrd")


def test_not_an_rrd(tmp_path):
    p = tmp_path / "film.csv"
    p.write_text("x")
    with pytest.raises(ConfigError, match="film.csv"):
        view.viewer_command(p)


def test_cli_reports_one_line_and_exit_2(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nothere.rrd")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothere.rrd" in err


def test_commands(tmp_path):
    p = tmp_path / "recording.rrd"
    p.write_bytes(b"")
    native = view.viewer_command(p)
    assert native[-1] == str(p) and "--web-viewer" not in native
    web = view.viewer_command(p, web=True, port=9876)
    i = web.index("--bind")
    assert web[i + 1] == "127.0.0.1" and "--web-viewer" in web and web[-1] == "9876"
    with pytest.raises(ConfigError, match="--port"):
        view.viewer_command(p, port=9876)


def test_rerun_cli_is_found():
    cmd = view.rerun_command()
    assert cmd[0].endswith("rerun") or cmd[1:] == ["-m", "rerun"]
    assert subprocess.run([*cmd, "--version"], capture_output=True, timeout=60).returncode == 0


def test_run_starts_the_viewer(tmp_path, monkeypatch):
    p = tmp_path / "recording.rrd"
    p.write_bytes(b"")
    seen = {}

    def fake_run(cmd, check):
        seen["cmd"] = cmd
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(view.subprocess, "run", fake_run)
    assert main(["view", str(p), "--web"]) == 0
    assert seen["cmd"][1:] == [str(p), "--web-viewer", "--bind", "127.0.0.1"] or seen["cmd"][0] == sys.executable
