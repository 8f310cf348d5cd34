"""`opl view FILE.rrd`: open the rerun viewer on a recording written by `opl run` / `opl play`.

The native viewer by default; `--web` serves the web viewer from the rerun wheel itself (no network
needed) on 127.0.0.1 only, so the recording is not served to the network.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from opl.errors import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser("view", help="open the rerun viewer on a recording (.rrd)")
    p.add_argument("file", metavar="FILE.rrd", help="a recording written by opl (recording.rrd)")
    p.add_argument(
        "--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead of the native viewer"
    )
    p.add_argument("--port", type=int, default=None, help="web viewer port with --web (default: rerun's, 9090)")
    p.set_defaults(run=run)


def rerun_command() -> list[str]:
    """The rerun CLI: the one beside this Python (the venv's bin), else on PATH, else `python -m rerun`."""
    here = Path(sys.executable).parent / "rerun"
    if here.is_file():
        return [str(here)]
    found = shutil.which("rerun")
    return [found] if found else [sys.executable, "-m", "rerun"]


def viewer_command(file: str | Path, web: bool = False, port: int | None = None) -> list[str]:
    """The command line that opens `file` (checked: an existing .rrd file) in the rerun viewer."""
    path = Path(file)
    if path.suffix.lower() != ".rrd":
        raise ConfigError(f"{path}: not a rerun recording (want a .rrd file)")
    if not path.is_file():
        raise ConfigError(f"{path}: no such recording")
    cmd = [*rerun_command(), str(path)]
    if web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1"]
        if port is not None:
            if not 0 <= port <= 65535:
                raise ConfigError(f"--port {port}: want 0..65535")
            cmd += ["--web-viewer-port", str(port)]
    elif port is not None:
        raise ConfigError("--port only applies with --web")
    return cmd


def run(args) -> int:
    cmd = viewer_command(args.file, web=args.web, port=args.port)
    try:
        return subprocess.run(cmd, check=False).returncode
    except FileNotFoundError as exc:
        raise ConfigError(f"cannot start the rerun viewer ({cmd[0]}): {exc.strerror}") from exc
