"""A helper process for the second core: `Helper` forks one process early and runs calls there.

`opl run` is a chain of stages, most of them single-threaded numpy, on a machine with two cores. The
helper takes the independent pieces of a stage (a patch's rasters, a stroke's tilted variants, half of the
film) while this process works on the rest, and warms the imports that only the outputs need (rerun,
matplotlib) while this process plans.

Rules that keep it safe and the results the same with or without it:
- fork only while this process runs a single thread (before Embree starts its thread pool on the first
  ray cast): `Helper.start` otherwise returns a serial Helper, so a library caller or a test process
  that has cast rays gets the serial path instead of a child that could deadlock;
- every piece is a plain function of its arguments, so whichever process runs it returns the same value,
  and callers split the work into the same pieces whether a helper exists or not;
- large values the pieces share (the part, its surface tree) are sent once with `share` and named by a
  `Ref` afterwards; the helper runs calls in the order they were submitted;
- big arrays (>= BIG_ARRAY_BYTES) cross as files in /dev/shm (through the pipe where it is full);
- a helper that dies leaves its pieces to this process (`Task.result`), so a run never fails for it.
"""

from __future__ import annotations

import io
import os
import pickle
import shutil
import sys
import tempfile
import threading
import time
import types
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from opl import trace
from opl.trace import span

#: Arrays of at least this many bytes travel between the processes as files in shared memory
#: (/dev/shm), not through the pipe, which copies them through the kernel several times.
BIG_ARRAY_BYTES = 1 << 20

#: Name start of a helper's folder for big arrays, followed by the owning process id.
FOLDER_PREFIX = "opl-helper-"

_SHARED: dict[str, Any] = {}  # in the helper: the values `Helper.share` sent
_FOLDER: list[str] = []  # in the helper: where its big arrays go (the folder of the Helper it serves)


class _Packer(pickle.Pickler):
    """Pickles with every big plain ndarray written to a file of its own in `folder` (named in the pickle)."""

    def __init__(self, file, folder: str) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.folder, self.files = folder, []

    def persistent_id(self, obj):
        if type(obj) is np.ndarray and obj.nbytes >= BIG_ARRAY_BYTES and not obj.dtype.hasobject:
            try:
                fd, path = tempfile.mkstemp(dir=self.folder, suffix=".bin")
            except OSError:
                return None  # no room or no folder: the array goes through the pipe instead
            try:
                with os.fdopen(fd, "wb") as fh:
                    np.ascontiguousarray(obj).tofile(fh)
            except OSError:  # a full /dev/shm (a container's is often 64 MB): through the pipe
                os.unlink(path)
                return None
            self.files.append(path)
            return ("array", path, obj.dtype.str, obj.shape)
        return None


class _Unpacker(pickle.Unpickler):
    def persistent_load(self, pid):
        _, path, dtype, shape = pid
        try:
            return np.fromfile(path, dtype=np.dtype(dtype)).reshape(shape)
        finally:
            os.unlink(path)


def _pack(value, folder: str) -> tuple[bytes, list[str]]:
    buffer = io.BytesIO()
    packer = _Packer(buffer, folder)
    packer.dump(value)
    return buffer.getvalue(), packer.files


def _unpack(data: bytes):
    return _Unpacker(io.BytesIO(data)).load()


@dataclass(frozen=True)
class Ref:
    """Names a value sent with `Helper.share` (resolved to the value in either process)."""

    key: str


@dataclass(frozen=True)
class _Failed:
    """What a `share_call` left under its key when building the value raised: later calls that name the
    key raise that error, as raised."""

    error: BaseException


def _resolve(values, shared: dict[str, Any]):
    out = [shared[v.key] if isinstance(v, Ref) else v for v in values]
    for value in out:
        if isinstance(value, _Failed):
            raise value.error
    return out


def _identity(value):
    return value


def _apply(item, fn: Callable, *args, **kwargs):
    """fn(item, *args, **kwargs): `Helper.map` of a callable object sent once (fn arrives resolved)."""
    return fn(item, *args, **kwargs)


def _name(fn: Callable) -> str:
    return getattr(fn, "__name__", type(fn).__name__)


