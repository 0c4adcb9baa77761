"""PyBullet owns the rigid body of the RMF, the obstacle bodies and the contacts.

Every PyBullet call passes this module's client id, so several simulations can live in one
process. Obstacles are rebuilt from a ``World`` record whenever it changes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.geometry import matrix_to_quaternion
from rmfcli.sim.mesh import floor_box, pyramid_vertices, rotation_z_to
from rmfcli.sim.vehicle import GRAVITY_MPS2, AccelerationController, VehicleParams
from rmfcli.sim.world import Box, Cylinder, MeshSolid, Obstacle, Pyramid, World

FloatArray = npt.NDArray[np.float64]


class StaticBodies:
    """The static bodies of one world — each obstacle and the floor — in one PyBullet client.

    ``replace`` swaps in another world's bodies. Collision shapes are made once per geometry
    and reused: PyBullet never frees a shape that a body has used, so making new ones at every
    re-shuffle (every epoch, every seeded reset) would grow the client without bound. A shape
    is therefore built in the obstacle's own frame and placed by the body's pose.

    A triangle mesh (``MeshSolid``) is a static concave trimesh in {w} itself; no other world
    shares it. PyBullet will not reliably remove a used shape (``removeCollisionShape`` warns
    "it is used" after its body is gone, and later removals fail), so leaving or entering a
    world with meshes resets the whole client instead — the confined stage draws a new mine
    every epoch — and ``on_reset`` rebuilds what else the client held (the RMF).
    """

    def __init__(self, pb: Any, client: int, on_reset: Callable[[], None] | None = None) -> None:
        self._pb = pb
        self._client = client
        self._on_reset = on_reset
        self.body_ids: list[int] = []
        self._shapes: dict[tuple[Any, ...], int] = {}
        self._holds_mesh = False

    def replace(self, world: World) -> None:
        pb, cid = self._pb, self._client
        has_mesh = any(isinstance(o, MeshSolid) for o in world.obstacles)
        if has_mesh or self._holds_mesh:
            pb.resetSimulation(physicsClientId=cid)
            self._shapes.clear()
            if self._on_reset is not None:
                self._on_reset()
        else:
            for body in self.body_ids:
                pb.removeBody(body, physicsClientId=cid)
        self._holds_mesh = has_mesh
        obstacles: list[Obstacle] = []
        for o in world.obstacles:
            obstacles.extend(mesh_parts(o) if isinstance(o, MeshSolid) else [o])
        if world.floor_size is not None:
            obstacles.append(floor_box(world.floor_size))
        self.body_ids = [self._create(o) for o in obstacles]

    @property
    def shape_count(self) -> int:
        """Collision shapes made so far (one per distinct geometry)."""
        return len(self._shapes)

    def _mesh_shape(self, mesh: MeshSolid) -> int:
        pb, cid = self._pb, self._client
        shape = int(
            pb.createCollisionShape(
                pb.GEOM_MESH,
                vertices=mesh.vertices.tolist(),
                indices=mesh.triangles.reshape(-1).tolist(),
                flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
                physicsClientId=cid,
            )
        )
        if shape < 0:
            raise RuntimeError(f"PyBullet refused the triangle mesh {mesh.name!r}")
        return shape

    def _shape(self, obstacle: Obstacle) -> int:
        pb, cid = self._pb, self._client
        if isinstance(obstacle, MeshSolid):
            return self._mesh_shape(obstacle)
        if isinstance(obstacle, Box):
            key: tuple[Any, ...] = ("box", *obstacle.size)
        elif isinstance(obstacle, Cylinder):
            key = ("cylinder", obstacle.radius, obstacle.height)
        else:
            key = ("pyramid", obstacle.base, obstacle.height)
        if key not in self._shapes:
            if isinstance(obstacle, Box):
                shape = pb.createCollisionShape(
                    pb.GEOM_BOX, halfExtents=[0.5 * s for s in obstacle.size], physicsClientId=cid
                )
            elif isinstance(obstacle, Cylinder):
                shape = pb.createCollisionShape(
                    pb.GEOM_CYLINDER,
                    radius=obstacle.radius,
                    height=obstacle.height,
                    physicsClientId=cid,
                )
            else:  # the base centre at the origin, unrotated
                local = Pyramid((0.0, 0.0, 0.0), obstacle.base, obstacle.height)
                verts = pyramid_vertices(local).tolist()
                shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=verts, physicsClientId=cid)
            self._shapes[key] = int(shape)
        return self._shapes[key]

    def _create(self, obstacle: Obstacle) -> int:
        pb = self._pb
        if isinstance(obstacle, MeshSolid):
            position, orientation = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]
        elif isinstance(obstacle, Cylinder):
            position = list(obstacle.center)
            orientation = list(matrix_to_quaternion(rotation_z_to(obstacle.axis)))
        else:
            yaw = math.radians(obstacle.yaw_deg)
            position = list(obstacle.center)
            orientation = list(pb.getQuaternionFromEuler([0.0, 0.0, yaw]))
        body = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=self._shape(obstacle),
            basePosition=position,
            baseOrientation=orientation,
            physicsClientId=self._client,
        )
        return int(body)


# PyBullet's command buffers take at most 131,072 vertices and 524,288 indices a shape
# (SharedMemoryPublic.h: B3_MAX_NUM_VERTICES, B3_MAX_NUM_INDICES); a map of a recording has
# more. A part of this many triangles stays under both (three vertices a triangle at worst).
MESH_PART_TRIANGLES = 40_000


def mesh_parts(mesh: MeshSolid) -> list[MeshSolid]:
    """``mesh`` as pieces PyBullet takes, each its own static trimesh (the same surface: a
    contact with any piece is a contact with the mesh)."""
    if len(mesh.triangles) <= MESH_PART_TRIANGLES:
        return [mesh]
    parts = []
    for start in range(0, len(mesh.triangles), MESH_PART_TRIANGLES):
        tris = mesh.triangles[start : start + MESH_PART_TRIANGLES]
        used, local = np.unique(tris, return_inverse=True)
        parts.append(
            MeshSolid(
                mesh.vertices[used],
                local.reshape(-1, 3).astype(np.int32),
                name=f"{mesh.name}[{start}:]",
            )
        )
    return parts


@dataclass
class RigidState:
    """State of the RMF. Position and velocity in {w} (m, m/s); ω in {b} (rad/s)."""

    position: FloatArray
    velocity: FloatArray
    quaternion_xyzw: FloatArray
    rotation_world_body: FloatArray
    angular_velocity_body: FloatArray


class PhysicsWorld:
    """A PyBullet DIRECT client holding the RMF and one world's obstacles.

    Args:
        vehicle: the RMF's parameters.
        physics_hz: integration rate, Hz.
    """

    def __init__(self, vehicle: VehicleParams, physics_hz: float = 240.0) -> None:
        from rmfcli.quiet import quiet_import

        pb: Any = quiet_import("pybullet")  # its build-time banner on stderr kept off
        self._pb = pb
        self.vehicle = vehicle
        self.dt_s = 1.0 / physics_hz
        self.client = pb.connect(pb.DIRECT)
        self._static = StaticBodies(self._pb, self.client, on_reset=self._add_rmf)
        self.world: World | None = None
        self._add_rmf()

    def _add_rmf(self) -> None:
        """Gravity, the time step and the RMF's body: what a fresh (or reset) client needs."""
        pb, vehicle = self._pb, self.vehicle
        pb.setGravity(0.0, 0.0, -GRAVITY_MPS2, physicsClientId=self.client)
        pb.setTimeStep(self.dt_s, physicsClientId=self.client)
        half = [0.5 * s for s in vehicle.collision_size_m]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        self.rmf_id = pb.createMultiBody(
            baseMass=vehicle.mass_kg,
            baseCollisionShapeIndex=shape,
            basePosition=[0.0, 0.0, 1.0],
            physicsClientId=self.client,
        )
        # PyBullet damps every body by default; the RMF model has no drag (SPEC §1, §2.4).
        pb.changeDynamics(
            self.rmf_id,
            -1,
            localInertiaDiagonal=list(vehicle.inertia_kgm2),
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=self.client,
        )

    def close(self) -> None:
        if self.client >= 0:
            self._pb.disconnect(physicsClientId=self.client)
            self.client = -1

    # ----------------------------------------------------------------------------- obstacles
    def set_world(self, world: World) -> None:
        """Replace every obstacle body by those of ``world`` (the floor included)."""
        self._static.replace(world)
        self.world = world

    # ----------------------------------------------------------------------------- the RMF
    def reset_rmf(self, position: FloatArray, yaw_rad: float = 0.0) -> None:
        pb, cid = self._pb, self.client
        quat = pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
        pb.resetBasePositionAndOrientation(
            self.rmf_id, list(map(float, position)), quat, physicsClientId=cid
        )
        pb.resetBaseVelocity(self.rmf_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=cid)

    def state(self) -> RigidState:
        pb, cid = self._pb, self.client
        pos, quat = pb.getBasePositionAndOrientation(self.rmf_id, physicsClientId=cid)
        vel, omega_world = pb.getBaseVelocity(self.rmf_id, physicsClientId=cid)
        R = np.asarray(pb.getMatrixFromQuaternion(quat), dtype=np.float64).reshape(3, 3)
        return RigidState(
            position=np.asarray(pos, dtype=np.float64),
            velocity=np.asarray(vel, dtype=np.float64),
            quaternion_xyzw=np.asarray(quat, dtype=np.float64),
            rotation_world_body=R,
            angular_velocity_body=R.T @ np.asarray(omega_world, dtype=np.float64),
        )

    def fly(
        self,
        controller: AccelerationController,
        accel_cmd_world: tuple[float, float, float],
        steps: int,
        disturbance_world_n: tuple[float, float, float] | None = None,
    ) -> bool:
        """Hold a commanded acceleration for ``steps`` physics steps with the controller in the
        loop; True (and stop early) as soon as the RMF touches anything. ``disturbance_world_n``
        is an extra force on the centre of mass, newtons, {w} (domain randomisation).

        The four rotor forces are applied as their resultant — the thrust through the centre of
        mass plus the torque — which is the same wrench on a rigid body in two calls instead of
        five. Both are given in {w}: PyBullet's LINK_FRAME torque on a base is unreliable.
        """
        pb, cid, body = self._pb, self.client, self.rmf_id
        for _ in range(steps):
            pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
            _, omega = pb.getBaseVelocity(body, physicsClientId=cid)
            R = pb.getMatrixFromQuaternion(quat)
            # ω in {b} = Rᵀ ω_w
            w_body = (
                R[0] * omega[0] + R[3] * omega[1] + R[6] * omega[2],
                R[1] * omega[0] + R[4] * omega[1] + R[7] * omega[2],
                R[2] * omega[0] + R[5] * omega[1] + R[8] * omega[2],
            )
            thrust_n, (tx, ty, tz) = controller.wrench(accel_cmd_world, R, w_body)
            force = [R[2] * thrust_n, R[5] * thrust_n, R[8] * thrust_n]
            torque = [
                R[0] * tx + R[1] * ty + R[2] * tz,
                R[3] * tx + R[4] * ty + R[5] * tz,
                R[6] * tx + R[7] * ty + R[8] * tz,
            ]
            pb.applyExternalForce(body, -1, force, pos, pb.WORLD_FRAME, physicsClientId=cid)
            pb.applyExternalTorque(body, -1, torque, pb.WORLD_FRAME, physicsClientId=cid)
            if disturbance_world_n is not None:
                pb.applyExternalForce(
                    body, -1, disturbance_world_n, pos, pb.WORLD_FRAME, physicsClientId=cid
                )
            pb.stepSimulation(physicsClientId=cid)
            if pb.getContactPoints(bodyA=body, physicsClientId=cid):
                return True
        return False
