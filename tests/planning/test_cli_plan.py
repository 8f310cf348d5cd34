"""`opl plan`: outputs, CSV round trip, recording contents, one-line errors."""

import csv
import json

import numpy as np
import pytest

from opl.cli import main
from opl.commands.plan import CSV_COLUMNS, read_toolpath_csv, toolpath_rows
from opl.planning.planner import plan
from opl.scene import load_scene

from .helpers import SCENES


@pytest.mark.slow
def test_plan_writes_csv_json_and_recording(tmp_path, capsys):
    out = tmp_path / "seat-out"
    assert main(["plan", str(SCENES / "seat.toml"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "scene seat" in text and "patches" in text and "strokes" in text
    with open(out / "toolpath.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS
    kinds = {r[1] for r in rows[1:]}
    assert {"approach", "stroke", "turn", "retreat"} <= kinds
    on = [r for r in rows[1:] if r[-1] == "1"]
    assert on and all(r[1] == "stroke" for r in on)
    summary = json.loads((out / "plan.json").read_text())
    assert summary["scene"] == "seat" and summary["strokes"] > 0 and summary["spacing"]["w_mm"] > 0
    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(str(out / "plan.rrd")).stream()}
    assert {"/world/path/planned", "/world/path/moves", "/world/patches/0", "/world/patches/unpainted"} <= paths


def test_csv_round_trip(tmp_path):
    from opl.commands.plan import write_toolpath_csv

    pl = plan(load_scene(SCENES / "panel.toml"))
    path = write_toolpath_csv(tmp_path / "toolpath.csv", pl.toolpath)
    back = read_toolpath_csv(path)
    assert len(back.segments) == len(pl.toolpath.segments)
    for a, b in zip(pl.toolpath.segments, back.segments):
        assert (a.kind, a.patch, a.stroke, a.gun_on) == (b.kind, b.patch, b.stroke, b.gun_on)
        assert np.array_equal(a.positions_mm, b.positions_mm)  # shortest round-trip floats
        assert np.allclose(a.rotations, b.rotations, atol=1e-12)
        assert (np.isnan(a.speed_mm_s) and np.isnan(b.speed_mm_s)) or a.speed_mm_s == b.speed_mm_s
    rows = toolpath_rows(pl.toolpath)
    assert all(float(r[11]) >= 0 for r in rows)  # qw >= 0
    spray = np.array([[float(x) for x in r[12:15]] for r in rows])
    assert np.allclose(np.linalg.norm(spray, axis=1), 1.0)


def test_bad_csv_is_one_clear_error(tmp_path):
    from opl.errors import ConfigError

    p = tmp_path / "toolpath.csv"
    p.write_text(",".join(CSV_COLUMNS) + "\n0,stroke,0,0,0,1,2,3,0,0,0,1,0,0,1,100,x\n")
    with pytest.raises(ConfigError, match="toolpath.csv: line 2"):
        read_toolpath_csv(p)
    p.write_text(",".join(CSV_COLUMNS) + "\n0,spray,0,0,0,1,2,3,0,0,0,1,0,0,1,100,1\n")
    with pytest.raises(ConfigError, match="toolpath.csv: line 2, column kind: 'spray'"):
        read_toolpath_csv(p)


def test_errors_are_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "seat.toml"
    bad.write_text('name = "x"\n[part]\nmesh = "x.obj"\n[planning]\npatchs = 3\n')
    assert main(["plan", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("opl: seat.toml: [planning] patchs: unknown key") and "\n" not in err
    missing = tmp_path / "m.toml"
    missing.write_text('name = "x"\n[part]\nmesh = "nothing.obj"\n')
    assert main(["plan", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert "nothing.obj: mesh file not found" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
