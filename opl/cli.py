"""The `opl` command line. Each subcommand lives in `opl.commands.<name>` with `add_parser` and `run`.

An `OplError` becomes one line on stderr and exit code 2; any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time

#: When the command line started (before the commands' imports): `opl run` reports its whole time from here.
STARTED_S = time.perf_counter()

# One BLAS thread unless the user says otherwise: OPL's matrices are small (the speed fit's least squares,
# 3000 x 40 products), where OpenBLAS's threads cost more CPU than they give back in wall time, and the
# other core is better spent elsewhere. Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def _keep_freed_memory() -> None:
    """Have glibc's malloc keep freed memory for reuse instead of giving it back to the system at once.
    By default every block over 128 kB (rising as it learns) is mmap'ed and unmapped again, so numpy's
    large temporaries fault in fresh pages on every call (system time); blocks up to 32 MiB (glibc's
    ceiling) now come from the heap and up to 1 GiB of free heap is kept. Peak memory is unchanged. Skipped where the user sets MALLOC_* tunables, or off glibc."""
    if any(k.startswith("MALLOC_") for k in os.environ) or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
    mallopt(m_mmap_threshold, 32 << 20)
    mallopt(m_trim_threshold, 1 << 30)
    mallopt(m_top_pad, 64 << 20)


_keep_freed_memory()

from opl.errors import OplError  # noqa: E402

COMMANDS = ("scene", "spacing", "plan", "run", "play", "export", "view", "corner", "calibrate", "sweep")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own usage errors: one line, exit 2
        sys.stderr.write(f"opl: {message}\n")
        raise SystemExit(2)


#: The distributions whose versions decide OPL's numbers, as `opl --version` lists them for a bug report.
VERSIONED = ("numpy", "scipy", "trimesh", "pybullet", "rerun-sdk", "toppra", "ruckig", "embreex", "cascadio")


def version_text() -> str:
    """`opl <version>`, then `<name> <version>` (or `<name> not installed`) for each of VERSIONED."""
    from importlib import metadata

    from opl import __version__

    lines = [f"opl {__version__}"]
    for name in VERSIONED:
        try:
            lines.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            lines.append(f"{name} not installed")
    return "\n".join(lines) + "\n"


class _Version(argparse.Action):
    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="print the versions of opl and of the "
                         "libraries that compute its results, then exit")

    def __call__(self, parser, namespace, values, option_string=None):
        sys.stdout.write(version_text())
        raise SystemExit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="opl", description="Offline programming for spray-painting robots.")
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"opl.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"opl.commands.{name}":
                continue  # command not built yet
            raise
        module.add_parser(sub)
    return parser


def _import_quietly(name: str) -> None:
    """Import a module whose C code prints a banner on import (pybullet prints its build time), with
    the process's stdout and stderr pointed at /dev/null meanwhile, so errors stay one line."""
    if name in sys.modules:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        try:
            importlib.import_module(name)
        except ImportError:
            pass  # the command that needs it reports the problem
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command in ("run", "play"):
        _import_quietly("pybullet")
    try:
        from opl import trace

        trace.start()
        return int(args.run(args) or 0)
    except OplError as exc:
        sys.stderr.write(f"opl: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("opl: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
