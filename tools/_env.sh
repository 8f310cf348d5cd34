# Sourced by tools/demo and tools/test: create or refresh .venv/ at the repository root from the lock,
# only when it is missing or the lock or pyproject.toml changed since the last install (a stamp file
# holds their hash). OPL_VENV names another environment (tools/test --latest uses one of its own).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${OPL_VENV:-$root/.venv}"
lock="$root/tools/requirements.lock"
stamp="$venv/.opl-lock.sha256"
python="${PYTHON:-python3}"
want="$(cat "$lock" "$root/pyproject.toml" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "opl: setting up $venv from tools/requirements.lock (first run or the lock changed) ..." >&2
  [ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
  "$root/tools/_install.sh" "$venv" >&2
  echo "$want" > "$stamp"
fi
# Byte-compile the package (only files changed since their .pyc): the editable install leaves opl/ to be
# compiled on import, and where PYTHONDONTWRITEBYTECODE is set (this project's machines) every `opl`
# process would compile all of it again. Python checks each .pyc against its source, so a stale one is
# never used.
"$venv/bin/python" -m compileall -q "$root/opl" >/dev/null || true
export PATH="$venv/bin:$PATH"
export MPLBACKEND=Agg
cd "$root"
