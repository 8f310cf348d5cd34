"""The gun file: its TOML round trip, and scenes that use it (`[gun] file = ...`) or the new gun models."""

import math
import tomllib

import pytest

from opl.calibration.fit import compare_models, fit_stripes
from opl.calibration.gun_file import gun_file_text, gun_table, toml_text
from opl.errors import ConfigError
from opl.gun.models import BetaGun, EllipticalBetaGun, GaussianGun
from opl.scene import gun_at_standoff, parse_scene

from .helpers import five_stripes


def scene(**gun):
    return {"name": "s", "part": {"mesh": "part.obj"}, "gun": gun}


@pytest.fixture(scope="module")
def fitted():
    return fit_stripes(five_stripes(0), "elliptical_beta")


def test_toml_round_trip_of_every_value_kind():
    tables = {"t": {"s": 'a "quoted" \\ path\nwith ünïcode', "f": 0.1 + 0.2, "tiny": 1e-300, "neg": -2.5e-7,
                    "i": 3, "b": True, "none": None, "nan": math.nan, "inf": -math.inf, "list": [1.0, 2, "x"],
                    "sub": {"k": 1.5}, "rows": [{"a": 1}, {"a": 2, "b": "c"}]}}
    back = tomllib.loads(toml_text(tables, "a comment\non two lines"))["t"]
    assert back["s"] == tables["t"]["s"] and back["f"] == 0.1 + 0.2 and back["tiny"] == 1e-300
    assert back["neg"] == -2.5e-7 and back["i"] == 3 and back["b"] is True and "none" not in back
    assert math.isnan(back["nan"]) and back["inf"] == -math.inf and back["list"] == [1.0, 2, "x"]
    assert back["sub"] == {"k": 1.5} and back["rows"] == [{"a": 1}, {"a": 2, "b": "c"}]


def test_gun_file_holds_exactly_the_scene_keys_and_reads_back_bit_for_bit(fitted, tmp_path):
    text = gun_file_text(fitted, "stripes.csv", compare_models(five_stripes(0)))
    data = tomllib.loads(text)
    assert set(data) == {"gun", "fit"}
    assert set(data["gun"]) == {"model", "standoff_mm", "qu_mm_s", "a_mm", "b_mm", "b1", "b2"}
    assert data["gun"] == gun_table(fitted)
    assert data["fit"]["source"] == "stripes.csv" and len(data["fit"]["stripes"]) == 5
    assert [m["model"] for m in data["fit"]["models"]] == ["elliptical_beta", "beta", "gaussian"]
    (tmp_path / "gun.toml").write_text(text)
    s = parse_scene(scene(file="gun.toml"), "scene.toml", tmp_path)
    assert isinstance(s.gun, EllipticalBetaGun) and s.gun.name == "gun"
    for key in ("qu_mm_s", "a_mm", "b_mm", "b1", "b2", "standoff_mm", "transfer_efficiency"):
        assert getattr(s.gun, key) == getattr(fitted.gun, key), key


def test_scene_keys_override_the_file(fitted, tmp_path):
    (tmp_path / "guns").mkdir()
    (tmp_path / "guns" / "g.toml").write_text(gun_file_text(fitted, "stripes.csv"))
    moved = parse_scene(scene(file="guns/g.toml", standoff_mm=250.0), "scene.toml", tmp_path).gun
    want = gun_at_standoff(fitted.gun, 250.0)
    assert moved.standoff_mm == 250.0 and moved.a_mm == pytest.approx(want.a_mm, rel=1e-12)
    assert moved.flux_mm3_s() == pytest.approx(fitted.gun.flux_mm3_s(), rel=1e-12)  # same flux, wider footprint
    changed = parse_scene(scene(file="guns/g.toml", b2=3.0, transfer_efficiency=0.7), "scene.toml", tmp_path).gun
    assert changed.b2 == 3.0 and changed.a_mm == fitted.gun.a_mm and changed.transfer_efficiency == 0.7


@pytest.mark.parametrize("gun, files, needle", [
    ({"file": "g.toml", "preset": "gasparetto2010"}, {}, "give either file or preset, not both"),
    ({"file": "missing.toml"}, {}, r"\[gun\] file = 'missing.toml' not found"),
    ({"file": "g.txt"}, {}, "must name a gun file"),
    ({"file": "g.toml"}, {"g.toml": "[fit]\nx = 1\n"}, r"g.toml: \[gun\] table is missing"),
    ({"file": "g.toml"}, {"g.toml": "[gun]\npreset = \"gasparetto2010\"\n[extra]\n"}, r"g.toml: extra: unknown key"),
    ({"file": "g.toml"}, {"g.toml": "[gun]\nfile = \"h.toml\"\n"}, "a gun file cannot name another gun file"),
    ({"file": "g.toml"}, {"g.toml": "[gun]\nmodel = \"beta\"\nstandoff_mm = 200\nqu_mm_s = 1\nradius_mm = 90\n"},
     r"g.toml: \[gun\] beta: required key is missing"),
    ({"file": "g.toml", "model": "gaussian"}, {"g.toml": "[gun]\npreset = \"gasparetto2010\"\n"},
     "does not match gun file 'g.toml'"),
    ({"file": "g.toml"}, {"g.toml": "[gun\n"}, "is not valid TOML"),
])
def test_bad_gun_files_are_one_line_errors(tmp_path, gun, files, needle):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(ConfigError, match=needle):
        parse_scene(scene(**gun), "scene.toml", tmp_path)


def test_a_gun_file_may_hold_a_preset_with_a_measured_transfer_efficiency(tmp_path):
    (tmp_path / "g.toml").write_text('[gun]\npreset = "gasparetto2010"\ntransfer_efficiency = 0.55\n[fit]\nnote = "x"\n')
    g = parse_scene(scene(file="g.toml"), "scene.toml", tmp_path).gun
    assert g.name == "gasparetto2010" and g.transfer_efficiency == 0.55
    assert g.sprayed_mm3_s() == pytest.approx(g.flux_mm3_s() / 0.55, rel=1e-12)


def test_scenes_take_the_beta_and_gaussian_models():
    b = parse_scene(scene(model="beta", qu_mm_s=1.2, radius_mm=100.0, beta=2.0, standoff_mm=200.0), "s.toml").gun
    assert b == BetaGun(qu_mm_s=1.2, radius_mm=100.0, beta=2.0, standoff_mm=200.0)
    g = parse_scene(scene(model="gaussian", qu_mm_s=1.0, sigma_x_mm=50.0, sigma_y_mm=20.0, standoff_mm=180.0,
                          transfer_efficiency=0.8), "s.toml").gun
    assert g == GaussianGun(qu_mm_s=1.0, sigma_x_mm=50.0, sigma_y_mm=20.0, standoff_mm=180.0,
                            transfer_efficiency=0.8)
    far = gun_at_standoff(g, 360.0)
    assert far.sigma_x_mm == 100.0 and far.qu_mm_s == 0.25 and far.flux_mm3_s() == pytest.approx(g.flux_mm3_s())
    with pytest.raises(ConfigError, match=r"beta = 0.5 must be >= 1"):
        parse_scene(scene(model="beta", qu_mm_s=1.2, radius_mm=100.0, beta=0.5, standoff_mm=200.0), "s.toml")
    with pytest.raises(ConfigError, match=r"transfer_efficiency = 1.2 must be <= 1"):
        parse_scene(scene(preset="gasparetto2010", transfer_efficiency=1.2), "s.toml")
