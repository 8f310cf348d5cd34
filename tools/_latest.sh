#!/usr/bin/env bash
# tools/test --latest: install the newest versions inside pyproject.toml's ranges into a fresh
# .venv-latest/, list how they differ from tools/requirements.lock, and run the suite with them (less the
# tests that hold the environment to the lock). The lock is only read.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv-latest"
echo "opl: setting up $venv with the newest versions pyproject.toml allows ..." >&2
rm -rf "$venv"
"${PYTHON:-python3}" -m venv "$venv" || exit 2
export PIP_EXTRA_INDEX_URL=" " PIP_DISABLE_PIP_VERSION_CHECK=1
"$venv/bin/python" -m pip install --quiet --upgrade pip flit_core >&2 || exit 2
"$venv/bin/python" -m pip install --quiet --upgrade --no-build-isolation -e "$root[test]" >&2 || exit 2
"$venv/bin/python" -m compileall -q "$root/opl" >/dev/null || true
cd "$root"
echo "== versions that differ from tools/requirements.lock"
"$venv/bin/python" tools/lock_check.py --report
export PATH="$venv/bin:$PATH" MPLBACKEND=Agg OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}" \
  OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
echo "== the suite with them"
"$venv/bin/python" -m pytest -n 2 -q -m "not lock" "$@"
rc=$?
if [ $rc -eq 0 ]; then
  echo "tools/test --latest: the suite passes with the newest versions (the lock is unchanged)"
else
  echo "tools/test --latest: the suite FAILS with the newest versions (pytest exit $rc; the lock is unchanged)"
fi
exit $rc
