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
from graspd.models.grouping import GraspGrouping
from graspd.models.sampling import balanced_sample_batch, farthest_point_sample, graspable_mask
from graspd.models.sparse_conv import sparse_quantize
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

    def voxel_features(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """points (B, N, 3) metres -> the backbone's decoder features (V, planes[-1]) of the
        occupied voxels, before its final 1x1 conv, and the voxel of each point, (B, N) int64
        (features of ones: the geometry enters through the voxel coordinates, GSNet). A
        point's feature is its voxel's (devoxelisation)."""
        B, N, _ = points.shape
        coords, inverse = sparse_quantize(points, self.config.voxel_size)
        return self.backbone.decoder_ones(coords).feats, inverse.view(B, N)

    def forward(self, points: torch.Tensor, instance: torch.Tensor | None = None,
                generator: torch.Generator | None = None, timer: StageTimer | None = None,
                num_seeds: int | None = None) -> NetworkOutput:
        """points (B, N, 3) camera frame. instance (B, N) int64 (0 = background), when given,
        switches seeding to graspable balance sampling (GBS, paper Algorithm 1). ``timer``
        records backbone / seeding / approach / grouping / swadnet. ``num_seeds`` overrides the
        config's at inference (the heads are per seed, so any count runs the same weights)."""
        lap = timer.lap if timer is not None else (lambda name: None)
        hidden, voxel = self.voxel_features(points)
        lap("backbone")
        # GSNet's per-point 1x1 conv, run once per voxel (the points of a voxel share its
        # features) as one matmul, then read at the points. It and the backbone's final 1x1
        # conv are both linear, so they run as one (planes[-1] -> 3) map, and the backbone's
        # C-d features are made at the seeds only (docs/results/journal "Ninth pass"). No (B, N, C)
        # point features: in training their copy, its gradient and the head's backward took
        # ~10 % of a step.
        final_weight, final_bias = self.backbone.final_linear()
        head_weight = self.graspable.weight[:, :, 0]
        head = nn.functional.linear(hidden, head_weight @ final_weight,
                                    head_weight @ final_bias + self.graspable.bias)
        head = head.index_select(0, voxel.reshape(-1)).view(*voxel.shape, -1)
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
        seed_voxel = torch.gather(voxel, 1, seed_index)
        seed_features = nn.functional.linear(hidden.index_select(0, seed_voxel.reshape(-1)),
                                             final_weight, final_bias)
        seed_features = seed_features.view(*seed_voxel.shape, -1).transpose(1, 2).contiguous()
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
