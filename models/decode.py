"""Network outputs -> GraspSet: the best (angle, depth) bins per seed, as GSNet's pred_decode.

Per seed: bin = argmax over the A x D scores (ties: the lowest angle, then depth),
score = that bin's score, width = WIDTH_MARGIN * predicted / WIDTH_LABEL_SCALE clamped to
[0, gripper.max_width], depth = DEPTHS[depth bin], height = gripper.height,
rotation = discretisation.bin_rotations()[view, angle] (approach = -view), translation = the
seed point. All seeds decode at once; only the final per-item split is a Python loop.

With ``grasps_per_seed`` G > 1 a seed also gives its next best in-plane angles (each at its
best depth), each at least ``angle_separation`` bins (circularly: a parallel gripper turned
by pi is the same grasp) from the angles already taken, so that grasp NMS (30 degrees) keeps
them all: GSNet decodes one grasp per seed, and grasp NMS then leaves fewer distinct grasps
per object than the 10 the protocol scores (docs/results/journal/2026-12-23-grasps-per-seed.md).
The r-th grasp of a seed
(r = 0, 1, ...) scores ``rank_discount ** r`` times its bin's score, so that a seed's
further angles rank after the seeds' best grasps of like score (chosen on the validation
split). Rows: every seed's first grasp in seed order (the G = 1 output), then every seed's
second, and so on; a seed whose angles run out gives fewer.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from graspd.core.discretisation import (
    DEPTHS,
    NUM_ANGLES,
    NUM_VIEWS,
    bin_rotations,
    fibonacci_views,
    inplane_angles,
)
from graspd.core.grasp_set import GraspSet
from graspd.core.gripper import GRASPNET_GRIPPER, GripperSpec

# GSNet pred_decode: predicted widths are widened by 20% so that calibration error in the
# depth camera does not put a finger into the object at execution.
WIDTH_MARGIN = 1.2
WIDTH_LABEL_SCALE = 10.0  # widths are regressed in metres x 10, docs/CONVENTIONS.md "Training" (loss)
# 3 bins of pi / 12: 45 degrees, clear of graspnetAPI's 30-degree NMS threshold (2 bins sit
# on it, and float rounding then suppresses some).
ANGLE_SEPARATION_BINS = 3
MAX_GRASPS_PER_SEED = NUM_ANGLES // ANGLE_SEPARATION_BINS  # more never fit 45 degrees apart
RANK_DISCOUNT = 0.5  # chosen on data/val among 1, 0.5 and 0.01
# (docs/results/journal/2026-12-23-grasps-per-seed.md)


def fit_to_stroke(grasps: GraspSet, stroke: float, width_margin: float = WIDTH_MARGIN) -> GraspSet:
    """The decoded grasps a gripper opening at most ``stroke`` metres can execute, their widths
    clamped to it: those whose width before the calibration margin fits. The margin is room
    to spare, not room the object needs, so it gives way to the stroke as decode_grasps lets
    it give way to the network's gripper (GSNet clamps to its max_width, it drops nothing);
    dropping every margined width above the stroke would drop the grasps across any object
    wider than stroke / 1.2 (docs/results/journal/2026-12-25-large-objects.md)."""
    kept = grasps[grasps.widths <= stroke * width_margin]
    return kept.with_widths(np.minimum(kept.widths, np.float32(stroke)))


@lru_cache(maxsize=4)
def _bin_rotation_table(num_views: int, num_angles: int) -> np.ndarray:
    """(V, A, 3, 3) float32, read-only: discretisation's bin rotations, built once per size."""
    table = bin_rotations(fibonacci_views(num_views), inplane_angles(num_angles))
    table.setflags(write=False)
    return table


