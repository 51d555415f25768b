"""Write a tiny dataset in the GraspNet-1Billion layout from real meshes and annotations.

The depth and label images are ray-cast (open3d) through a pinhole camera, the labels are
graspd annotations written in GraspNet's keys, so the loader is tested on the published
layout without the (unavailable) dataset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh
from PIL import Image
from scipy.io import savemat

from graspd.core.camera import REALSENSE_D435, CameraIntrinsics
from graspd.core.discretisation import DEPTHS, NUM_ANGLES, inplane_angles
from graspd.core.transforms import transform_points
from graspd.datasets.graspnet_layout import mesh_path
from graspd.labels.annotation import AnnotationConfig, ObjectAnnotation, annotate_object
from graspd.labels.object_mesh import ObjectMesh
from graspd.labels.scene_labels import table_mesh

FACTOR_DEPTH = 1000.0


def render_depth_and_label(meshes: list[ObjectMesh], T_cam_objs: list[np.ndarray], T_cam_table: np.ndarray,
                           intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """z-depth (H, W) metres and label (H, W) uint8 (k + 1 for meshes[k], 0 table/none)."""
    scene = o3d.t.geometry.RaycastingScene()
    ids = {}
    pairs = zip(meshes, T_cam_objs, strict=True)
    parts = [(m.vertices, m.triangles, T, k + 1) for k, (m, T) in enumerate(pairs)]
    parts.append((*table_mesh(), T_cam_table, 0))
    for vertices, triangles, T, label in parts:
        v = transform_points(T, vertices).astype(np.float32)
        gid = scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(triangles.astype(np.uint32)))
        ids[gid] = label
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        o3d.core.Tensor(intrinsics.K), o3d.core.Tensor(np.eye(4)), intrinsics.width, intrinsics.height)
    out = scene.cast_rays(rays)
    r = rays.numpy()
    t = out["t_hit"].numpy()
    hit = np.isfinite(t)
    depth = np.where(hit, (r[..., 2] + r[..., 5] * np.where(hit, t, 0)), 0.0).astype(np.float32)
    geometry = out["geometry_ids"].numpy()
    lut = np.zeros(max(ids) + 2, dtype=np.uint8)
    for gid, label in ids.items():
        lut[gid] = label
    label = np.where(hit, lut[np.minimum(geometry, len(lut) - 1)], 0).astype(np.uint8)
    return depth, label


def make_graspnet_root(root: Path, scenes: tuple[int, ...] = (0,), cameras: tuple[str, ...] = ("realsense",)
                       ) -> tuple[Path, list[ObjectAnnotation], list[np.ndarray], np.ndarray]:
    """A box and a cylinder (object ids 7 and 42) on the table, seen from 0.6 m above, as the
    one frame of each of ``scenes`` and ``cameras`` -> (root, annotations, T_table_objs, T_table_cam)."""
    box = o3d.geometry.TriangleMesh.create_box(0.05, 0.04, 0.08)
    box.translate((-0.025, -0.02, 0.0))
    cyl = o3d.geometry.TriangleMesh.create_cylinder(0.025, 0.1, resolution=64)
    cyl.translate((0, 0, 0.05))
    meshes = [ObjectMesh.from_legacy("box", box), ObjectMesh.from_legacy("cyl", cyl)]
    anns = [annotate_object(m, AnnotationConfig(num_points=25, seed=i)) for i, m in enumerate(meshes)]
    T_objs = [np.eye(4), np.eye(4)]
    T_objs[0][:3, 3] = [0.06, 0.0, 0.0]
    T_objs[1][:3, 3] = [-0.06, 0.02, 0.0]
    # Camera 0.6 m above the table, looking down (OpenCV: z forward = table's -z).
    T_table_cam = np.eye(4)
    T_table_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_table_cam[:3, 3] = [0.0, 0.0, 0.6]
    for scene in scenes:
        for camera in cameras:
            write_graspnet_fixture(root, meshes, anns, [7, 42], T_objs, T_table_cam, REALSENSE_D435, scene,
                                   camera)
    return root, anns, T_objs, T_table_cam


def write_graspnet_fixture(root: Path, meshes: list[ObjectMesh], annotations: list[ObjectAnnotation],
                           object_ids: list[int], T_table_objs: list[np.ndarray], T_table_cam: np.ndarray,
                           intrinsics: CameraIntrinsics, scene: int = 0, camera: str = "realsense") -> None:
    """One scene, one annotation frame (0000), and the objects' meshes in root/models."""
    cam_dir = root / "scenes" / f"scene_{scene:04d}" / camera
    for sub in ("depth", "label", "meta"):
        (cam_dir / sub).mkdir(parents=True, exist_ok=True)
    T_cam_table = np.linalg.inv(T_table_cam)
    T_cam_objs = [T_cam_table @ T for T in T_table_objs]
    depth, label_by_row = render_depth_and_label(meshes, T_cam_objs, T_cam_table, intrinsics)
    # GraspNet label pixels and cls_indexes hold object id + 1.
    lut = np.array([0] + [i + 1 for i in object_ids], dtype=np.uint8)
    Image.fromarray(np.rint(depth * FACTOR_DEPTH).astype(np.uint16)).save(cam_dir / "depth" / "0000.png")
    Image.fromarray(lut[label_by_row]).save(cam_dir / "label" / "0000.png")
    poses = np.stack([T[:3, :4] for T in T_cam_objs], axis=-1)
    savemat(cam_dir / "meta" / "0000.mat", {
        "cls_indexes": np.array([[i + 1 for i in object_ids]], dtype=np.float64), "poses": poses,
        "intrinsic_matrix": intrinsics.K, "factor_depth": np.array([[FACTOR_DEPTH]])})
    np.save(cam_dir / "camera_poses.npy", np.eye(4)[None].repeat(1, axis=0))
    np.save(cam_dir / "cam0_wrt_table.npy", T_table_cam)
    (cam_dir.parent / "object_id_list.txt").write_text("\n".join(str(i) for i in object_ids) + "\n")
    for mesh, oid in zip(meshes, object_ids, strict=True):
        path = mesh_path(root, oid)
        path.parent.mkdir(parents=True, exist_ok=True)
        trimesh.Trimesh(mesh.vertices, mesh.triangles, process=False).export(path)
    (root / "grasp_label").mkdir(exist_ok=True)
    coll_dir = root / "collision_label" / f"scene_{scene:04d}"
    coll_dir.mkdir(parents=True, exist_ok=True)
    scene_masks = {}
    for k, (ann, oid) in enumerate(zip(annotations, object_ids, strict=True)):
        shape = ann.mu.shape
        offsets = np.zeros((*shape, 3), dtype=np.float32)
        offsets[..., 0] = inplane_angles()[None, None, :, None]
        offsets[..., 1] = np.asarray(DEPTHS, np.float32)
        offsets[..., 2] = ann.width
        scores = np.where(ann.mu > 0, ann.mu, -1.0).astype(np.float32)
        np.savez_compressed(root / "grasp_label" / f"{oid:03d}_labels.npz", points=ann.points,
                            offsets=offsets, collision=ann.collision, scores=scores)
        # Scene collision: the first angle bin of every grasp, so the loader's merge is visible.
        mask = np.zeros(shape, dtype=bool)
        mask[:, :, 0] = True
        scene_masks[f"arr_{k}"] = mask
    assert NUM_ANGLES > 1
    np.savez_compressed(coll_dir / "collision_labels.npz", **scene_masks)
