"""The scene pipeline of grasp-datagen: build a cluttered scene, label it, render its views.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspd.core.camera import REALSENSE_D435, CameraIntrinsics
from graspd.core.transforms import transform_points
from graspd.datasets.dataset_format import (
    SPLITS,
    FrameRecord,
    SceneObjectRecord,
    SceneRecord,
    frame_path,
    save_collision,
    scene_dir,
)
from graspd.labels.annotation import ObjectAnnotation
from graspd.labels.annotation_jobs import output_path
from graspd.labels.object_mesh import ObjectMesh, load_object_mesh
from graspd.labels.scene_labels import frame_labels, point_graspness, scene_collision_masks
from graspd.sim_client.objects import ObjectModel
from graspd.sim_client.rendering import DepthNoise, apply_depth_noise, render_frame, sample_camera_poses
from graspd.sim_client.scene import SceneConfig, build_scene, scene_object_indices

PACKED_FRACTION = 0.3  # share of "packed" (placed upright) scenes; the rest are piles
OBJECT_SET_SEED = 0  # generated primitives: fixed, so every split and seed sees the same "seen" objects
DATAGEN_LABEL_POINTS = 500  # label points per object: labels cost ~linear in points


@dataclass(frozen=True)
class DatagenConfig:
    root: Path
    split: str
    num_scenes: int
    views: int
    seed: int
    intrinsics: CameraIntrinsics = REALSENSE_D435
    noise: DepthNoise = DepthNoise()
    scene: SceneConfig = SceneConfig()
    packed_fraction: float = PACKED_FRACTION

    def scene_seed(self, index: int) -> int:
        entropy = [self.seed, SPLITS.index(self.split), index]
        return int(np.random.SeedSequence(entropy).generate_state(1)[0])

    def objects_used(self, models: list[ObjectModel], scenes: list[int]) -> list[ObjectModel]:
        """The models the given scenes draw, in pool order."""
        drawn = {int(j) for i in scenes
                 for j in scene_object_indices(len(models), self.scene, self.scene_seed(i))}
        return [m for j, m in enumerate(models) if j in drawn]


@dataclass(frozen=True)
class SceneTiming:
    index: int
    seconds_total: float
    seconds_labels: float
    frames: int
    skipped: bool = False


def labellable(models: list[ObjectModel]) -> tuple[list[ObjectModel], list[tuple[str, str]]]:
    """The models whose mesh can be labelled, and (name, reason) for the others (pybullet_data's
    random_urdfs/168 has no triangles). Deterministic, so every shard draws from the same pool."""
    usable, skipped = [], []
    for model in models:
        try:
            load_object_mesh(model.mesh, scale=model.scale)
        except ValueError as err:
            skipped.append((model.name, str(err)))
        else:
            usable.append(model)
    return usable, skipped


def generate_scene(config: DatagenConfig, models: list[ObjectModel], index: int) -> SceneTiming:
    """Build, label and render scene ``index``; writes COMPLETE last."""
    sdir = scene_dir(config.root, index)
    if (sdir / "COMPLETE").is_file():
        return SceneTiming(index, 0.0, 0.0, 0, skipped=True)
    start = time.perf_counter()
    seed = config.scene_seed(index)
    rng = np.random.default_rng(seed)
    mode = "packed" if rng.random() < config.packed_fraction else "pile"
    (sdir / "frames").mkdir(parents=True, exist_ok=True)
    with build_scene(models, dataclasses.replace(config.scene, mode=mode), seed) as scene:
        label_start = time.perf_counter()
        by_name = {m.name: m for m in models}
        meshes: dict[int, ObjectMesh] = {}
        annotations: dict[int, ObjectAnnotation] = {}
        poses: dict[int, np.ndarray] = {}
        for placed in scene.objects:
            model = by_name[placed.model.name]
            meshes[placed.instance_id] = load_object_mesh(model.mesh, scale=model.scale)
            annotations[placed.instance_id] = ObjectAnnotation.load(output_path(config.root / "objects",
                                                                                 model.name))
            poses[placed.instance_id] = placed.T_world_obj
        masks = scene_collision_masks(annotations, meshes, poses)
        save_collision(sdir / "collision.npz", masks)
        graspness = {i: point_graspness(annotations[i], masks[i]) for i in annotations}
        label_world = {i: transform_points(poses[i], a.points) for i, a in annotations.items()}
        label_seconds = time.perf_counter() - label_start
        for f, T_world_cam in enumerate(sample_camera_poses(config.views, rng)):
            frame = render_frame(scene, config.intrinsics, T_world_cam)
            depth = apply_depth_noise(frame.depth, rng, config.noise)
            depth_mm = np.clip(np.rint(depth * FrameRecord.DEPTH_SCALE), 0, 65535).astype(np.uint16)
            t0 = time.perf_counter()
            depth_m = depth_mm.astype(np.float32) / np.float32(FrameRecord.DEPTH_SCALE)
            g, nearest = frame_labels(depth_m, frame.instance, config.intrinsics, T_world_cam,
                                      label_world, graspness)
            label_seconds += time.perf_counter() - t0
            FrameRecord(depth_mm, frame.rgb, frame.instance.astype(np.uint16), T_world_cam,
                        config.intrinsics.K, g, nearest).save(frame_path(config.root, index, f))
        SceneRecord(index, seed, mode, tuple(
            SceneObjectRecord(o.instance_id, o.model.name, o.T_world_obj) for o in scene.objects)).save(sdir)
    (sdir / "COMPLETE").write_text("")
    return SceneTiming(index, time.perf_counter() - start, label_seconds, config.views)
