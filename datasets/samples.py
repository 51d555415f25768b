"""Training samples from graspd scene datasets or the GraspNet-1Billion layout (``training_frames``
picks by the folder).

A sample is one camera frame, as the network sees it (camera frame, metres):
    points (N, 3) float32      sampled cloud points inside the workspace
    objectness (N,) int64      1 on an object, 0 on the table / background
    instance (N,) int64        0 off objects, k + 1 on the frame's k-th object
    graspness (N,) float32     point graspness label (paper Eq. 2), 0 off objects
    label_index (N,) int64     row of the point's nearest label point in the sample's
                               label arrays below (-1 off objects)
    label_points (L, 3) float32   the label points that label_index refers to (of the
                               frame's objects, in object order), camera frame
    label_mu (L, 300, 12, 4) uint8   friction code (labels.annotation), 0 where the
                               grasp is not force-closure or collides (self or scene);
                               bins are camera-frame views and angles (grasp_labels)
    label_width (L, 300, 12, 4) uint8  width code; metres = code * width_quantum
    label_good (L, 300) uint8  per label row and view: its grasps with 0 < mu <= VIEW_MAX_MU
                               (the view target's count, computed here from the few nonzero
                               codes: 20x cheaper than over the batch's seeds in the loss)
``collate`` stacks samples and offsets label_index into the batch's concatenated labels.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from graspd.core.camera import CameraIntrinsics, depth_to_points
from graspd.core.discretisation import DEPTHS, NUM_ANGLES, NUM_POINTS, NUM_VIEWS
from graspd.core.transforms import transform_points
from graspd.datasets.dataset_format import (
    DatasetInfo,
    FrameRecord,
    FreeCells,
    PackedRows,
    SceneRecord,
    frame_path,
    load_collisions,
    scene_dir,
)
from graspd.datasets.graspnet_layout import (
    DEFAULT_CAMERA,
    GRASPNET_SCENES,
    GraspNetFrame,
    frame_ids,
    grasp_label_path,
    is_graspnet_root,
    present_scenes,
    read_frame,
    read_grasp_labels,
    scene_collisions,
)
from graspd.datasets.label_store import ObjectLabels, ObjectLabelStore
from graspd.labels.annotation import GRASPNESS_MAX_MU, ObjectAnnotation
from graspd.labels.force_closure import MU_LABEL, quantise_friction
from graspd.labels.grasp_labels import bin_remap, remap_labels
from graspd.labels.scene_labels import nearest_indices

WORKSPACE_MARGIN = 0.02  # metres around the objects' box kept in the cloud (GSNet's outlier)
# Collision masks kept in memory: ~0.46 GB for the 625 scenes of data/train-240
# (docs/results/journal/2026-12-18-speed-fifth-pass.md)
SCENE_CACHE_BYTES = 1 << 30
FLIP_PROBABILITY = 0.5  # GSNet: mirror across the camera's YZ plane
MAX_TILT = np.pi / 6  # GSNet: rotate about the camera x axis by up to 30 degrees
VIEW_MAX_MU = 0.6  # view graspness counts grasps with 0 < mu <= 0.6, docs/CONVENTIONS.md


@dataclass(frozen=True)
class SampleConfig:
    num_points: int = NUM_POINTS
    augment: bool = False
    grasp_labels: bool = True  # False: points and instance ids only (segmentation), 10-50x faster

    def __post_init__(self) -> None:
        if self.num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {self}")


@dataclass(frozen=True)
class FrameObject:
    """The labels of one object in one frame, object-frame bins."""

    points: np.ndarray  # (P, 3) object frame
    mu: np.ndarray  # (P, V, A, D) uint8, 0 where invalid or the gripper hits the object itself
    width: np.ndarray  # (P, V, A, D) uint8 codes
    T_cam_obj: np.ndarray
    # (P, V, A, D) bool, row-indexable, or its free cells: grasps the rest of the scene
    # blocks. Applied per row read (``free_mu``): a sample reads about a third of the rows.
    blocked: FreeCells | PackedRows | np.ndarray

    def free_mu(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """(len(rows), V, A, D) uint8 mu codes of these label rows, 0 where invalid or colliding."""
        if isinstance(self.blocked, FreeCells):
            return self.blocked.keep_free(self.mu[rows], rows)
        return np.where(self.blocked[rows], np.uint8(0), self.mu[rows])


class _FrameDataset(Dataset):
    """Shared sampling and labelling; subclasses load frames.

    A DataLoader fetches a batch through ``__getitems__``, which builds its samples on
    ``load_threads`` threads (None: as many as torch's intra-op threads, so one inside a
    DataLoader worker). Decompression and numpy release the GIL, and the cores that run the
    step are idle while the training process loads its next batch. Samples are the same for
    any thread count: each draws from its own (seed, epoch, index) generator.
    """

    load_threads: int | None = None

    def __init__(self, config: SampleConfig, seed: int) -> None:
        self.config = config
        self.seed = seed
        self.epoch = 0
        self._pool: tuple[int, int, ThreadPoolExecutor] | None = None  # (pid, threads, pool)
        self._pool_lock = threading.Lock()

    def __getstate__(self) -> dict:
        # DataLoader workers started by spawn get the dataset pickled: no pool, a new lock.
        return {k: v for k, v in self.__dict__.items() if k not in ("_pool", "_pool_lock")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _pool=None, _pool_lock=threading.Lock())

    def __getitems__(self, indices: list[int]) -> list[dict[str, np.ndarray]]:
        threads = torch.get_num_threads() if self.load_threads is None else self.load_threads
        if threads <= 1 or len(indices) <= 1:
            return [self[i] for i in indices]
        with self._pool_lock:
            # A forked DataLoader worker inherits the pool object but not its threads.
            if self._pool is None or self._pool[:2] != (os.getpid(), threads):
                if self._pool is not None and self._pool[0] == os.getpid():
                    self._pool[2].shutdown(wait=False)
                pool = ThreadPoolExecutor(threads, thread_name_prefix="graspd-samples")
                self._pool = (os.getpid(), threads, pool)
            pool = self._pool[2]
        return list(pool.map(self.__getitem__, indices))

    def set_epoch(self, epoch: int) -> None:
        """Change the random sampling and augmentation (deterministic per epoch and index)."""
        self.epoch = epoch

    def load_frame(self, index: int) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics, np.ndarray,
                                              list[FrameObject], np.ndarray | None, np.ndarray | None]:
        """-> depth (H, W) metres; instance (H, W) int, 0 = background and k + 1 = objects[k];
        intrinsics; T_table_cam (table frame: top at z = 0); objects; and optionally
        precomputed per-pixel graspness and label point (H, W) (None: computed here)."""
        raise NotImplementedError

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        rng = np.random.default_rng([self.seed, self.epoch, index])
        depth, instance, intrinsics, T_table_cam, objects, pix_graspness, pix_label = self.load_frame(index)
        points, pixels = depth_to_points(depth, intrinsics)
        points, pixels = crop_to_objects(points, pixels, instance, T_table_cam)
        if not len(points):
            raise ValueError(f"frame {index} has no points in the workspace")
        n = self.config.num_points
        choice = rng.choice(len(points), n, replace=len(points) < n)
        points, pixels = points[choice], pixels[choice]
        inst = instance.reshape(-1)[pixels].astype(np.int64)
        M = np.eye(3)
        if self.config.augment:
            if rng.random() < FLIP_PROBABILITY:
                M = np.diag([-1.0, 1.0, 1.0]) @ M
            angle = rng.uniform(-MAX_TILT, MAX_TILT)
            c, s = np.cos(angle), np.sin(angle)
            M = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]]) @ M
        points = (points @ M.T).astype(np.float32)
        if not self.config.grasp_labels:
            return {"points": points, "instance": inst}
        # Label rows: the label points the sampled points reference, objects in order. Only
        # those are remapped: the loss reads no other (a train sample referenced 185 of 500).
        offsets = np.cumsum([0] + [len(obj.points) for obj in objects])
        if pix_label is not None:
            local = pix_label.reshape(-1)[pixels].astype(np.int64)
            graspness = pix_graspness.reshape(-1)[pixels].astype(np.float32)
        else:
            local, graspness = self._nearest_labels(points, inst, objects)
        label_index = np.full(n, -1, dtype=np.int64)
        for row in range(len(objects)):
            sel = (inst == row + 1) & (local >= 0)
            label_index[sel] = offsets[row] + local[sel]
        graspness = np.where(label_index >= 0, graspness, 0.0).astype(np.float32)
        on = label_index >= 0
        used, label_index[on] = np.unique(label_index[on], return_inverse=True)
        label_points, label_mu, label_width = [], [], []
        for row, obj in enumerate(objects):
            keep = used[(used >= offsets[row]) & (used < offsets[row + 1])] - offsets[row]
            R = M @ obj.T_cam_obj[:3, :3]
            view_index, angle_index = bin_remap(R)
            label_points.append(obj.points[keep] @ R.T + M @ obj.T_cam_obj[:3, 3])
            label_mu.append(remap_labels(obj.free_mu(keep), view_index, angle_index))
            label_width.append(remap_labels(obj.width[keep], view_index, angle_index))
        empty = np.zeros((0, NUM_VIEWS, NUM_ANGLES, len(DEPTHS)), dtype=np.uint8)
        label_mu = np.concatenate(label_mu) if objects else empty
        return {
            "points": points,
            "objectness": (label_index >= 0).astype(np.int64), "graspness": graspness,
            "instance": np.where(label_index >= 0, inst, 0),
            "label_index": label_index,
            "label_points": np.concatenate(label_points).astype(np.float32) if objects
            else np.zeros((0, 3), np.float32),
            "label_mu": label_mu,
            "label_width": np.concatenate(label_width) if objects else empty,
            "label_good": good_grasp_counts(label_mu),
        }

    @staticmethod
    def _nearest_labels(points: np.ndarray, inst: np.ndarray,
                        objects: list[FrameObject]) -> tuple[np.ndarray, np.ndarray]:
        """Nearest label point and normalised graspness for sampled points (GraspNet layout,
        which ships no per-pixel labels)."""
        local = np.full(len(points), -1, dtype=np.int64)
        value = np.zeros(len(points), dtype=np.float32)
        for i, obj in enumerate(objects):
            sel = np.flatnonzero(inst == i + 1)
            if not len(sel):
                continue
            cam = transform_points(obj.T_cam_obj, obj.points)
            idx = nearest_indices(points[sel], cam)
            mu = obj.free_mu()
            valid = (mu > 0) & (mu <= quantise_friction(np.float32(GRASPNESS_MAX_MU), MU_LABEL))
            per_point = valid.reshape(len(valid), -1).mean(axis=1)
            local[sel], value[sel] = idx, per_point[idx]
        on = local >= 0
        if on.any():
            lo, hi = value[on].min(), value[on].max()
            value[on] = (value[on] - lo) / max(hi - lo, 1e-9)
        return local, value


class SceneDataset(_FrameDataset):
    """Frames of a graspd dataset directory (datasets.dataset_format): those of its complete
    scenes, or with ``scenes`` N of its first N scenes, each of which must be complete (a run
    then names its data exactly, however far the directory was generated)."""

    def __init__(self, root: str | Path, config: SampleConfig = SampleConfig(), seed: int = 0,
                 label_cache: Path | None = None, scenes: int | None = None) -> None:
        super().__init__(config, seed)
        self.root = Path(root)
        self.info = DatasetInfo.load(self.root)
        if scenes is not None and not 1 <= scenes <= self.info.num_scenes:
            raise ValueError(f"scenes must be in [1, {self.info.num_scenes}] for {self.root}, got {scenes}")
        complete = [s for s in range(self.info.num_scenes if scenes is None else scenes)
                    if (scene_dir(self.root, s) / "COMPLETE").is_file()]
        if scenes is not None and len(complete) < scenes:
            missing = sorted(set(range(scenes)) - set(complete))
            raise ValueError(f"{self.root}: scene {missing[0]} of the first {scenes} is not complete "
                             f"({len(missing)} are not; grasp-datagen resumes them)")
        self.frames = [(s, f) for s in complete for f in range(self.info.views_per_scene)]
        if not self.frames:
            raise ValueError(f"{self.root} holds no complete scene")
        self._labels = ObjectLabelStore(_decode_annotation, "graspd-annotation", label_cache)
        self._collisions = SceneCollisions()

    def __len__(self) -> int:
        return len(self.frames)

    def load_frame(self, index: int):
        scene_index, frame_index = self.frames[index]
        sdir = scene_dir(self.root, scene_index)
        scene = SceneRecord.load(sdir)
        frame = FrameRecord.load(frame_path(self.root, scene_index, frame_index))
        T_cam_world = np.linalg.inv(frame.T_world_cam)
        objects = []
        instance = np.zeros_like(frame.instance, dtype=np.int64)
        blocked = self._collisions(sdir / "collision.npz") if self.config.grasp_labels else {}
        for row, obj in enumerate(sorted(scene.objects, key=lambda o: o.instance_id)):
            instance[frame.instance == obj.instance_id] = row + 1
            if not self.config.grasp_labels:
                continue
            points, mu, width = self._labels(self.root / self.info.objects[obj.name].annotation)
            objects.append(FrameObject(points, mu, width, T_cam_world @ obj.T_world_obj,
                                       blocked[obj.instance_id]))
        intrinsics = frame.intrinsics
        return (frame.depth_m, instance, intrinsics, frame.T_world_cam, objects,
                frame.graspness, frame.label_point)


class SceneCollisions:
    """collision.npz path -> {instance id: mask}, decoded once and kept in memory while the
    masks take at most ``max_bytes`` in this process (each DataLoader worker keeps its own;
    least recently used scenes leave first). Entries are keyed by the file's path, size and
    modification time, so a regenerated file is read afresh. A mask is kept as its FreeCells
    where those take fewer bytes than the packed bits (every object of the test splits: 0-2.5 %
    of the cells are free), else packed. Two threads missing the same scene both decode it;
    one copy is kept."""

    def __init__(self, max_bytes: int = SCENE_CACHE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._scenes: OrderedDict[tuple, tuple[dict[int, FreeCells | PackedRows], int]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:
        return {"max_bytes": self.max_bytes}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["max_bytes"])

    def __call__(self, path: Path) -> dict[int, FreeCells | PackedRows]:
        stat = path.stat()
        key = (path, stat.st_size, stat.st_mtime_ns)
        with self._lock:
            if key in self._scenes:
                self._scenes.move_to_end(key)
                return self._scenes[key][0]
        masks: dict[int, FreeCells | PackedRows] = {}
        for inst, packed in load_collisions(path).items():
            free = FreeCells.from_packed(packed)
            masks[inst] = free if free.nbytes < packed.nbytes else packed
        size = sum(mask.nbytes for mask in masks.values())
        with self._lock:
            if key not in self._scenes:
                self._scenes[key] = (masks, size)
                self._bytes += size
                while self._bytes > self.max_bytes and len(self._scenes) > 1:
                    self._bytes -= self._scenes.popitem(last=False)[1][1]
        return masks


class GraspNetDataset(_FrameDataset):
    """Frames of GraspNet-1Billion (Fang et al.) in its published layout (datasets.graspnet_layout).
    Friction is rounded up onto graspd's label list and widths onto its width codes."""

    def __init__(self, root: str | Path, scenes: Sequence[int], camera: str = DEFAULT_CAMERA,
                 config: SampleConfig = SampleConfig(), seed: int = 0, max_width: float = 0.1,
                 label_cache: Path | None = None) -> None:
        super().__init__(config, seed)
        self.root, self.camera, self.max_width = Path(root), camera, max_width
        self.frames = [(scene, ann) for scene in scenes for ann in frame_ids(self.root, scene, camera)]
        if not self.frames:
            raise ValueError(f"{self.root} holds no {camera} frame in scenes {list(scenes)}")
        self._labels = ObjectLabelStore(self._decode_graspnet_labels, f"graspnet|max_width={max_width}",
                                        label_cache)

    def __len__(self) -> int:
        return len(self.frames)

    def _decode_graspnet_labels(self, path: Path) -> ObjectLabels:
        labels = read_grasp_labels(path, self.max_width)
        return ObjectLabels(labels.points, np.where(labels.collision, np.uint8(0), labels.mu_code),
                            labels.width_code)

    def load_frame(self, index: int):
        scene, ann = self.frames[index]
        frame = read_frame(self.root, scene, ann, self.camera)
        blocked = scene_collisions(self.root, scene) if self.config.grasp_labels else {}
        objects, instance = [], np.zeros(frame.instance.shape, dtype=np.int64)
        for row, (object_id, T_cam_obj) in enumerate(zip(frame.object_ids, frame.T_cam_objs, strict=True)):
            instance[frame.instance == object_id + 1] = row + 1
            if not self.config.grasp_labels:
                continue
            points, mu, width = self._labels(grasp_label_path(self.root, object_id))
            objects.append(FrameObject(points, mu, width, T_cam_obj, blocked[object_id]))
        return frame.depth_m, instance, frame.intrinsics, frame.T_world_cam, objects, None, None


