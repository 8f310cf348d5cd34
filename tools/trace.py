"""Print an OPL_TRACE file as a timeline: one row per span, indented by process, times in seconds from the
first span, and how busy each process was.

    OPL_TRACE=/tmp/run.trace opl run scenes/chair.toml && python tools/trace.py /tmp/run.trace [--min-s 0.02]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from opl.trace import read  # noqa: E402


def busy_s(spans) -> float:
    """Seconds covered by the union of (start, end) spans."""
    total, end = 0.0, float("-inf")
    for _, a, b, _ in sorted(spans, key=lambda s: s[1]):
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trace", help="the file OPL_TRACE named")
    ap.add_argument("--min-s", type=float, default=0.02, help="hide calls shorter than this (stages always shown)")
    args = ap.parse_args(argv)
    try:
        spans = read(args.trace)
    except OSError as exc:
        print(f"{args.trace}: {exc.strerror}", file=sys.stderr)
        return 2
    if not spans:
        print(f"{args.trace}: no spans", file=sys.stderr)
        return 2
    t0 = min(s[1] for s in spans)
    pids = list(dict.fromkeys(s[0] for s in spans))
    print(f"{'start_s':>8} {'end_s':>7} {'took_s':>6}  process {' / '.join(map(str, pids))}")
    for pid, a, b, label in spans:
        if b - a >= args.min_s or label.startswith("stage "):
            print(f"{a - t0:8.2f} {b - t0:7.2f} {b - a:6.2f}  {'    ' * pids.index(pid)}{label}")
    end = max(s[2] for s in spans) - t0
    for pid in pids:
        calls = [s for s in spans if s[0] == pid and not s[3].startswith("stage ")]
        print(f"process {pid}: calls cover {busy_s(calls):.2f} s of {end:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
