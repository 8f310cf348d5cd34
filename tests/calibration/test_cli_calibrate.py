"""`opl calibrate` end to end: the JSON, the gun file, the plot, one-line errors, and `opl run` with the
calibrated gun."""

import importlib.util
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from opl.cli import main
from opl.io.stripes_csv import write_stripes_csv

from .helpers import FIVE, TRUE_GUN, five_stripes, stripe

PNG = b"\x89PNG\r\n\x1a\n"
TRUE_TE = 0.6


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def stripes_csv(tmp_path_factory):
    """The five stripes, with the flow of a gun whose transfer efficiency is TRUE_TE."""
    flow = TRUE_GUN.flux_mm3_s() / TRUE_TE
    rng = np.random.default_rng(0)
    st = [stripe(TRUE_GUN, *plan, rng=rng, flow=flow) for plan in FIVE]
    return write_stripes_csv(tmp_path_factory.mktemp("stripes") / "stripes.csv", st)


def test_json_has_the_promised_fields_and_the_gun_file_is_written(stripes_csv, tmp_path, capsys):
    gun = tmp_path / "GUN.toml"
    png = tmp_path / "fit.png"
    code, out, err = run_cli(capsys, "calibrate", stripes_csv, "--model", "elliptical_beta", "--out", gun,
                             "--json", "--plot", png)
    assert code == 0 and err == ""
    data = json.loads(out)
    for key in ("model", "standoff_mm", "params", "stderr", "rmse_mm", "r2", "stripes"):
        assert key in data
    assert data["model"] == "elliptical_beta" and data["standoff_mm"] == 200.0
    assert set(data["params"]) == {"qu_mm_s", "a_mm", "b_mm", "b1", "b2"} == set(data["stderr"])
    assert data["params"]["qu_mm_s"] == pytest.approx(TRUE_GUN.qu_mm_s, rel=0.05)
    assert [s["stripe"] for s in data["stripes"]] == ["slow", "fast", "along", "far_across", "far_along"]
    assert all(s["r2"] > 0.99 and s["rmse_mm"] > 0 for s in data["stripes"])
    assert data["transfer_efficiency"] == pytest.approx(TRUE_TE, rel=0.03)
    assert data["gun_file"] == str(gun)
    g = tomllib.loads(gun.read_text())["gun"]
    assert g["model"] == "elliptical_beta" and g["transfer_efficiency"] == data["transfer_efficiency"]
    assert {k: g[k] for k in data["params"]} == data["params"]
    assert png.read_bytes()[:8] == PNG
    assert sorted(p.name for p in tmp_path.iterdir()) == ["GUN.toml", "fit.png"]  # no temporaries left


def test_auto_lists_the_models_and_the_text_report(stripes_csv, tmp_path, capsys):
    code, out, err = run_cli(capsys, "calibrate", stripes_csv, "--out", tmp_path / "g.toml")
    assert code == 0, err
    assert "* elliptical_beta" in out and "dBIC" in out and "b_mm and b2 trade off" in out
    assert "transfer efficiency 6" in out and f"gun file: {tmp_path / 'g.toml'}" in out
    assert tomllib.loads((tmp_path / "g.toml").read_text())["fit"]["selected_by"] == "bic"


def test_one_rotation_says_what_it_cannot_separate_and_writes_no_gun(tmp_path, capsys):
    path = write_stripes_csv(tmp_path / "across.csv", [s for s in five_stripes(1) if s.rotation_rad == 0.0])
    code, out, err = run_cli(capsys, "calibrate", path, "--model", "elliptical_beta", "--out", tmp_path / "g.toml",
                             "--json")
    assert code == 2
    data = json.loads(out)
    assert data["params"]["qu_mm_s"] is None and data["params"]["b_mm"] is None and data["params"]["b2"] is None
    assert data["not_separated"][0]["combination"] == "qu_mm_s * b_mm * B(1/2, b2)"
    assert data["gun_file"] is None and not (tmp_path / "g.toml").exists()
    assert err.count("\n") == 1 and "do not separate qu_mm_s, b_mm, b2" in err and "--fix" in err
    code, _, err = run_cli(capsys, "calibrate", path, "--out", tmp_path / "g.toml")  # auto: the same, and beta named
    assert code == 2 and err.count("\n") == 1 and "--model beta, which fits as well" in err
    code, out, err = run_cli(capsys, "calibrate", path, "--model", "elliptical_beta", "--out", tmp_path / "g.toml",
                             "--fix", "b_mm=46.57", "--fix", "b2=4.72")
    assert code == 0 and "(fixed)" in out and (tmp_path / "g.toml").exists()


