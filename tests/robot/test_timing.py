"""Timing: limits respected on every sample, constant tool speed on strokes, shortfalls reported."""

import math

import numpy as np
import pytest

from opl.errors import ConfigError
from opl.robot.gun_off import transition_time_s
from opl.robot.joint_path import solve_toolpath
from opl.robot.kinematics import forward_kinematics
from opl.robot.synthetic import raster_toolpath
from opl.robot.timing import DEFAULT_SAMPLE_RATE_HZ, time_joint_path
from opl.robot.trajectory import JointTrajectory

TOL = 1e-6


def test_fixed_step_and_consistent_shapes(panel_trajectory, robot):
    tr = panel_trajectory
    assert isinstance(tr, JointTrajectory)
    n = len(tr)
    assert tr.sample_rate_hz == DEFAULT_SAMPLE_RATE_HZ
    np.testing.assert_allclose(np.diff(tr.time_s), 1.0 / DEFAULT_SAMPLE_RATE_HZ, rtol=1e-9)
    assert tr.q.shape == tr.qd.shape == tr.qdd.shape == (n, 6)
    assert tr.tcp_position_mm.shape == (n, 3) and tr.tcp_rotation.shape == (n, 3, 3)
    assert tr.gun_on.dtype == bool and tr.patch.dtype.kind == "i"
    assert np.all(tr.patch[~tr.gun_on] == -1) and np.all(tr.patch[tr.gun_on] == 0)
    np.testing.assert_allclose(tr.q[0], robot.home_q_rad, atol=1e-12)  # starts and ends at home, at rest
    np.testing.assert_allclose(tr.q[-1], robot.home_q_rad, atol=1e-9)
    assert np.abs(tr.qd[[0, -1]]).max() < 1e-9
    poses = forward_kinematics(robot, tr.q)
    np.testing.assert_allclose(poses[:, :3, 3], tr.tcp_position_mm, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(tr.tcp_quaternion_xyzw, axis=1), 1.0, atol=1e-12)
    assert np.all(tr.tcp_quaternion_xyzw[:, 3] >= 0)


def test_no_sample_exceeds_position_velocity_or_acceleration_limits(panel_trajectory, robot):
    tr = panel_trajectory
    assert np.all(tr.q >= robot.lower_rad - TOL) and np.all(tr.q <= robot.upper_rad + TOL)
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))
    # Independent check: finite differences of the sampled positions.
    dt = np.diff(tr.time_s)[:, None]
    v = np.diff(tr.q, axis=0) / dt
    assert np.all(np.abs(v) <= robot.velocity_rad_s * (1 + 1e-3))
    a = np.diff(v, axis=0) / dt[1:]
    assert np.all(np.abs(a) <= robot.acceleration_rad_s2 * (1 + 1e-2))
    # ... and the velocities and accelerations stored agree with them.
    np.testing.assert_allclose(0.5 * (tr.qd[1:] + tr.qd[:-1]), v, atol=2e-3)


def test_strokes_run_at_constant_tool_speed(panel_trajectory, panel_toolpath, robot):
    tr = panel_trajectory
    assert not tr.shortfalls
    speed = panel_toolpath.strokes[0].speed_mm_s
    on = tr.gun_on[1:] & tr.gun_on[:-1]
    # Tool speed by finite differences of forward kinematics along the timed strokes.
    p = forward_kinematics(robot, tr.q)[:, :3, 3]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(tr.time_s)
    assert np.abs(v[on] / speed - 1.0).max() < 2e-3
    # The gun is on for as long as the strokes take at that speed.
    painted_mm = sum(s.length_mm for s in panel_toolpath.strokes)
    assert tr.gun_on.sum() / tr.sample_rate_hz == pytest.approx(painted_mm / speed, abs=len(panel_toolpath.strokes) * 0.0041)


def test_gun_is_off_during_moves_and_the_stroke_poses_are_the_planned_ones(panel_trajectory, panel_joint_path):
    tr = panel_trajectory
    on = np.flatnonzero(tr.gun_on)
    starts = on[np.concatenate([[True], np.diff(on) > 1])]
    assert len(starts) == len(panel_joint_path.strokes)
    for s, k in zip(panel_joint_path.strokes, starts):
        # The first gun-on sample lies on the stroke line (within 1 sample of travel of its start).
        d = np.linalg.norm(tr.tcp_position_mm[k] - s.positions_mm[0])
        assert d <= s.speed_mm_s / tr.sample_rate_hz + 1e-6


