"""GSNet's grasp heads: ApproachNet (where to approach from) and SWADNet (how to grasp).

Layouts: seed features channels-first (B, C, M); per-seed outputs seed-major (B, M, ...).
The view and bin conventions are graspd.core.discretisation's, defined once there.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from graspd.core.discretisation import (
    NUM_ANGLES,
    NUM_DEPTHS,
    NUM_VIEWS,
    fibonacci_views,
    rotation_from_approach,
)

SWAD_HIDDEN = 256  # SWADNet's first 1x1 conv, docs/CONVENTIONS.md "Network": (in, 256) then (256, 2 x A x D)
_MIN_MAX_EPS = 1e-8  # GSNet's guard on the min-max normalisation of the view scores


class ApproachOutput(NamedTuple):
    """view_score: (B, M, V) float logits; view_index: (B, M) int64; view_rot: (B, M, 3, 3)
    float grasp rotation of that view at in-plane angle 0 (approach = -view); features:
    (B, C, M) seed features + the ApproachNet residual (the grouping input)."""

    view_score: torch.Tensor
    view_index: torch.Tensor
    view_rot: torch.Tensor
    features: torch.Tensor


class ApproachNet(nn.Module):
    """Per-seed view scores: relu(1x1 conv C -> C) is the residual, 1x1 conv C -> V the scores.

    View choice: in training mode a view is drawn per seed from a multinomial over the
    min-max normalised (detached) scores, so lower-scored views are still explored; in eval
    mode the argmax. The minimum view always has weight 0; a seed whose scores are all equal
    (all weights 0) draws uniformly. ``sample`` overrides the mode; ``generator`` makes draws
    reproducible.
    """

    def __init__(self, seed_dim: int = 512, num_views: int = NUM_VIEWS) -> None:
        super().__init__()
        if seed_dim < 1 or num_views < 1:
            raise ValueError(f"seed_dim and num_views must be >= 1, got {seed_dim}, {num_views}")
        self.seed_dim = seed_dim
        self.num_views = num_views
        self.conv_residual = nn.Conv1d(seed_dim, seed_dim, 1)
        self.conv_views = nn.Conv1d(seed_dim, num_views, 1)
        views = torch.from_numpy(fibonacci_views(num_views))
        rotations = torch.from_numpy(rotation_from_approach(-views.numpy(), 0.0))
        self.register_buffer("views", views, persistent=False)  # (V, 3)
        self.register_buffer("view_rotations", rotations, persistent=False)  # (V, 3, 3)

    def forward(
        self,
        seed_features: torch.Tensor,
        generator: torch.Generator | None = None,
        sample: bool | None = None,
    ) -> ApproachOutput:
        """seed_features: (B, seed_dim, M) float -> ``ApproachOutput``."""
        if seed_features.ndim != 3 or seed_features.shape[1] != self.seed_dim:
            raise ValueError(f"seed_features must be (B, {self.seed_dim}, M), "
                             f"got {tuple(seed_features.shape)}")
        residual = torch.relu(self.conv_residual(seed_features))
        view_score = self.conv_views(residual).transpose(1, 2).contiguous()  # (B, M, V)
        do_sample = self.training if sample is None else sample
        view_index = sample_views(view_score, generator) if do_sample else view_score.argmax(dim=-1)
        view_rot = self.view_rotations.to(view_score.dtype)[view_index]
        return ApproachOutput(view_score, view_index, view_rot, seed_features + residual)


def sample_views(view_score: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One view per seed drawn with probability proportional to its min-max normalised score.

    view_score: (B, M, V) float (detached here). Returns: (B, M) int64.
    """
    B, M, V = view_score.shape
    s = view_score.detach().reshape(B * M, V).float()
    lo, hi = s.amin(dim=1, keepdim=True), s.amax(dim=1, keepdim=True)
    weights = (s - lo) / (hi - lo + _MIN_MAX_EPS)
    weights = torch.where(weights.sum(dim=1, keepdim=True) > 0, weights, torch.ones_like(weights))
    return torch.multinomial(weights, 1, generator=generator).view(B, M)


class SWADNet(nn.Module):
    """Score and width per (angle, depth) bin: 1x1 conv in -> 256, ReLU, 1x1 conv 256 -> 2 x A x D.

    forward(features (B, in_dim, M)) -> (score, width), each (B, M, A, D) float; width is in
    the training label unit (metres x 10, see graspd.models.decode).
    """

    def __init__(
        self, in_dim: int = 256, num_angles: int = NUM_ANGLES, num_depths: int = NUM_DEPTHS,
        hidden: int = SWAD_HIDDEN,
    ) -> None:
        super().__init__()
        if min(in_dim, num_angles, num_depths, hidden) < 1:
            raise ValueError(f"SWADNet sizes must be >= 1, got in_dim={in_dim}, num_angles={num_angles}, "
                             f"num_depths={num_depths}, hidden={hidden}")
        self.in_dim, self.num_angles, self.num_depths = in_dim, num_angles, num_depths
        self.conv_hidden = nn.Conv1d(in_dim, hidden, 1)
        self.conv_swad = nn.Conv1d(hidden, 2 * num_angles * num_depths, 1)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if features.ndim != 3 or features.shape[1] != self.in_dim:
            raise ValueError(f"features must be (B, {self.in_dim}, M), got {tuple(features.shape)}")
        B, _, M = features.shape
        out = self.conv_swad(torch.relu(self.conv_hidden(features)))
        # Channel layout (2, A, D), GSNet's: index 0 = score, 1 = width.
        out = out.view(B, 2, self.num_angles, self.num_depths, M).permute(0, 1, 4, 2, 3)
        return out[:, 0], out[:, 1]
