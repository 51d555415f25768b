"""graspnetAPI's evaluation protocol on in-memory frames: precision@k and AP of predicted grasps.

One frame (graspnetAPI eval_utils.eval_grasp and graspnet_eval.eval_scene), camera frame:
1. clip widths to [0, max_width]; grasp NMS (0.03 m, 30 deg);
2. assign every grasp to the object whose model point is nearest to its translation;
3. per object keep the max_per_object best by score, then the top_k of the scene;
4. collision against every object's model points and the table grid, in the grasp frame,
   after cropping the scene to the assigned object's box +- collision_outlier; a grasp with
   fewer than empty_threshold scene points between its fingers is "empty";
5. collision or empty: mu = -1; otherwise the minimal mu on mu_levels by force closure on
   the assigned object's mesh (labels.force_closure), 0 if none passes;
6. precision@k per mu level = #(0 < mu <= level among the k best) / k, k = 1..top_k.
AP = mean of precision over k and mu levels, x100 as the papers report it.

Where graspnetAPI is ambiguous or fragile, graspd chooses:
- exactly top_k grasps are kept (graspnetAPI also keeps grasps tied with the top_k-th
  score, which never enter precision@top_k; which tied grasp ranks first is arbitrary in
  graspnetAPI, here it is the NMS order: stable on the input order);
- mu = 0 marks "collision-free but not force closure" (graspnetAPI writes -1 for it too);
  both count as failures, so precision is unchanged;
- a frame with no grasps or no objects scores zero precision (graspnetAPI raises).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import open3d as o3d

from graspd.core.grasp_set import (
    NMS_ROTATION_THRESH,
    NMS_TRANSLATION_THRESH,
    OBJECT_ID,
    WIDTH,
    GraspSet,
    width_class_masks,
)
from graspd.core.gripper import GRASPNET_GRIPPER, GripperSpec
from graspd.core.transforms import invert_rigid, transform_points
from graspd.labels.force_closure import MU_EVAL, grasp_friction
from graspd.labels.object_mesh import ObjectMesh
from graspd.labels.scene_labels import TABLE_SIZE

TOP_K = 50  # graspnetAPI eval_scene TOP_K
MAX_PER_OBJECT = 10  # graspnetAPI eval_grasp: grasp_i[:10]
MAX_WIDTH = 0.1  # metres, graspnetAPI eval_scene clips widths to [0, 0.1]
MODEL_VOXEL = 0.008  # metres, graspnetAPI voxel_sample_points(model, 0.008)
EMPTY_THRESHOLD = 10  # graspnetAPI collision_detection empty_thresh
COLLISION_OUTLIER = 0.05  # metres, graspnetAPI collision_detection outlier
# graspnetAPI create_table_points(1.0, 1.0, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid_size=0.008):
# a solid grid centred under the scene whose top face is the plane z = 0 of the table frame.
TABLE_GRID = 0.008  # metres
REPORTED_MU = (0.8, 0.4)  # the per-mu APs the GraspNet papers report (AP0.8, AP0.4)

_SURFACE_SAMPLES_PER_VOXEL = 16  # dense sampling: about 4 x 4 samples per voxel face
_ASSIGN_BLOCK = 1 << 22  # distance-matrix elements per block (32 MiB of float64)
_COLLISION_BLOCK = 1 << 21  # grasp x point pairs per block (48 MiB of float64 coordinates)

Scale = Literal["small", "medium", "large"]


@dataclass(frozen=True)
class EvalConfig:
    """Settings of the evaluation; the defaults are graspnetAPI's."""

    top_k: int = TOP_K
    max_per_object: int = MAX_PER_OBJECT
    mu_levels: tuple[float, ...] = MU_EVAL
    nms_translation: float = NMS_TRANSLATION_THRESH  # metres
    nms_rotation: float = float(NMS_ROTATION_THRESH)  # radians
    max_width: float = MAX_WIDTH
    model_voxel: float = MODEL_VOXEL  # for model_points(); the caller samples the models
    empty_threshold: int = EMPTY_THRESHOLD
    collision_outlier: float = COLLISION_OUTLIER
    gripper: GripperSpec = field(default_factory=lambda: GRASPNET_GRIPPER)

    def __post_init__(self) -> None:
        for name, least in (("top_k", 1), ("max_per_object", 1), ("empty_threshold", 0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= least):
                raise ValueError(f"EvalConfig.{name} must be an integer >= {least}, got {value!r}")
        levels = tuple(float(m) for m in self.mu_levels)
        object.__setattr__(self, "mu_levels", levels)  # a tuple whatever sequence was given
        if not levels or min(levels) <= 0 or np.any(np.diff(levels) <= 0):
            raise ValueError(f"EvalConfig.mu_levels must be positive and increasing, got {self.mu_levels}")
        for name in ("nms_translation", "nms_rotation", "max_width", "model_voxel"):
            if not getattr(self, name) > 0:
                raise ValueError(f"EvalConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.collision_outlier >= 0:
            raise ValueError(f"EvalConfig.collision_outlier must be >= 0, got {self.collision_outlier!r}")


EVAL_CONFIG = EvalConfig()
SCALE_EVAL = EvalConfig(top_k=20, max_per_object=5)  # Ma et al.'s scale-balanced AP


@dataclass(frozen=True, eq=False)
class EvalObject:
    """One object of a frame.

    instance_id: the id written to FrameResult.object_ids and the grasps' object_id column.
    mesh: the object's mesh in its object frame (force closure).
    T_cam_obj: (4, 4) float64 pose, camera <- object.
    model_points: (M, 3) float32 surface points, object frame, voxel-sampled
        (model_points(mesh, config.model_voxel)); used for assignment, collision and emptiness.
    """

    instance_id: int
    mesh: ObjectMesh
    T_cam_obj: np.ndarray
    model_points: np.ndarray

    def __post_init__(self) -> None:
        T = np.asarray(self.T_cam_obj, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"object {self.instance_id}: T_cam_obj must be 4x4, got {T.shape}")
        points = np.ascontiguousarray(self.model_points, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"object {self.instance_id}: model_points must be (M>0, 3), got {points.shape}")
        object.__setattr__(self, "T_cam_obj", T)
        object.__setattr__(self, "model_points", points)

    @property
    def points_cam(self) -> np.ndarray:
        """(M, 3) float64 model points in the camera frame."""
        return transform_points(self.T_cam_obj, self.model_points.astype(np.float64))


@dataclass(frozen=True, eq=False)
class EvalFrame:
    """The ground truth of one camera frame.

    objects: the objects in the scene (instance ids unique).
    T_cam_table: (4, 4) float64 pose, camera <- table (table frame: z up, table top at z = 0),
        or None for a scene without a table.
    table_points: derived, (P, 3) float64 graspnetAPI table grid in the camera frame
        (make_table_points); (0, 3) without a table.
    """

    objects: Sequence[EvalObject]
    T_cam_table: np.ndarray | None
    table_points: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        objects = tuple(self.objects)
        ids = [o.instance_id for o in objects]
        if len(set(ids)) != len(ids):
            raise ValueError(f"EvalFrame: instance ids must be unique, got {ids}")
        object.__setattr__(self, "objects", objects)
        if self.T_cam_table is None:
            object.__setattr__(self, "table_points", np.zeros((0, 3)))
        else:
            T = np.asarray(self.T_cam_table, dtype=np.float64)
            if T.shape != (4, 4):
                raise ValueError(f"EvalFrame: T_cam_table must be 4x4, got {T.shape}")
            object.__setattr__(self, "T_cam_table", T)
            object.__setattr__(self, "table_points", make_table_points(T))


@dataclass(frozen=True, eq=False)
class FrameResult:
    """The evaluated grasps of one frame, best first (K <= top_k).

    grasps: K grasps, camera frame, widths clipped, object_id column = assigned instance id.
    mu: (K,) float32 smallest passing mu_level; 0 = not force closure at any; -1 = collision or empty.
    object_ids: (K,) int64 assigned instance ids.
    precision: (top_k, L) float64, precision[k - 1, j] = precision@k at mu_levels[j], in [0, 1].
    collision, empty: (K,) bool, the two reasons for mu = -1 (graspnetAPI's masks).
    """

    grasps: GraspSet
    mu: np.ndarray
    object_ids: np.ndarray
    precision: np.ndarray
    collision: np.ndarray
    empty: np.ndarray

    @property
    def ap(self) -> float:
        """This frame's AP in percent."""
        return 100.0 * float(self.precision.mean())


def model_points(mesh: ObjectMesh, voxel: float = MODEL_VOXEL, seed: int = 0) -> np.ndarray:
    """Dense uniform surface samples, voxel-downsampled with open3d (graspnetAPI voxel_sample_points).

    Returns: (M, 3) float32 object-frame points, one per occupied voxel (the voxel's centroid).
    """
    if not voxel > 0:
        raise ValueError(f"voxel must be > 0, got {voxel!r}")
    legacy = mesh.legacy()
    n = max(int(math.ceil(_SURFACE_SAMPLES_PER_VOXEL * legacy.get_surface_area() / voxel**2)), 1000)
    o3d.utility.random.seed(seed)
    cloud = legacy.sample_points_uniformly(number_of_points=n).voxel_down_sample(voxel)
    return np.asarray(cloud.points, dtype=np.float32)


def make_table_points(T_cam_table: np.ndarray) -> np.ndarray:
    """graspnetAPI's table grid (1 x 1 x 0.05 m solid, 8 mm grid, top at z = 0), camera frame.

    T_cam_table: (4, 4) camera <- table. Returns: (P, 3) float64, P = 125 * 125 * 6.
    """
    # linspace with int(l / grid) samples, exactly as create_table_points spaces them.
    sx, sy, sz = TABLE_SIZE
    xs = np.linspace(0.0, sx, int(sx / TABLE_GRID)) - sx / 2
    ys = np.linspace(0.0, sy, int(sy / TABLE_GRID)) - sy / 2
    zs = np.linspace(0.0, sz, int(sz / TABLE_GRID)) - sz
    grid = np.stack(np.meshgrid(xs, ys, zs, indexing="xy"), axis=-1).reshape(-1, 3)
    T = np.asarray(T_cam_table, dtype=np.float64)
    return transform_points(T, grid)


def assign_to_objects(translations: np.ndarray, object_points: Sequence[np.ndarray],
                      block_elements: int = _ASSIGN_BLOCK) -> np.ndarray:
    """Index of the object owning the nearest point to each translation (graspnetAPI assignment).

    translations: (N, 3); object_points: per object (M_i, 3), same frame.
    Returns: (N,) int64 object index. Blocks of grasps keep the distance matrix at
    ``block_elements`` entries.
    """
    q = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    if not object_points:
        raise ValueError("assign_to_objects needs at least one object")
    points = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in object_points])
    labels = np.repeat(np.arange(len(object_points)), [len(p) for p in object_points])
    # Centred coordinates: |a|^2 - 2ab + |b|^2 then cancels far less in float64.
    origin = points.mean(axis=0)
    points, q = points - origin, q - origin
    p_sq = (points * points).sum(axis=1)
    out = np.empty(len(q), dtype=np.int64)
    step = max(1, block_elements // len(points))
    for start in range(0, len(q), step):
        block = q[start:start + step]
        # |q|^2 is constant per row and cannot change the argmin.
        out[start:start + step] = np.argmin(p_sq[None, :] - 2.0 * (block @ points.T), axis=1)
    return labels[out]


def friction_by_object(grasps: GraspSet, owner: np.ndarray, meshes: Sequence[ObjectMesh],
                       T_frame_obj: Sequence[np.ndarray], levels: tuple[float, ...] = MU_EVAL) -> np.ndarray:
    """(N,) float32: each grasp's minimal passing mu on ``levels`` on the mesh of the object
    ``owner`` indexes (into ``meshes`` and their poses ``T_frame_obj``, the grasps' frame <-
    object), 0 where it is force-closure at none (``labels.force_closure.grasp_friction``)."""
    mu = np.zeros(len(grasps), dtype=np.float32)
    for k, (mesh, T) in enumerate(zip(meshes, T_frame_obj, strict=True)):
        mine = np.flatnonzero(owner == k)
        if len(mine):
            mu[mine] = grasp_friction(mesh, grasps[mine].transformed(invert_rigid(T)), levels)
    return mu


def collision_and_empty(grasps: GraspSet, points: np.ndarray, gripper: GripperSpec = GRASPNET_GRIPPER,
                        empty_threshold: int = EMPTY_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """graspnetAPI's final-pose collision and emptiness test of the box gripper.

    grasps: N grasps; points: (P, 3) scene points, same frame. Uses the grasps' own width
    and depth and the gripper's height, finger_width and depth_base.
    Returns: collision (N,) bool (a point inside a finger or the palm), empty (N,) bool
    (fewer than ``empty_threshold`` points between the fingers).
    """
    n = len(grasps)
    collision = np.zeros(n, dtype=bool)
    inner_count = np.zeros(n, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if n == 0 or len(points) == 0:
        return collision, inner_count < empty_threshold
    t = grasps.translations.astype(np.float64)
    R = grasps.rotations.astype(np.float64)
    # The boxes' faces per axis, (N, 1) columns (open boxes, as graspnetAPI tests them); the
    # fingers share their x and z faces, the palm its z faces with them.
    boxes = gripper.final_pose_boxes(grasps.widths, grasps.depths)
    (left_lo, left_hi), (right_lo, right_hi), (palm_lo, palm_hi) = (
        (lo[:, None, :], hi[:, None, :]) for lo, hi in (boxes["left"], boxes["right"], boxes["palm"]))
    step = max(1, _COLLISION_BLOCK // len(points))
    for start in range(0, n, step):
        s = slice(start, start + step)
        # Grasp-frame coordinates (p - t) @ R: x approach, y closing, z height; (n_b, P) each.
        local = np.matmul(points[None] - t[s, None], R[s])
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        in_height = (z > left_lo[s, :, 2]) & (z < left_hi[s, :, 2])
        along_fingers = in_height & (x > left_lo[s, :, 0]) & (x < left_hi[s, :, 0])
        left = along_fingers & (y > left_lo[s, :, 1]) & (y < left_hi[s, :, 1])
        right = along_fingers & (y > right_lo[s, :, 1]) & (y < right_hi[s, :, 1])
        palm = (in_height & (x > palm_lo[s, :, 0]) & (x < palm_hi[s, :, 0])
                & (y > palm_lo[s, :, 1]) & (y < palm_hi[s, :, 1]))
        collision[s] = (left | right | palm).any(axis=1)
        # Between the fingers: graspnetAPI's ~(y < -w/2) & ~(y > w/2), i.e. |y| <= w/2.
        inner_count[s] = (along_fingers & (y >= left_hi[s, :, 1]) & (y <= right_lo[s, :, 1])).sum(axis=1)
    return collision, inner_count < empty_threshold


def precision_at_k(mu: np.ndarray, mu_levels: Sequence[float], top_k: int) -> np.ndarray:
    """graspnetAPI's grasp accuracy table of grasps ranked best first.

    mu: (K,) float32 as in FrameResult. Returns: (top_k, L) float64 with entry [k - 1, j]
    = #(0 < mu_i <= mu_levels[j], i < k) / k; the divisor stays k beyond K (graspnetAPI).
    """
    # float32 on both sides: mu holds float32 copies of the levels, and float32(0.2) > 0.2.
    levels = np.asarray(mu_levels, dtype=np.float32)
    mu = np.asarray(mu, dtype=np.float32)[:top_k]
    good = (mu[:, None] > 0) & (mu[:, None] <= levels[None, :])
    counts = np.zeros((top_k, len(levels)))
    if len(mu):
        counts[:len(mu)] = np.cumsum(good, axis=0)
        counts[len(mu):] = counts[len(mu) - 1]
    return counts / np.arange(1, top_k + 1, dtype=np.float64)[:, None]


def evaluate_frame(grasps: GraspSet, frame: EvalFrame, config: EvalConfig = EVAL_CONFIG) -> FrameResult:
    """Evaluate predicted grasps (camera frame) on one frame with graspnetAPI's protocol."""
    levels = np.asarray(config.mu_levels, dtype=np.float32)
    if len(grasps) == 0 or not frame.objects:
        none = np.zeros(0, dtype=bool)
        return FrameResult(GraspSet(), np.zeros(0, np.float32), np.zeros(0, np.int64),
                           precision_at_k(np.zeros(0, np.float32), levels, config.top_k), none, none)

    array = grasps.array.copy()
    array[:, WIDTH] = np.clip(array[:, WIDTH], 0.0, config.max_width)
    kept = GraspSet(array).nms(config.nms_translation, config.nms_rotation)  # best first

    object_points = [obj.points_cam for obj in frame.objects]
    owner = assign_to_objects(kept.translations, object_points)
    rows = _select(owner, len(frame.objects), config.max_per_object, config.top_k)
    kept, owner = kept[rows], owner[rows]

    scene = np.concatenate([*object_points, frame.table_points])
    collision = np.zeros(len(kept), dtype=bool)
    empty = np.zeros(len(kept), dtype=bool)
    mu = np.full(len(kept), -1.0, dtype=np.float32)
    for i, points in enumerate(object_points):
        mine = np.flatnonzero(owner == i)
        if len(mine) == 0:
            continue
        # graspnetAPI crops the scene to the assigned object's box +- outlier for speed.
        lo = points.min(axis=0) - config.collision_outlier
        hi = points.max(axis=0) + config.collision_outlier
        workspace = scene[((scene > lo) & (scene < hi)).all(axis=1)]
        collision[mine], empty[mine] = collision_and_empty(kept[mine], workspace, config.gripper,
                                                           config.empty_threshold)
    ok = ~(collision | empty)
    mu[ok] = friction_by_object(kept[ok], owner[ok], [obj.mesh for obj in frame.objects],
                                [obj.T_cam_obj for obj in frame.objects], tuple(config.mu_levels))

    ids = np.asarray([obj.instance_id for obj in frame.objects], dtype=np.int64)[owner]
    out = kept.array.copy()
    out[:, OBJECT_ID] = ids
    return FrameResult(GraspSet(out), mu, ids, precision_at_k(mu, levels, config.top_k), collision, empty)


def summarize(results: Sequence[FrameResult], config: EvalConfig = EVAL_CONFIG) -> dict:
    """Average the frames' precision tables, in percent as the GraspNet papers report.

    Returns: {"AP": mean over k and mu, "AP0.8" / "AP0.4": mean over k at that mu (for the
    REPORTED_MU present in mu_levels), "precision": [mean over k per mu level],
    "mu_levels": [...], "frames": number of frames, "frame_AP": [each frame's AP], for paired
    comparisons of two detectors on the same frames, "outcomes": what became of the evaluated
    grasps (top_k per frame at most): mean "grasps" per frame and the shares of them in
    "collision", "empty" (collision-free, fewer than empty_threshold points between the
    fingers), "no_force_closure" (at any mu level) and "force_closure"}.
    """
    if not results:
        raise ValueError("summarize needs at least one frame result")
    shape = (config.top_k, len(config.mu_levels))
    for r in results:
        if r.precision.shape != shape:
            raise ValueError(f"a frame's precision table is {r.precision.shape}, the config expects {shape}")
    mean = np.mean([r.precision for r in results], axis=0)  # (top_k, L)
    per_mu = 100.0 * mean.mean(axis=0)
    summary: dict = {"AP": 100.0 * float(mean.mean())}
    for level in REPORTED_MU:
        j = np.flatnonzero(np.isclose(config.mu_levels, level))
        if len(j):
            summary[f"AP{level}"] = float(per_mu[j[0]])
    summary["precision"] = [float(p) for p in per_mu]
    summary["mu_levels"] = [float(m) for m in config.mu_levels]
    summary["frames"] = len(results)
    summary["frame_AP"] = [r.ap for r in results]
    collision = np.concatenate([r.collision for r in results])
    empty = np.concatenate([r.empty for r in results]) & ~collision
    mu = np.concatenate([r.mu for r in results])
    shares = {"collision": collision, "empty": empty, "no_force_closure": mu == 0, "force_closure": mu > 0}
    summary["outcomes"] = {"grasps": len(mu) / len(results),
                           **{k: float(v.mean()) if len(mu) else 0.0 for k, v in shares.items()}}
    return summary


def scale_filter(grasps: GraspSet, scale: Scale) -> GraspSet:
    """The grasps of one width class (Ma et al.): small < 0.04 <= medium < 0.07 <= large, metres."""
    masks = width_class_masks(grasps.widths)
    if scale not in masks:
        raise ValueError(f"scale must be one of {sorted(masks)}, got {scale!r}")
    return grasps[masks[scale]]


def _select(owner: np.ndarray, num_objects: int, max_per_object: int, top_k: int) -> np.ndarray:
    """Rows of best-first grasps kept: the first max_per_object of each object, then the first top_k.

    owner: (N,) object index per grasp, rows already best first. Returns: (<= top_k,) int64.
    """
    counts = np.bincount(owner, minlength=num_objects)
    by_owner = np.argsort(owner, kind="stable")  # best first within each object
    rank = np.empty(len(owner), dtype=np.int64)
    rank[by_owner] = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.flatnonzero(rank < max_per_object)[:top_k]
