"""The pybullet benchmark's ceiling: a planner that knows the true object poses.

For each object as placed in the simulator, the oracle takes graspd's own force-closure
labels of its mesh (``labels.annotation``, the labels the networks train on; annotated
once and cached on disk), keeps those free of the table at the object's current pose
(``labels.scene_labels.scene_collision_masks``) and ranks them by label quality (1.1 - mu,
graspnetAPI's), ties broken by the label point's graspness (paper Eq. 2: points whose
grasps mostly work are robust to small pose errors). In that order, it proposes the grasps
whose Panda hand, along the whole approach at the full stroke or at the label's width (as
the client opens it), is free of every object's
true surface (the same python-fcl check as the client's, on points sampled from the
meshes at their poses instead of the observed cloud; faster than the labels' swept maps
for the few grasps asked). Its grasps then pass the same reach, width and fcl filters and
the same execution as any planner's, so its success rate splits the gap to a perfect hand
into what the detector loses and what the hand, the physics and the choice lose.

Only a simulator knows the true poses: the oracle is a benchmark instrument, not a planner
a robot can run. ``grasp-sim --planner oracle`` loads it by name (``ORACLE``), like any
plug-in planner, so that graspd.sim_client needs nothing of graspd.labels.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspd.client.segments import Segment
from graspd.core.discretisation import DEPTHS, bin_rotations
from graspd.core.files import cache_dir
from graspd.core.grasp_set import GraspSet
from graspd.core.transforms import transform_points
from graspd.evaluation.protocol import assign_to_objects, friction_by_object
from graspd.labels.annotation import GRASPNESS_MAX_MU, AnnotationConfig, ObjectAnnotation
from graspd.labels.annotation_jobs import AnnotateJob, run_job
from graspd.labels.object_mesh import ObjectMesh, load_object_mesh
from graspd.labels.scene_labels import point_graspness, scene_collision_masks
from graspd.sim_client.grasp_choice import MAX_APPROACH_ANGLE_DEG, ChoiceConfig
from graspd.sim_client.hand_collision import HandCollisionChecker
from graspd.sim_client.objects import ObjectModel
from graspd.sim_client.observation import Observation
from graspd.sim_client.panda_hand import PANDA_MAX_OPENING, hand_poses
from graspd.sim_client.planners import Plan
from graspd.sim_client.scene import Scene

CACHE_ENV = "GRASPD_ORACLE_LABELS"  # folder of the oracle's object labels (default: the user cache)
GRASPS_PER_POINT = 8  # best label grasps kept per point before the NMS: enough that some are free
CANDIDATE_SPACING = 0.01  # m: the NMS between candidates (graspnetAPI's 3 cm would keep few a bottle)
SURFACE_SPACING = 0.004  # m between the points that stand for a true surface (under a finger's width)
MAX_SURFACE_POINTS = 8000  # per object


@dataclass(frozen=True)
class OracleConfig:
    """max_mu: the friction a label may need (graspnetAPI's eval list ends at 1.2; the labels'
    graspness uses 0.8); max_approach_angle_deg: label grasps outside the hand's cone are
    not proposed (the choice would drop them anyway); top_k: grasps proposed, each free of
    the true scene along an approach of ``pregrasp_distance``."""

    max_mu: float = GRASPNESS_MAX_MU
    max_approach_angle_deg: float = MAX_APPROACH_ANGLE_DEG
    top_k: int = 20
    pregrasp_distance: float = ChoiceConfig.pregrasp_distance
    annotation: AnnotationConfig = AnnotationConfig()

    def __post_init__(self) -> None:
        if not self.max_mu > 0:
            raise ValueError(f"OracleConfig.max_mu must be positive, got {self.max_mu!r}")
        if not 0 < self.max_approach_angle_deg <= 180:
            raise ValueError(f"OracleConfig.max_approach_angle_deg must lie in (0, 180], "
                             f"got {self.max_approach_angle_deg!r}")
        if isinstance(self.top_k, bool) or not isinstance(self.top_k, int) or self.top_k < 1:
            raise ValueError(f"OracleConfig.top_k must be an integer >= 1, got {self.top_k!r}")


class OraclePlanner:
    """``plan_from_truth(observation, scene)`` -> world-frame label grasps of the scene's objects."""

    def __init__(self, config: OracleConfig = OracleConfig(), labels_dir: Path | None = None) -> None:
        self.config = config
        self.labels_dir = cache_dir(CACHE_ENV, "oracle-labels") if labels_dir is None else Path(labels_dir)
        self._annotations: dict[tuple[Path, float], ObjectAnnotation] = {}

    def __call__(self, observation: Observation) -> GraspSet:
        raise TypeError("the oracle plans from the simulator's true poses: grasp-sim calls plan_from_truth")

    def plan_from_truth(self, observation: Observation, scene: Scene) -> Plan:
        placed = scene.objects
        if not placed:
            return Plan(GraspSet())
        annotations = {o.instance_id: self.annotation(o.model) for o in placed}
        meshes = {o.instance_id: _mesh(o.model.mesh, o.model.scale) for o in placed}
        poses = {o.instance_id: o.T_world_obj for o in placed}
        masks = scene_collision_masks(annotations, meshes, poses, other_objects=False)
        sets = [self._object_grasps(annotations[i], masks[i], poses[i], i) for i in annotations]
        candidates = GraspSet.concatenate(sets).nms(CANDIDATE_SPACING).sorted_by_score()
        candidates = candidates[candidates.widths <= PANDA_MAX_OPENING]
        surfaces = [transform_points(o.T_world_obj, _surface(o.model.mesh, o.model.scale)) for o in placed]
        truth = HandCollisionChecker(np.concatenate(surfaces))
        free = []
        for k, T_world_hand in enumerate(hand_poses(candidates)):
            # The fingers open as the client opens them: the full stroke, else the grasp's width.
            if any(truth.approach_collision(T_world_hand, opening, self.config.pregrasp_distance) is None
                   for opening in (PANDA_MAX_OPENING, float(candidates.widths[k]))):
                free.append(k)
                if len(free) == self.config.top_k:
                    break
        segments = tuple(_true_segment(scene, o.instance_id, meshes[o.instance_id]) for o in placed)
        return Plan(candidates[np.array(free, dtype=np.int64)], segments)

    def annotation(self, model: ObjectModel) -> ObjectAnnotation:
        """The object's labels, annotated on first use and cached under ``labels_dir``."""
        key = (Path(model.mesh), model.scale)
        if key not in self._annotations:
            self.labels_dir.mkdir(parents=True, exist_ok=True)
            job = AnnotateJob(key[0], self.labels_dir, model.scale, self.config.annotation,
                              name=f"{model.source}-{model.name}")
            self._annotations[key] = ObjectAnnotation.load(run_job(job).path)
        return self._annotations[key]

    def _object_grasps(self, annotation: ObjectAnnotation, scene_collision: np.ndarray,
                       T_world_obj: np.ndarray, instance_id: int) -> GraspSet:
        valid = annotation.valid(self.config.max_mu) & ~scene_collision
        rotations = bin_rotations()  # (V, A, 3, 3), object frame
        approach_z = (T_world_obj[2, :3] @ rotations[..., 0].reshape(-1, 3).T).reshape(rotations.shape[:2])
        upright = -approach_z >= np.cos(np.radians(self.config.max_approach_angle_deg))
        valid &= upright[None, :, :, None]
        if not valid.any():
            return GraspSet()
        # Score = label quality (multiples of 0.1); its ties go to robust points (graspness),
        # then to shallow grasps, which the Panda's short fingers reach without the palm.
        graspness = point_graspness(annotation, scene_collision)
        shallow = -1e-3 * np.arange(len(DEPTHS))
        score = (np.where(valid, 1.1 - annotation.mu, -np.inf) + 0.01 * graspness[:, None, None, None]
                 + shallow[None, None, None, :])
        flat = score.reshape(len(score), -1)
        k = min(GRASPS_PER_POINT, flat.shape[1])
        best = np.argpartition(-flat, k - 1, axis=1)[:, :k]
        p = np.repeat(np.arange(len(flat)), k)
        b = best.ravel()
        keep = np.isfinite(flat[p, b])
        p, b = p[keep], b[keep]
        v, a, d = np.unravel_index(b, valid.shape[1:])
        local = GraspSet.from_components(
            translations=annotation.points[p], rotations=rotations[v, a],
            widths=annotation.width[p, v, a, d], depths=np.asarray(DEPTHS, dtype=np.float32)[d],
            scores=flat[p, b], heights=annotation.gripper.height, object_ids=instance_id)
        return local.transformed(T_world_obj)


