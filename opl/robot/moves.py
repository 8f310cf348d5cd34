"""Gun-off moves: ruckig jerk-limited point-to-point joint moves, chained through waypoints.

A chain goes from a joint state (q, qd, qdd), through waypoint configurations (k, 6), to a target
state. Each leg is one community-ruckig point-to-point calculation; ruckig's own intermediate-waypoint
feature is never used (the community version sends such problems to a remote server).

Waypoints are first visited at rest. Then pass-through velocities are tried: per joint, the harmonic
mean of the mean velocities of the two legs around the waypoint (zero where the joint reverses or stops
there, as in monotone cubic interpolation), scaled by PASS_THROUGH_SCALES and refined once with the new
leg durations; a candidate is kept only if every leg exists, stays inside the position limits, no joint
swings past the range spanned by its leg's ends by more than the rest chain does plus
PASS_THROUGH_OVERSHOOT_RAD, and the chain is faster. The waypoints themselves are always reached exactly
(a leg ends at its waypoint's configuration).

Limits: TIMING_LIMIT_FRACTION of the velocity and acceleration limits, and the jerk limit.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import ruckig

from opl.robot.model import TIMING_LIMIT_FRACTION, RobotModel

_RUCKIG_OK = (ruckig.Result.Working, ruckig.Result.Finished)
# Pass-through velocity candidates: multiples of the harmonic-mean leg velocity.
PASS_THROUGH_SCALES = (1.0, 1.6)
# How far (rad) a joint may swing beyond its leg's ends in a pass-through chain, beyond the rest chain.
PASS_THROUGH_OVERSHOOT_RAD = 0.01
# The search over pass-through velocities: candidate values (fractions of the velocity limit) per joint
# and waypoint, and how many sweeps over all of them.
SEARCH_FRACTIONS = (-0.5, -0.2, 0.0, 0.2, 0.5)
SEARCH_SWEEPS = 1


@dataclass(frozen=True)
class Move:
    """One ruckig trajectory between two joint states; `evaluate(t)` gives q, qd, qdd (m, 6). It pickles
    as its inputs (robot, start and target states) and is computed again where it is loaded (ruckig's
    trajectories do not pickle; the same inputs give the same trajectory)."""

    trajectory: ruckig.Trajectory
    inputs: tuple | None = None  # (robot, start, target) as given to ruckig

    def __reduce__(self):
        if self.inputs is None:
            raise TypeError("a Move made without its inputs does not pickle")
        return _recomputed, self.inputs

    @property
    def duration_s(self) -> float:
        return float(self.trajectory.duration)

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration_s)
        q, qd, qdd = (np.empty((len(t), 6)) for _ in range(3))
        for k, tk in enumerate(t):
            q[k], qd[k], qdd[k] = self.trajectory.at_time(float(tk))
        return q, qd, qdd

    def extrema(self) -> tuple[np.ndarray, np.ndarray]:
        """(6,) lowest and highest position of each joint along the move (rad): ruckig's, and those of its
        jerk-constant phases in closed form (`profile_extrema`), which ruckig's own can miss."""
        return self._extrema

    def quick_extrema(self) -> tuple[np.ndarray, np.ndarray]:
        """ruckig's own position extrema (Trajectory.position_extrema): cheap, for comparing candidate
        moves; the limits are checked with `extrema`."""
        ext = self.trajectory.position_extrema
        return np.array([e.min for e in ext]), np.array([e.max for e in ext])

    def rate_extrema(self) -> tuple[np.ndarray, np.ndarray]:
        """(6,) largest |velocity| (rad/s) and |acceleration| (rad/s^2) of each joint along the move, from
        its jerk-constant phases in closed form (`profile_rate_extrema`)."""
        return self._rates

    @functools.cached_property
    def _rates(self) -> tuple[np.ndarray, np.ndarray]:
        return profile_rate_extrema(self.trajectory)

    @functools.cached_property
    def _extrema(self) -> tuple[np.ndarray, np.ndarray]:
        ext = self.trajectory.position_extrema
        lo, hi = np.array([e.min for e in ext]), np.array([e.max for e in ext])
        plo, phi = profile_extrema(self.trajectory)
        return np.minimum(lo, plo), np.maximum(hi, phi)


