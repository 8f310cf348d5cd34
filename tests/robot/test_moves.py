"""Gun-off move chains: waypoints reached exactly, limits kept, pass-through never slower than rest."""

import numpy as np
import pytest

from opl.robot.moves import chain_moves, pass_through_velocities, rest, ruckig_move

TOL = 1e-6


def _limits_hold(robot, chain, rate=500.0):
    t = np.linspace(0.0, chain.duration_s, max(3, int(chain.duration_s * rate)))
    q, qd, qdd = chain.evaluate(t)
    assert np.all(q >= robot.lower_rad - TOL) and np.all(q <= robot.upper_rad + TOL)
    assert np.all(np.abs(qd) <= robot.velocity_rad_s * (1 + TOL))
    assert np.all(np.abs(qdd) <= robot.acceleration_rad_s2 * (1 + TOL))


def test_pass_through_velocity_is_the_harmonic_mean_or_zero(robot):
    points = np.zeros((3, 6))
    points[1, 0], points[2, 0] = 1.0, 3.0  # j1: slopes 1 and 2 rad/s -> 2 * 1 * 2 / 3
    points[1, 1], points[2, 1] = 0.5, 0.2  # j2 reverses: 0
    v = pass_through_velocities(robot, points, [1.0, 1.0])
    assert v.shape == (1, 6)
    assert v[0, 0] == pytest.approx(4.0 / 3.0)
    assert v[0, 1] == 0.0 and np.all(v[0, 2:] == 0.0)
    fast = pass_through_velocities(robot, points * 100.0, [1.0, 1.0])
    assert np.all(np.abs(fast) <= robot.velocity_rad_s)


def test_chain_reaches_every_waypoint_and_keeps_the_limits(robot):
    q0 = robot.home_q_rad
    wps = q0 + np.array([[0.3, 0.1, -0.1, 0.2, 0.1, 0.4],
                         [0.7, 0.2, -0.2, 0.5, 0.2, 0.9],
                         [1.0, 0.1, -0.3, 0.6, 0.1, 1.5]])
    target = q0 + np.array([1.2, -0.1, -0.2, 0.4, 0.0, 1.8])
    chain = chain_moves(robot, rest(q0), wps, rest(target))
    slow = chain_moves(robot, rest(q0), wps, rest(target), pass_through=False)
    assert len(chain.moves) == len(wps) + 1
    ends = np.cumsum([m.duration_s for m in chain.moves])
    q_end, _, _ = chain.evaluate(ends)
    np.testing.assert_allclose(q_end[:-1], wps, atol=1e-9)  # each waypoint at the end of its leg
    np.testing.assert_allclose(q_end[-1], target, atol=1e-9)
    _limits_hold(robot, chain)
    _limits_hold(robot, slow)
    # j1 and j6 move one way all along: they pass the waypoints moving, and the chain is faster.
    assert np.all(slow.pass_through_rad_s == 0.0)
    assert np.all(np.abs(chain.pass_through_rad_s[:, [0, 5]]) > 0.05)
    assert chain.duration_s < 0.9 * slow.duration_s


def test_chain_from_a_moving_state_and_without_waypoints(robot):
    q0 = robot.home_q_rad
    start = (q0, np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.3]), np.zeros(6))
    target = rest(q0 + 0.4)
    chain = chain_moves(robot, start, np.zeros((0, 6)), target)
    direct = ruckig_move(robot, start, target)
    assert len(chain.moves) == 1 and chain.duration_s == pytest.approx(direct.duration_s)
    q, qd, _ = chain.evaluate(np.array([0.0]))
    np.testing.assert_allclose(q[0], q0, atol=1e-12)
    np.testing.assert_allclose(qd[0], start[1], atol=1e-9)
    _limits_hold(robot, chain)


