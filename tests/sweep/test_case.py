"""`run_case` on its own, in this process: a case that fails (a bug included) returns a failed outcome
with one line, leaves no marker and raises nothing; a pool worker that dies fails its case only."""

import signal
from pathlib import Path

import pytest

from opl.errors import PlanningError
from opl.sweep.backends import run_local
from opl.sweep.case import CASE_MARKER, load_sweep, plan_cases, run_case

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