def decode_grasps(
    seed_xyz: torch.Tensor,
    view_index: torch.Tensor,
    score: torch.Tensor,
    width: torch.Tensor,
    gripper: GripperSpec = GRASPNET_GRIPPER,
    object_ids: torch.Tensor | None = None,
    num_views: int = NUM_VIEWS,
    depths: tuple[float, ...] = DEPTHS,
    width_margin: float = WIDTH_MARGIN,
    grasps_per_seed: int = 1,
    angle_separation: int = ANGLE_SEPARATION_BINS,
    rank_discount: float = RANK_DISCOUNT,
) -> list[GraspSet]:
    """One GraspSet of up to G x M grasps per batch item (module docstring for the rules).

    seed_xyz: (B, M, 3) float, the frame of the grasps; view_index: (B, M) int64 in [0, num_views);
    score, width: (B, M, A, D) float, SWADNet outputs (width in label units);
    object_ids: (B, M) int per-seed instance ids, None = -1 (unknown).
    Returns: B GraspSets (numpy float32), seeds in input order.
    """
    if seed_xyz.ndim != 3 or seed_xyz.shape[-1] != 3:
        raise ValueError(f"seed_xyz must be (B, M, 3), got {tuple(seed_xyz.shape)}")
    B, M, _ = seed_xyz.shape
    if view_index.shape != (B, M):
        raise ValueError(f"view_index must be (B, M) = {(B, M)}, got {tuple(view_index.shape)}")
    if score.ndim != 4 or score.shape[:2] != (B, M) or width.shape != score.shape:
        raise ValueError(f"score and width must both be (B, M, A, D) with (B, M) = {(B, M)}, "
                         f"got {tuple(score.shape)} and {tuple(width.shape)}")
    A, D = score.shape[2:]
    if len(depths) != D:
        raise ValueError(f"score has {D} depth bins but {len(depths)} depths were given")
    if object_ids is not None and object_ids.shape != (B, M):
        raise ValueError(f"object_ids must be (B, M) = {(B, M)}, got {tuple(object_ids.shape)}")
    if grasps_per_seed < 1 or angle_separation < 1:
        raise ValueError(f"grasps_per_seed and angle_separation must be >= 1, got {grasps_per_seed} "
                         f"and {angle_separation}")

    with torch.no_grad():
        bins, taken = _best_bins(score.reshape(B, M, A, D), grasps_per_seed, angle_separation)
        best_score = score.reshape(B, M, A * D).gather(-1, bins)  # (B, M, G)
        if grasps_per_seed > 1:
            ranks = torch.arange(bins.shape[-1], device=score.device, dtype=score.dtype)
            best_score = best_score * rank_discount ** ranks
        best_width = width.reshape(B, M, A * D).gather(-1, bins)
        best_width = (best_width * (width_margin / WIDTH_LABEL_SCALE)).clamp(0.0, gripper.max_width)
        columns = [best_score, best_width, bins, taken, view_index, seed_xyz]
        best_score, best_width, bins, taken, views, xyz = (c.detach().cpu().numpy() for c in columns)

    if views.size and (views.min() < 0 or views.max() >= num_views):
        raise ValueError(f"view_index must lie in [0, {num_views}), got [{views.min()}, {views.max()}]")
    angle_bin, depth_bin = np.divmod(bins, D)
    rotations = _bin_rotation_table(num_views, A)[views[..., None], angle_bin]  # (B, M, G, 3, 3)
    depth = np.asarray(depths, dtype=np.float32)[depth_bin]
    ids = np.full((B, M), -1, dtype=np.float32) if object_ids is None else object_ids.cpu().numpy()

    def rows(a: np.ndarray, b: int) -> np.ndarray:  # (M, G, ...) -> the taken rows, grasp rank major
        return a[b].swapaxes(0, 1)[taken[b].T]

    point = np.broadcast_to(xyz[:, :, None], (B, M, bins.shape[2], 3))
    seed_ids = np.broadcast_to(ids[:, :, None], bins.shape)
    return [
        GraspSet.from_components(
            translations=rows(point, b), rotations=rows(rotations, b), widths=rows(best_width, b),
            depths=rows(depth, b), scores=rows(best_score, b), heights=gripper.height,
            object_ids=rows(seed_ids, b),
        )
        for b in range(B)
    ]


def _best_bins(score: torch.Tensor, count: int, separation: int) -> tuple[torch.Tensor, torch.Tensor]:
    """score (B, M, A, D) -> flat bins (B, M, G) int64 into A x D and taken (B, M, G) bool.

    The first bin is the argmax of all A x D (ties: the first bin); each next is the best depth
    of the best angle at circular distance >= separation from every angle taken so far; where
    none is left the bin repeats the first and is not taken.
    """
    B, M, A, D = score.shape
    first = score.reshape(B, M, A * D).argmax(dim=-1)
    bins, taken = [first], [torch.ones_like(first, dtype=torch.bool)]
    if count > 1:
        angle_score, angle_depth = score.max(dim=-1)  # (B, M, A)
        angles = torch.arange(A, device=score.device)
        free = torch.ones_like(angle_score, dtype=torch.bool)
        angle = first // D
        for _ in range(count - 1):
            gap = (angles - angle[..., None]) % A
            free &= torch.minimum(gap, A - gap) >= separation
            masked = angle_score.masked_fill(~free, float("-inf"))
            angle = masked.argmax(dim=-1)
            ok = free.gather(-1, angle[..., None])[..., 0]
            bins.append(torch.where(ok, angle * D + angle_depth.gather(-1, angle[..., None])[..., 0], first))
            taken.append(ok)
    return torch.stack(bins, dim=-1), torch.stack(taken, dim=-1)
