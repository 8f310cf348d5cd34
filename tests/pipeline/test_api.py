"""The README's Python example runs as it is, and `import opl` stays light."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- api-example -->\n```python\n(.*?)```", text, re.DOTALL)
    assert m, "README.md has no api-example block"
    return m.group(1)


@pytest.mark.slow
def test_the_readme_example_runs():
    code = readme_example()
    assert len(code.strip().splitlines()) <= 12
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    m = re.fullmatch(r"(\d+) patches, cycle ([\d.]+) s, ([\d.]+)% of the area within \+-5%\n", run.stdout)
    assert m, run.stdout
    assert int(m.group(1)) >= 1 and float(m.group(2)) > 0 and float(m.group(3)) >= 99.0  # the panel's target


def test_import_opl_is_light_and_names_its_api():
    code = ("import sys, opl; heavy = [m for m in ('numpy', 'pybullet', 'opl.run.pipeline') if m in sys.modules]; "
            "print(heavy, sorted(n for n in opl.__all__))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == ("[] ['OplError', 'RunResult', '__version__', 'load_scene', 'plan', 'replay', "
                           "'run_scene']")
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        import opl

        opl.nothing  # noqa: B018
