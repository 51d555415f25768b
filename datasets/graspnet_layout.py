"""The GraspNet-1Billion layout (Fang et al., CVPR 2020): its scene splits and its files read
into one frame, for training (datasets.samples.GraspNetDataset) and for the benchmark
(evaluation.benchmark.GraspNetSplitReader).

    root/scenes/scene_XXXX/{camera}/{depth,label}/XXXX.png, meta/XXXX.mat,
        camera_poses.npy, cam0_wrt_table.npy; scene_XXXX/object_id_list.txt
    root/grasp_label/XXX_labels.npz   points, offsets (P,V,A,D,3: angle, depth, width),
                                      scores (P,V,A,D friction, <= 0 invalid), collision
    root/collision_label/scene_XXXX/collision_labels.npz   arr_i per object of the list
    root/models/XXX/nontextured.ply   the object meshes, metres
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspd.core.camera import CameraIntrinsics
from graspd.labels.annotation import WIDTH_CODES
from graspd.labels.force_closure import MU_LABEL, quantise_friction

# The published splits: train on scenes 0-99, test seen / similar / novel objects (Fang et al.).
GRASPNET_SCENES = {"train": range(0, 100), "seen": range(100, 130), "similar": range(130, 160),
                   "novel": range(160, 190)}
CAMERAS = ("realsense", "kinect")
DEFAULT_CAMERA = "realsense"


def is_graspnet_root(root: Path) -> bool:
    """A folder in this layout, not a graspd dataset (whose marker is its dataset.json)."""
    layout = (root / "scenes").is_dir() and (root / "grasp_label").is_dir()
    return layout and not (root / "dataset.json").is_file()


def scene_path(root: Path, scene: int) -> Path:
    return root / "scenes" / f"scene_{scene:04d}"


def frame_ids(root: Path, scene: int, camera: str) -> list[int]:
    """The annotation frames of one scene and camera (256 in the published data)."""
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
    depth_dir = scene_path(root, scene) / camera / "depth"
    if not depth_dir.is_dir():
        raise FileNotFoundError(f"GraspNet scene not found: {depth_dir}")
    return [int(p.stem) for p in sorted(depth_dir.glob("*.png"))]


def present_scenes(root: Path, split: str, camera: str) -> list[int]:
    """The scenes of a split that the folder has for the camera (the data set comes in parts)."""
    scenes = GRASPNET_SCENES[split]
    present = [s for s in scenes if (scene_path(root, s) / camera / "depth").is_dir()]
    if not present:
        raise ValueError(f"{root} holds no {camera} frame of GraspNet-1Billion's {split} split "
                         f"(scenes {scenes.start}-{scenes.stop - 1})")
    return present


def scene_object_ids(root: Path, scene: int) -> list[int]:
    """The scene's objects in the order of its collision labels (object_id_list.txt)."""
    return [int(line) for line in (scene_path(root, scene) / "object_id_list.txt").read_text().split()]


def scene_collisions(root: Path, scene: int) -> dict[int, np.ndarray]:
    """object id -> (P, V, A, D) bool: the grasps that the scene's other objects block."""
    ids = scene_object_ids(root, scene)
    with np.load(root / "collision_label" / f"scene_{scene:04d}" / "collision_labels.npz") as f:
        return {object_id: f[f"arr_{i}"].astype(bool) for i, object_id in enumerate(ids)}


def grasp_label_path(root: Path, object_id: int) -> Path:
    return root / "grasp_label" / f"{object_id:03d}_labels.npz"


@dataclass(frozen=True)
class GraspLabels:
    """One object's grasp_label file in graspd's codes, bins [point, view, angle, depth]."""

    points: np.ndarray  # (P, 3) float32, object frame
    mu_code: np.ndarray  # (P, V, A, D) uint8: friction rounded up onto MU_LABEL, 0 where invalid
    width_code: np.ndarray  # (P, V, A, D) uint8: width / (max_width / WIDTH_CODES)
    collision: np.ndarray  # (P, V, A, D) bool: the gripper hits the object itself


def read_grasp_labels(path: Path, max_width: float) -> GraspLabels:
    """A grasp_label file (``grasp_label_path``) decoded."""
    with np.load(path) as f:
        friction = f["scores"].astype(np.float32)
        mu_code = np.where(friction > 0, quantise_friction(friction, MU_LABEL), 0).astype(np.uint8)
        width_code = width_code_from_metres(f["offsets"][..., 2], max_width)
        return GraspLabels(f["points"].astype(np.float32), mu_code, width_code, f["collision"].astype(bool))


def width_code_from_metres(width: np.ndarray, max_width: float) -> np.ndarray:
    return np.clip(np.rint(width / (max_width / WIDTH_CODES)), 0, 255).astype(np.uint8)


def mesh_path(root: Path, object_id: int) -> Path:
    return root / "models" / f"{object_id:03d}" / "nontextured.ply"


@dataclass(frozen=True)
class GraspNetFrame:
    """One annotation frame. The world is the table frame (its top at z = 0), as in a graspd
    FrameRecord, so the two feed datasets.samples.cropped_cloud alike."""

    depth_m: np.ndarray  # (H, W) float32 metres, 0 = no return
    instance: np.ndarray  # (H, W) int64: object id + 1 (GraspNet's label image), 0 = table / none
    intrinsics: CameraIntrinsics
    T_world_cam: np.ndarray  # (4, 4) camera pose in the table frame
    object_ids: tuple[int, ...]  # the objects annotated in this frame (meta cls_indexes - 1)
    T_cam_objs: tuple[np.ndarray, ...]  # their poses, camera frame


def read_frame(root: Path, scene: int, ann: int, camera: str) -> GraspNetFrame:
    from PIL import Image
    from scipy.io import loadmat

    cam_dir = scene_path(root, scene) / camera
    meta = loadmat(cam_dir / "meta" / f"{ann:04d}.mat")
    depth = np.asarray(Image.open(cam_dir / "depth" / f"{ann:04d}.png"), dtype=np.float32)
    depth /= float(np.asarray(meta["factor_depth"]).reshape(-1)[0])
    label = np.asarray(Image.open(cam_dir / "label" / f"{ann:04d}.png")).astype(np.int64)
    cls_indexes = np.asarray(meta["cls_indexes"]).reshape(-1).astype(int)
    poses = np.asarray(meta["poses"]).reshape(3, 4, -1)
    T_cam_objs = []
    for row in range(len(cls_indexes)):
        T = np.eye(4)
        T[:3] = poses[:, :, row]
        T_cam_objs.append(T)
    camera_poses = np.load(cam_dir / "camera_poses.npy")
    T_table_cam = np.load(cam_dir / "cam0_wrt_table.npy") @ camera_poses[ann]
    intrinsics = CameraIntrinsics.from_matrix(meta["intrinsic_matrix"], depth.shape)
    return GraspNetFrame(depth, label, intrinsics, T_table_cam, tuple(int(c) - 1 for c in cls_indexes),
                         tuple(T_cam_objs))