def test_too_fast_stroke_is_slowed_only_where_needed_and_reported(robot, panel):
    # 2.5 m/s over a short panel: the wrist cannot keep up everywhere.
    tp = raster_toolpath([dict(panel, height_mm=100.0, speed_mm_s=2500.0)])
    tr = time_joint_path(robot, solve_toolpath(robot, tp))
    assert tr.shortfalls
    sf = tr.shortfalls[0]
    assert sf.min_speed_mm_s < sf.commanded_mm_s * 0.99
    assert sf.start_mm <= sf.end_mm <= sf.length_mm
    assert sf.limiting.split()[0] in {f"j{j}" for j in range(1, 7)}
    assert sf.limiting.split()[1] in ("velocity", "acceleration")
    assert sf.message.startswith(f"stroke {sf.stroke} of patch {sf.patch}: tool speed drops to")
    # Limits still hold.
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))
    # Never faster than commanded.
    on = tr.gun_on[1:] & tr.gun_on[:-1]
    v = np.linalg.norm(np.diff(tr.tcp_position_mm, axis=0), axis=1) * tr.sample_rate_hz
    assert v[on].max() <= 2500.0 * 1.002


def test_start_configuration_and_no_return_home(robot, panel_joint_path):
    q0 = robot.home_q_rad + np.array([0.3, -0.1, 0.1, 0.0, 0.2, 0.5])
    tr = time_joint_path(robot, panel_joint_path, q_start=q0, end_at_home=False, sample_rate_hz=100.0)
    np.testing.assert_allclose(tr.q[0], q0, atol=1e-12)
    assert np.abs(tr.qd[-1]).max() < 1e-9
    assert not np.allclose(tr.q[-1], robot.home_q_rad, atol=1e-3)
    with pytest.raises(ConfigError, match="sample_rate_hz"):
        time_joint_path(robot, panel_joint_path, sample_rate_hz=0.0)
    with pytest.raises(ConfigError, match="q_start"):
        time_joint_path(robot, panel_joint_path, q_start=np.full(6, 10.0))


def test_transition_time_between_tool_poses(robot):
    a = forward_kinematics(robot, robot.home_q_rad)[0]
    b = a.copy()
    b[:3, 3] += (0.0, 300.0, 100.0)
    t_ab = transition_time_s(robot, a, b)
    assert 0.2 < t_ab < 3.0
    assert transition_time_s(robot, a, a) == 0.0
    c = a.copy()
    c[:3, 3] += (0.0, 900.0, 100.0)
    assert transition_time_s(robot, a, c) > t_ab
    # j1 alone through 90 deg from rest to rest takes at least the bang-bang time at the acceleration limit.
    q = robot.home_q_rad.copy()
    q[0] = math.pi / 2
    d = forward_kinematics(robot, q)[0]
    t_min = 2.0 * math.sqrt((math.pi / 2) / robot.acceleration_rad_s2[0])
    assert transition_time_s(robot, a, d) >= t_min