@pytest.mark.parametrize("argv, needle", [
    (["--model", "cone"], "--model 'cone': unknown"),
    (["--out", "gun.json"], "the gun file must end in .toml"),
    (["--plot", "fit.pdf"], "the plot file must end in .png"),
    (["--fix", "b2"], "--fix 'b2': want KEY=VALUE"),
    (["--fix", "b2=nan"], "--fix 'b2=nan'"),
    (["--standoff-mm", "-3"], "--standoff-mm -3 must be between"),
    (["--model", "gaussian", "--fix", "b2=3"], "b2 is not a parameter of model gaussian"),
])
def test_bad_arguments_are_one_line_exit_2(stripes_csv, tmp_path, capsys, argv, needle):
    args = ["calibrate", stripes_csv, "--out", tmp_path / "g.toml", *argv]
    if "--out" in argv:
        args = ["calibrate", stripes_csv, *argv]
    code, out, err = run_cli(capsys, *args)
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "g.toml").exists()


def test_bad_csv_is_one_line_exit_2_naming_file_column_stripe_value(tmp_path, capsys):
    (tmp_path / "s.csv").write_text("stripe,x_mm,thickness_mm,speed_mm_s,standoff_mm,gun_rotation_deg\n"
                                    "a,0,0.1,200,200,0\na,1,0.1,200,200,0\na,2,NaN,200,200,0\n")
    code, _, err = run_cli(capsys, "calibrate", tmp_path / "s.csv", "--out", tmp_path / "g.toml")
    assert code == 2 and err == "opl: s.csv line 4 (stripe a): thickness_mm = NaN must be finite\n"


def write_small_scene(folder: Path, **replace) -> Path:
    """tests/pipeline's 300 x 400 mm panel and its scene (loaded by path: the test folders are not one package)."""
    spec = importlib.util.spec_from_file_location(
        "pipeline_conftest", Path(__file__).resolve().parents[1] / "pipeline" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.write_small_scene(folder, **replace)


@pytest.mark.slow
def test_opl_run_with_a_calibrated_gun_file(stripes_csv, tmp_path, capsys):
    """Calibrate, then run a 300 x 400 mm panel with the gun file (held at 220 mm by the scene): the run
    uses the calibrated gun (its name, its flux over the measured transfer efficiency as the paint sprayed)
    and still lays the film it plans for."""
    gun_file = tmp_path / "guns" / "GUN.toml"
    code, _, err = run_cli(capsys, "calibrate", stripes_csv, "--model", "elliptical_beta", "--out", gun_file)
    assert code == 0, err
    scene = write_small_scene(tmp_path, **{'preset = "gasparetto2010"': 'file = "guns/GUN.toml"',
                                           "standoff_mm = 200.0": "standoff_mm = 220.0"})
    out = tmp_path / "out"
    code, stdout, err = run_cli(capsys, "run", scene, "--out", out, "--no-progress",
                                "--no-recording")
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["gun"] == "GUN"
    g = tomllib.loads(gun_file.read_text())["gun"]
    from opl.gun.models import EllipticalBetaGun

    flux = EllipticalBetaGun(**{k: g[k] for k in ("qu_mm_s", "a_mm", "b_mm", "b1", "b2", "standoff_mm")}).flux_mm3_s()
    paint = report["paint"]
    assert paint["sprayed_mm3"] == pytest.approx(flux / g["transfer_efficiency"] * report["gun_on_time_s"], rel=1e-6)
    assert paint["transfer_efficiency"] == pytest.approx(paint["deposited_mm3"] / paint["sprayed_mm3"])
    assert paint["transfer_efficiency"] < g["transfer_efficiency"]  # the measured share, less what misses the panel
    assert report["thickness"]["within_tolerance_area_fraction"] > 0.9