def true_friction(scene: Scene, grasps_world: GraspSet) -> tuple[np.ndarray, np.ndarray]:
    """What each world-frame grasp (any planner's) needs on the true scene: (mu, owner) with mu
    (N,) the friction it needs on the true mesh of the placed object nearest its point
    (graspnetAPI's assignment and force-closure test on MU_EVAL; 0 = force-closure at none)
    and owner (N,) that object's instance id; both empty without objects or grasps. A
    diagnostic of how sound a planner's candidates are, which only a simulator can give."""
    placed = scene.objects
    if not placed or not len(grasps_world):
        return np.zeros(0, dtype=np.float32), np.zeros(0, dtype=np.int64)
    surfaces = [transform_points(o.T_world_obj, _surface(o.model.mesh, o.model.scale)) for o in placed]
    nearest = assign_to_objects(grasps_world.translations, surfaces)
    mu = friction_by_object(grasps_world, nearest, [_mesh(o.model.mesh, o.model.scale) for o in placed],
                            [o.T_world_obj for o in placed])
    return mu, np.array([o.instance_id for o in placed], dtype=np.int64)[nearest]


def _true_segment(scene: Scene, instance_id: int, mesh: ObjectMesh) -> Segment:
    """The object as a segmenter would see it if it saw everything: the centroid is the
    simulated body's centre of mass, the box that of its mesh at its pose."""
    placed = scene.object(instance_id)
    T = placed.T_world_obj
    vertices = transform_points(T, mesh.vertices)
    centre_of_mass = np.asarray(scene.client.getBasePositionAndOrientation(placed.body_id)[0])
    return Segment(instance_id, len(vertices), centre_of_mass, vertices.min(axis=0), vertices.max(axis=0))


@functools.lru_cache(maxsize=64)
def _surface(path: Path, scale: float) -> np.ndarray:
    """(n, 3) points spread over the mesh surface, SURFACE_SPACING apart (object frame)."""
    mesh = _mesh(path, scale)
    a, b, c = (mesh.vertices[mesh.triangles[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    count = int(np.clip(area / SURFACE_SPACING**2, 200, MAX_SURFACE_POINTS))
    return mesh.sample_surface(count).astype(np.float64)


@functools.lru_cache(maxsize=64)
def _mesh(path: Path, scale: float) -> ObjectMesh:
    return load_object_mesh(path, scale=scale)


ORACLE = OraclePlanner()  # ``grasp-sim --planner oracle``
