"""The GraspNet-protocol benchmark of a split: its frames (a graspd dataset's, or a test split
of GraspNet-1Billion read from its layout), the grasp sources (a detector, saved predictions,
the label oracle, random grasps) and the per-split report.

A grasp source is a plain callable, LabelledFrame -> GraspSet (camera frame).
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from graspd.core.camera import depth_to_points
from graspd.core.discretisation import DEPTHS, NUM_ANGLES, NUM_VIEWS, bin_rotations
from graspd.core.grasp_set import GraspSet
from graspd.core.gripper import GRASPNET_GRIPPER
from graspd.core.transforms import transform_points
from graspd.datasets.dataset_format import (
    DatasetInfo,
    FrameRecord,
    SceneRecord,
    frame_path,
    load_collisions,
    resolve_mesh_uri,
    scene_dir,
)
from graspd.datasets.graspnet_layout import (
    DEFAULT_CAMERA,
    GRASPNET_SCENES,
    GraspNetFrame,
    frame_ids,
    grasp_label_path,
    is_graspnet_root,
    mesh_path,
    present_scenes,
    read_frame,
    read_grasp_labels,
    scene_collisions,
)
from graspd.datasets.samples import cropped_cloud
from graspd.evaluation.protocol import (
    EVAL_CONFIG,
    SCALE_EVAL,
    EvalFrame,
    EvalObject,
    FrameResult,
    evaluate_frame,
    model_points,
    scale_filter,
    summarize,
)
from graspd.labels.annotation import WIDTH_CODES, ObjectAnnotation
from graspd.labels.force_closure import MU_LABEL
from graspd.labels.object_mesh import ObjectMesh, load_object_mesh
from graspd.models.collision_detector import COLLISION_THRESH, CollisionConfig
from graspd.models.decode import RANK_DISCOUNT
from graspd.models.detector import GRASPS_PER_SEED
from graspd.models.sampling import NUM_SEEDS
from graspd.models.segmentation import PLANE_DBSCAN, load_segmenter

SCALES = ("small", "medium", "large")
ORACLE_CANDIDATES = 2000  # label grasps drawn per object before NMS: NMS is O(n^2)
RANDOM_GRASPS = NUM_SEEDS  # as many as GSNet's seeds
DETECTOR_KEEP = NUM_SEEDS  # the detector's grasps kept for the protocol, which takes its own top 50


@dataclass(frozen=True)
class LabelledFrame:
    scene: int
    frame: int
    record: FrameRecord | GraspNetFrame
    eval_frame: EvalFrame
    annotations: Mapping[int, ObjectAnnotation]  # instance id -> labels (object frame)
    scene_collision: Mapping[int, np.ndarray]  # instance id -> grasps the other objects block


class SplitReader:
    """The frames of a graspd dataset with what the evaluator needs, meshes loaded once."""

    def __init__(self, root: Path, ycb_dir: Path | None = None) -> None:
        self.root, self.ycb_dir = root, ycb_dir
        self.info = DatasetInfo.load(root)
        self.split = self.info.split
        self.num_frames = self.info.num_scenes * self.info.views_per_scene
        self._mesh = functools.lru_cache(maxsize=None)(self._load_mesh)
        self._model_points = functools.lru_cache(maxsize=None)(
            lambda name: model_points(self._mesh(name), EVAL_CONFIG.model_voxel))
        self._annotation = functools.lru_cache(maxsize=32)(
            lambda name: ObjectAnnotation.load(root / self.info.objects[name].annotation))

    def _load_mesh(self, name: str) -> ObjectMesh:
        entry = self.info.objects[name]
        return load_object_mesh(resolve_mesh_uri(entry.mesh, self.root, self.ycb_dir), scale=entry.scale)

    def frames(self, max_frames: int | None = None) -> Iterator[LabelledFrame]:
        count = 0
        for s in range(self.info.num_scenes):
            sdir = scene_dir(self.root, s)
            if not (sdir / "COMPLETE").is_file():
                continue
            scene = SceneRecord.load(sdir)
            for f in range(self.info.views_per_scene):
                if max_frames is not None and count >= max_frames:
                    return
                record = FrameRecord.load(frame_path(self.root, s, f))
                T_cam_world = np.linalg.inv(record.T_world_cam)
                objects = [EvalObject(o.instance_id, self._mesh(o.name), T_cam_world @ o.T_world_obj,
                                      self._model_points(o.name)) for o in scene.objects]
                annotations = {o.instance_id: self._annotation(o.name) for o in scene.objects}
                packed = load_collisions(sdir / "collision.npz")
                collision = {o.instance_id: packed[o.instance_id][:] for o in scene.objects}
                yield LabelledFrame(s, f, record, EvalFrame(objects, T_cam_world), annotations, collision)
                count += 1


class GraspNetSplitReader:
    """The frames of one of GraspNet-1Billion's test splits (datasets.graspnet_layout), one
    camera's, of the split's scenes that the folder has, as the graspd benchmark reads them:
    meshes from root/models, the friction and collision labels of grasp_label/ and
    collision_label/ (for the oracle, read when asked)."""

    def __init__(self, root: Path, split: str, camera: str = DEFAULT_CAMERA) -> None:
        if split not in GRASPNET_SCENES or split == "train":
            raise ValueError(f"GraspNet-1Billion's test splits are seen, similar and novel, got {split!r}")
        self.root, self.split, self.camera = root, split, camera
        self.scenes = present_scenes(root, split, camera)
        self._frames = {scene: frame_ids(root, scene, camera) for scene in self.scenes}
        self.num_frames = sum(len(ids) for ids in self._frames.values())
        self._mesh = functools.lru_cache(maxsize=None)(
            lambda object_id: load_object_mesh(mesh_path(root, object_id)))
        self._model_points = functools.lru_cache(maxsize=None)(
            lambda object_id: model_points(self._mesh(object_id), EVAL_CONFIG.model_voxel))
        self._annotation = functools.lru_cache(maxsize=16)(self._load_annotation)
        self._collisions = functools.lru_cache(maxsize=1)(lambda scene: scene_collisions(root, scene))

    def _load_annotation(self, object_id: int) -> ObjectAnnotation:
        max_width = GRASPNET_GRIPPER.max_width
        labels = read_grasp_labels(grasp_label_path(self.root, object_id), max_width)
        return ObjectAnnotation(labels.points, labels.mu_code, labels.width_code, labels.collision, MU_LABEL,
                                max_width / WIDTH_CODES, GRASPNET_GRIPPER, mesh_sha256="",
                                config_json=json.dumps({"source": "graspnet"}))

    def _collision(self, scene: int, object_id: int) -> np.ndarray:
        return self._collisions(scene)[object_id]

    def frames(self, max_frames: int | None = None) -> Iterator[LabelledFrame]:
        count = 0
        for scene, anns in self._frames.items():
            for ann in anns:
                if max_frames is not None and count >= max_frames:
                    return
                frame = read_frame(self.root, scene, ann, self.camera)
                # instance ids are GraspNet's label values, object id + 1
                objects = [EvalObject(object_id + 1, self._mesh(object_id), T_cam_obj,
                                      self._model_points(object_id))
                           for object_id, T_cam_obj in zip(frame.object_ids, frame.T_cam_objs, strict=True)]
                ids = frame.object_ids
                annotations = _LazyMapping({i + 1: functools.partial(self._annotation, i) for i in ids})
                collision = _LazyMapping({i + 1: functools.partial(self._collision, scene, i) for i in ids})
                eval_frame = EvalFrame(objects, np.linalg.inv(frame.T_world_cam))
                yield LabelledFrame(scene, ann, frame, eval_frame, annotations, collision)
                count += 1


class _LazyMapping(Mapping):
    """A mapping whose values are computed when read: GraspNet's labels are 10-100 MB an object
    and only the oracle reads them."""

    def __init__(self, loaders: dict[int, Callable[[], Any]]) -> None:
        self._loaders = loaders

    def __getitem__(self, key: int) -> Any:
        return self._loaders[key]()

    def __iter__(self) -> Iterator[int]:
        return iter(self._loaders)

    def __len__(self) -> int:
        return len(self._loaders)


def open_split(root: Path, ycb_dir: Path | None = None, split: str | None = None,
               camera: str = DEFAULT_CAMERA) -> SplitReader | GraspNetSplitReader:
    """The reader for a data folder: a graspd dataset (whose split must be ``split`` if given)
    or a GraspNet-1Billion root, whose ``split`` it reads."""
    if is_graspnet_root(root):
        if split is None:
            raise ValueError(f"{root} is a GraspNet-1Billion root: name its test split with --split "
                             "(seen, similar or novel)")
        return GraspNetSplitReader(root, split, camera)
    reader = SplitReader(root, ycb_dir)
    if split is not None and split != reader.split:
        raise ValueError(f"{root} holds split {reader.split!r}, not {split!r}")
    return reader


def oracle_grasps(frame: LabelledFrame, per_object: int = EVAL_CONFIG.max_per_object,
                  candidates: int = ORACLE_CANDIDATES, seed: int = 0) -> GraspSet:
    """The best label grasps of each visible object, collision-free in the scene, camera frame:
    per object, a random draw of its lowest-mu grasps, grasp NMS, then the protocol's cap."""
    rng = np.random.default_rng(seed)
    visible = set(np.unique(frame.record.instance)) - {0}
    sets = []
    for obj in frame.eval_frame.objects:
        if obj.instance_id not in visible:
            continue
        ann = frame.annotations[obj.instance_id]
        grasps = _label_grasps(ann, frame.scene_collision[obj.instance_id], obj.instance_id)
        if not len(grasps):
            continue
        best = grasps[grasps.scores >= grasps.scores.max() - 1e-6]  # ties at the lowest mu
        draw = best[rng.permutation(len(best))[:candidates]] if len(best) > candidates else best
        sets.append(draw.nms().top_k(per_object).transformed(obj.T_cam_obj))
    return GraspSet.concatenate(sets)


