"""A small sweep on the pipeline tests' flat panel: two standoffs that run and one the scene loader
rejects, run once per test session with the local backend."""

import csv
import importlib.util
from pathlib import Path

import pytest

from opl.cli import main

_PIPELINE = Path(__file__).resolve().parents[1] / "pipeline" / "conftest.py"

SWEEP = """scene = "small.toml"

[grid]
"gun.standoff_mm" = [180.0, 220.0, -5.0]
"""


def write_small_scene(folder: Path, **replace) -> Path:
    """tests/pipeline's 300 x 400 mm panel and its scene (the fastest scene to run)."""
    spec = importlib.util.spec_from_file_location("pipeline_conftest", _PIPELINE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.write_small_scene(folder, **replace)


def write_sweep(folder: Path, text: str = SWEEP) -> Path:
    write_small_scene(folder)
    path = folder / "sweep.toml"
    path.write_text(text)
    return path


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames), list(reader)


@pytest.fixture(scope="session")
def small_sweep(tmp_path_factory) -> Path:
    return write_sweep(tmp_path_factory.mktemp("sweep"))


@pytest.fixture(scope="session")
def local_sweep(small_sweep, tmp_path_factory) -> Path:
    """Output folder of `opl sweep` on the small sweep, local backend, 2 workers."""
    out = tmp_path_factory.mktemp("sweep-out") / "out"
    assert main(["sweep", str(small_sweep), "--out", str(out), "--workers", "2", "--no-progress",
                 "--no-recording"]) == 0
    return out
