"""Training and evaluation of the instance segmenter that GBS needs (models/segmentation.py).

    python -m graspd.training.segmenter_training --data DIR --out DIR [--resume] [--epochs E]
        [--max-steps S] [--batch-size B] [--lr LR] [--seed S] [--config JSON] [--device cpu|cuda]
        [--eval-data DIR] [--eval-frames N]
    grasp-segeval --data DIR --segmentation (SEG_CKPT | plane-dbscan) --out report.json [--max-frames N]

The grasp network's recipe and conventions (training/grasp_training.py), single process: Adam at
lr 0.001 x 0.95 per epoch, batch 4, the training frames' samples (points and instances only) with
GSNet's flip and tilt.
Losses (UOIS-style): foreground cross-entropy + SmoothL1 of the centre offsets on object
points, the target being the centroid of the object's sampled points minus the point.
out/last.pt resumes (model, optimizer, epoch, step, RNG), out/curves.csv gets a row per
logged step, out/segmenter.pt is the final float16 weights (``load_segmenter`` reads it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812 - the torch convention

from graspd.datasets.dataset_format import DatasetInfo, FrameRecord, frame_path, scene_dir
from graspd.datasets.graspnet_layout import DEFAULT_CAMERA
from graspd.datasets.samples import (
    SampleConfig,
    cropped_cloud,
    training_frames,
)
from graspd.models.segmentation import (
    CHECKPOINT_KIND,
    OFFSET_UNIT,
    PointSegmenter,
    Segmenter,
    SegmenterConfig,
    SegmenterOutput,
    instance_metrics,
)
from graspd.training.loop import LoopConfig  # the grasp network's recipe (GSNet), as grasp_training.py's
from graspd.training.trainer import Trainer, TrainingTask

EPOCHS = 10
LOSS_WEIGHTS = {"foreground": 1.0, "offset": 1.0}  # both terms are O(1) at the start
FINAL_WEIGHTS = "segmenter.pt"


@dataclass(frozen=True)
class SegTrainConfig:
    data: Path
    out: Path
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=EPOCHS))
    camera: str = DEFAULT_CAMERA  # GraspNet-1Billion data: whose frames


# -- losses ----------------------------------------------------------------------------------
def centre_offsets(points: torch.Tensor, instance: torch.Tensor) -> torch.Tensor:
    """Offset targets: points (B, N, 3) float, instance (B, N) int64 (0 background, k + 1
    object k) -> (B, N, 3): the centroid of the point's object (its points in this sample)
    minus the point; 0 on background."""
    B, N, _ = points.shape
    ids = int(instance.max()) + 1 if instance.numel() else 1
    key = (torch.arange(B, device=points.device)[:, None] * ids + instance).reshape(-1)
    sums = points.new_zeros((B * ids, 3)).index_add_(0, key, points.reshape(-1, 3))
    counts = torch.bincount(key, minlength=B * ids).clamp_(min=1).to(points.dtype)
    centres = (sums / counts[:, None]).index_select(0, key).view(B, N, 3)
    return torch.where((instance > 0)[..., None], centres - points, torch.zeros_like(points))


def segmentation_losses(out: SegmenterOutput, points: torch.Tensor,
                        instance: torch.Tensor) -> dict[str, torch.Tensor]:
    """out: the segmenter on points (B, N, 3); instance (B, N) int64. Returns scalar tensors
    "foreground" (cross-entropy), "offset" (SmoothL1 in OFFSET_UNIT units, object points;
    0 when the batch has none) and "total" (weighted by LOSS_WEIGHTS)."""
    on_object = instance > 0
    terms = {"foreground": F.cross_entropy(out.foreground_logits, on_object.long())}
    pred = out.offsets.transpose(1, 2)[on_object]
    if len(pred):
        target = centre_offsets(points, instance)[on_object]
        terms["offset"] = F.smooth_l1_loss(pred / OFFSET_UNIT, target / OFFSET_UNIT)
    else:
        terms["offset"] = out.offsets.sum() * 0.0  # keeps the graph for backward
    terms["total"] = sum(LOSS_WEIGHTS[k] * terms[k] for k in LOSS_WEIGHTS)
    return terms


def collate_points(samples: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Stack samples' points (B, N, 3) float32 and instance (B, N) int64 (other keys, such as
    SceneDataset's grasp labels, are left behind)."""
    return {key: torch.from_numpy(np.stack([s[key] for s in samples])) for key in ("points", "instance")}


# -- training --------------------------------------------------------------------------------
def train_segmenter(cfg: SegTrainConfig) -> dict:
    """Train (or resume from out/last.pt) and return the last losses and the totals."""
    torch.manual_seed(cfg.loop.seed)
    seg = cfg.segmenter
    sample = SampleConfig(num_points=seg.num_points, augment=True, grasp_labels=False)
    dataset = training_frames(cfg.data, sample, cfg.loop.seed, camera=cfg.camera)
    model = PointSegmenter(seg).to(torch.device(cfg.loop.device))

    def loss(net, batch):
        return segmentation_losses(net(batch["points"]), batch["points"], batch["instance"])

    def check_config(stored: dict) -> None:
        if SegmenterConfig.from_dict(stored) != seg:
            raise ValueError(f"{cfg.out / 'last.pt'} was trained with another SegmenterConfig: {stored}")

    task = TrainingTask(model, loss, dataset, collate_points, kind=CHECKPOINT_KIND,
                        model_config=seg.to_dict(), loss_names=tuple(LOSS_WEIGHTS), final_name=FINAL_WEIGHTS,
                        check_config=check_config)
    result = Trainer(cfg, task).run()
    return {**result, "model": model.eval()}


# -- evaluation ------------------------------------------------------------------------------
METRIC_KEYS = ("overlap_precision", "overlap_recall", "overlap_f", "mean_iou", "objects_075")


def evaluate_segmenter(segmenter: Segmenter, dataset_root: str | Path, max_frames: int | None = None) -> dict:
    """Average ``instance_metrics`` over the frames of a graspd dataset (complete scenes in
    order, at most max_frames). Each frame's cloud is its depth back-projected and cropped
    to the objects' box + 2 cm (cropped_cloud, the detector's test-time workspace); the
    ground truth is the frame's instance image. Returns the mean of each metric, "frames"
    and "seconds_per_frame_median" (segment alone)."""
    root = Path(dataset_root)
    info = DatasetInfo.load(root)
    per_frame: list[dict[str, float]] = []
    seconds: list[float] = []
    for s in range(info.num_scenes):
        if not (scene_dir(root, s) / "COMPLETE").is_file():
            continue
        for f in range(info.views_per_scene):
            if max_frames is not None and len(per_frame) >= max_frames:
                break
            record = FrameRecord.load(frame_path(root, s, f))
            points, instance = cropped_cloud(record)
            start = time.perf_counter()
            pred = segmenter.segment(points)
            seconds.append(time.perf_counter() - start)
            per_frame.append(instance_metrics(pred, instance))
    if not per_frame:
        raise ValueError(f"{root} has no complete scene to evaluate")
    report: dict = {k: float(np.mean([m[k] for m in per_frame])) for k in METRIC_KEYS}
    report["frames"] = len(per_frame)
    report["seconds_per_frame_median"] = float(np.median(seconds))
    return report
