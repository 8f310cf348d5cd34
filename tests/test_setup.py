"""The set-up: the environment is the lock's, the first run is quiet, `opl --version` names what computes.

The tests marked `lock` hold the running environment to tools/requirements.lock; `tools/test --latest`
deselects them, since there the environment differs from the lock on purpose."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import sysconfig
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _lock_check():
    spec = importlib.util.spec_from_file_location("lock_check", ROOT / "tools" / "lock_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_lock_parser_reads_pins_and_markers(tmp_path):
    lock = tmp_path / "requirements.lock"
    lock.write_text(
        "# a comment\n"
        "numpy==2.4.6 ; python_full_version >= '3.0' \\\n"
        "    --hash=sha256:00\n"
        "    # via opl\n"
        "Foo_Bar==1.0 \\\n"
        "    --hash=sha256:11\n"
        "colorama==0.4.6 ; sys_platform == 'no-such-platform' \\\n"
        "    --hash=sha256:22\n")
    assert _lock_check().locked_versions(lock) == {"numpy": "2.4.6", "foo-bar": "1.0"}


@pytest.mark.lock
def test_the_environment_is_the_lock():
    lock = _lock_check()
    locked = lock.locked_versions()
    assert {"numpy", "scipy", "trimesh", "pybullet", "rerun-sdk", "toppra", "ruckig", "flit-core"} <= set(locked)
    assert lock.differences() == []


@pytest.mark.lock
def test_version_names_opl_and_the_locked_libraries():
    out = subprocess.run([sys.executable, "-m", "opl.cli", "--version"], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert out[0] == f"opl {project['version']}"
    locked = _lock_check().locked_versions()
    names = ["numpy", "scipy", "trimesh", "pybullet", "rerun-sdk", "toppra", "ruckig", "embreex", "cascadio"]
    assert [line.split()[0] for line in out[1:]] == names
    for line in out[1:]:
        name, version = line.split(maxsplit=1)
        assert version == locked.get(name, "not installed"), line


@pytest.mark.lock
@pytest.mark.slow
def test_first_setup_says_what_it_does_and_prints_no_warning(tmp_path):
    """tools/_env.sh's whole set-up into a new environment that sees this one's packages through a .pth
    file: the lock's install step runs for real (finding every pin satisfied), then OPL's own build."""
    scratch = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(scratch)
    purelib = Path(sysconfig.get_paths(vars={"base": str(scratch), "platbase": str(scratch)})["purelib"])
    (purelib / "opl-host.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["OPL_VENV"] = str(scratch)
    run = subprocess.run(["bash", "-c", 'source tools/_env.sh && opl --version'], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    lines = run.stderr.splitlines()  # the set-up's own output; the command's is on stdout
    assert lines[0].startswith(f"opl: setting up {scratch} from tools/requirements.lock")
    noisy = [ln for ln in (run.stdout + run.stderr).splitlines() if re.search(r"warning|deprecat", ln, re.IGNORECASE)]
    assert noisy == []
    assert any(ln.startswith("Successfully installed opl-") for ln in lines)
    assert run.stdout.splitlines()[0].startswith("opl ")
    # a second call finds the stamp and installs nothing
    again = subprocess.run(["bash", "-c", 'source tools/_env.sh && opl --version'], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "setting up" not in again.stderr and "pip" not in again.stderr