def rest(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joint state at rest at q (6,)."""
    q = np.asarray(q, dtype=float)
    return q, np.zeros(6), np.zeros(6)


def _ruckig_input(robot: RobotModel, a, b, straight: bool = False) -> ruckig.InputParameter:
    inp = ruckig.InputParameter(6)
    if straight:  # every joint in the same phase: a rest-to-rest move is a straight joint segment
        inp.synchronization = ruckig.Synchronization.Phase
    inp.current_position, inp.current_velocity, inp.current_acceleration = (list(map(float, x)) for x in a)
    inp.target_position, inp.target_velocity, inp.target_acceleration = (list(map(float, x)) for x in b)
    inp.max_velocity = list(robot.velocity_rad_s * TIMING_LIMIT_FRACTION)
    inp.max_acceleration = list(robot.acceleration_rad_s2 * TIMING_LIMIT_FRACTION)
    inp.max_jerk = list(robot.jerk_rad_s3)
    return inp


def _ruckig_once(robot: RobotModel, start, target, straight: bool = False, exact: bool = True) -> Move | None:
    traj = ruckig.Trajectory(6)
    try:
        result = ruckig.Ruckig(6).calculate(_ruckig_input(robot, start, target, straight), traj)
    except ruckig.RuckigError:
        return None
    if result not in _RUCKIG_OK:
        return None
    move = Move(traj, (robot, start, target, straight))
    return move if _inside(robot, move, exact) else None


def _inside(robot: RobotModel, move: Move, exact: bool = True) -> bool:
    """Whether the move keeps inside the joint position limits (by ruckig's extrema alone, if not exact),
    and, exact, inside the true velocity and acceleration limits too: from a moving start ruckig may brake
    past the (TIMING_LIMIT_FRACTION) limits it was given, and a start near them can then break the true
    ones (a j6 at 1.0006 x its velocity limit, 70 ms after a stroke)."""
    lo, hi = move.extrema() if exact else move.quick_extrema()
    if np.any(lo < robot.lower_rad - 1e-9) or np.any(hi > robot.upper_rad + 1e-9):
        return False
    if not exact:
        return True
    v, a = move.rate_extrema()
    return not (np.any(v > robot.velocity_rad_s) or np.any(a > robot.acceleration_rad_s2))


def _phase_rates(t: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest |velocity| and |acceleration| per row of jerk-constant phases (each (rows, phases)): at the
    phase ends, and for the velocity where the acceleration a + j s crosses zero inside a phase."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s_mid = np.where(np.abs(j) > 1e-12, -a / j, np.nan)
    s = np.stack([np.zeros_like(t), t, s_mid], axis=-1)  # (rows, phases, 3)
    ok = np.isfinite(s) & (s >= 0.0) & (s <= t[..., None]) & (t[..., None] > 0.0)
    s = np.where(ok, s, 0.0)
    vel = np.abs(v[..., None] + a[..., None] * s + 0.5 * j[..., None] * s * s)
    acc = np.abs(a[..., None] + j[..., None] * s)
    return np.where(ok, vel, 0.0).max(axis=(-1, -2)), np.where(ok[..., :2], acc[..., :2], 0.0).max(axis=(-1, -2))


def _phase_extrema(t: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest position per row of jerk-constant phases (each (rows, phases): durations t, start
    states p, v, a, jerks j): the phase ends and every interior point where the velocity
    v + a s + j s^2 / 2 is zero."""
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = a * a - 2.0 * j * v
        root = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
        cubic = np.abs(j) > 1e-12
        s1 = np.where(cubic, (-a + root) / j, np.where(np.abs(a) > 1e-12, -v / a, np.nan))
        s2 = np.where(cubic, (-a - root) / j, np.nan)
    s = np.stack([np.zeros_like(t), t, s1, s2], axis=-1)  # (rows, phases, 4)
    ok = np.isfinite(s) & (s >= 0.0) & (s <= t[..., None])
    s = np.where(ok, s, 0.0)
    x = p[..., None] + v[..., None] * s + 0.5 * a[..., None] * s * s + j[..., None] * s ** 3 / 6.0
    live = ok & (t[..., None] > 0.0)
    lo = np.where(live, x, np.inf).min(axis=(-1, -2))
    hi = np.where(live, x, -np.inf).max(axis=(-1, -2))
    return lo, hi


def profile_extrema(trajectory) -> tuple[np.ndarray, np.ndarray]:
    """(dofs,) lowest and highest position of a ruckig Trajectory, from its profiles' jerk-constant phases
    (and their braking pre-phases) in closed form. Trajectory.position_extrema can miss the swing past a
    moving start (a j1 running at 0.67 rad/s 10 mrad from its limit was reported at the start position
    while it swung 30 mrad further)."""
    n = trajectory.degrees_of_freedom
    lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
    for section in trajectory.profiles:
        for phases in ([(prof.t, prof.p, prof.v, prof.a, prof.j) for prof in section],
                       [(b.t, b.p, b.v, b.a, b.j) for b in (prof.brake for prof in section)]):
            k = len(phases[0][0])
            t, p, v, a, j = (np.array([ph[i][:k] for ph in phases], dtype=float) for i in range(5))
            got_lo, got_hi = _phase_extrema(t, p, v, a, j)
            lo, hi = np.minimum(lo, got_lo), np.maximum(hi, got_hi)
    return lo, hi


def profile_rate_extrema(trajectory) -> tuple[np.ndarray, np.ndarray]:
    """(dofs,) largest |velocity| and |acceleration| of a ruckig Trajectory over its profiles' jerk-constant
    phases and their braking pre-phases, in closed form."""
    n = trajectory.degrees_of_freedom
    vmax, amax = np.zeros(n), np.zeros(n)
    for section in trajectory.profiles:
        for phases in ([(prof.t, prof.v, prof.a, prof.j) for prof in section],
                       [(b.t, b.v, b.a, b.j) for b in (prof.brake for prof in section)]):
            k = len(phases[0][0])
            t, v, a, j = (np.array([ph[i][:k] for ph in phases], dtype=float) for i in range(4))
            got_v, got_a = _phase_rates(t, v, a, j)
            vmax, amax = np.maximum(vmax, got_v), np.maximum(amax, got_a)
    return vmax, amax


def _recomputed(robot: RobotModel, start, target, straight: bool = False) -> Move:
    move = _ruckig_once(robot, start, target, straight)
    if move is None:  # cannot happen for inputs that gave a move before
        raise RuntimeError("ruckig found no move for inputs it solved before")
    return move


def _clip_state(robot: RobotModel, state, zero_acceleration: bool = False):
    """A joint state with velocity and acceleration just inside the move limits (ruckig is strict)."""
    q, qd, qdd = (np.asarray(x, dtype=float) for x in state)
    vmax = robot.velocity_rad_s * TIMING_LIMIT_FRACTION * (1 - 1e-6)
    amax = robot.acceleration_rad_s2 * TIMING_LIMIT_FRACTION * (1 - 1e-6)
    qdd = np.zeros(6) if zero_acceleration else np.clip(qdd, -amax, amax)
    return q, np.clip(qd, -vmax, vmax), qdd


def ruckig_move(robot: RobotModel, start, target, straight: bool = False, exact: bool = True) -> Move | None:
    """Jerk-limited move between joint states (q, qd, qdd) (each (6,)), or None if ruckig finds none or
    the move would leave the joint position limits. Retries with zero end accelerations. straight: the
    joints phase-synchronised, so that a move between two rests keeps to the straight joint segment.
    exact False: the limits by ruckig's own extrema only (a search's candidates; `_inside` checks the one
    kept)."""
    move = _ruckig_once(robot, _clip_state(robot, start), _clip_state(robot, target), straight, exact)
    if move is None and (np.any(start[2]) or np.any(target[2])):
        move = _ruckig_once(robot, _clip_state(robot, start, True), _clip_state(robot, target, True), straight,
                            exact)
    return move


@dataclass(frozen=True)
class Chain:
    """Moves from a start state through waypoints to a target state, in order.

    moves: one per leg (len(waypoints) + 1). pass_through_rad_s: (k, 6) the velocities at the
    waypoints (zeros where visited at rest).
    """

    moves: tuple[Move, ...]
    pass_through_rad_s: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(sum(m.duration_s for m in self.moves))

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd (m, 6) at times t (m,) from the chain's start."""
        t = np.asarray(t, dtype=float)
        starts = np.concatenate([[0.0], np.cumsum([m.duration_s for m in self.moves])])
        which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.moves) - 1)
        q, qd, qdd = (np.empty((len(t), 6)) for _ in range(3))
        for k, m in enumerate(self.moves):
            sel = which == k
            if sel.any():
                q[sel], qd[sel], qdd[sel] = m.evaluate(t[sel] - starts[k])
        return q, qd, qdd