def test_move_past_a_joint_limit_is_refused(robot):
    q = robot.home_q_rad.copy()
    q[0] = robot.upper_rad[0] - 0.01
    start = (q, np.array([3.0, 0.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(6))  # j1 at 3 rad/s, 0.01 rad from its limit
    assert ruckig_move(robot, start, rest(q)) is None  # it cannot stop before the limit
    assert chain_moves(robot, start, np.zeros((0, 6)), rest(q)) is None


def test_a_chain_pickles_as_its_inputs_and_comes_back_the_same(robot):
    """Moves cross to the helper process as their ruckig inputs and are solved again there."""
    import pickle

    q0, q2 = robot.home_q_rad, robot.home_q_rad + np.array([0.6, -0.2, 0.3, 0.5, -0.4, 0.8])
    chain = chain_moves(robot, rest(q0), [0.5 * (q0 + q2) + 0.05], rest(q2))
    back = pickle.loads(pickle.dumps(chain))
    assert len(back.moves) == len(chain.moves)
    t = np.linspace(0.0, chain.duration_s, 57)
    for got, want in zip(back.evaluate(t), chain.evaluate(t)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(back.pass_through_rad_s, chain.pass_through_rad_s)


def test_a_move_braking_from_speed_near_a_limit_stays_inside_it(robot):
    # j1 runs towards its lower limit at 0.67 rad/s, 0.01 rad from it: braking swings it past the start,
    # which ruckig's own position extrema miss; the move is refused rather than run past the limit
    from opl.robot.moves import ruckig_move, rest

    q = np.array([robot.lower_rad[0] + 0.0097, -0.54, -1.0, 0.5, -1.3, -0.6])
    target = q.copy()
    target[0] += 0.6
    start = (q, np.array([-0.667, 0.35, 0.0, 0.0, 0.0, 0.0]), np.zeros(6))
    move = ruckig_move(robot, start, rest(target))
    if move is not None:
        got, _, _ = move.evaluate(np.linspace(0.0, move.duration_s, 2001))
        assert got[:, 0].min() >= robot.lower_rad[0] - 1e-9
    assert move is None  # this one cannot brake in 0.01 rad at the acceleration limit
    lo, _ = ruckig_move(robot, (q, np.array([-0.05, 0.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(6)), rest(target)).extrema()
    assert lo[0] >= robot.lower_rad[0]


def test_profile_extrema_bound_dense_samples_of_random_moves(robot):
    # the closed-form extrema of the jerk-constant phases against 3000 samples of each move
    from opl.robot.moves import profile_extrema

    rng = np.random.default_rng(5)
    for k in range(40):
        q, target = (rng.uniform(robot.lower_rad * 0.8, robot.upper_rad * 0.8) for _ in range(2))
        v = rng.uniform(-0.5, 0.5, 6) * robot.velocity_rad_s if k % 2 else np.zeros(6)
        a = rng.uniform(-0.5, 0.5, 6) * robot.acceleration_rad_s2 if k % 3 == 0 else np.zeros(6)
        move = ruckig_move(robot, (q, v, a), rest(target))
        if move is None:
            continue
        got, _, _ = move.evaluate(np.linspace(0.0, move.duration_s, 3001))
        lo, hi = profile_extrema(move.trajectory)
        assert np.all(lo <= got.min(axis=0) + 1e-9) and np.all(hi >= got.max(axis=0) - 1e-9)
        assert np.all(got.min(axis=0) - lo < 1e-4) and np.all(hi - got.max(axis=0) < 1e-4)


def test_rate_extrema_are_the_moves_own_and_a_move_that_brakes_past_the_true_limits_is_refused(robot):
    """From a j6 at 0.9 of its velocity limit still accelerating at 0.9 of its acceleration limit, ruckig's
    jerk-limited braking overshoots the true velocity limit: the closed-form extrema say so (as dense
    sampling does), and the exact check refuses the move, so the timing slows the join instead."""
    from opl.robot.moves import rest, ruckig_move

    q0 = robot.home_q_rad
    start = (q0, np.r_[np.zeros(5), 0.9 * robot.velocity_rad_s[5]], np.r_[np.zeros(5), 0.9 * robot.acceleration_rad_s2[5]])
    quick = ruckig_move(robot, start, rest(q0 + 0.5), exact=False)
    assert quick is not None
    v, a = quick.rate_extrema()
    t = np.linspace(0.0, quick.duration_s, 20001)
    _, qd, qdd = quick.evaluate(t)
    assert np.allclose(v, np.abs(qd).max(axis=0), rtol=1e-4)
    assert np.allclose(a, np.abs(qdd).max(axis=0), rtol=2e-3)
    assert v[5] > robot.velocity_rad_s[5]
    kept = ruckig_move(robot, start, rest(q0 + 0.5), exact=True)  # the retry from zero acceleration
    _, qd, qdd = kept.evaluate(np.linspace(0.0, kept.duration_s, 20001))
    assert np.all(np.abs(qd).max(axis=0) <= robot.velocity_rad_s)
    assert np.all(np.abs(qdd).max(axis=0) <= robot.acceleration_rad_s2)
    assert np.allclose(qdd[0], 0.0, atol=1e-9)
    calm = (q0, np.r_[np.zeros(5), 0.5 * robot.velocity_rad_s[5]], np.zeros(6))
    assert ruckig_move(robot, calm, rest(q0 + 0.5), exact=True) is not None