def _call(fn: Callable, packed: bytes) -> bytes:
    start = time.time()
    args, kwargs = _unpack(packed)
    try:
        kwargs = dict(zip(kwargs, _resolve(kwargs.values(), _SHARED)))
        return _pack(fn(*_resolve(args, _SHARED), **kwargs), _FOLDER[0])[0]
    finally:
        trace.record(f"helper {_name(args[1])} (kept as {args[0]})" if fn is _keep_call else f"helper {_name(fn)}",
                     start)


def _store(key: str, packed: bytes) -> None:
    with span(f"helper receives {key}"):
        _SHARED[key] = _unpack(packed)


def _keep_call(key: str, fn: Callable, *args):
    _SHARED[key] = fn(*args)
    return _SHARED[key]


def _drop(key: str, fn: Callable | None) -> None:
    value = _SHARED.pop(key, None)
    if fn is not None and value is not None:
        fn(value)


def _serve(folder: str, parent_pid: int) -> None:
    _FOLDER[:] = [folder]
    _die_with(parent_pid)


def _die_with(parent_pid: int) -> None:
    """In the helper: have the kernel kill it when its parent dies (Linux's PR_SET_PDEATHSIG), so that an
    `opl run` killed from outside (a batch system's SIGKILL) leaves no orphan holding its memory. The
    pool's pipes cannot tell it: a forked child holds their parent's ends too."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os._exit(1)


def _store_call(key: str, fn: Callable, packed: bytes) -> None:
    with span(f"helper {_name(fn)}"):
        try:
            _SHARED[key] = fn(*_resolve(_unpack(packed), _SHARED))
        except Exception as exc:  # noqa: BLE001 - raised again by the calls that use the value
            _SHARED[key] = _Failed(exc)


def _warm(modules: Sequence[str]) -> None:
    import importlib

    os.environ.setdefault("MPLBACKEND", "Agg")
    with span(f"helper imports {' '.join(modules)}"):
        for name in modules:
            try:
                importlib.import_module(name)
            except ImportError:
                pass  # whoever needs it reports the problem


def _remove_stale_folders(root: str) -> None:
    """Remove the big-array folders of helpers whose process is gone (a run killed before its clean-up)."""
    try:
        names = os.listdir(root)
    except OSError:
        return
    for name in names:
        if not name.startswith(FOLDER_PREFIX):
            continue
        pid = name[len(FOLDER_PREFIX):].split("-", 1)[0]
        if pid.isdigit() and not alive(int(pid)):
            shutil.rmtree(os.path.join(root, name), ignore_errors=True)


def alive(pid: int) -> bool:
    """True if a process with this id runs (someone else's included)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # someone else's process
        return True
    return True


def fork_is_safe() -> bool:
    """True while this process runs one thread only: no Embree (TBB) pool, BLAS pool or other thread
    that a forked child could inherit in the middle of holding a lock. (Embree starts its pool on the
    first ray cast, not on import.)"""
    import threading

    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:  # no procfs: Python's own threads at least
        return threading.active_count() == 1


class Helper:
    """One forked helper process (see the module docstring), from `Helper.start()`; `Helper()` is the
    serial stand-in, which runs every call here, in order."""

    def __init__(self, pool=None, folder: str | None = None) -> None:
        self._pool, self._folder = pool, folder
        self._local: dict[str, Any] = {}
        self._later: list[tuple[Callable, tuple]] = []  # calls for the helper's next idle stretch
        self._tail: Future | None = None  # the last call sent to the helper
        self.broken = pool is None  # no helper process: every call runs here, in order

    def _send(self, fn: Callable, *args) -> Future:
        """Queue fn(*args) in the helper; the helper runs its calls in order, so the last one sent
        (`_tail`) ends when the helper is free."""
        future = self._pool.submit(fn, *args)
        self._tail = future
        return future

    @property
    def parallel(self) -> bool:
        """True while a helper process takes calls."""
        return not self.broken

    @classmethod
    def start(cls) -> "Helper":
        """A helper process, or a serial Helper (every call run here) where one would not help or not be
        safe: one core, no fork, more than one thread running here (`fork_is_safe`), or OPL_HELPER=0 in
        the environment."""
        import multiprocessing as mp

        if os.environ.get("OPL_HELPER", "1") == "0" or (os.cpu_count() or 1) < 2:
            return cls()
        if "fork" not in mp.get_all_start_methods() or not fork_is_safe():
            return cls()
        return cls._fork()

    @classmethod
    def _fork(cls) -> "Helper":
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        sys.stdout.flush()  # else the child would print this process's buffered text again
        sys.stderr.flush()
        root = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
        _remove_stale_folders(root)
        folder = tempfile.mkdtemp(prefix=f"{FOLDER_PREFIX}{os.getpid()}-", dir=root)
        pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("fork"))
        helper = cls(pool, folder)
        helper._pool.submit(_serve, folder, os.getpid())  # forks now, before this process goes on
        return helper

    def warm(self, modules: Sequence[str], now: bool = False) -> None:
        """Have the helper import these modules in its next idle stretch (`idle`), or now: after the
        calls it has (a helper that will be idle until then)."""
        if not self.broken:
            if now:
                self._send(_warm, tuple(modules))
            else:
                self._later.append((_warm, (tuple(modules),)))

    def idle(self) -> None:
        """Say that the helper will have nothing to do for a while (this process is on serial work): it
        runs the calls queued for such a stretch (`warm`)."""
        while self._later and not self.broken:
            fn, args = self._later.pop(0)
            self._send(fn, *args)

    def share(self, key: str, value) -> Ref:
        """Send value to the helper once, to be named by the returned Ref in later calls."""
        self._local[key] = value
        if not self.broken:
            self._send(_store, key, _pack(value, self._folder)[0])
        return Ref(key)

    def share_call(self, key: str, fn: Callable, *args, here=None) -> Ref:
        """Like `share`, but the helper builds the value itself as fn(*args) (for values that do not
        pickle, such as a PyBullet client), in call order; here: this process's value, if it has one
        already (else it is built here too, when first needed)."""
        self._local[key] = _Lazy(fn, args) if here is None else here
        if not self.broken:
            self._send(_store_call, key, fn, _pack(args, self._folder)[0])
        return Ref(key)

    def keep(self, key: str, fn: Callable, *args) -> "Task":
        """Compute fn(*args) in the helper (in call order) and keep it there under key, for later calls
        to name by Ref(key); the returned Task's result brings it here too (without a helper process it
        is computed here, when first asked for)."""
        if self.broken:
            self._local[key] = _Lazy(fn, args)
            return Task(self, self.local, (key,), {}, None, [])
        task = self.submit(_keep_call, key, fn, *args)
        task._keeps = key
        return task

    def fetch(self, key: str):
        """The value kept under key (`share_call`, `keep`): the helper's, sent here (in call order), or
        this process's own where there is no helper."""
        return self.submit(_identity, Ref(key)).result()

    def drop(self, key: str, fn: Callable | None = None) -> None:
        """Forget key in both processes; where the value was built, fn(value) is called on it first (in
        the helper in call order, after whatever builds it). Waits for the helper; a helper that is gone
        is not an error."""
        value = self._local.pop(key, None)
        if fn is not None and value is not None and not isinstance(value, _Lazy):
            fn(value)
        if not self.broken:
            try:
                self._send(_drop, key, fn).result()
            except BaseException:  # noqa: BLE001 - the helper died or was shut down (or Ctrl-C reached it
                pass  # while it dropped the value): nothing left to drop

    def set_local(self, key: str, value) -> None:
        """This process's value for a key the helper builds for itself (`share_call` without `here`)."""
        self._local[key] = value

    def local(self, key: str):
        value = self._local[key]
        if isinstance(value, _Lazy):
            value = self._local[key] = value.fn(*_resolve(value.args, self._local))
        return value

    def _here(self, fn: Callable, args: tuple, kwargs: dict):
        with span(_name(fn)):
            values = {v.key: self.local(v.key) for v in (*args, *kwargs.values()) if isinstance(v, Ref)}
            kwargs = dict(zip(kwargs, _resolve(kwargs.values(), values)))
            return fn(*_resolve(args, values), **kwargs)

    def submit(self, fn: Callable, *args, **kwargs) -> "Task":
        """Run fn(*args, **kwargs) in the helper (Refs resolved there); `result` of the returned Task."""
        future, files = None, []
        if not self.broken:
            packed, files = _pack((args, kwargs), self._folder)
            try:
                future = self._send(_call, fn, packed)
            except RuntimeError:  # the pool is broken or shut down
                self.broken = True
        return Task(self, fn, args, kwargs, future, files)

    def map(self, fn: Callable, items: Sequence, *args, **kwargs) -> list:
        """[fn(item, *args, **kwargs) for item in items], shared out: the helper and this process each take
        the next unclaimed item, in order, whenever they are free (the helper gets its first one when the
        calls it already has are done, and its next one as its last one returns), so each item runs once.
        Put the costly items first."""
        n = len(items)
        if self.broken or n < 2:
            return [self._here(fn, (item, *args), kwargs) for item in items]
        if not isinstance(fn, types.FunctionType):  # a callable object (a stage's bound problem): sent once
            args, fn = (self._sent_once(fn), *args), _apply
        lock = threading.RLock()  # a claim and the helper's record of it are one step (see the end)
        cursor = [0]  # items from cursor[0] on are unclaimed
        theirs: dict[int, Task] = {}

        def claim() -> int | None:
            with lock:
                if cursor[0] >= n:
                    return None
                cursor[0] += 1
                return cursor[0] - 1

        def hand_over(_done=None) -> None:  # also from the pool's thread, as the helper's last call ends
            with lock:
                i = claim()
                if i is None:
                    return
                task = theirs[i] = self.submit(fn, items[i], *args, **kwargs)
            if task._future is not None:
                task._future.add_done_callback(hand_over)

        out: list = [None] * n
        mine = claim()  # this process starts on the first (costliest) item, the helper on the next one
        busy = self._tail  # once it is free: an item queued behind other work would wait there
        if busy is not None and not busy.done():  # while this process could have done it
            busy.add_done_callback(hand_over)
        else:
            hand_over()
        while mine is not None:
            out[mine] = self._here(fn, (items[mine], *args), kwargs)
            mine = claim()
        with lock:  # every item is claimed now: those the helper claimed are all in `theirs`
            pending = list(theirs.items())
        for i, task in pending:
            out[i] = task.result()
        return out

    def _sent_once(self, fn) -> Ref:
        """A Ref to a callable object `map` was given, shared with the helper the first time it is seen (so
        a stage can hand map the same bound problem generation after generation without it crossing each
        time; such an object must not change once given)."""
        key = f"map.callable.{id(fn)}"
        if self._local.get(key) is not fn:
            self.share(key, fn)
        return Ref(key)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool, self.broken = None, True
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
            self._folder = None

    def __enter__(self) -> "Helper":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class _Lazy:
    fn: Callable
    args: tuple


