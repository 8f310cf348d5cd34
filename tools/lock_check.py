"""Compare the running environment with tools/requirements.lock.

    python tools/lock_check.py            # exit 1 and name each package that differs from the lock
    python tools/lock_check.py --report   # print the differences, always exit 0 (tools/test --latest)

Only the lock's entries whose environment markers hold here count (the lock is universal: it also pins
what Windows or newer Pythons would get). Reads the lock; never writes it.
"""

from __future__ import annotations

import argparse
import re
import sys
from importlib import metadata
from pathlib import Path

from packaging.markers import Marker
from packaging.utils import canonicalize_name

LOCK = Path(__file__).resolve().parent / "requirements.lock"
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*(?:\\)?$")


def locked_versions(path: Path = LOCK) -> dict[str, str]:
    """{canonical name: version} for every pin in the lock file whose marker holds in this environment."""
    out = {}
    for line in Path(path).read_text().splitlines():
        m = _PIN.match(line.strip())
        if m is None:
            continue
        name, version, marker = m.groups()
        if marker is None or Marker(marker).evaluate():
            out[canonicalize_name(name)] = version
    return out


def differences(path: Path = LOCK) -> list[tuple[str, str, str | None]]:
    """(name, locked version, installed version or None) for each locked package not installed as locked."""
    diff = []
    for name, want in sorted(locked_versions(path).items()):
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = None
        if have != want:
            diff.append((name, want, have))
    return diff


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", action="store_true", help="print the differences and exit 0")
    args = parser.parse_args(argv)
    diff = differences()
    for name, want, have in diff:
        print(f"{name}: locked {want}, installed {have or 'nothing'}")
    if not diff:
        print(f"every one of the {len(locked_versions())} locked packages is installed as locked")
    return 0 if args.report or not diff else 1


if __name__ == "__main__":
    sys.exit(main())
