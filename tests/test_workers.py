"""The helper process: each piece run once, by either process, with the same value; shared values and big
arrays cross intact; nothing left in shared memory; a dead helper's pieces run here; errors arrive as
raised."""

import os
import threading

import numpy as np
import pytest

from opl.errors import PlanningError
from opl.workers import BIG_ARRAY_BYTES, Helper, Ref, fork_is_safe


def square_with_pid(x, offset=0):
    return x * x + offset, os.getpid()


def total_of(item, values):
    return item + int(np.sum(values))


def echo(value):
    return value


def fail(message):
    raise PlanningError(message)


def die_unless(pid):
    if os.getpid() != pid:
        os._exit(3)  # the helper dies mid-call
    return "here"


@pytest.fixture
def helper():
    h = Helper._fork()  # pytest's own threads make Helper.start() refuse; these calls cast no rays
    yield h
    h.close()


def test_map_runs_each_item_once_with_the_values_of_a_plain_loop(helper):
    items = list(range(40))
    got = helper.map(square_with_pid, items, offset=1)
    assert [v for v, _ in got] == [x * x + 1 for x in items]
    serial = Helper().map(square_with_pid, items, offset=1)
    assert [v for v, _ in serial] == [v for v, _ in got]
    assert {pid for _, pid in serial} == {os.getpid()}


def test_map_shares_out_work_that_takes_time(helper):
    helper.submit(echo, 0).result()  # the helper is up
    pids = [pid for _, pid in helper.map(_sleepy_pid, list(range(8)))]
    assert set(pids) == {os.getpid(), helper.submit(os.getpid).result()}, "both processes took items"


def _sleepy_pid(x):
    import time

    time.sleep(0.05)
    return x, os.getpid()


def test_map_does_not_wait_for_a_helper_busy_with_other_work(helper):
    """Items are handed to the helper only once the calls it already has are done: here it sleeps for
    1.5 s, so this process does every item, without waiting for it."""
    import time

    busy = helper.submit(time.sleep, 1.5)
    start = time.perf_counter()
    got = helper.map(square_with_pid, list(range(6)))
    assert time.perf_counter() - start < 1.0
    assert [v for v, _ in got] == [x * x for x in range(6)] and {p for _, p in got} == {os.getpid()}
    busy.result()
    assert {p for _, p in helper.map(_sleepy_pid, list(range(8)))} == {os.getpid(), helper.submit(
        os.getpid).result()}, "a free helper takes items again"


def test_shared_values_resolve_in_both_processes(helper):
    ref = helper.share("values", np.arange(10))
    assert isinstance(ref, Ref)
    assert helper.map(total_of, [1, 2, 3], ref) == [46, 47, 48]
    assert Helper().share("values", np.arange(10)) == Ref("values")


def test_share_call_builds_the_value_in_each_process(helper):
    ref = helper.share_call("pid", os.getpid)
    there = helper.submit(echo, ref).result()
    assert there != os.getpid()
    assert helper.local("pid") == os.getpid()
    mine = helper.share_call("given", os.getpid, here="built here")
    assert helper.local("given") == "built here" and isinstance(mine, Ref)


class Closable:
    """A value that says (in a file, as the helper is another process) when it was closed, and where."""

    def __init__(self, path):
        self.path = path

    def close(self):
        with open(self.path, "a") as fh:
            fh.write(f"{os.getpid()}\n")


def close_it(value):
    value.close()


def test_keep_names_its_value_by_ref_and_drop_closes_it_where_it_was_built(helper, tmp_path):
    task = helper.keep("kept", square_with_pid, 7)
    assert task.ref == Ref("kept") and helper.submit(echo, task.ref).result()[0] == 49
    assert helper.submit(echo, 5).ref is None
    log = tmp_path / "closed.txt"
    helper.share_call("thing", Closable, str(log))
    helper.drop("thing", close_it)  # built in the helper only: closed there, waited for
    assert log.read_text().split() != [str(os.getpid())] and len(log.read_text().split()) == 1
    serial = Helper()
    serial.share_call("thing", Closable, str(tmp_path / "never.txt"))
    serial.drop("thing", close_it)  # never built here: nothing to close
    assert not (tmp_path / "never.txt").exists()
    serial.set_local("other", Closable(str(tmp_path / "here.txt")))
    serial.drop("other", close_it)
    assert (tmp_path / "here.txt").read_text().split() == [str(os.getpid())]


def test_fetch_brings_a_kept_value_here_and_a_failed_build_raises_where_it_is_used(helper):
    helper.share_call("squares", np.square, np.arange(4))
    assert np.array_equal(helper.fetch("squares"), [0, 1, 4, 9])
    helper.share_call("broken", fail, "cannot build it")
    with pytest.raises(PlanningError, match="cannot build it"):
        helper.submit(echo, Ref("broken")).result()
    serial = Helper()
    serial.share_call("squares", np.square, np.arange(3))
    assert np.array_equal(serial.fetch("squares"), [0, 1, 4])