def _label_grasps(ann: ObjectAnnotation, scene_collision: np.ndarray, instance_id: int) -> GraspSet:
    valid = (ann.mu_code > 0) & ~ann.collision & ~scene_collision
    p, v, a, d = np.nonzero(valid)
    mu = ann.mu[p, v, a, d]
    return GraspSet.from_components(ann.points[p], bin_rotations()[v, a], ann.width[p, v, a, d],
                                    np.asarray(DEPTHS, np.float32)[d], 1.1 - mu,
                                    ann.gripper.height, instance_id)


def random_grasps(frame: LabelledFrame, rng: np.random.Generator, n: int = RANDOM_GRASPS) -> GraspSet:
    """Random bins at random points of the frame's cloud (on objects or not)."""
    intrinsics = frame.record.intrinsics
    points, _ = depth_to_points(frame.record.depth_m, intrinsics)
    T_world_cam = frame.record.T_world_cam
    world = transform_points(T_world_cam, points)
    near_table = points[(np.abs(world[:, :2]) < 0.3).all(axis=1) & (world[:, 2] > -0.01)]
    centres = near_table[rng.integers(0, len(near_table), n)]
    rotations = bin_rotations().reshape(-1, 3, 3)[rng.integers(0, NUM_VIEWS * NUM_ANGLES, n)]
    return GraspSet.from_components(centres, rotations, rng.uniform(0.01, 0.1, n),
                                    rng.choice(np.asarray(DEPTHS, np.float32), n), rng.uniform(0, 1, n))


