"""Dense force-closure grasp annotation of one object mesh (GraspNet-style labels).

For P label points on the surface and every bin of the discrete grasp space (300 views x
12 angles x 4 depths) the annotator stores the minimal friction mu (0 = invalid), the
grasp width, and whether the gripper collides with the object.

Definitions (kept identical to the evaluator's, so labels and scores agree):
- A grasp's translation is the label point; its contact line runs through
  translation + depth * approach along the closing axis (graspnetAPI eval).
- Contacts: both fingers close from the gripper's full opening towards the centre
  (force_closure.close_fingers). Width = 2 * (larger centre-to-contact distance) +
  WIDTH_CLEARANCE, so that with the fingers symmetric about the centre the object sits
  strictly between them; wider than the gripper's opening is invalid.
- Collision: the gripper (two finger boxes and the palm slab, GripperSpec) swept along its
  approach from outside the object to the grasp pose must touch nothing. That is stricter
  than graspnetAPI's check of the final pose alone: a label grasp must also be reachable.

Collisions come from labels.swept_collision (one ray-cast map per view and angle);
contacts take two rays per grasp.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from graspd.core.discretisation import DEPTHS, NUM_ANGLES, NUM_VIEWS, bin_rotations
from graspd.core.files import save_npz
from graspd.core.grasp_set import GraspSet
from graspd.core.gripper import GRASPNET_GRIPPER, GripperSpec
from graspd.labels.force_closure import MU_LABEL, close_fingers, min_friction, quantise_friction
from graspd.labels.object_mesh import ObjectMesh
from graspd.labels.swept_collision import SweptVolumeMaps

ANNOTATION_FORMAT_VERSION = 1
WIDTH_CLEARANCE = 0.01  # metres in total: 5 mm between each finger and its contact
WIDTH_CODES = 250  # width is stored as uint8 code * max_width / WIDTH_CODES
GRASPNESS_MAX_MU = 0.8  # docs/CONVENTIONS.md "Training": valid = 0 < mu <= 0.8, collision-free


@dataclass(frozen=True)
class AnnotationConfig:
    """Everything that changes the labels; its JSON is part of the cache key."""

    num_points: int = 1000
    gripper: GripperSpec = field(default_factory=lambda: GRASPNET_GRIPPER)
    width_clearance: float = WIDTH_CLEARANCE
    collision_resolution: float = 0.002  # metres per pixel of the swept-volume maps
    mu_levels: tuple[float, ...] = MU_LABEL
    seed: int = 0

    def __post_init__(self) -> None:
        if self.num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {self.num_points}")
        if not 0 < self.collision_resolution <= self.gripper.finger_width / 2:
            raise ValueError("collision_resolution must be in (0, finger_width / 2], "
                             f"got {self.collision_resolution}")
        if not 0 <= self.width_clearance < self.gripper.max_width:
            raise ValueError(f"width_clearance must be in [0, max_width), got {self.width_clearance}")
        if list(self.mu_levels) != sorted(self.mu_levels) or min(self.mu_levels) <= 0:
            raise ValueError(f"mu_levels must be positive and increasing, got {self.mu_levels}")

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @property
    def width_quantum(self) -> float:
        return self.gripper.max_width / WIDTH_CODES


@dataclass(frozen=True)
class ObjectAnnotation:
    """Labels of one object. Arrays are indexed [point, view, angle, depth].

    points: (P, 3) float32 label points, object frame, metres.
    mu_code: (P, V, A, D) uint8, k > 0 means minimal mu = mu_levels[k - 1]; 0 = invalid.
    width_code: (P, V, A, D) uint8, width = code * width_quantum metres (0 where invalid).
    collision: (P, V, A, D) bool, gripper-object collision (swept along the approach).
    """

    points: np.ndarray
    mu_code: np.ndarray
    width_code: np.ndarray
    collision: np.ndarray
    mu_levels: tuple[float, ...]
    width_quantum: float
    gripper: GripperSpec
    mesh_sha256: str
    config_json: str

    @property
    def mu(self) -> np.ndarray:
        """(P, V, A, D) float32 minimal mu, 0 where invalid."""
        table = np.concatenate([[0.0], self.mu_levels]).astype(np.float32)
        return table[self.mu_code]

    @property
    def width(self) -> np.ndarray:
        """(P, V, A, D) float32 metres."""
        return self.width_code.astype(np.float32) * np.float32(self.width_quantum)

    def valid(self, max_mu: float) -> np.ndarray:
        """Force-closure at max_mu and collision-free: (P, V, A, D) bool."""
        mu = self.mu
        return (mu > 0) & (mu <= max_mu + 1e-6) & ~self.collision

    def grasps(self, max_mu: float = GRASPNESS_MAX_MU) -> GraspSet:
        """The valid grasps as a grasp set in the object frame, scored 1.1 - mu as
        graspnetAPI's loadGrasp does (lower friction needed = better)."""
        p, v, a, d = np.nonzero(self.valid(max_mu))
        rotations = bin_rotations()[v, a]
        return GraspSet.from_components(
            translations=self.points[p], rotations=rotations, widths=self.width[p, v, a, d],
            depths=np.asarray(DEPTHS, dtype=np.float32)[d], scores=1.1 - self.mu[p, v, a, d],
            heights=self.gripper.height)

    def save(self, path: str | Path) -> None:
        """Write one compressed .npz, atomically and reproducibly (``save_npz``)."""
        save_npz(
            Path(path), format_version=np.int32(ANNOTATION_FORMAT_VERSION), points=self.points,
            mu=self.mu_code, width=self.width_code, collision=self.collision,
            mu_levels=np.asarray(self.mu_levels, dtype=np.float32),
            width_quantum=np.float32(self.width_quantum), depths=np.asarray(DEPTHS, np.float32),
            gripper=np.str_(json.dumps(self.gripper.to_dict())), mesh_sha256=np.str_(self.mesh_sha256),
            config=np.str_(self.config_json))

    @classmethod
    def load(cls, path: str | Path) -> ObjectAnnotation:
        with np.load(path, allow_pickle=False) as f:
            version = int(f["format_version"])
            if version != ANNOTATION_FORMAT_VERSION:
                raise ValueError(f"{path}: annotation format {version}, "
                                 f"this graspd reads {ANNOTATION_FORMAT_VERSION}")
            return cls(points=f["points"], mu_code=f["mu"], width_code=f["width"],
                       collision=f["collision"], mu_levels=tuple(float(m) for m in f["mu_levels"]),
                       width_quantum=float(f["width_quantum"]),
                       gripper=GripperSpec.from_dict(json.loads(str(f["gripper"]))),
                       mesh_sha256=str(f["mesh_sha256"]), config_json=str(f["config"]))


