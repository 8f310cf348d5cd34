"""`run_case` on its own, in this process: a case that fails (a bug included) returns a failed outcome
with one line, leaves no marker and raises nothing; a pool worker that dies fails its case only."""

import json
import signal
from dataclasses import replace
from pathlib import Path

import pytest

from opl.errors import PlanningError
from opl.sweep.backends import run_local
from opl.sweep.case import CASE_MARKER, finished, load_sweep, plan_cases, run_case

from .conftest import write_sweep


@pytest.fixture
def task(tmp_path):
    path = write_sweep(tmp_path / "in", 'scene = "small.toml"\n[grid]\n"gun.standoff_mm" = [180.0]\n')
    (task,) = plan_cases(load_sweep(path), tmp_path / "out")
    folder = Path(task.case_dir)
    folder.mkdir(parents=True)
    (folder / CASE_MARKER).write_text('{"case_id": "an earlier, interrupted rerun"}\n')
    return task


@pytest.mark.parametrize("error, expected", [
    (PlanningError("plan: part out of reach\n(all 3 strokes)"), "plan: part out of reach (all 3 strokes)"),
    (ZeroDivisionError("float division by zero"), "bug in opl: ZeroDivisionError: float division by zero"),
])
def test_a_failing_case_is_an_outcome_not_an_exception(task, monkeypatch, error, expected):
    import opl.run.pipeline

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(opl.run.pipeline, "run_scene", fail)
    outcome = run_case(task)
    assert (outcome.status, outcome.error, outcome.figures) == ("failed", expected, {})
    assert ("Traceback" in outcome.bug_traceback) == isinstance(error, ZeroDivisionError)
    assert not (Path(task.case_dir) / CASE_MARKER).exists()  # the old marker went first


def test_ctrl_c_in_a_case_goes_through(task, monkeypatch):
    import opl.run.pipeline

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(opl.run.pipeline, "run_scene", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_case(task)


def test_a_worker_that_dies_fails_its_task_only():
    """A task that kills its worker takes the pool down; the tasks it lost run again, each alone, and
    only the one that kills its worker again fails."""
    tasks = [signal.SIGWINCH, signal.SIGKILL, signal.SIGWINCH]  # raise_signal(SIGWINCH): ignored, returns None
    got = list(run_local(signal.raise_signal, tasks, 1, lambda task, why: (task, why), imports=()))
    assert sorted(got, key=str) == sorted([None, None, (signal.SIGKILL, "its worker process died (a crash or out "
                                                                        "of memory)")], key=str)


def _finish(task, recording: bool) -> None:
    folder = Path(task.case_dir)
    report = {"thickness": {"within_tolerance_area_fraction": 0.9}, "cycle_time_s": 10.0, "gun_on_time_s": 8.0,
              "paint": {"sprayed_mm3": 1e5, "transfer_efficiency": 0.6}, "unreachable_strokes": [{}, {}]}
    (folder / "report.json").write_text(json.dumps(report))
    (folder / CASE_MARKER).write_text(json.dumps({"case_id": task.case_id, "recording": recording, "wall_s": 3.5}))


def test_a_case_is_reused_only_where_its_marker_names_it_and_it_has_what_is_wanted(task):
    assert finished(task) is None  # the marker names another case
    _finish(task, recording=False)
    done = finished(task)
    assert (done.status, done.reused, done.wall_s) == ("ok", True, 3.5)
    assert done.figures == {"within_tolerance_area_fraction": 0.9, "cycle_time_s": 10.0, "gun_on_time_s": 8.0,
                            "sprayed_mm3": 1e5, "transfer_efficiency": 0.6, "unreachable_strokes_count": 2}
    assert finished(replace(task, recording=True)) is None  # a recording is wanted now: run it again
    _finish(task, recording=True)
    assert finished(replace(task, recording=False)) is not None  # one with a recording does for one without
    (Path(task.case_dir) / "report.json").unlink()
    assert finished(task) is None  # the marker without the outputs: not finished
