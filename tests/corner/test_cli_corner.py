"""`opl corner` end to end: the table, JSON with unit-suffixed keys, the plot, --paper, one-line errors."""

import json

import pytest

from opl.cli import main
from opl.studies.corner_strategies import STRATEGIES


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_json_has_every_strategy_with_unit_suffixed_keys(capsys):
    code, out, err = run_cli(capsys, "corner", "--angle-deg", "120", "--json")
    assert code == 0 and err == ""
    data = json.loads(out)
    assert data["angle_deg"] == 120.0 and data["gun"] == "gasparetto2010"
    for key in ("target_mm", "spacing_mm", "speed_mm_s", "band_mm", "tolerance_rel"):
        assert key in data
    assert [s["name"] for s in data["strategies"]] == list(STRATEGIES)
    for s in data["strategies"]:
        for key in ("within_tolerance_fraction", "rel_std", "sprayed_mm3_per_m", "lost_mm3_per_m",
                    "transfer_efficiency"):
            assert key in s
        assert 0.0 <= s["within_tolerance_fraction"] <= 1.0


def test_table_and_plot(tmp_path, capsys):
    png = tmp_path / "corner.png"
    code, out, err = run_cli(capsys, "corner", "--plot", str(png))
    assert code == 0 and err == ""
    for name in STRATEGIES:
        assert name in out
    assert "within +-10%" in out and "TE" in out
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name != "corner.png"]  # no temp file left behind


def test_paper_prints_heights_deviation_and_grid(capsys):
    code, out, err = run_cli(capsys, "corner", "--paper", "--json")
    assert code == 0
    paper = json.loads(out)["paper"]
    assert len(paper["heights_mm"]) == 12 and all(150 <= h <= 250 for h in paper["heights_mm"])
    assert paper["deviation_um2_mm2"] > 0 and "trapezoid" in paper["grid"]
    assert paper["paper_reported_deviation"] == 29.4667
    code, out, err = run_cli(capsys, "corner", "--paper")
    assert code == 0 and "H12" in out and "grid:" in out and "192.15" in out


@pytest.mark.parametrize("argv, needle", [
    (["--angle-deg", "45"], "--angle-deg = 45.0"),
    (["--angle-deg", "151"], "--angle-deg = 151.0"),
    (["--target-mm", "-1"], "--target-mm"),
    (["--optimiser", "ga"], "--optimiser"),
    (["--plot", "x.svg"], "--plot"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, argv, needle):
    code, out, err = run_cli(capsys, "corner", *argv)
    assert code == 2 and out == ""
    assert err.startswith("opl: ") and needle in err and err.count("\n") == 1
