"""Bad input across the CLI: exit code 2, one line naming the file/key/item and its value, and the output
folder left exactly as it was (an earlier run's files intact, nothing new or half-written)."""


import numpy as np
import pytest

from opl.cli import main

from .conftest import write_small_scene


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.exists() else {}


def expect_error(capsys, argv, out_dir, *needles):
    before = snapshot(out_dir)
    code = main(argv)
    _, err = capsys.readouterr()
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert snapshot(out_dir) == before
    return lines[0]


@pytest.fixture
def out_dir(tmp_path):
    """An output folder holding an earlier run's files."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text('{"earlier": true}\n')
    (out / "coating.csv").write_text("x_mm\n1\n")
    return out


SCENE_CASES = [
    ({'name = "small"': 'name = "small'}, ["small.toml"]),  # malformed TOML
    ({"seed = 3": "seed = 3\npatchs = 4"}, ["small.toml", "patchs", "unknown key"]),
    ({"seed = 3": 'seed = "three"'}, ["small.toml", "seed", "three"]),
    ({'mesh = "small.obj"': 'mesh = "missing.obj"'}, ["missing.obj"]),
    ({"standoff_mm = 200.0": "standoff_mm = -5.0"}, ["standoff_mm", "-5"]),
    ({"standoff_mm = 200.0": "standoff_mm = 0.0"}, ["standoff_mm", "0"]),
    ({"target_mm = 0.9": "target_mm = 0.0"}, ["target_mm", "0"]),
    ({"target_mm = 0.9": "target_mm = -0.9"}, ["target_mm", "-0.9"]),
    ({"tolerance = 0.1": "tolerance = 0.0"}, ["tolerance", "0"]),
    ({"tolerance = 0.1": "tolerance = -0.2"}, ["tolerance", "-0.2"]),
    ({'preset = "gasparetto2010"': 'preset = "airbrush"'}, ["airbrush"]),
    ({'segmentation = "planar"': 'segmentation = "voronoi"'}, ["segmentation", "voronoi"]),
    ({'units = "mm"': 'units = "m"'}, ["small.obj", "implausible"]),  # a mm mesh declared in metres
    ({"position_mm = [1150.0, 0.0, 1150.0]": "position_mm = [6000.0, 0.0, 1150.0]"}, ["out of reach"]),
]


@pytest.mark.parametrize("replace, needles", SCENE_CASES, ids=[n[-1] for _, n in SCENE_CASES])
def test_bad_scene(tmp_path, capsys, out_dir, replace, needles):
    scene = write_small_scene(tmp_path / "scene", **replace)
    expect_error(capsys, ["run", str(scene), "--out", str(out_dir), "--no-progress"], out_dir, *needles)


def write_obj(path, verts, faces):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in verts] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("kind", ["empty", "nan", "metres"])
def test_bad_mesh(tmp_path, capsys, out_dir, kind):
    scene = write_small_scene(tmp_path / "scene")
    mesh = tmp_path / "scene" / "small.obj"
    verts = np.array([[0.0, 0.0, 0.0], [300.0, 0.0, 0.0], [0.0, 400.0, 0.0], [300.0, 400.0, 0.0]])
    faces = [(0, 1, 2), (1, 3, 2)]
    if kind == "empty":
        mesh.write_text("# nothing here\n")
        needle = "empty"
    elif kind == "nan":
        verts[1, 0] = np.nan
        write_obj(mesh, verts, faces)
        needle = "finite"
    else:  # a part modelled in metres, declared in millimetres
        write_obj(mesh, verts / 1000.0, faces)
        needle = "implausible"
    expect_error(capsys, ["run", str(scene), "--out", str(out_dir), "--no-progress"], out_dir, "small.obj", needle)


@pytest.fixture(scope="module")
def good_csv(small_run):
    return (small_run / "trajectory.csv").read_text().splitlines()


def edit_csv(lines, kind):
    header = lines[0].split(",")
    rows = [l.split(",") for l in lines[1:]]
    if kind == "missing-column":
        k = header.index("q3_rad")
        header.pop(k)
        for r in rows:
            r.pop(k)
        return [",".join(header)] + [",".join(r) for r in rows], ["q3_rad", "missing"]
    if kind == "time":
        rows[10][0] = rows[9][0]
        return [lines[0]] + [",".join(r) for r in rows], ["time_s", "line 12"]
    if kind == "nan":
        rows[5][header.index("q2_rad")] = "nan"
        return [lines[0]] + [",".join(r) for r in rows], ["q2_rad", "nan", "line 7"]
    if kind == "limit":
        rows[20][header.index("q5_rad")] = "3.5"
        return [lines[0]] + [",".join(r) for r in rows], ["q5_rad", "3.5", "limit"]
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["missing-column", "time", "nan", "limit"])
def test_bad_trajectory_csv(tmp_path, capsys, out_dir, small_scene, good_csv, kind):
    lines, needles = edit_csv(good_csv, kind)
    path = tmp_path / "edited.csv"
    path.write_text("\n".join(lines) + "\n")
    expect_error(capsys, ["play", str(path), "--scene", str(small_scene), "--out", str(out_dir), "--no-progress"],
                 out_dir, "edited.csv", *needles)


def test_interrupted_write_leaves_no_partial_file(tmp_path, monkeypatch):
    """A crash while writing an output (simulated in the middle of the CSV rows) keeps the old file and
    leaves no temporary behind."""
    from opl.run import outputs

    target = tmp_path / "coating.csv"
    target.write_text("old\n")

    class Boom(Exception):
        pass

    class Samples:
        points_mm = np.zeros((1000, 3))
        normals = np.zeros((1000, 3))
        areas_mm2 = np.ones(1000)

    class Coating:
        samples = Samples()
        thickness_mm = np.zeros(1000)

    calls = {"n": 0}
    real_repr = repr

    def exploding_repr(x):
        calls["n"] += 1
        if calls["n"] > 3000:
            raise Boom()
        return real_repr(x)

    monkeypatch.setitem(outputs.__builtins__ if isinstance(outputs.__builtins__, dict) else vars(outputs.__builtins__),
                        "repr", exploding_repr)
    with pytest.raises(Boom):
        outputs.write_coating_csv(target, Coating())
    monkeypatch.undo()
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["coating.csv"]


def test_console_gives_one_stderr_line_without_banners(tmp_path):
    """Through a real process: pybullet's import banner must not add lines to an error."""
    import subprocess
    import sys

    scene = write_small_scene(tmp_path / "scene", **{"position_mm = [1150.0, 0.0, 1150.0]":
                                                     "position_mm = [6000.0, 0.0, 1150.0]"})
    proc = subprocess.run([sys.executable, "-m", "opl", "run", str(scene), "--no-progress", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "out of reach" in proc.stderr and proc.stdout == ""
    assert not (tmp_path / "out").exists()
