#!/usr/bin/env bash
# Install the locked dependencies and OPL itself (editable) into the virtual environment $1.
# Every package comes pinned and hashed from tools/requirements.lock (--no-deps: nothing outside the lock
# gets in); OPL is built by the locked flit_core, without an isolated build environment that would fetch
# an unpinned backend. Extra package indexes from pip's configuration are not consulted: the lock's
# packages come from the main index (a second index could serve another file under the same name, and a
# local one that lacks a package makes pip warn once per package).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$1"
export PIP_EXTRA_INDEX_URL=" " PIP_DISABLE_PIP_VERSION_CHECK=1
"$venv/bin/python" -m pip install --require-hashes --no-deps \
  -r "$root/tools/requirements.lock"
"$venv/bin/python" -m pip install --no-deps --no-build-isolation -e "$root"