def _legs(robot: RobotModel, states: list, straight: bool = False) -> list[Move] | None:
    legs = []
    for a, b in zip(states[:-1], states[1:]):
        m = ruckig_move(robot, a, b, straight)
        if m is None:
            return None
        legs.append(m)
    return legs


def _overshoot(legs: list[Move], points: np.ndarray) -> np.ndarray:
    """(legs, 6) how far each joint swings beyond the range of its leg's end positions (rad)."""
    out = np.empty((len(legs), 6))
    for i, m in enumerate(legs):
        lo, hi = m.quick_extrema()  # as the search compares its candidates
        a, b = points[i], points[i + 1]
        out[i] = np.maximum(np.minimum(a, b) - lo, hi - np.maximum(a, b)).clip(min=0.0)
    return out


def pass_through_velocities(robot: RobotModel, points: np.ndarray, durations, scale: float = 1.0) -> np.ndarray:
    """(k, 6) joint velocities at the k = len(points) - 2 interior points of a chain.

    points (k + 2, 6) rad: start, waypoints, target; durations (k + 1,) s of the legs between them.
    Per joint the harmonic mean of the legs' mean velocities (0 where their signs differ), times
    `scale`, within the move velocity limit.
    """
    points = np.asarray(points, dtype=float)
    dt = np.maximum(np.asarray(durations, dtype=float), 1e-9)[:, None]
    slope = np.diff(points, axis=0) / dt
    s1, s2 = slope[:-1], slope[1:]
    same = s1 * s2 > 0
    v = np.where(same, 2.0 * s1 * s2 / np.where(same, s1 + s2, 1.0), 0.0) * scale
    vmax = robot.velocity_rad_s * TIMING_LIMIT_FRACTION * (1 - 1e-6)
    return np.clip(v, -vmax, vmax)