def annotate_object(mesh: ObjectMesh, config: AnnotationConfig = AnnotationConfig(),
                    points: np.ndarray | None = None, views_per_chunk: int = 10,
                    progress: Callable[[int], object] | None = None) -> ObjectAnnotation:
    """Annotate every grasp bin of ``config.num_points`` surface points of ``mesh``.

    points: optional (P, 3) label points to use instead of sampling the surface.
    Memory is bounded by ``views_per_chunk``; ``progress(n)`` is called per finished view.
    """
    if points is None:
        points = mesh.sample_surface(config.num_points, seed=config.seed)
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    rotations = bin_rotations()
    shape = (len(points), NUM_VIEWS, NUM_ANGLES, len(DEPTHS))
    mu_code = np.zeros(shape, dtype=np.uint8)
    width_code = np.zeros(shape, dtype=np.uint8)
    collision = np.zeros(shape, dtype=bool)
    maps = SweptVolumeMaps(mesh, *mesh.bounding_sphere, config.gripper, config.collision_resolution)
    for start in range(0, NUM_VIEWS, views_per_chunk):
        views = slice(start, min(start + views_per_chunk, NUM_VIEWS))
        mu_c, width_c, coll = _annotate_views(mesh, points, rotations[views], maps, config)
        mu_code[:, views], width_code[:, views], collision[:, views] = mu_c, width_c, coll
        if progress is not None:
            progress(views.stop - views.start)
    return ObjectAnnotation(points, mu_code, width_code, collision, tuple(config.mu_levels),
                            config.width_quantum, config.gripper, mesh.sha256, config.to_json())


def _annotate_views(mesh: ObjectMesh, points: np.ndarray, rotations: np.ndarray,
                    maps: SweptVolumeMaps, config: AnnotationConfig):
    """Labels for a chunk of views. rotations: (Vc, A, 3, 3). Returns (P, Vc, A, D) arrays."""
    g = config.gripper
    n_v, n_a = rotations.shape[:2]
    front = maps.footprint_min_front(rotations)  # (Vc, A, ny, nz)
    local = maps.local_points(points, rotations)  # (Vc, A, P, 3)
    approach = np.broadcast_to(rotations[:, :, None, :, 0], local.shape)
    closing = np.broadcast_to(rotations[:, :, None, :, 1], local.shape).reshape(-1, 3)
    out_shape = (n_v, n_a, len(points), len(DEPTHS))
    mu_code = np.zeros(out_shape, dtype=np.uint8)
    width_code = np.zeros(out_shape, dtype=np.uint8)
    collision = np.zeros(out_shape, dtype=bool)
    for k, depth in enumerate(DEPTHS):
        centres = (points[None, None] + depth * approach).reshape(-1, 3)
        contacts = close_fingers(mesh, centres, closing, g.max_width)
        width = 2.0 * contacts.offsets.max(axis=1) + config.width_clearance
        code = quantise_friction(min_friction(contacts, closing), config.mu_levels)
        code[width > g.max_width] = 0
        width = np.where(code > 0, width, 0.0)
        # Grasps that close on nothing are checked with the gripper fully open.
        open_width = np.where(code > 0, width, g.max_width).reshape(n_v, n_a, -1)
        coll = maps.collides(front, local, depth, open_width)
        mu_code[..., k] = code.reshape(n_v, n_a, -1)
        width_code[..., k] = np.rint(width / config.width_quantum).astype(np.uint8).reshape(n_v, n_a, -1)
        collision[..., k] = coll
    to_pvad = (2, 0, 1, 3)
    return mu_code.transpose(to_pvad), width_code.transpose(to_pvad), collision.transpose(to_pvad)