def test_two_patches_with_a_transition(robot, panel):
    seat = dict(centre_mm=(1000.0, 300.0, 1000.0), width_mm=400.0, height_mm=200.0, spacing_mm=100.0,
                speed_mm_s=400.0)
    tp = raster_toolpath([dict(panel, height_mm=200.0), seat])
    assert any(s.kind == "transition" for s in tp.segments)
    jp = solve_toolpath(robot, tp)
    assert not jp.unreachable and set(jp.patch_branches) == {0, 1}
    tr = time_joint_path(robot, jp)
    assert set(np.unique(tr.patch[tr.gun_on])) == {0, 1}
    assert np.all(tr.patch[~tr.gun_on] == -1)
    assert np.all(np.abs(tr.qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(tr.qdd) <= robot.acceleration_rad_s2 * (1 + TOL))
    assert np.all(tr.q >= robot.lower_rad - TOL) and np.all(tr.q <= robot.upper_rad + TOL)


def _wobbly(toolpath, step_deg: float):
    """The tool path with every stroke's gun turned about its spray axis by +-step_deg at alternate samples:
    a joint path with a kink at every sample, as a jittery surface normal gives."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    segs = []
    for seg in toolpath.segments:
        if seg.kind == "stroke":
            sign = np.where(np.arange(len(seg.positions_mm)) % 2 == 0, 1.0, -1.0)
            turn = Rotation.from_rotvec(np.radians(step_deg) * sign[:, None] * [0.0, 0.0, 1.0]).as_matrix()
            seg = replace(seg, rotations=seg.rotations @ turn)
        segs.append(seg)
    return replace(toolpath, segments=tuple(segs))


def test_a_kinked_stroke_keeps_every_limit_between_toppras_grid_points(robot, panel):
    """Finite differences of the 4 ms samples within the limits x (1 + 1e-6), where toppra timing the
    stroke on its own samples alone breaks them between its grid points."""
    from opl.robot.limits import LIMIT_SLACK, check_limits
    from opl.robot.stroke_timing import _stroke_path, _toppra, limit_ratios

    tp = _wobbly(raster_toolpath([dict(panel, height_mm=100.0)], step_mm=8.0), 3.0)
    jp = solve_toolpath(robot, tp)
    stroke = next(s for s in jp.segments if s.kind == "stroke")
    path = _stroke_path(stroke)
    plain = _toppra(robot, stroke, path, path.ss_waypoints, 1.0, 1.0)
    assert max(r.max() for r in limit_ratios(robot, plain)) > 1.05  # the case the refinement is for
    tr = time_joint_path(robot, jp)
    check = check_limits(robot, tr.time_s, tr.q)
    assert check.ok, (check.velocity_fraction, check.acceleration_fraction)
    assert LIMIT_SLACK == 1e-6 and check.acceleration_fraction.max() <= 1.0 + 1e-6


def test_limit_check_counts_samples_over_and_places_the_worst(robot):
    t = np.arange(0.0, 1.0, 0.004)
    q = np.zeros((len(t), 6))
    a = 1.5 * robot.acceleration_rad_s2[3]  # j4 accelerates at 1.5x its limit over 0.2-0.4 s
    w = np.clip(t - 0.2, 0.0, 0.2)
    q[:, 3] = 0.5 * a * w ** 2 + a * 0.2 * np.clip(t - 0.4, 0.0, None)
    from opl.robot.limits import check_limits

    check = check_limits(robot, t, q)
    assert not check.ok and check.acceleration_over[3] > 0 and check.acceleration_over.sum() == check.acceleration_over[3]
    assert check.acceleration_fraction[3] == pytest.approx(1.5, rel=1e-6)
    assert 0.2 <= check.worst_acceleration_time_s <= 0.4
    assert check_limits(robot, t, np.zeros((len(t), 6))).ok


def test_a_stroke_that_cannot_be_timed_is_skipped_and_the_program_goes_on(robot, panel, monkeypatch):
    """The middle stroke of three fails in toppra: the program runs the other two, passes the skipped one's
    ends with the gun off, and says which it skipped."""
    import opl.robot.stroke_timing as stroke_timing
    import opl.robot.timing as timing
    from opl.errors import TimingError
    from opl.robot.limits import check_limits

    jp = solve_toolpath(robot, raster_toolpath([dict(panel, height_mm=200.0)]))
    strokes = [s for s in jp.segments if s.kind == "stroke"]
    assert len(strokes) == 3
    bad = strokes[1].segment_index
    real = stroke_timing.time_stroke

    def failing(robot_, seg, *args):
        if seg.segment_index == bad:
            raise TimingError(f"stroke {seg.stroke} of patch {seg.patch}: no feasible speed along the stroke")
        return real(robot_, seg, *args)

    monkeypatch.setattr(timing, "time_stroke", failing)
    tr = time_joint_path(robot, jp)
    assert [(s.patch, s.stroke, s.reason) for s in tr.skipped] == [
        (strokes[1].patch, strokes[1].stroke, "no feasible speed along the stroke")]
    assert tr.skipped[0].message.startswith(f"stroke {strokes[1].stroke} of patch {strokes[1].patch} (")
    # two gun-on stretches, each as long as its stroke; the program still starts and ends at home at rest
    on = tr.gun_on.astype(int)
    assert np.count_nonzero(np.diff(on) == 1) == 2
    np.testing.assert_allclose(tr.q[[0, -1]], [robot.home_q_rad, robot.home_q_rad], atol=1e-9)
    np.testing.assert_allclose(tr.qd[[0, -1]], 0.0, atol=1e-9)
    assert check_limits(robot, tr.time_s, tr.q).ok
    # the arm passes the skipped stroke's start and end poses, gun off
    for q_end in strokes[1].q[[0, -1]]:
        near = np.linalg.norm(tr.q - q_end, axis=1).min()
        assert near < 0.02


def test_the_sampled_check_counts_positions_past_a_limit(robot):
    from opl.robot.limits import check_limits

    t = np.arange(0.0, 1.0, 0.004)
    q = np.zeros((len(t), 6))
    q[:, 0] = np.linspace(robot.lower_rad[0] + 0.1, robot.lower_rad[0] - 0.1, len(t))  # slow, but past the limit
    check = check_limits(robot, t, q)
    assert not check.ok
    assert check.position_over[0] == int(np.sum(q[:, 0] < robot.lower_rad[0] - 1e-9))
    assert check.position_over[1:].sum() == 0 and check.velocity_over.sum() == check.acceleration_over.sum() == 0


def test_a_stroke_follows_its_speed_profile(robot, panel):
    """A stroke whose commanded speed rises from 150 to 300 mm/s along it (1 / speed linear): the sampled
    tool speed follows the profile and the gun is on for the profile's time."""
    from dataclasses import replace

    from opl.toolpath import ToolPath

    tp = raster_toolpath([dict(panel, speed_mm_s=150.0)])
    segs = list(tp.segments)
    k = next(i for i, s in enumerate(segs) if s.kind == "stroke")
    s = segs[k]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(s.positions_mm, axis=0), axis=1))])
    prof = 1.0 / np.interp(arc, [0.0, arc[-1]], [1.0 / 150.0, 1.0 / 300.0])
    segs[k] = replace(s, speed_mm_s=300.0, profile_mm_s=prof)
    tp = ToolPath(tuple(segs), tp.meta)
    tr = time_joint_path(robot, solve_toolpath(robot, tp))
    assert not [sf for sf in tr.shortfalls if sf.stroke == s.stroke and sf.patch == s.patch]
    on = np.flatnonzero(tr.gun_on)
    first = on[: np.flatnonzero(np.diff(on) > 1)[0] + 1] if np.any(np.diff(on) > 1) else on
    p = forward_kinematics(robot, tr.q[first])[:, :3, 3]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) * tr.sample_rate_hz
    along = np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1)) - 0.5 * np.linalg.norm(np.diff(p, axis=0), axis=1)
    want = 1.0 / np.interp(along, [0.0, arc[-1]], [1.0 / 150.0, 1.0 / 300.0])
    assert np.abs(v / want - 1.0)[2:-2].max() < 0.01
    expected_s = float(np.trapezoid(1.0 / prof, arc))
    assert len(first) / tr.sample_rate_hz == pytest.approx(expected_s, abs=2.0 / tr.sample_rate_hz)