def _search_velocities(robot: RobotModel, start, wps: np.ndarray, target, v0: np.ndarray, allowed: np.ndarray,
                       points: np.ndarray):
    """Coordinate search over the pass-through velocities (k, 6) from v0 for the shortest chain whose legs
    keep within `allowed` overshoot (legs, 6). Returns (legs, v) or None if v0 itself is infeasible."""
    vmax = robot.velocity_rad_s * TIMING_LIMIT_FRACTION * (1 - 1e-6)
    k = len(wps)

    def state(i, v):  # joint state at chain point i (0: start, k + 1: target)
        if i == 0:
            return start
        if i == k + 1:
            return target
        return wps[i - 1], v[i - 1], np.zeros(6)

    def leg(i, v):  # leg i (from point i to i + 1), or None if missing or overshooting
        m = ruckig_move(robot, state(i, v), state(i + 1, v), exact=False)
        if m is None:
            return None
        lo, hi = m.quick_extrema()
        a, b = points[i], points[i + 1]
        over = np.maximum(np.minimum(a, b) - lo, hi - np.maximum(a, b))
        return None if np.any(over > allowed[i]) else m

    v = v0.copy()
    legs = [leg(i, v) for i in range(k + 1)]
    if any(m is None for m in legs):
        return None
    for _ in range(SEARCH_SWEEPS):
        improved = False
        for i in range(k):
            for j in range(6):
                here = legs[i].duration_s + legs[i + 1].duration_s
                best = None
                for f in SEARCH_FRACTIONS:
                    trial = v.copy()
                    trial[i, j] = f * vmax[j]
                    if abs(trial[i, j] - v[i, j]) < 1e-9:
                        continue
                    a, b = leg(i, trial), leg(i + 1, trial)
                    if a is None or b is None:
                        continue
                    d = a.duration_s + b.duration_s
                    if d < here - 1e-6:
                        here, best = d, (trial[i, j], a, b)
                if best is not None:
                    v[i, j], legs[i], legs[i + 1] = best
                    improved = True
        if not improved:
            break
    return legs, v


def chain_moves(robot: RobotModel, start, waypoints, target, pass_through: bool = True,
                straight: bool = False) -> Chain | None:
    """The fastest verified chain from `start` through `waypoints` (k, 6) to `target` (module docstring),
    or None if no leg sequence exists even with the waypoints visited at rest. straight: the legs
    phase-synchronised (`ruckig_move`); with pass_through False, the legs between waypoints then keep to
    the straight joint segments between them."""
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 6)
    points = np.vstack([np.asarray(start[0], dtype=float)[None], wps, np.asarray(target[0], dtype=float)[None]])
    legs = _legs(robot, [start] + [rest(q) for q in wps] + [target], straight)
    if legs is None:
        return None
    best = Chain(tuple(legs), np.zeros((len(wps), 6)))
    if not pass_through or not len(wps):
        return best
    allowed = _overshoot(legs, points) + PASS_THROUGH_OVERSHOOT_RAD
    rest_durations = [m.duration_s for m in legs]
    seeds = [np.zeros((len(wps), 6))]
    for scale in PASS_THROUGH_SCALES:
        seeds.append(pass_through_velocities(robot, points, rest_durations, scale))
    for v0 in seeds:
        got = _search_velocities(robot, start, wps, target, v0, allowed, points)
        if got is None:
            continue
        chain = Chain(tuple(got[0]), got[1])
        if chain.duration_s < best.duration_s - 1e-9 and all(_inside(robot, m) for m in chain.moves):
            best = chain
    return best
