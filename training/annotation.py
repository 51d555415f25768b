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

How it stays fast: the swept volume of a box moving along +x is its (y, z) footprint times
(-inf, front face). So per (view, angle) one orthographic ray-cast map of the object's first
surface along x, min-filtered over a finger's footprint, answers every label point and
depth with a handful of look-ups; contacts take two rays per grasp.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from graspd.client.discretisation import DEPTHS, NUM_ANGLES, NUM_VIEWS, bin_rotations
from graspd.client.grasp_set import GraspSet
from graspd.client.gripper import GRASPNET_GRIPPER, GripperSpec
from graspd.training.force_closure import MU_LABEL, close_fingers, min_friction, quantise_friction
from graspd.training.object_mesh import ObjectMesh

ANNOTATION_FORMAT_VERSION = 1
WIDTH_CLEARANCE = 0.01  # metres in total: 5 mm between each finger and its contact
WIDTH_CODES = 250  # width is stored as uint8 code * max_width / WIDTH_CODES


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

    def grasps(self, max_mu: float = 0.8) -> GraspSet:
        """The valid grasps as a grasp set in the object frame, scored 1.1 - mu as
        graspnetAPI's loadGrasp does (lower friction needed = better)."""
        p, v, a, d = np.nonzero(self.valid(max_mu))
        rotations = bin_rotations()[v, a]
        return GraspSet.from_components(
            translations=self.points[p], rotations=rotations, widths=self.width[p, v, a, d],
            depths=np.asarray(DEPTHS, dtype=np.float32)[d], scores=1.1 - self.mu[p, v, a, d],
            heights=self.gripper.height)

    def save(self, path: str | Path) -> None:
        """Write one compressed .npz atomically (a crash never leaves a half file)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".partial.npz")
        np.savez_compressed(
            tmp, format_version=np.int32(ANNOTATION_FORMAT_VERSION), points=self.points,
            mu=self.mu_code, width=self.width_code, collision=self.collision,
            mu_levels=np.asarray(self.mu_levels, dtype=np.float32),
            width_quantum=np.float32(self.width_quantum), depths=np.asarray(DEPTHS, np.float32),
            gripper=np.str_(json.dumps(self.gripper.to_dict())), mesh_sha256=np.str_(self.mesh_sha256),
            config=np.str_(self.config_json))
        tmp.replace(path)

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
    maps = _SweptVolumeMaps(mesh, config)
    for start in range(0, NUM_VIEWS, views_per_chunk):
        views = slice(start, min(start + views_per_chunk, NUM_VIEWS))
        mu_c, width_c, coll = _annotate_views(mesh, points, rotations[views], maps, config)
        mu_code[:, views], width_code[:, views], collision[:, views] = mu_c, width_c, coll
        if progress is not None:
            progress(views.stop - views.start)
    return ObjectAnnotation(points, mu_code, width_code, collision, tuple(config.mu_levels),
                            config.width_quantum, config.gripper, mesh.sha256, config.to_json())


def _annotate_views(mesh: ObjectMesh, points: np.ndarray, rotations: np.ndarray,
                    maps: _SweptVolumeMaps, config: AnnotationConfig):
    """Labels for a chunk of views. rotations: (Vc, A, 3, 3). Returns (P, Vc, A, D) arrays."""
    g = config.gripper
    n_v, n_a = rotations.shape[:2]
    front = maps.footprint_min_front(rotations)  # (Vc, A, ny, nz)
    # Label points in every bin frame, relative to the mesh centre: (Vc, A, P, 3).
    local = np.einsum("pk,vakj->vapj", points - maps.centre, rotations, optimize=True)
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


class _SweptVolumeMaps:
    """Orthographic first-surface maps of one mesh, per grasp frame (view, angle).

    The map of a frame R holds, for each pixel (y, z) of the plane orthogonal to the
    approach x, the smallest x at which a ray through the pixel centre meets the surface
    (inf where none), then min-filtered over a finger's footprint (finger_width x height).
    A gripper box with front face at x = f and that footprint sweeps through the object iff
    the filtered value at the box's pixel is < f. Rays are one pixel apart, so a surface
    edge can hide up to half a pixel inside a footprint: every box is grown by half a pixel
    (the margin) on each side and in front, and footprints are snapped outwards to whole
    pixels. The check is thus conservative by 0.5 to 1.5 pixels, and misses only features
    thinner than a pixel.
    """

    def __init__(self, mesh: ObjectMesh, config: AnnotationConfig) -> None:
        g, s = config.gripper, config.collision_resolution
        self.mesh, self.gripper, self.pixel, self.margin = mesh, g, s, s / 2  # see the class doc
        self.centre, radius = mesh.bounding_sphere
        self.y_max = radius + g.max_width / 2 + g.finger_width + 3 * s
        self.z_max = radius + g.height / 2 + 3 * s
        self.x_start = -(radius + s)
        self.ny = int(np.ceil(2 * self.y_max / s))
        self.nz = int(np.ceil(2 * self.z_max / s))
        self.tile = g.finger_width + 2 * self.margin  # y extent of one grown finger
        self.ky = int(np.floor(self.tile / s)) + 1
        self.kz = int(np.floor((g.height + 2 * self.margin) / s)) + 1
        iy, iz = np.meshgrid(np.arange(self.ny), np.arange(self.nz), indexing="ij")
        self._pixel_yz = np.stack([-self.y_max + (iy + 0.5) * s, -self.z_max + (iz + 0.5) * s],
                                  axis=-1).reshape(-1, 2).astype(np.float32)
        # Tiles of one grown finger cover the grown palm (outer width <= max_width + 2 fingers).
        outer = g.max_width + 2 * g.finger_width + 2 * self.margin
        self.num_tiles = int(np.ceil(outer / self.tile - 1e-9))

    def footprint_min_front(self, rotations: np.ndarray) -> np.ndarray:
        """(Vc, A, ny, nz) float32: min over the finger footprint starting at each pixel."""
        n_v, n_a = rotations.shape[:2]
        r = rotations.reshape(-1, 3, 3).astype(np.float32)
        # Ray origins: x = x_start, (y, z) = pixel centre, in each frame; direction +x.
        yz = self._pixel_yz
        origins = (self.x_start * r[:, None, :, 0] + yz[None, :, 0:1] * r[:, None, :, 1]
                   + yz[None, :, 1:2] * r[:, None, :, 2] + self.centre.astype(np.float32))
        directions = np.broadcast_to(r[:, None, :, 0], origins.shape)
        t_hit, _ = self.mesh.cast_rays(origins.reshape(-1, 3), directions.reshape(-1, 3))
        front = (self.x_start + t_hit).reshape(n_v * n_a, self.ny, self.nz)
        front = _sliding_min(_sliding_min(front, self.ky, axis=1), self.kz, axis=2)
        return front.reshape(n_v, n_a, self.ny, self.nz)

    def collides(self, front: np.ndarray, local: np.ndarray, depth: float,
                 width: np.ndarray) -> np.ndarray:
        """Swept-volume collision of the gripper at each label point for one depth.

        front: (Vc, A, ny, nz) from footprint_min_front; local: (Vc, A, P, 3) label points in
        the bin frames; width: (Vc, A, P) opening. Returns (Vc, A, P) bool.
        """
        g, s, m = self.gripper, self.pixel, self.margin
        n_v, n_a = width.shape[:2]
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        left = y - width / 2 - g.finger_width - m  # lower y edge of the grown left finger
        right = y + width / 2 - m  # lower y edge of the grown right finger
        tiles = left[..., None] + self.tile * np.arange(self.num_tiles)
        tiles = np.minimum(tiles, right[..., None])  # the last tile is the right finger
        iy = np.clip(np.floor((tiles + self.y_max) / s).astype(np.int64), 0, self.ny - 1)
        iz = np.clip(np.floor((z - g.height / 2 - m + self.z_max) / s).astype(np.int64), 0, self.nz - 1)
        frame = np.arange(n_v * n_a).reshape(n_v, n_a, 1, 1)
        flat = (frame * self.ny + iy) * self.nz + iz[..., None]
        tile_front = front.reshape(-1)[flat]  # (Vc, A, P, tiles)
        fingers = np.minimum(tile_front[..., 0], tile_front[..., -1])
        palm = tile_front.min(axis=-1)
        return (fingers < x + depth + m) | (palm < x - g.depth_base + m)


def _sliding_min(a: np.ndarray, k: int, axis: int) -> np.ndarray:
    """Minimum over the window [i, i + k) along axis, same shape (inf past the end)."""
    pad = [(0, 0)] * a.ndim
    pad[axis] = (0, k - 1)
    padded = np.pad(a, pad, constant_values=np.inf)
    out = np.take(padded, np.arange(a.shape[axis]), axis=axis)
    for offset in range(1, k):
        np.minimum(out, np.take(padded, np.arange(offset, offset + a.shape[axis]), axis=axis), out=out)
    return out
