"""Cluttered table-top scenes in pybullet: objects piled or packed on a table, settled.

World frame: table top at z = 0, the workspace a square of half-size 0.15 m centred on the
origin, z up. Every scene owns its own pybullet DIRECT client: several scenes live side by
side in one process (or one per worker process) and none touches pybullet's default client.

Poses: pybullet reports a body's centre-of-mass frame; ``PlacedObject.T_world_obj`` is the
frame of the visual mesh after its URDF scale (link frame x URDF visual origin), so
``world point = T_world_obj @ (scale * mesh vertex)`` for the mesh file the model names.
pybullet pads convex-hull collision shapes by a 1 mm margin, so resting meshes float ~1 mm
above the table (and each other); the poses are the simulator's, the gap is physical there.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from types import TracebackType

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from graspd.core.grasp_set import rotation_to_quaternion_xyzw
from graspd.sim_client.objects import ObjectModel

MODES = ("pile", "packed")
GRAVITY = 9.81  # m/s^2
TIME_STEP = 1.0 / 240.0  # s, pybullet's default and VGN's
SOLVER_ITERATIONS = 150  # VGN (Breyer et al. 2020) simulation settings
# A 3 m x 3 m slab: wide enough that a camera 0.85 m away at 35 deg elevation sees table to
# the top of its image (the upper image edge meets z = 0 about 1.3 m behind the centre).
TABLE_HALF_EXTENTS = (1.5, 1.5, 0.025)  # m
TABLE_COLOUR = (0.75, 0.72, 0.68, 1.0)
TABLE_FRICTION = 1.0  # lateral, as the objects'
REMOVE_BELOW_Z = -0.05  # m: an object whose centre of mass is lower has left the table
REMOVE_OUTSIDE_XY = 0.3  # m: |x| or |y| of the centre of mass beyond this is off the workspace
PILE_CLEARANCE = 0.02  # m: a dropped object starts at least this far above the pile's top
PACKED_CLEARANCE = 0.001  # m: packed objects start just above the table
PACKED_GAP = 0.005  # m between the collision shapes of packed objects
PACKED_ATTEMPTS = 100  # random spots tried per packed object before it is skipped
SETTLE_CHECK_STEPS = 12  # velocities are checked every 0.05 s of simulated time
SETTLE_MAX_STEPS = 1200  # 5 s of simulated time per settling phase
SETTLE_LINEAR_VELOCITY = 0.01  # m/s: an object is at rest below this ...
SETTLE_ANGULAR_VELOCITY = 0.1  # rad/s: ... and this, on two checks running


def pose_matrix(client: BulletClient, position: tuple, orientation: tuple) -> np.ndarray:
    """(4, 4) float64 from a pybullet position and xyzw quaternion."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(client.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    T[:3, 3] = position
    return T


@dataclass(frozen=True)
class SceneConfig:
    """How a scene is laid out and settled.

    mode "pile": objects dropped one after another, each with a uniformly random
    orientation, from drop_height above the table (higher if the pile is taller) over a
    random spot of the workspace, each settling before the next (VGN's piles); "packed":
    objects stand in their mesh frame's upright pose with random yaw on non-overlapping
    spots, then settle together (VGN's packed scenes).
    """

    min_objects: int = 1
    max_objects: int = 10
    mode: str = "pile"
    workspace_half_size: float = 0.15  # m
    drop_height: tuple[float, float] = (0.1, 0.3)  # m, of the object's lowest point
    settle_max_steps: int = SETTLE_MAX_STEPS
    settle_linear_velocity: float = SETTLE_LINEAR_VELOCITY
    settle_angular_velocity: float = SETTLE_ANGULAR_VELOCITY

    def __post_init__(self) -> None:
        for name in ("min_objects", "max_objects", "settle_max_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"SceneConfig.{name} must be an integer >= 1, got {value!r}")
        if self.max_objects < self.min_objects:
            raise ValueError(f"SceneConfig.max_objects ({self.max_objects}) must be >= "
                             f"min_objects ({self.min_objects})")
        if self.mode not in MODES:
            raise ValueError(f"SceneConfig.mode must be one of {MODES}, got {self.mode!r}")
        for name in ("workspace_half_size", "settle_linear_velocity", "settle_angular_velocity"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"SceneConfig.{name} must be a positive number, got {value!r}")
        if self.workspace_half_size >= REMOVE_OUTSIDE_XY:
            raise ValueError(f"SceneConfig.workspace_half_size must be < {REMOVE_OUTSIDE_XY} m, "
                             f"got {self.workspace_half_size}")
        lo, hi = self.drop_height
        if not 0 < lo <= hi:
            raise ValueError(f"SceneConfig.drop_height must be (low, high) with 0 < low <= high, "
                             f"got {self.drop_height}")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True, eq=False)