def prediction_source(pred_dir: Path, camera: str | None = None) -> Callable[[LabelledFrame], GraspSet]:
    """Saved graspnetAPI arrays: PRED/scene_XXXX/XXXX.npy, or graspnet-baseline's and GSNet's
    dump layout PRED/scene_XXXX/<camera>/XXXX.npy (``camera``: realsense, kinect, ...; needed
    only when a scene folder holds several cameras)."""
    def load(frame: LabelledFrame) -> GraspSet:
        scene = pred_dir / f"scene_{frame.scene:04d}"
        name = f"{frame.frame:04d}.npy"
        if camera is not None:
            candidates = [scene / camera / name]
        else:
            candidates = [scene / name] if (scene / name).is_file() else sorted(scene.glob(f"*/{name}"))
        if len(candidates) > 1:
            raise ValueError(f"{scene} holds predictions of several cameras "
                             f"({', '.join(p.parent.name for p in candidates)}): pass --camera")
        if not candidates or not candidates[0].is_file():
            raise FileNotFoundError(f"no predictions for scene {frame.scene} frame {frame.frame} in {scene} "
                                    f"(looked for {name}{'' if camera is None else ' under ' + camera})")
        return GraspSet.from_npy(candidates[0])
    return load


GROUND_TRUTH = "ground-truth"  # the frame's true masks: a diagnostic only