def test_big_arrays_cross_bitwise_and_leave_no_files(helper):
    big = np.random.default_rng(1).normal(size=(3, BIG_ARRAY_BYTES // 8 + 7))
    fortran = np.asfortranarray(np.arange(BIG_ARRAY_BYTES // 4, dtype=np.int32).reshape(-1, 4))
    value = {"big": big, "fortran": fortran, "small": np.arange(3), "text": "unit_mm"}
    back = helper.submit(echo, value).result()
    assert back["big"].tobytes() == big.tobytes() and back["big"].shape == big.shape
    assert np.array_equal(back["fortran"], fortran)
    assert back["text"] == "unit_mm" and np.array_equal(back["small"], np.arange(3))
    assert os.listdir(helper._folder) == []


def test_a_taken_task_removes_its_argument_files(helper):
    helper.submit(_sleepy_pid, 0)  # keeps the helper busy while the next calls queue up
    tasks = [helper.submit(echo, np.zeros(BIG_ARRAY_BYTES // 8 + 1)) for _ in range(4)]
    taken = [t for t in tasks if t.take()]
    assert taken, "some calls were still queued"
    for t in tasks:
        assert t.result().shape == (BIG_ARRAY_BYTES // 8 + 1,)
    assert os.listdir(helper._folder) == []
    folder = helper._folder
    helper.close()
    assert not os.path.exists(folder)


def test_errors_arrive_as_raised(helper):
    with pytest.raises(PlanningError, match="patch 3: no raster line"):
        helper.submit(fail, "patch 3: no raster line").result()


def test_a_dead_helper_leaves_its_calls_to_this_process(helper):
    assert helper.submit(die_unless, os.getpid()).result() == "here"
    assert not helper.parallel
    assert helper.map(square_with_pid, [2, 3])[1][0] == 9


def test_start_refuses_to_fork_beside_other_threads(monkeypatch):
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait)
    thread.start()
    try:
        assert not fork_is_safe()
        assert not Helper.start().parallel
    finally:
        stop.set()
        thread.join()
    monkeypatch.setenv("OPL_HELPER", "0")
    assert not Helper.start().parallel


def test_start_removes_the_folders_of_dead_runs(tmp_path, monkeypatch):
    import subprocess
    import sys

    import opl.workers as workers

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = tmp_path / f"{workers.FOLDER_PREFIX}{int(gone.stdout)}-abc"
    live = tmp_path / f"{workers.FOLDER_PREFIX}{os.getpid()}-abc"
    other = tmp_path / "opl-helper-notapid"
    for d in (dead, live, other):
        d.mkdir()
        (d / "x.bin").write_bytes(b"0")
    workers._remove_stale_folders(str(tmp_path))
    assert not dead.exists() and live.exists() and other.exists()


def test_big_arrays_go_through_the_pipe_when_shared_memory_is_full(tmp_path, monkeypatch):
    """A full /dev/shm (a container's is often 64 MB) or a missing folder: the array is pickled inline."""
    import errno

    import opl.workers as workers

    big = np.arange(BIG_ARRAY_BYTES // 8 + 5, dtype=float)

    class Full:
        def tofile(self, fh):
            fh.write(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(workers.np, "ascontiguousarray", lambda a: Full())
    data, files = workers._pack({"big": big}, str(tmp_path))
    assert files == [] and os.listdir(tmp_path) == []
    assert np.array_equal(workers._unpack(data)["big"], big)
    monkeypatch.undo()
    data, files = workers._pack(big, str(tmp_path / "gone"))
    assert files == [] and np.array_equal(workers._unpack(data), big)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads process states from /proc (Linux)")
def test_the_helper_dies_with_its_parent(tmp_path):
    """A parent killed outright (SIGKILL, as a batch system's timeout sends) takes its helper with it."""
    import signal
    import subprocess
    import sys
    import time

    script = ("import os, sys, time\n"
              "from opl.workers import Helper\n"
              "h = Helper._fork()\n"
              "print(h.submit(os.getpid).result(), flush=True)\n"
              "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert child != parent.pid and os.path.exists(f"/proc/{child}")
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(timeout=10)

    def gone():
        try:
            with open(f"/proc/{child}/stat") as fh:
                return fh.read().split(") ")[1].split()[0] == "Z"  # a zombie is dead, waiting for its reaper
        except FileNotFoundError:
            return True

    deadline = time.monotonic() + 10
    while not gone() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert gone(), f"helper {child} outlived its killed parent"


class _Scaled:
    def __init__(self, factor, big):
        self.factor, self.big = factor, big

    def __call__(self, x):
        return x * self.factor + int(self.big.sum()), os.getpid()


def test_map_of_a_callable_object_sends_it_once_and_gives_the_plain_values(helper):
    fn = _Scaled(3, np.ones(BIG_ARRAY_BYTES // 8 + 1))
    expected = [fn(x)[0] for x in range(8)]
    for _ in range(3):  # three "generations": the object crosses the first time only
        assert [v for v, _ in helper.map(fn, list(range(8)))] == expected
    assert sum(k.startswith("map.callable.") for k in helper._local) == 1
