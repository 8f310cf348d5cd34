"""trajectory.csv / executed.csv: exact header, exact round trip, one-line errors for edited files."""

import math

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.robot.execution import execute
from opl.robot.model import irb52
from opl.io.trajectory_csv import HEADER, read_trajectory_csv, write_execution_csv, write_trajectory_csv

WANT_HEADER = "time_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,x_mm,y_mm,z_mm,qx,qy,qz,qw,gun_on,patch"


@pytest.fixture(scope="module")
def written(tmp_path_factory, robot, panel_trajectory):
    path = tmp_path_factory.mktemp("csv") / "trajectory.csv"
    write_trajectory_csv(path, robot, panel_trajectory)
    return path


def test_header_and_rows(written, panel_trajectory):
    lines = written.read_text().splitlines()
    assert HEADER == WANT_HEADER and lines[0] == WANT_HEADER
    assert len(lines) == len(panel_trajectory) + 1
    first = lines[1].split(",")
    assert len(first) == 16 and first[-2] in ("0", "1") and first[-1] == "-1"


def test_write_read_gives_the_same_arrays(written, robot, panel_trajectory):
    back = read_trajectory_csv(written, robot, pose_tolerance_mm=1e-6)
    tr = panel_trajectory
    for name in ("time_s", "q", "tcp_position_mm", "tcp_rotation", "gun_on", "patch"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tr, name), err_msg=name)
    np.testing.assert_allclose(back.tcp_quaternion_xyzw, tr.tcp_quaternion_xyzw, atol=0)
    assert back.sample_rate_hz == pytest.approx(tr.sample_rate_hz)
    np.testing.assert_allclose(back.qd, tr.qd, atol=0.05)  # finite differences of q


def test_deterministic_and_atomic(tmp_path, robot, panel_trajectory, written):
    again = tmp_path / "trajectory.csv"
    write_trajectory_csv(again, robot, panel_trajectory)
    assert again.read_bytes() == written.read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == ["trajectory.csv"]  # no temporary left behind


def test_pose_columns_are_in_the_robot_base_frame(tmp_path, panel_joint_path, panel_trajectory):
    base = np.array([500.0, -250.0, 100.0])
    moved = irb52(base)
    path = tmp_path / "t.csv"
    write_trajectory_csv(path, moved, panel_trajectory)
    row = path.read_text().splitlines()[1].split(",")
    np.testing.assert_allclose([float(v) for v in row[7:10]], panel_trajectory.tcp_position_mm[0] - base)


def test_executed_csv_round_trip_and_replay(tmp_path, robot, panel_trajectory):
    short = _head(panel_trajectory, 300)
    log = execute(robot, short)
    path = write_execution_csv(tmp_path / "executed.csv", robot, log)
    back = read_trajectory_csv(path, robot, pose_tolerance_mm=1e-3)
    np.testing.assert_array_equal(back.q, log.q)
    np.testing.assert_array_equal(back.time_s, log.time_s)
    replay = execute(robot, back)  # what the reader returns can be replayed
    assert replay.max_tracking_error_mm < 1.0


def _head(tr, n):
    from opl.robot.trajectory import JointTrajectory

    s = slice(0, n)
    return JointTrajectory(tr.time_s[s], tr.q[s], tr.qd[s], tr.qdd[s], tr.gun_on[s], tr.patch[s],
                           tr.tcp_position_mm[s], tr.tcp_rotation[s], sample_rate_hz=tr.sample_rate_hz)


def _edit(written, tmp_path, edit):
    lines = written.read_text().splitlines()
    lines = edit(lines)
    path = tmp_path / "edited.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def _set(lines, line, column, value):
    """Set one field on file line `line` (1 = the header)."""
    cols = lines[0].split(",")
    fields = lines[line - 1].split(",")
    fields[cols.index(column)] = value
    lines[line - 1] = ",".join(fields)
    return lines


@pytest.mark.parametrize("edit, pattern", [
    (lambda l: [l[0].replace(",q3_rad", "")] + [",".join(r.split(",")[:3] + r.split(",")[4:]) for r in l[1:]],
     r"line 1: missing column\(s\) q3_rad"),
    (lambda l: [l[0].replace("qw", "q_w")] + l[1:], r"line 1: missing column\(s\) qw"),
    (lambda l: _set(l, 5, "q2_rad", "nan"), r"line 5, column q2_rad: 'nan' is not finite"),
    (lambda l: _set(l, 6, "x_mm", "inf"), r"line 6, column x_mm: 'inf' is not finite"),
    (lambda l: _set(l, 7, "q4_rad", "abc"), r"line 7, column q4_rad: 'abc' is not a number"),
    (lambda l: _set(l, 9, "time_s", "0.004"), r"line 9, column time_s: 0.004 is not after the previous row's 0.024"),
    (lambda l: _set(l, 4, "q5_rad", "2.5"), r"line 4, column q5_rad: 2.5 rad \(143.2 deg\) is beyond the joint_5 "
                                             r"limits \[-115.0, 115.0\] deg"),
    (lambda l: _set(l, 3, "gun_on", "2"), r"line 3, column gun_on: 2 must be 0 or 1"),
    (lambda l: _set(l, 3, "patch", "-3"), r"line 3, column patch: -3 must be an integer >= -1"),
    (lambda l: l[:4] + [l[4] + ",7"] + l[5:], r"line 5: 17 fields, the header has 16"),
    (lambda l: l[:1], r"no data rows"),
    (lambda l: _set(l, 11, "q1_rad", "0.5"), r"line 11, column q1_rad: the joint moves at .* rad/s from the previous row"),
])
def test_edited_file_errors_name_file_line_column_and_value(written, tmp_path, robot, edit, pattern):
    path = _edit(written, tmp_path, edit)
    with pytest.raises(ConfigError, match=pattern) as info:
        read_trajectory_csv(path, robot)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path))


def test_pose_check_is_optional(written, tmp_path, robot):
    path = _edit(written, tmp_path, lambda l: _set(l, 13, "z_mm", "0.0"))
    read_trajectory_csv(path, robot)  # joints are what is replayed; the pose is recomputed
    with pytest.raises(ConfigError, match=r"line 13, columns x_mm..z_mm: the pose is .* mm from the tcp"):
        read_trajectory_csv(path, robot, pose_tolerance_mm=1.0)


def test_missing_file_and_empty_file(tmp_path, robot):
    with pytest.raises(ConfigError, match="cannot read"):
        read_trajectory_csv(tmp_path / "nope.csv", robot)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ConfigError, match="the file is empty"):
        read_trajectory_csv(empty, robot)


def test_non_uniform_time_is_accepted(written, tmp_path, robot):
    path = _edit(written, tmp_path, lambda l: _set(l, 4, "time_s", "0.0075"))
    back = read_trajectory_csv(path, robot)
    assert math.isnan(back.sample_rate_hz)
    assert back.time_s[2] == 0.0075