class Task:
    """A call handed to the helper; `result()` waits for it, or runs it here where the helper could not."""

    def __init__(self, helper: Helper, fn: Callable, args: tuple, kwargs: dict, future: Future | None,
                 files: list[str]) -> None:
        self._helper, self._fn, self._args, self._kwargs, self._future = helper, fn, args, kwargs, future
        self._files = files  # the big arguments' files, which the helper removes when it reads them
        self._keeps: str | None = None  # `Helper.keep`'s key: the result is kept here too
        self.taken = False

    @property
    def ref(self) -> Ref | None:
        """For a `Helper.keep` task, a Ref to the kept value (for later calls to name); else None."""
        return None if self._keeps is None else Ref(self._keeps)

    def take(self) -> bool:
        """Claim the call for this process if the helper has not started it (then `result` runs it here)."""
        if self._future is None or self._future.cancel():
            self._future, self.taken = None, True
            for path in self._files:
                os.unlink(path)
        return self.taken

    def result(self):
        value = self._result()
        if self._keeps is not None:
            self._helper._local[self._keeps] = value
        return value

    def _result(self):
        if self._future is not None:
            from concurrent.futures.process import BrokenProcessPool

            try:
                return _unpack(self._future.result())
            except BrokenProcessPool:  # the helper died: this process does its share
                self._helper.broken = True
        return self._helper._here(self._fn, self._args, self._kwargs)