class PlacedObject:
    """One object in a scene. T_world_obj: (4, 4) float64, mesh frame (after scale) -> world."""

    instance_id: int
    model: ObjectModel
    T_world_obj: np.ndarray
    body_id: int


@dataclass
class _Body:
    model: ObjectModel
    body_id: int
    T_com_mesh: np.ndarray  # (4, 4): mesh frame in the body's centre-of-mass frame, constant


class Scene:
    """A table with objects in its own pybullet client. Use as a context manager or close().

    ``objects`` reads the poses from the simulator on each access, so they stay true after
    ``step`` or ``remove_object``. Instance ids are 1..K right after ``build_scene``;
    removing an object leaves the other ids unchanged.
    """

    def __init__(self, mode: str = "pile", seed: int = 0, gui: bool = False) -> None:
        self.mode = mode
        self.seed = seed
        # gui: pybullet's own window (needs a display), to watch a scene; DIRECT otherwise.
        self.client = BulletClient(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
        self.client.setGravity(0.0, 0.0, -GRAVITY)
        self.client.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, numSolverIterations=SOLVER_ITERATIONS)
        c = self.client
        hx, hy, hz = TABLE_HALF_EXTENTS
        self.table_id = c.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, hz]),
            baseVisualShapeIndex=c.createVisualShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, hz],
                                                     rgbaColor=TABLE_COLOUR),
            basePosition=[0.0, 0.0, -hz])
        c.changeDynamics(self.table_id, -1, lateralFriction=TABLE_FRICTION)
        self._bodies: dict[int, _Body] = {}  # instance id -> body, in load order
        self._closed = False

    # -- objects -------------------------------------------------------------------------
    @property
    def objects(self) -> list[PlacedObject]:
        """The objects in instance-id order, with their current poses."""
        return [self._placed(i, b) for i, b in self._bodies.items()]

    @property
    def instance_ids(self) -> list[int]:
        return list(self._bodies)

    def object(self, instance_id: int) -> PlacedObject:
        return self._placed(instance_id, self._body(instance_id))

    def body_to_instance(self) -> dict[int, int]:
        """pybullet body id -> instance id, for segmentation masks and contact queries."""
        return {b.body_id: i for i, b in self._bodies.items()}

    def add_object(self, model: ObjectModel, T_world_obj: np.ndarray) -> int:
        """Load ``model`` with its mesh frame at T_world_obj (4, 4); returns the new instance id."""
        T_world_link = np.asarray(T_world_obj, dtype=np.float64) @ np.linalg.inv(model.T_link_mesh)
        orientation = rotation_to_quaternion_xyzw(T_world_link[:3, :3])[0].tolist()
        # loadURDF places the URDF link frame (not the centre of mass) at the given pose.
        body_id = self.client.loadURDF(str(model.urdf), basePosition=T_world_link[:3, 3].tolist(),
                                       baseOrientation=orientation)
        pos, orn = self.client.getDynamicsInfo(body_id, -1)[3:5]  # link -> centre-of-mass frame
        T_link_com = pose_matrix(self.client, pos, orn)
        instance_id = max(self._bodies, default=0) + 1
        self._bodies[instance_id] = _Body(model, body_id, np.linalg.inv(T_link_com) @ model.T_link_mesh)
        return instance_id

    def set_object_pose(self, instance_id: int, T_world_obj: np.ndarray) -> None:
        """Teleport an object so its mesh frame is at T_world_obj (4, 4); velocities are zeroed."""
        body = self._body(instance_id)
        T_world_com = np.asarray(T_world_obj, dtype=np.float64) @ np.linalg.inv(body.T_com_mesh)
        orientation = rotation_to_quaternion_xyzw(T_world_com[:3, :3])[0].tolist()
        # resetBasePositionAndOrientation takes the centre-of-mass frame (loadURDF the link frame).
        self.client.resetBasePositionAndOrientation(body.body_id, T_world_com[:3, 3].tolist(), orientation)
        self.client.resetBaseVelocity(body.body_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def remove_object(self, instance_id: int) -> None:
        """Take an object out of the simulation (a grasped object lifted away)."""
        self.client.removeBody(self._body(instance_id).body_id)
        del self._bodies[instance_id]

    def renumber(self) -> None:
        """Make instance ids contiguous 1..K again, keeping their order."""
        self._bodies = {i + 1: b for i, b in enumerate(self._bodies.values())}

    # -- simulation ----------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.client.stepSimulation()

    def settle(self, max_steps: int = SETTLE_MAX_STEPS, linear_velocity: float = SETTLE_LINEAR_VELOCITY,
               angular_velocity: float = SETTLE_ANGULAR_VELOCITY) -> int:
        """Step until every object is at rest on two checks running, or max_steps; returns steps run."""
        steps, calm = 0, 0
        while steps < max_steps and calm < 2:
            n = min(SETTLE_CHECK_STEPS, max_steps - steps)
            self.step(n)
            steps += n
            calm = calm + 1 if self._at_rest(linear_velocity, angular_velocity) else 0
        return steps

    def _at_rest(self, linear_velocity: float, angular_velocity: float) -> bool:
        for body in self._bodies.values():
            lin, ang = self.client.getBaseVelocity(body.body_id)
            if np.linalg.norm(lin) > linear_velocity or np.linalg.norm(ang) > angular_velocity:
                return False
        return True

    def remove_fallen(self) -> list[int]:
        """Remove objects that left the table or the workspace; returns their instance ids."""
        fallen = []
        for instance_id, body in list(self._bodies.items()):
            (x, y, z), _ = self.client.getBasePositionAndOrientation(body.body_id)
            if z < REMOVE_BELOW_Z or abs(x) > REMOVE_OUTSIDE_XY or abs(y) > REMOVE_OUTSIDE_XY:
                self.remove_object(instance_id)
                fallen.append(instance_id)
        return fallen

    # -- lifetime ------------------------------------------------------------------------
    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.client.disconnect()

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Scene(mode={self.mode!r}, seed={self.seed}, objects={len(self._bodies)})"

    # -- helpers -------------------------------------------------------------------------
    def _body(self, instance_id: int) -> _Body:
        try:
            return self._bodies[instance_id]
        except KeyError:
            raise KeyError(f"no object with instance id {instance_id} (have {list(self._bodies)})") from None

    def _placed(self, instance_id: int, body: _Body) -> PlacedObject:
        pos, orn = self.client.getBasePositionAndOrientation(body.body_id)
        T = pose_matrix(self.client, pos, orn) @ body.T_com_mesh
        T.setflags(write=False)
        return PlacedObject(instance_id, body.model, T, body.body_id)


def build_scene(models: list[ObjectModel], config: SceneConfig | None = None, seed: int = 0,
                gui: bool = False) -> Scene:
    """Build and settle a scene; deterministic in (models, config, seed).

    The number of objects is uniform in [min_objects, max_objects]; models are drawn
    without replacement (with it when there are fewer models than objects). Objects that
    leave the table or workspace are removed and the ids renumbered 1..K, so a scene may
    hold fewer objects than drawn (packed: also those that found no free spot).
    """
    config = SceneConfig() if config is None else config
    if not models:
        raise ValueError("build_scene needs at least one object model")
    rng = np.random.default_rng(seed)
    chosen = _draw_objects(rng, len(models), config)
    scene = Scene(config.mode, seed, gui)
    try:
        settle = {"max_steps": config.settle_max_steps, "linear_velocity": config.settle_linear_velocity,
                  "angular_velocity": config.settle_angular_velocity}
        if config.mode == "pile":
            for index in chosen:
                _drop(scene, models[index], config, rng)
                scene.settle(**settle)
        else:
            for index in chosen:
                _place_packed(scene, models[index], config, rng)
            scene.settle(**settle)
        scene.remove_fallen()
        scene.renumber()
    except BaseException:
        scene.close()
        raise
    return scene


def scene_object_indices(num_models: int, config: SceneConfig | None = None, seed: int = 0) -> np.ndarray:
    """Indices into the models of the objects ``build_scene`` drops for this seed (before any
    fall off): what a dataset must annotate for the scene, known without simulating it."""
    return _draw_objects(np.random.default_rng(seed), num_models, SceneConfig() if config is None else config)


def _draw_objects(rng: np.random.Generator, num_models: int, config: SceneConfig) -> np.ndarray:
    n = int(rng.integers(config.min_objects, config.max_objects + 1))
    return rng.choice(num_models, size=n, replace=n > num_models)


def _drop(scene: Scene, model: ObjectModel, config: SceneConfig, rng: np.random.Generator) -> None:
    """Spawn over a random workspace spot, uniformly random orientation, lowest point at
    drop_height above the table or PILE_CLEARANCE above the pile, whichever is higher."""
    hs = config.workspace_half_size
    xy = rng.uniform(-hs, hs, 2)
    q = rng.normal(size=4)  # a normalised 4D Gaussian is a uniform random rotation
    q /= np.linalg.norm(q)
    height = rng.uniform(*config.drop_height)
    c = scene.client
    pile_top = max((c.getAABB(o.body_id)[1][2] for o in scene._bodies.values()), default=0.0)
    T = pose_matrix(c, (xy[0], xy[1], 0.0), q.tolist())
    instance_id = scene.add_object(model, T @ model.T_link_mesh)
    _lift(scene, instance_id, max(height, pile_top + PILE_CLEARANCE))


def _place_packed(scene: Scene, model: ObjectModel, config: SceneConfig, rng: np.random.Generator) -> None:
    """Stand the object upright (link frame z up) on the table at a random spot and yaw that
    keeps PACKED_GAP from every other object (VGN's packed scenes); skip it if none is found."""
    instance_id = scene.add_object(model, model.T_link_mesh)
    body_id = scene._bodies[instance_id].body_id
    others = [b.body_id for i, b in scene._bodies.items() if i != instance_id]
    hs = config.workspace_half_size
    for _ in range(PACKED_ATTEMPTS):
        yaw = rng.uniform(0.0, 2.0 * np.pi)
        T = np.eye(4)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:2, 3] = rng.uniform(-hs, hs, 2)
        scene.set_object_pose(instance_id, T @ model.T_link_mesh)
        _lift(scene, instance_id, PACKED_CLEARANCE)
        # Exact collision shapes, not bounding circles: elongated objects pack side by side.
        if not any(scene.client.getClosestPoints(body_id, other, PACKED_GAP) for other in others):
            return
    scene.remove_object(instance_id)


def _lift(scene: Scene, instance_id: int, lowest_z: float) -> None:
    """Translate an object vertically so the bottom of its collision AABB is at lowest_z."""
    body_id = scene._bodies[instance_id].body_id
    c = scene.client
    dz = lowest_z - c.getAABB(body_id)[0][2]
    pos, orn = c.getBasePositionAndOrientation(body_id)
    # Both work in the centre-of-mass frame, so a shift of it shifts the object alike.
    c.resetBasePositionAndOrientation(body_id, [pos[0], pos[1], pos[2] + dz], orn)
