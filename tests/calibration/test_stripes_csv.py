"""STRIPES.csv: round trip, and every kind of bad input a one-line ConfigError naming where and what."""

import math

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.io.stripes_csv import read_stripes_csv, write_stripes_csv

from .helpers import TRUE_GUN, five_stripes, stripe

HEADER = "stripe,x_mm,thickness_mm,speed_mm_s,standoff_mm,gun_rotation_deg"


def test_round_trip_keeps_every_number(tmp_path):
    st = five_stripes(0)
    st[1] = stripe(TRUE_GUN, "flowed", 300.0, 200.0, 0.0, flow=12345.5)
    path = write_stripes_csv(tmp_path / "s.csv", st)
    back = read_stripes_csv(path)
    assert [s.name for s in back] == [s.name for s in st]
    for a, b in zip(st, back):
        np.testing.assert_array_equal(a.x_mm, b.x_mm)
        np.testing.assert_array_equal(a.thickness_mm, b.thickness_mm)
        assert (a.speed_mm_s, a.standoff_mm, a.flow_mm3_s) == (b.speed_mm_s, b.standoff_mm, b.flow_mm3_s)
        assert b.rotation_rad == pytest.approx(a.rotation_rad, abs=1e-15)
    assert [p.name for p in tmp_path.iterdir()] == ["s.csv"]  # written atomically, nothing left behind


def test_columns_in_any_order_and_interleaved_stripes(tmp_path):
    rows = ["gun_rotation_deg,standoff_mm,speed_mm_s,thickness_mm,x_mm,stripe"]
    for x in range(-3, 4):
        rows.append(f"0,200,100,{0.1 * (4 - abs(x))},{x},a")
        rows.append(f"90,210,150,{0.2 * (4 - abs(x))},{x},b")
    (tmp_path / "s.csv").write_text("\n".join(rows) + "\n")
    a, b = read_stripes_csv(tmp_path / "s.csv")
    assert (a.name, a.count, a.speed_mm_s, a.rotation_rad) == ("a", 7, 100.0, 0.0)
    assert (b.name, b.standoff_mm, b.rotation_rad) == ("b", 210.0, pytest.approx(math.pi / 2))
    assert a.flow_mm3_s is None


def write(tmp_path, header, lines):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join([header, *lines]) + "\n")
    return path


GOOD = [f"s1,{x},{0.1 * (5 - abs(x))},200,200,0" for x in range(-4, 5)]


@pytest.mark.parametrize("header, lines, needle", [
    ("stripe,x_mm,thickness_mm,standoff_mm,gun_rotation_deg", ["s1,0,0.1,200,0"],
     "bad.csv: column speed_mm_s is missing"),
    (HEADER + ",colour", [line + ",red" for line in GOOD], "bad.csv: column 'colour' is unknown"),
    (HEADER, GOOD[:3] + ["s1,1,0.2,-200,200,0"], r"bad.csv line 5 \(stripe s1\): speed_mm_s = -200 must be > 0"),
    (HEADER, GOOD[:3] + ["s1,1,nan,200,200,0"], r"line 5 \(stripe s1\): thickness_mm = nan must be finite"),
    (HEADER, GOOD[:3] + ["s1,1,-0.01,200,200,0"], r"thickness_mm = -0.01 must be >= 0"),
    (HEADER, GOOD[:3] + ["s1,abc,0.1,200,200,0"], r"x_mm = 'abc' is not a number"),
    (HEADER, GOOD + ["s2,0,0.3,200,200,0"], r"stripe s2: 1 reading; a stripe's profile needs at least 3"),
    (HEADER, GOOD[:3] + ["s1,1,0.1,300,200,0"], r"line 5 \(stripe s1\): speed_mm_s = 300, but line 2 has 200"),
    (HEADER, GOOD[:3] + ["s1,1,0.1,200,5,0"], r"standoff_mm = 5 must be between 20 and 2000"),
    (HEADER, [f"s1,{x},0,200,200,0" for x in range(5)], r"stripe s1: every thickness_mm is 0"),
    (HEADER, GOOD[:3] + ["s1,1,0.1,200"], r"line 5: 4 fields, the header has 6"),
    (HEADER, [], r"bad.csv: no readings after the header"),
    (HEADER + ",flow_mm3_s", [line + ",0" for line in GOOD], r"flow_mm3_s = 0 must be > 0"),
    (HEADER + ",flow_mm3_s", [GOOD[0] + ",100"] + [line + "," for line in GOOD[1:]],
     r"flow_mm3_s = empty, but line 2 has 100"),
])
def test_bad_input_is_one_line_naming_the_place(tmp_path, header, lines, needle):
    with pytest.raises(ConfigError, match=needle) as exc:
        read_stripes_csv(write(tmp_path, header, lines))
    assert "\n" not in str(exc.value)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(ConfigError, match="stripes file not found"):
        read_stripes_csv(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ConfigError, match="empty.csv: empty"):
        read_stripes_csv(tmp_path / "empty.csv")