def training_frames(root: Path, config: SampleConfig, seed: int, scenes: int | None = None,
                    camera: str = DEFAULT_CAMERA) -> SceneDataset | GraspNetDataset:
    """The training frames of a data folder: a graspd dataset's (its complete scenes, or its
    first ``scenes``), or, when the folder is in that layout, those of GraspNet-1Billion's
    train split that the camera has (the split comes in parts), or its first ``scenes``, each
    of which must be there."""
    if not is_graspnet_root(root):
        return SceneDataset(root, config, seed=seed, scenes=scenes)
    if scenes is None:
        return GraspNetDataset(root, present_scenes(root, "train", camera), camera=camera, config=config,
                               seed=seed)
    train = GRASPNET_SCENES["train"]
    if not 1 <= scenes <= len(train):
        raise ValueError(f"scenes must be in [1, {len(train)}] for GraspNet-1Billion's train split, "
                         f"got {scenes}")
    return GraspNetDataset(root, list(train)[:scenes], camera=camera, config=config, seed=seed)


def _decode_annotation(path: Path) -> ObjectLabels:
    ann = ObjectAnnotation.load(path)
    return ObjectLabels(ann.points, np.where(ann.collision, np.uint8(0), ann.mu_code), ann.width_code)


def good_grasp_counts(codes: np.ndarray) -> np.ndarray:
    """codes (P, V, A, D) uint8 friction codes -> (P, V) uint8: per row and view, the grasps
    that close at mu <= VIEW_MAX_MU (codes in 1 .. its code). Reads only the nonzero codes."""
    code_max = MU_LABEL.index(VIEW_MAX_MU) + 1
    if codes.dtype != np.uint8:
        raise ValueError(f"codes must be uint8 friction codes, got {codes.dtype}")
    flat = np.ascontiguousarray(codes).reshape(-1)
    if flat.size % 8 == 0:  # scan 8-byte words: 4x faster than flatnonzero on bytes at ~1 % nonzero
        words = np.flatnonzero(flat.view(np.uint64) != 0)
        nonzero = (words[:, None] * 8 + np.arange(8)).reshape(-1)
    else:
        nonzero = np.flatnonzero(flat)
    values = flat[nonzero]
    good = nonzero[(values > 0) & (values <= code_max)]
    if flat.size < 2**31:
        good = good.astype(np.int32)  # numpy divides int32 with SIMD
    per_view = int(np.prod(codes.shape[2:]))
    counts = np.bincount(good // per_view, minlength=codes.shape[0] * codes.shape[1])
    return counts.reshape(codes.shape[:2]).astype(np.uint8)


def crop_to_objects(points: np.ndarray, pixels: np.ndarray, instance: np.ndarray,
                    T_table_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the points inside the objects' box in the table frame, grown by WORKSPACE_MARGIN
    (GSNet's workspace mask); all points when the frame shows no object."""
    on_object = instance.reshape(-1)[pixels] > 0
    if not on_object.any():
        return points, pixels
    table = transform_points(T_table_cam, points)
    lo = table[on_object].min(axis=0) - WORKSPACE_MARGIN
    hi = table[on_object].max(axis=0) + WORKSPACE_MARGIN
    # Column by column: 7x faster than .all(axis=1) over an (N, 3) bool array.
    keep = np.ones(len(table), dtype=bool)
    for axis in range(3):
        column = table[:, axis]
        keep &= column > lo[axis]
        keep &= column < hi[axis]
    return points[keep], pixels[keep]


def cropped_cloud(record: FrameRecord | GraspNetFrame) -> tuple[np.ndarray, np.ndarray]:
    """A frame as the detector gets it in evaluation: its depth back-projected and cropped to
    the objects' box (crop_to_objects), and each point's true instance id (0 = background)."""
    instance = record.instance.astype(np.int64)
    points, pixels = depth_to_points(record.depth_m, record.intrinsics)
    points, pixels = crop_to_objects(points, pixels, instance, np.asarray(record.T_world_cam))
    return points, instance.reshape(-1)[pixels]


def collate(samples: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Stack per-point arrays (B, N, ...); concatenate label arrays with label_batch (L,) and
    offset label_index into the concatenation."""
    out: dict[str, torch.Tensor] = {}
    for key in ("points", "objectness", "graspness", "instance"):
        out[key] = torch.from_numpy(np.stack([s[key] for s in samples]))
    offsets = np.cumsum([0] + [len(s["label_points"]) for s in samples])
    out["label_index"] = torch.from_numpy(np.stack([
        np.where(s["label_index"] >= 0, s["label_index"] + offsets[b], -1) for b, s in enumerate(samples)]))
    for key in ("label_points", "label_mu", "label_width", "label_good"):
        out[key] = torch.from_numpy(np.concatenate([s[key] for s in samples]))
    out["label_batch"] = torch.from_numpy(np.concatenate(
        [np.full(len(s["label_points"]), b, dtype=np.int64) for b, s in enumerate(samples)]))
    return out
