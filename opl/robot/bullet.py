"""A PyBullet DIRECT world with the robot, optionally the part (static concave mesh) and the floor.

This is the one place where mm become m for PyBullet: the world is built in metres from the robot model
(URDF, base position in mm) and a part mesh given in world mm; poses come back in mm.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from opl.errors import GeometryError
from opl.robot.model import pose_matrix, JOINT_NAMES, TCP_LINK, RobotModel

MM = 1e-3  # metres per millimetre


def _mesh_arrays(part_mesh) -> tuple[np.ndarray, np.ndarray]:
    """(v, 3) vertices (m) and flat triangle indices of a trimesh-like mesh in world mm."""
    vertices = np.asarray(part_mesh.vertices, dtype=float)
    faces = np.asarray(part_mesh.faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3 or faces.ndim != 2 or faces.shape[1] != 3 \
            or len(faces) == 0:
        raise GeometryError(f"part mesh with vertices {vertices.shape} and faces {faces.shape}: want (v, 3), (f, 3)")
    if not np.all(np.isfinite(vertices)):
        raise GeometryError("part mesh has non-finite vertices")
    return vertices * MM, faces.reshape(-1)


#: Faces per PyBullet mesh shape: one shape takes a bounded number of vertices and indices (a 210 k-face
#: chair fails in createCollisionShape), so a larger mesh becomes several static bodies of this many faces
#: at most, each with only its own vertices.
MAX_SHAPE_FACES = 100_000


def static_mesh_bodies(client: int, vertices_m: np.ndarray, faces: np.ndarray) -> list[int]:
    """Static concave-mesh bodies for a triangle mesh (vertices in metres), as few as MAX_SHAPE_FACES
    allows, in face order; their union is the mesh."""
    vertices_m = np.asarray(vertices_m, dtype=float)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    bodies = []
    for a in range(0, len(faces), MAX_SHAPE_FACES):
        chunk = faces[a:a + MAX_SHAPE_FACES]
        if len(faces) <= MAX_SHAPE_FACES and len(vertices_m) <= MAX_SHAPE_FACES:
            v, idx = vertices_m, chunk.ravel()
        else:
            used, idx = np.unique(chunk.ravel(), return_inverse=True)
            v = vertices_m[used]
        shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=v.tolist(), indices=idx.tolist(),
                                        physicsClientId=client)
        bodies.append(pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=client))
    return bodies


class BulletWorld:
    """PyBullet DIRECT client with the robot (fixed base), optional part and floor; use as a context
    manager. Attributes: client, robot_id, part_ids (the part's bodies: one, or several for a mesh over
    MAX_SHAPE_FACES), part_id (the first, or None), floor_id (or None), joint_indices (6,),
    link_index {link name: index; base_link -1}, tcp_index."""

    def __init__(self, robot: RobotModel, part_mesh=None, floor: bool = False, gravity: bool = True,
                 time_step_s: float = 1.0 / 1000.0):
        self.robot = robot
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        try:
            pb.setGravity(0.0, 0.0, -9.81 if gravity else 0.0, physicsClientId=c)
            pb.setTimeStep(time_step_s, physicsClientId=c)
            self.robot_id = pb.loadURDF(
                str(robot.urdf_path), basePosition=(robot.base_position_mm * MM).tolist(),
                useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
            self.link_index = {"base_link": -1}
            joint_by_name = {}
            for i in range(pb.getNumJoints(self.robot_id, physicsClientId=c)):
                info = pb.getJointInfo(self.robot_id, i, physicsClientId=c)
                joint_by_name[info[1].decode()] = i
                self.link_index[info[12].decode()] = i
            missing = [n for n in JOINT_NAMES if n not in joint_by_name]
            if missing or TCP_LINK not in self.link_index:
                raise GeometryError(f"{robot.urdf_path}: missing joints {missing} or link {TCP_LINK!r}")
            self.joint_indices = [joint_by_name[n] for n in robot.joint_names]
            self.tcp_index = self.link_index[TCP_LINK]
            self.link_name = {i: n for n, i in self.link_index.items()}
            self.part_ids: tuple[int, ...] = ()
            if part_mesh is not None:
                vertices, indices = _mesh_arrays(part_mesh)
                self.part_ids = tuple(static_mesh_bodies(c, vertices, indices.reshape(-1, 3)))
            self.part_id = self.part_ids[0] if self.part_ids else None
            self.floor_id = None
            if floor:
                plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
                self.floor_id = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=plane,
                                                   physicsClientId=c)
        except BaseException:
            pb.disconnect(c)
            raise

    def __enter__(self) -> "BulletWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def set_q(self, q, qd=None) -> None:
        """Teleport the joints to q (6,) rad (velocities qd, default 0)."""
        qd = np.zeros(6) if qd is None else qd
        pb.resetJointStatesMultiDof(self.robot_id, self.joint_indices, [[float(v)] for v in q],
                                    targetVelocities=[[float(v)] for v in qd], physicsClientId=self.client)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Actual joint positions and velocities (6,) each."""
        states = pb.getJointStates(self.robot_id, self.joint_indices, physicsClientId=self.client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def link_pose(self, link: str | int) -> np.ndarray:
        """(4, 4) world pose (mm) of a link frame (URDF frame, not its centre of mass)."""
        idx = self.link_index[link] if isinstance(link, str) else link
        state = pb.getLinkState(self.robot_id, idx, computeForwardKinematics=1, physicsClientId=self.client)
        return pose_matrix(np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3), np.asarray(state[4]) / MM)

    def tcp_pose(self) -> np.ndarray:
        return self.link_pose(self.tcp_index)