def detector_source(checkpoint: Path, collision_check: bool = True, balanced: bool = False,
                    segmentation: str = PLANE_DBSCAN, collision_thresh: float = COLLISION_THRESH,
                    num_seeds: int = NUM_SEEDS,
                    grasps_per_seed: int = GRASPS_PER_SEED,
                    rank_discount: float = RANK_DISCOUNT) -> Callable[[LabelledFrame], GraspSet]:
    """graspd's detector on each frame; with ``balanced``, GBS seeds over the instances of
    ``segmentation``: a segmentation checkpoint's path, PLANE_DBSCAN or GROUND_TRUTH."""
    from graspd.models.detector import DetectOptions, GraspDetector

    detector = GraspDetector.from_checkpoint(checkpoint,
                                             collision=CollisionConfig(collision_thresh=collision_thresh))
    segmenter = None
    if balanced and segmentation != GROUND_TRUTH:
        segmenter = load_segmenter(segmentation)
    options = DetectOptions(max_grasps=DETECTOR_KEEP, collision_check=collision_check, balanced=balanced,
                            num_seeds=num_seeds, grasps_per_seed=grasps_per_seed, rank_discount=rank_discount)

    def detect(frame: LabelledFrame) -> GraspSet:
        points, true_instance = cropped_cloud(frame.record)
        instance = None
        if segmenter is not None:
            instance = segmenter.segment(points)
        elif balanced:
            instance = true_instance
        return detector.detect(points, options, instance).grasps

    return detect


def evaluate_split(reader: SplitReader | GraspNetSplitReader, grasps_of: Callable[[LabelledFrame], GraspSet],
                   max_frames: int | None = None) -> dict:
    """Run the protocol (and its scale-balanced variant) over the split; returns the report."""
    results: list[FrameResult] = []
    scale_results: dict[str, list[FrameResult]] = {s: [] for s in SCALES}
    scale_share: dict[str, list[float]] = {s: [] for s in SCALES}  # of each frame's grasps
    seconds = []
    total = reader.num_frames
    for frame in tqdm(reader.frames(max_frames), total=min(total, max_frames or total), unit="frame",
                      desc=f"eval {reader.split}"):
        grasps = grasps_of(frame)
        start = time.perf_counter()
        results.append(evaluate_frame(grasps, frame.eval_frame, EVAL_CONFIG))
        seconds.append(time.perf_counter() - start)
        for scale in SCALES:
            of_scale = scale_filter(grasps, scale)
            scale_results[scale].append(evaluate_frame(of_scale, frame.eval_frame, SCALE_EVAL))
            scale_share[scale].append(len(of_scale) / max(len(grasps), 1))
    if not results:
        raise ValueError(f"{reader.root} has no complete scene to evaluate")
    report = summarize(results, EVAL_CONFIG)
    report["scale"] = {s: summarize(r, SCALE_EVAL) for s, r in scale_results.items()}
    for s in SCALES:
        report["scale"][s]["grasp_share"] = float(np.mean(scale_share[s]))
    report["split"] = reader.split
    report["seconds_per_frame_median"] = float(np.median(seconds))
    return report
