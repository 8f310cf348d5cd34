"""Clearance of the arm and gun to the part, the floor and themselves along a joint trajectory.

PyBullet's getClosestPoints between each robot link and the part (a static concave mesh, world mm) and,
optionally, the floor (the world's z = 0 plane), within a small margin. Keep the margin small (tens of
mm): against a concave mesh PyBullet returns one point per triangle within it.

Self-collision (`self_collision`, on by default in `check_collisions`): every pair of links with collision
geometry that are not rigidly attached or joined by a joint, and that are clear of each other by more
than the margin at the zero configuration (pairs the primitive geometry overlaps there by construction are
left out, like an allowed-collision matrix; `self_pairs`), is checked at every checked sample; a contact
is reported with obstacle "self:<other link>". The gun-off move planner (opl.robot.gun_off) avoids the
part and the floor only; self contacts are reported, not re-planned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from opl.errors import ConfigError
from opl.robot.bullet import MM, BulletWorld
from opl.robot.model import CLEARANCE_MARGIN_MM, RobotModel

DEFAULT_MARGIN_MM = CLEARANCE_MARGIN_MM
# Links that stand on the floor by construction (the base) are not checked against it.
FLOOR_EXEMPT_LINKS = ("base_link",)
#: Link pairs not checked for self-collision: ABB's joint limits keep the real arm's upper arm and forearm
#: (joint 3) and forearm and flange (joint 5) apart, but the model's primitive boxes and cylinders overlap
#: inside those limits (the upper-arm box meets the forearm tube from q3 = +0.5 rad).
SELF_COLLISION_IGNORED = (("link_2", "link_4"), ("link_4", "link_6"))


@dataclass(frozen=True)
class Contact:
    """A robot link closer than the margin to an obstacle at one trajectory sample.

    distance_mm < 0 is penetration. point_mm (3,): the closest point on the link (world mm).
    """

    sample: int
    time_s: float
    link: str
    obstacle: str  # "part", "floor" or "self:<other link>"
    distance_mm: float
    point_mm: np.ndarray

    @property
    def message(self) -> str:
        state = "penetrates" if self.distance_mm < 0 else "is within"
        other = f"link {self.obstacle[5:]} (self-collision)" if self.obstacle.startswith("self:") else \
            f"the {self.obstacle}"
        return f"t = {self.time_s:.3f} s (sample {self.sample}): {self.link} {state} {other} ({self.distance_mm:+.1f} mm)"


@dataclass(frozen=True)
class CollisionReport:
    """Contacts (the closest one per sample, link and obstacle) over the checked samples."""

    contacts: tuple[Contact, ...]
    checked_samples: np.ndarray
    margin_mm: float

    @property
    def ok(self) -> bool:
        return not self.contacts

    @property
    def samples(self) -> np.ndarray:
        """Sorted unique sample indices with a contact."""
        return np.unique([c.sample for c in self.contacts]).astype(int)

    @property
    def min_distance_mm(self) -> float:
        """Smallest distance among the contacts (inf when there is none within the margin)."""
        return min((c.distance_mm for c in self.contacts), default=float("inf"))

    def summary(self, limit: int = 10) -> list[str]:
        """One line per link and obstacle: how many samples, the first time and the worst distance."""
        groups: dict[tuple[str, str], list[Contact]] = {}
        for c in self.contacts:
            groups.setdefault((c.link, c.obstacle), []).append(c)
        lines = []
        for (link, obstacle), cs in sorted(groups.items()):
            worst = min(cs, key=lambda c: c.distance_mm)
            lines.append(f"{link} near the {obstacle} at {len(cs)} samples from t = {cs[0].time_s:.3f} s, "
                         f"closest {worst.distance_mm:+.1f} mm at t = {worst.time_s:.3f} s")
        return lines[:limit]


class ClearanceChecker:
    """The robot, the part and the floor in one PyBullet world, for repeated clearance queries.

    Use as a context manager. part_mesh: trimesh-like (vertices (v, 3) world mm, faces (f, 3)) or None;
    floor: the z = 0 plane. `contacts(q)` lists the links within margin_mm of an obstacle at one
    configuration (the closest point per link and obstacle).
    """

    def __init__(self, robot: RobotModel, part_mesh=None, floor: bool = True,
                 margin_mm: float = DEFAULT_MARGIN_MM, self_collision: bool = False):
        if not margin_mm > 0:
            raise ConfigError(f"check_collisions: margin_mm = {margin_mm} must be > 0")
        self.margin_mm = float(margin_mm)
        self.world = BulletWorld(robot, part_mesh=part_mesh, floor=floor, gravity=False)
        w = self.world
        self._exempt = {w.link_index[n] for n in FLOOR_EXEMPT_LINKS if n in w.link_index}
        self._obstacles = [(oid, "part") for oid in w.part_ids] + (
            [(w.floor_id, "floor")] if w.floor_id is not None else [])
        self._last_hit: tuple[int, int] | None = None  # (obstacle body, link) of the last in_contact hit
        self.self_pairs: tuple[tuple[int, int], ...] = self._self_pairs() if self_collision else ()
        links = sorted({i for pair in self.self_pairs for i in pair})
        self._pair_links = links
        self._pair_index = np.array([[links.index(a), links.index(b)] for a, b in self.self_pairs],
                                    dtype=np.int64).reshape(-1, 2)

    def _self_pairs(self) -> tuple[tuple[int, int], ...]:
        """Link pairs to check for self-collision (module docstring)."""
        w = self.world
        c = w.client
        n = pb.getNumJoints(w.robot_id, physicsClientId=c)
        parent = {i: pb.getJointInfo(w.robot_id, i, physicsClientId=c)[16] for i in range(n)}
        moving = {i: pb.getJointInfo(w.robot_id, i, physicsClientId=c)[2] != pb.JOINT_FIXED for i in range(n)}

        def body(i: int) -> int:  # the link a link is rigidly attached to, up the fixed joints
            while i >= 0 and not moving[i]:
                i = parent[i]
            return i

        shaped = [i for i in range(-1, n)
                  if pb.getCollisionShapeData(w.robot_id, i, physicsClientId=c)]
        w.set_q(np.zeros(6))
        pairs = []
        for k, a in enumerate(shaped):
            for b in shaped[k + 1:]:
                ra, rb = body(a), body(b)
                if ra == rb or (rb >= 0 and body(parent[rb]) == ra) or (ra >= 0 and body(parent[ra]) == rb):
                    continue  # rigidly attached, or joined by one joint
                names = {w.link_name.get(a), w.link_name.get(b)}
                if any(names == set(pair) for pair in SELF_COLLISION_IGNORED):
                    continue
                if pb.getClosestPoints(w.robot_id, w.robot_id, self.margin_mm * MM, linkIndexA=a, linkIndexB=b,
                                       physicsClientId=c):
                    continue  # overlapping at the zero configuration by construction
                pairs.append((a, b))
        return tuple(pairs)

    def near_self_pairs(self) -> list[tuple[int, int]]:
        """The self pairs whose axis-aligned boxes, grown by the margin, overlap at the current
        configuration (PyBullet's own link boxes): only those can be within the margin."""
        if not self.self_pairs:
            return []
        w = self.world
        boxes = np.array([np.concatenate(pb.getAABB(w.robot_id, i, physicsClientId=w.client))
                          for i in self._pair_links])  # (k, 6): min xyz, max xyz (m)
        lo, hi = boxes[:, :3] - self.margin_mm * MM, boxes[:, 3:] + self.margin_mm * MM
        a, b = self._pair_index[:, 0], self._pair_index[:, 1]
        overlap = np.all((lo[a] <= hi[b]) & (lo[b] <= hi[a]), axis=1)
        return [self.self_pairs[k] for k in np.flatnonzero(overlap)]

    def __enter__(self) -> "ClearanceChecker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.world.close()

    @property
    def has_obstacles(self) -> bool:
        return bool(self._obstacles)

    def in_contact(self, q) -> bool:
        """Whether any link is within the margin of an obstacle at q (6,) rad. Cheaper than `contacts`
        where links penetrate a fine mesh: the link found last time is asked first, on its own."""
        world = self.world
        world.set_q(q)
        c, d = world.client, self.margin_mm * MM
        if self._last_hit is not None:
            oid, link = self._last_hit
            if pb.getClosestPoints(world.robot_id, oid, d, linkIndexA=link, physicsClientId=c):
                return True
        self._last_hit = None
        for oid, name in self._obstacles:
            for p in pb.getClosestPoints(world.robot_id, oid, d, physicsClientId=c):
                if not (name == "floor" and p[3] in self._exempt):
                    self._last_hit = (oid, p[3])
                    return True
        for a, b in self.near_self_pairs():
            if pb.getClosestPoints(world.robot_id, world.robot_id, d, linkIndexA=a, linkIndexB=b, physicsClientId=c):
                return True
        return False

    def contacts(self, q, sample: int = 0, time_s: float = 0.0) -> list[Contact]:
        """Contacts at one configuration q (6,) rad, labelled with `sample` and `time_s`."""
        world = self.world
        world.set_q(q)
        # (getClosestPoints computes its own narrow phase after a joint reset)
        out = []
        best: dict[str, dict[int, tuple]] = {}  # per obstacle (a part in several bodies is one) and link
        for oid, name in self._obstacles:
            pts = pb.getClosestPoints(world.robot_id, oid, self.margin_mm * MM, physicsClientId=world.client)
            near = best.setdefault(name, {})
            for p in pts:
                link = p[3]
                if name == "floor" and link in self._exempt:
                    continue
                if link not in near or p[8] < near[link][8]:
                    near[link] = p
        for name, near in best.items():
            for link, p in sorted(near.items()):
                out.append(Contact(int(sample), float(time_s), world.link_name.get(link, str(link)), name,
                                   float(p[8]) / MM, np.asarray(p[5]) / MM))
        for a, b in self.near_self_pairs():
            pts = pb.getClosestPoints(world.robot_id, world.robot_id, self.margin_mm * MM, linkIndexA=a,
                                      linkIndexB=b, physicsClientId=world.client)
            if pts:
                p = min(pts, key=lambda p: p[8])
                out.append(Contact(int(sample), float(time_s), world.link_name.get(a, str(a)),
                                   f"self:{world.link_name.get(b, str(b))}", float(p[8]) / MM, np.asarray(p[5]) / MM))
        return out


class SelfClearance:
    """`clear(q)`: whether the arm keeps clear of itself (the self pairs of `ClearanceChecker`, within the
    margin) at every configuration of q (m, 6) rad; for the IK's branch choice. A context manager."""

    def __init__(self, robot: RobotModel, margin_mm: float = DEFAULT_MARGIN_MM):
        self.checker = ClearanceChecker(robot, part_mesh=None, floor=False, margin_mm=margin_mm,
                                        self_collision=True)

    def __enter__(self) -> "SelfClearance":
        return self

    def __exit__(self, *exc) -> None:
        self.checker.close()

    def clear(self, q) -> bool:
        w = self.checker.world
        d = self.checker.margin_mm * MM
        for qi in np.atleast_2d(np.asarray(q, dtype=float)):
            w.set_q(qi)
            for a, b in self.checker.near_self_pairs():
                if pb.getClosestPoints(w.robot_id, w.robot_id, d, linkIndexA=a, linkIndexB=b,
                                       physicsClientId=w.client):
                    return False
        return True


class ArmClearance:
    """`clear(q)`: whether the arm keeps clear of itself, the part and the floor (within the margin) at the
    configurations q (m, 6) rad; for the IK's branch choice of a whole program, so that a stroke runs on
    a branch that does not take the arm through the part where one exists. `touches_obstacle(q)`: the
    part and floor half alone. The obstacles are checked at every `stride`-th configuration and the last
    (a stroke's dense samples are at most 10 mm or 5 deg apart). arm: a SelfClearance to use (default: one
    of its own, closed with this one). A context manager."""

    def __init__(self, robot: RobotModel, part_mesh, margin_mm: float = DEFAULT_MARGIN_MM, stride: int = 2,
                 arm: "SelfClearance | None" = None):
        self._own_arm = arm is None
        self.arm = SelfClearance(robot, margin_mm) if arm is None else arm
        self.part = ClearanceChecker(robot, part_mesh=part_mesh, floor=True, margin_mm=margin_mm)
        self.stride = max(1, int(stride))

    def __enter__(self) -> "ArmClearance":
        return self

    def __exit__(self, *exc) -> None:
        if self._own_arm:
            self.arm.checker.close()
        self.part.close()

    def touches_obstacle(self, q) -> bool:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        picks = [*range(0, len(q) - 1, self.stride), len(q) - 1]
        return any(self.part.in_contact(q[k]) for k in picks)

    def clear(self, q) -> bool:
        return self.arm.clear(q) and not self.touches_obstacle(q)


_SHARED: dict = {}


def shared_self_clearance(robot: RobotModel, margin_mm: float = DEFAULT_MARGIN_MM) -> SelfClearance:
    """One SelfClearance per robot model and margin for the whole process (its PyBullet client is
    closed at exit): for callers that ask many small questions, like the planner's reach test."""
    key = (str(robot.urdf_path), float(margin_mm))
    if key not in _SHARED:
        import atexit

        arm = _SHARED[key] = SelfClearance(robot, margin_mm)
        atexit.register(arm.checker.close)
    return _SHARED[key]


def check_collisions(robot: RobotModel, time_s, q, part_mesh=None, floor: bool = True,
                     margin_mm: float = DEFAULT_MARGIN_MM, stride: int = 1,
                     self_collision: bool = True) -> CollisionReport:
    """Check robot links against the part, the floor and (self_collision) each other at every `stride`-th
    sample (and the last).

    time_s (n,) s and q (n, 6) rad (e.g. JointTrajectory.time_s, .q); part_mesh: a trimesh-like mesh
    (vertices (v, 3) world mm, faces (f, 3)) or None.
    """
    t = np.asarray(time_s, dtype=float)
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6 or len(t) != len(q):
        raise ConfigError(f"check_collisions: time_s {t.shape} and q {q.shape} want (n,) and (n, 6)")
    if not margin_mm > 0 or stride < 1:
        raise ConfigError(f"check_collisions: margin_mm = {margin_mm} must be > 0, stride = {stride} >= 1")
    samples = np.arange(0, len(q), int(stride))
    if len(q) and samples[-1] != len(q) - 1:
        samples = np.append(samples, len(q) - 1)
    contacts: list[Contact] = []
    with ClearanceChecker(robot, part_mesh=part_mesh, floor=floor, margin_mm=margin_mm,
                          self_collision=self_collision) as checker:
        for i in samples:
            contacts += checker.contacts(q[i], int(i), float(t[i]))
    return CollisionReport(tuple(contacts), samples, float(margin_mm))
