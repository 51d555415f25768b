"""The grasp network: GSNet's pipeline with the paper's grouping and sampling options.

points -> voxels -> ResUNet -> per-point features -> graspable predictor (objectness,
graspness) -> seeds (FPS over graspable points; GBS over an instance segmentation at
inference) -> ApproachNet (300 views) -> cylinder grouping (GSNet's or MrCG + PA) ->
SWADNet (score and width per angle x depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from graspd.models.backbone import ResUNet
from graspd.models.config import ModelConfig
from graspd.models.grasp_heads import ApproachNet, SWADNet
from graspd.models.grouping import GraspGrouping, gather_rows
from graspd.models.sampling import balanced_sample_batch, farthest_point_sample, graspable_mask
from graspd.models.sparse_conv import SparseTensor, devoxelize, sparse_quantize
from graspd.models.timing import StageTimer


@dataclass
class NetworkOutput:
    """objectness_logits (B, 2, N); graspness (B, N); seed_index (B, M) into the N points;
    seed_xyz (B, M, 3); view_score (B, M, 300); view_index (B, M); score, width (B, M, 12, 4)."""

    objectness_logits: torch.Tensor
    graspness: torch.Tensor
    seed_index: torch.Tensor
    seed_xyz: torch.Tensor
    view_score: torch.Tensor
    view_index: torch.Tensor
    score: torch.Tensor
    width: torch.Tensor


class GraspNetwork(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c = config.backbone.out_channels
        self.backbone = ResUNet(config.backbone)
        self.graspable = nn.Conv1d(c, 3, 1)  # 2 objectness logits + graspness, GSNet
        self.approach = ApproachNet(c)
        self.grouping = GraspGrouping(config.grouping)
        self.swad = SWADNet(config.grouping.out_dim)

    def point_features(self, points: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3) metres -> (B, N, C) backbone features, point-major (features of
        ones: the geometry enters through the voxel coordinates, GSNet)."""
        B, N, _ = points.shape
        coords, inverse = sparse_quantize(points, self.config.voxel_size)
        ones = points.new_ones((len(coords), self.config.backbone.in_channels))
        voxel_features = self.backbone(SparseTensor(coords, ones))
        return devoxelize(voxel_features, inverse).view(B, N, -1)

    def forward(self, points: torch.Tensor, instance: torch.Tensor | None = None,
                generator: torch.Generator | None = None, timer: StageTimer | None = None,
                num_seeds: int | None = None) -> NetworkOutput:
        """points (B, N, 3) camera frame. instance (B, N) int64 (0 = background), when given,
        switches seeding to graspable balance sampling (GBS, paper Algorithm 1). ``timer``
        records backbone / seeding / approach / grouping / swadnet. ``num_seeds`` overrides the
        config's at inference (the heads are per seed, so any count runs the same weights)."""
        lap = timer.lap if timer is not None else (lambda name: None)
        features = self.point_features(points)
        lap("backbone")
        # GSNet's 1x1 conv as one matmul on the point-major features: no (B, C, N) copy of
        # every point's features, only of the seeds' below (docs/RESULTS.md).
        head = nn.functional.linear(features, self.graspable.weight[:, :, 0], self.graspable.bias)
        objectness_logits, graspness = head[..., :2].transpose(1, 2), head[..., 2]
        mask = graspable_mask(objectness_logits, graspness, self.config.graspness_threshold)
        mask = _with_fallback(mask, objectness_logits)
        m = self.config.num_seeds if num_seeds is None else num_seeds
        with torch.no_grad():
            if instance is None:
                seed_index = farthest_point_sample(points, m, mask)
            else:
                seed_index = balanced_sample_batch(points, mask, instance, m)
        seed_xyz = torch.gather(points, 1, seed_index[..., None].expand(-1, -1, 3))
        seed_features = gather_rows(features, seed_index[..., None])[:, :, 0].transpose(1, 2).contiguous()
        lap("seeding")
        approach = self.approach(seed_features, generator=generator)
        lap("approach")
        grouped = self.grouping(seed_xyz, approach.features, approach.view_rot)
        lap("grouping")
        score, width = self.swad(grouped)
        lap("swadnet")
        return NetworkOutput(objectness_logits, graspness, seed_index, seed_xyz, approach.view_score,
                             approach.view_index, score, width)


def _with_fallback(mask: torch.Tensor, objectness_logits: torch.Tensor) -> torch.Tensor:
    """A cloud without graspable points (an untrained net, an empty table) seeds from its
    object points, else from all points, so seeding never fails."""
    empty = ~mask.any(dim=1)
    if not bool(empty.any()):
        return mask
    objects = objectness_logits.argmax(dim=1) == 1
    fallback = torch.where(objects.any(dim=1, keepdim=True), objects, torch.ones_like(objects))
    return torch.where(empty[:, None], fallback, mask)
