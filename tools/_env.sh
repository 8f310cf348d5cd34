# Sourced by tools/demo and tools/test: create or refresh .venv/ at the repository root, only when it is
# missing or pyproject.toml changed since the last install (a stamp file holds the file's hash).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.opl-pyproject.sha256"
python="${PYTHON:-python3}"
want="$(sha256sum "$root/pyproject.toml" | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "opl: setting up $venv (first run or pyproject.toml changed) ..." >&2
  [ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip >&2
  "$venv/bin/python" -m pip install --quiet -e "$root[test]" >&2
  echo "$want" > "$stamp"
fi
# Byte-compile the package (only files changed since their .pyc): the editable install leaves opl/ to be
# compiled on import, and where PYTHONDONTWRITEBYTECODE is set (this project's machines) every `opl`
# process would compile all of it again, about 0.1 s of each start-up. Python checks each .pyc against its
# source, so a stale one is never used.
"$venv/bin/python" -m compileall -q "$root/opl" >/dev/null || true
export PATH="$venv/bin:$PATH"
export MPLBACKEND=Agg
cd "$root"