def test_a_stroke_no_clear_move_reaches_is_left_out_and_the_program_goes_on(robot, panel, monkeypatch):
    """Where no route clears the gun-off move into the middle stroke of three (the checks made to say so),
    the program leaves that stroke out, says why, and joins the first stroke to the third; nothing it
    runs was found in contact."""
    import trimesh

    import opl.robot.timing as timing
    from opl.robot.limits import check_limits

    jp = solve_toolpath(robot, raster_toolpath([dict(panel, height_mm=200.0)]))
    strokes = [s for s in jp.segments if s.kind == "stroke"]
    blocked = (strokes[1].patch, strokes[1].stroke)
    real = timing._clear_moves

    def clear_moves(robot_, checker, chains, ends, strokes_, gaps, *args):
        routes, found = real(robot_, checker, chains, ends, strokes_, gaps, *args)
        for g in chains:  # the move into the blocked stroke keeps touching whatever route is tried
            after = gaps[g].after
            if after is not None and (strokes_[after].patch, strokes_[after].stroke) == blocked:
                found[g] = 5
        return routes, found

    monkeypatch.setattr(timing, "_clear_moves", clear_moves)
    far = trimesh.creation.box(extents=(50.0, 50.0, 50.0)).apply_translation([-1500.0, 0.0, 200.0])
    tr = time_joint_path(robot, jp, part_mesh=far)
    assert [(s.patch, s.stroke) for s in tr.skipped] == [blocked]
    assert "no gun-off move reaches it" in tr.skipped[0].reason
    assert np.count_nonzero(np.diff(tr.gun_on.astype(int)) == 1) == 2
    assert not any(m.contact_samples for m in tr.moves)
    assert check_limits(robot, tr.time_s, tr.q).ok
