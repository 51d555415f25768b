"""Scene and frame labels: collision-aware label grasps, point graspness (paper Eq. 2).

Per scene: each object's annotated grasps are checked against the other objects and the
table (swept gripper, labels.swept_collision). Per label point, graspness = the fraction
of its 300 x 12 x 4 grasps that are force-closure at mu <= GRASPNESS_MAX_MU and free of
collision with the object itself and the scene. Per frame, each object pixel takes the
graspness of the nearest label point of its object, min-max normalised over the frame.
"""

from __future__ import annotations

import numpy as np
import torch

from graspd.core.camera import CameraIntrinsics, depth_to_points
from graspd.core.gripper import GripperSpec
from graspd.core.transforms import transform_points
from graspd.labels.annotation import GRASPNESS_MAX_MU, ObjectAnnotation
from graspd.labels.object_mesh import ObjectMesh
from graspd.labels.swept_collision import SweptVolumeMaps, half_space_collisions, swept_collisions

TABLE_SIZE = (1.0, 1.0, 0.05)  # metres, graspnetAPI's table slab (top face at z = 0)
_NN_CHUNK = 8192


def table_mesh() -> tuple[np.ndarray, np.ndarray]:
    """The table slab as (8, 3) vertices in the world frame and (12, 3) triangles."""
    sx, sy, sz = TABLE_SIZE
    corners = np.array([[x, y, z] for z in (-sz, 0.0) for y in (-sy / 2, sy / 2) for x in (-sx / 2, sx / 2)])
    # Two triangles per face of the box, vertices numbered by bits (x, y, z).
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    triangles = np.array([t for a, b, c, d in faces for t in ((a, b, c), (a, c, d))], dtype=np.int64)
    return corners, triangles


def nearby_obstacles(target: int, meshes: dict[int, ObjectMesh], poses: dict[int, np.ndarray],
                     reach: float) -> ObjectMesh | None:
    """The other objects whose bounding sphere comes within ``reach`` of the target's sphere
    centre, merged into one mesh in the target's frame; None when there are none."""
    T_obj_world = np.linalg.inv(poses[target])
    centre_world = poses[target][:3, :3] @ meshes[target].bounding_sphere[0] + poses[target][:3, 3]
    parts_v, parts_t, offset = [], [], 0
    for inst, mesh in meshes.items():
        c, r = mesh.bounding_sphere
        gap = np.linalg.norm(poses[inst][:3, :3] @ c + poses[inst][:3, 3] - centre_world)
        if inst == target or gap > reach + r:
            continue
        T = T_obj_world @ poses[inst]
        parts_v.append(transform_points(T, mesh.vertices))
        parts_t.append(mesh.triangles + offset)
        offset += len(mesh.vertices)
    if not parts_v:
        return None
    return ObjectMesh.from_arrays(f"obstacles_of_{target}", np.concatenate(parts_v), np.concatenate(parts_t))


def scene_collision_masks(annotations: dict[int, ObjectAnnotation], meshes: dict[int, ObjectMesh],
                          poses: dict[int, np.ndarray], resolution: float = 0.002,
                          other_objects: bool = True) -> dict[int, np.ndarray]:
    """instance id -> (P, V, A, D) bool: label grasps hitting other objects or the table.

    Only grasps valid on their own object are checked; the rest read True (colliding).
    poses: instance id -> T_world_obj of the (scaled) mesh frame; the table top is the world
    plane z = 0, checked exactly (half_space_collisions); other objects by ray-cast maps
    (``other_objects=False``: the table only, for a caller that checks its few grasps itself).
    """
    masks = {}
    for inst, ann in annotations.items():
        gripper: GripperSpec = ann.gripper
        centre, radius = meshes[inst].bounding_sphere
        needed = (ann.mu_code > 0) & ~ann.collision
        widths = np.where(ann.mu_code > 0, ann.width, np.float32(gripper.max_width))
        # Table top: world z = 0, i.e. up . q < -t_z in the object frame, up = world +z there.
        up = poses[inst][2, :3]
        collides = half_space_collisions(up, float(-poses[inst][2, 3]), centre, radius, gripper,
                                         ann.points, widths)
        needed &= ~collides
        obstacles = (nearby_obstacles(inst, meshes, poses, SweptVolumeMaps.reach(radius, gripper, resolution))
                     if other_objects else None)
        if obstacles is not None:
            maps = SweptVolumeMaps(obstacles, centre, radius, gripper, resolution)
            collides |= swept_collisions(maps, ann.points, widths, needed) & needed
        masks[inst] = collides | ~((ann.mu_code > 0) & ~ann.collision)
    return masks


def point_graspness(annotation: ObjectAnnotation, scene_collision: np.ndarray) -> np.ndarray:
    """(P,) float32: fraction of each label point's grasps that are valid in the scene."""
    valid = annotation.valid(GRASPNESS_MAX_MU) & ~scene_collision
    return valid.reshape(len(valid), -1).mean(axis=1).astype(np.float32)


def frame_labels(depth_m: np.ndarray, instance: np.ndarray, intrinsics: CameraIntrinsics,
                 T_world_cam: np.ndarray, label_points_world: dict[int, np.ndarray],
                 graspness: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel graspness and nearest label point of one frame.

    depth_m: (H, W) metres; instance: (H, W) instance ids (0 = background);
    label_points_world: instance -> (P, 3); graspness: instance -> (P,) from point_graspness.
    Returns graspness (H, W) float16 normalised to [0, 1] over object pixels, and
    label_point (H, W) int32 (-1 off objects).
    """
    h, w = depth_m.shape
    points, pixels = depth_to_points(depth_m, intrinsics)
    T_cam_world = np.linalg.inv(T_world_cam)
    inst_of = instance.reshape(-1)[pixels]
    nearest = np.full(h * w, -1, dtype=np.int32)
    value = np.zeros(h * w, dtype=np.float32)
    for inst, world in label_points_world.items():
        sel = np.flatnonzero(inst_of == inst)
        if not len(sel):
            continue
        cam = transform_points(T_cam_world, world)
        idx = nearest_indices(points[sel], cam)
        nearest[pixels[sel]] = idx
        value[pixels[sel]] = graspness[inst][idx]
    on_object = nearest >= 0
    if on_object.any():
        lo, hi = value[on_object].min(), value[on_object].max()
        value[on_object] = (value[on_object] - lo) / max(hi - lo, 1e-9)
    return value.reshape(h, w).astype(np.float16), nearest.reshape(h, w)


def nearest_indices(queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Index of the nearest reference point for each query: (Q,) int32. Chunked, exact."""
    ref = torch.from_numpy(np.ascontiguousarray(references, dtype=np.float32))
    out = np.empty(len(queries), dtype=np.int32)
    for start in range(0, len(queries), _NN_CHUNK):
        q = torch.from_numpy(np.ascontiguousarray(queries[start:start + _NN_CHUNK], dtype=np.float32))
        out[start:start + len(q)] = torch.cdist(q, ref).argmin(dim=1).numpy()
    return out
