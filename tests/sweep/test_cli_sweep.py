"""A bad sweep file or option: exit code 2, one line naming the file, key or option and its value, and
nothing written (no run starts)."""

import sys

import pytest

from opl.cli import main

from .conftest import write_sweep


def expect_error(capsys, argv, out, *needles):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    _, err = capsys.readouterr()
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert not out.exists()
    return lines[0]


BAD_SWEEPS = [
    ('scene = "small.toml"\n[grid]\n"gun.standoff_mm" = 200.0\n',
     ('sweep.toml: [grid] "gun.standoff_mm" = 200.0 must be a non-empty list',)),
    ('scene = "small.toml"\n[zip]\n"gun.standoff_mm" = [1.0, 2.0]\n"coating.target_mm" = [0.9]\n',
     ("sweep.toml: [zip] lists must be of one length",)),
    ('scene = "nowhere.toml"\n', ('sweep.toml: scene "nowhere.toml": scene file not found',)),
    ('scenes = ["small.toml", "nowhere.toml"]\n', ('sweep.toml: scenes "nowhere.toml": scene file not found',)),
    ('scene = "small.toml"\n[grid]\n"gun.standof_mm" = [180.0]\n',
     ('sweep.toml: [grid] "gun.standof_mm": the scene has no such key', "[gun] standof_mm: unknown key")),
    ('scene = "small.toml"\n[zip]\n"gum.standoff_mm" = [180.0]\n',
     ('sweep.toml: [zip] "gum.standoff_mm": the scene has no such key', "gum: unknown key")),
    ('scene = "small.toml"\n[grid]\n"name.x" = [1]\n', ('sweep.toml: "name.x": name is not a table',)),
    ('scene = "small.toml"\n[grid\n', ("sweep.toml: not valid TOML",)),
]


@pytest.mark.parametrize("text, needles", BAD_SWEEPS)
def test_a_bad_sweep_file_is_one_line_and_exit_2(tmp_path, capsys, text, needles):
    path = write_sweep(tmp_path / "in", text)
    out = tmp_path / "out"
    expect_error(capsys, ["sweep", str(path), "--out", str(out), "--no-progress"], out, *needles)


def test_a_missing_sweep_file(tmp_path, capsys):
    out = tmp_path / "out"
    expect_error(capsys, ["sweep", str(tmp_path / "none.toml"), "--out", str(out)], out, "none.toml: sweep file not found")


@pytest.mark.parametrize("options, needle", [
    (["--workers", "0"], "--workers 0: must be at least 1"),
    (["--address", "auto"], "--address auto: is for --backend ray"),
    (["--backend", "slurm"], "argument --backend: invalid choice: 'slurm'"),
])
def test_bad_options(tmp_path, capsys, options, needle):
    path = write_sweep(tmp_path / "in")
    out = tmp_path / "out"
    expect_error(capsys, ["sweep", str(path), "--out", str(out), "--no-progress", *options], out, needle)


def test_the_ray_backend_without_ray_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: `import ray` raises ImportError
    path = write_sweep(tmp_path / "in")
    out = tmp_path / "out"
    expect_error(capsys, ["sweep", str(path), "--out", str(out), "--backend", "ray"], out,
                 "--backend ray: Ray is not installed (pip install 'opl[ray]')")
