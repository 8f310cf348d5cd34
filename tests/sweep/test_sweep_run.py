"""A real small sweep end to end: one row per case with its run's own figures, a failing case as a failed
row (exit 0), every finished case reused on a second sweep, Ctrl-C keeping what is done, and the Ray
backend giving the same figures as the local pool."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from opl.cli import main
from opl.sweep.backends import WORKER_ENV, run_local
from opl.sweep.case import CASE_MARKER

from .conftest import read_csv

pytestmark = pytest.mark.slow

COLUMNS = ["case_id", "scene", "gun.standoff_mm", "status", "error", "within_tolerance_area_fraction",
           "cycle_time_s", "gun_on_time_s", "sprayed_mm3", "transfer_efficiency", "unreachable_strokes_count",
           "wall_s"]
RUN_OUTPUTS = {"coating.csv", "executed.csv", "trajectory.csv", "report.json", "program.json", "film.png",
               "thickness_histogram.png"}


def _mtimes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in sorted((out / "cases").rglob("*"))}


def test_one_row_per_case_with_its_runs_figures(local_sweep):
    columns, rows = read_csv(local_sweep / "sweep.csv")
    assert columns == COLUMNS
    assert [r["gun.standoff_mm"] for r in rows] == ["180.0", "220.0", "-5.0"]
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]
    for row in rows[:2]:
        folder = local_sweep / "cases" / row["case_id"]
        assert RUN_OUTPUTS <= {p.name for p in folder.iterdir()}
        report = json.loads((folder / "report.json").read_text())
        assert report["standoff_mm"] == float(row["gun.standoff_mm"])  # the case ran with its own value
        assert float(row["cycle_time_s"]) == report["cycle_time_s"]
        assert float(row["gun_on_time_s"]) == report["gun_on_time_s"]
        assert float(row["sprayed_mm3"]) == report["paint"]["sprayed_mm3"]
        assert float(row["transfer_efficiency"]) == report["paint"]["transfer_efficiency"]
        assert float(row["within_tolerance_area_fraction"]) == report["thickness"]["within_tolerance_area_fraction"]
        assert int(row["unreachable_strokes_count"]) == len(report["unreachable_strokes"])
        assert report["timing_s"]["processes"] == 1  # no helper inside a case
        marker = json.loads((folder / CASE_MARKER).read_text())
        assert marker["case_id"] == row["case_id"] and float(row["wall_s"]) == marker["wall_s"] > 0
    assert rows[0]["cycle_time_s"] != rows[1]["cycle_time_s"]  # the standoff changed the program
    failed = rows[2]
    assert failed["error"].startswith("small.toml: [gun] standoff_mm = -5"), failed["error"]  # the loader's line
    assert failed["cycle_time_s"] == ""
    assert not (local_sweep / "cases" / failed["case_id"]).exists()
    assert (local_sweep / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(local_sweep.rglob(".*"))  # no temporary file left


def test_a_second_sweep_reuses_every_finished_case(small_sweep, local_sweep, capsys):
    before, csv_before = _mtimes(local_sweep), (local_sweep / "sweep.csv").read_text()
    assert main(["sweep", str(small_sweep), "--out", str(local_sweep), "--no-progress", "--no-recording"]) == 0
    assert "3 cases, 2 finished (2 from an earlier sweep), 1 failed" in capsys.readouterr().out
    assert _mtimes(local_sweep) == before  # no case written again
    assert (local_sweep / "sweep.csv").read_text() == csv_before


def test_workers_start_with_one_blas_thread_and_no_helper():
    keys = list(WORKER_ENV)
    saved = {k: os.environ.get(k) for k in keys}
    got = list(run_local(os.getenv, keys, 2, lambda task, why: why, imports=("numpy",)))
    assert sorted(got) == sorted(WORKER_ENV.values())
    assert {k: os.environ.get(k) for k in keys} == saved  # this process's environment as it was


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_keeps_the_finished_cases_and_the_csv_of_them(small_sweep, local_sweep, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["sweep", str(small_sweep), "--out", str(out), "--workers", "1", "--no-progress", "--no-recording"]
    # Ctrl-C as a terminal sends it: the sweep starts with SIGINT at its default (a test worker may run
    # with it ignored, which a child inherits, and Python then never raises KeyboardInterrupt)
    proc = subprocess.Popen([sys.executable, "-m", "opl.cli", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not list(out.glob(f"cases/*/{CASE_MARKER}")):  # the first case finished, the second running
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "opl: interrupted"
    done = {p.parent.name for p in out.glob(f"cases/*/{CASE_MARKER}")}
    _, rows = read_csv(out / "sweep.csv")
    assert len(done) == 1 and [r["case_id"] for r in rows if r["status"] == "ok"] == sorted(done)
    assert [r["gun.standoff_mm"] for r in rows] == ["180.0", "-5.0"]  # the bad value failed without a run
    assert workers  # the pool's worker (and multiprocessing's resource tracker): gone soon after the sweep
    deadline = time.monotonic() + 15
    while any(_running(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in workers if _running(pid)]
    # run again: the finished case is kept, the rest run, and all is as an uninterrupted sweep's
    (finished,) = done
    kept = {k: v for k, v in _mtimes(out).items() if k.startswith(f"cases/{finished}")}
    assert main(argv) == 0
    assert "(1 from an earlier sweep)" in capsys.readouterr().out
    assert {k: v for k, v in _mtimes(out).items() if k.startswith(f"cases/{finished}")} == kept
    _, rows = read_csv(out / "sweep.csv")
    _, expected = read_csv(local_sweep / "sweep.csv")
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in rows] == \
        [{k: v for k, v in r.items() if k != "wall_s"} for r in expected]


def test_the_ray_backend_gives_the_local_pools_figures(small_sweep, local_sweep, tmp_path):
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "opl.cli", "sweep", str(small_sweep), "--out", str(out), "--backend",
                          "ray", "--workers", "2", "--no-progress", "--no-recording"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    columns, rows = read_csv(out / "sweep.csv")
    _, expected = read_csv(local_sweep / "sweep.csv")
    assert columns == COLUMNS
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in rows] == \
        [{k: v for k, v in r.items() if k != "wall_s"} for r in expected]
    for row in rows[:2]:  # the same film too, not only the same summary
        assert (out / "cases" / row["case_id"] / "coating.csv").read_bytes() == \
            (local_sweep / "cases" / row["case_id"] / "coating.csv").read_bytes()
