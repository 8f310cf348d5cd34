"""OPL_TRACE: spans appended as lines, read back in start order; nothing written without it."""

import os
import subprocess
import sys
from pathlib import Path

from opl import trace

TOOL = Path(__file__).resolve().parent.parent / "tools" / "trace.py"


def test_spans_are_written_only_when_tracing_and_read_back_in_order(tmp_path, monkeypatch):
    path = tmp_path / "run.trace"
    monkeypatch.delenv(trace.ENV, raising=False)
    with trace.span("not traced"):
        pass
    assert not path.exists()
    monkeypatch.setenv(trace.ENV, str(path))
    trace.record("later", 20.0, 21.5)
    trace.record("stage plan", 10.0, 12.0)
    try:
        with trace.span("failing call"):
            raise ValueError("still traced")
    except ValueError:
        pass
    with open(path, "a") as fh:
        fh.write("123 half a line\n")  # a run killed mid-write
    spans = trace.read(str(path))
    assert [s[3] for s in spans] == ["stage plan", "later", "failing call"]
    assert spans[0] == (os.getpid(), 10.0, 12.0, "stage plan")
    assert spans[2][2] >= spans[2][1]


def test_the_tool_prints_the_timeline_and_each_process_busy_time(tmp_path):
    path = tmp_path / "run.trace"
    path.write_text("1 100.0 103.0 stage plan\n2 100.5 101.5 helper a\n2 101.0 102.0 helper b\n")
    out = subprocess.run([sys.executable, str(TOOL), str(path)], capture_output=True, text=True, check=True).stdout
    assert "stage plan" in out and "    helper b" in out
    assert "process 2: calls cover 1.50 s of 3.00 s" in out  # the union of overlapping spans
    missing = subprocess.run([sys.executable, str(TOOL), str(tmp_path / "none")], capture_output=True, text=True)
    assert missing.returncode == 2 and "none" in missing.stderr and "Traceback" not in missing.stderr


def test_each_command_starts_the_file_afresh_and_a_bad_path_is_one_line(tmp_path):
    path = tmp_path / "run.trace"
    path.write_text("1 1.0 2.0 an earlier run\n")
    env = dict(os.environ, OPL_TRACE=str(path))
    done = subprocess.run([sys.executable, "-m", "opl", "spacing", "--json"], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "an earlier run" not in path.read_text()
    env["OPL_TRACE"] = str(tmp_path / "no" / "such" / "folder" / "t.trace")
    bad = subprocess.run([sys.executable, "-m", "opl", "spacing", "--json"], env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and "OPL_TRACE=" in bad.stderr and "Traceback" not in bad.stderr
