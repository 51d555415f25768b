"""Seed sampling: farthest point sampling, GSNet's graspable mask and the paper's GBS.

Tensors in and out, on the device of the inputs (the FPS loop itself runs in fpsample, on the
CPU). Index tensors are int64.

Padding convention (shared by every sampler here): when fewer distinct candidates exist than
seeds requested, the first k outputs are the k candidates in sampling order and the rest
repeat that order cyclically, so every output index is a valid candidate and downstream
gathers never read an invalid point.
"""

from __future__ import annotations

import fpsample
import numpy as np
import torch

GRASPNESS_THRESHOLD = 0.1  # GSNet: graspable = objectness argmax == 1 and graspness > 0.1
NUM_SEEDS = 1024  # GSNet's M, docs/CONVENTIONS.md "Network"


def farthest_point_sample(xyz: torch.Tensor, m: int, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Exact greedy farthest point sampling of each batch item.

    xyz: (B, N, 3) float; m: seeds per item (>= 1); mask: (B, N) bool of candidate points,
    None = all points. Every item needs at least one candidate.
    Returns: (B, m) int64 indices into N, in pick order (the cylinder grouping keeps the first
    members in this order, so it is part of the model, as in GSNet). The first pick is the
    first candidate; each next pick maximises the distance to the picked set (ties: lowest
    index). Items with k < m candidates return their k candidates in FPS order, then repeat
    that order cyclically (module docstring).
    """
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must be (B, N, 3), got {tuple(xyz.shape)}")
    if m < 1:
        raise ValueError(f"m must be >= 1, got {m}")
    B, N, _ = xyz.shape
    if mask is None:
        mask = torch.ones(B, N, dtype=torch.bool, device=xyz.device)
    elif mask.shape != (B, N) or mask.dtype != torch.bool:
        raise ValueError(f"mask must be a (B, N) = {(B, N)} bool tensor, "
                         f"got {tuple(mask.shape)} {mask.dtype}")
    num_valid = mask.sum(dim=1)
    if N == 0 or bool((num_valid == 0).any()):
        raise ValueError(f"every batch item needs a candidate point; counts per item: {num_valid.tolist()}")
    seeds = []
    for b in range(B):
        picked = _fps_from(xyz[b], torch.nonzero(mask[b]).squeeze(1), m, None)
        seeds.append(picked[torch.arange(m, device=xyz.device) % len(picked)])
    return torch.stack(seeds)


def _fps_from(
    xyz: torch.Tensor, candidates: torch.Tensor, k: int, anchors: torch.Tensor | None
) -> torch.Tensor:
    """FPS of k points among candidates (c,) int64 indices into xyz (N, 3).

    With anchors (a, 3) the sampling continues from them (first pick = the candidate farthest
    from the anchors), else it starts at candidates[0]. Ties go to the candidate listed first;
    once every candidate lies on a picked point or an anchor, the rest follow in list order.
    Returns min(k, c) distinct indices into xyz, in pick order, no padding.
    """
    k = min(k, len(candidates))
    if k <= 0:
        return candidates.new_zeros(0)
    points = xyz.index_select(0, candidates).detach().cpu().to(torch.float32).numpy()
    rows = _fps_rows(points, k, None if anchors is None else anchors.detach().cpu().to(torch.float32).numpy())
    return candidates.index_select(0, torch.from_numpy(rows).to(candidates.device))


def _fps_rows(points: np.ndarray, k: int, anchors: np.ndarray | None) -> np.ndarray:
    """``_fps_from`` on numpy: points (n, 3) float32, 1 <= k <= n -> (k,) int64 rows.

    fpsample's C++ loop, 6-40x a torch loop of k steps, which spent ~30 us of per-op overhead
    on every step (docs/results/journal/2026-12-17-speed-third-pass.md). It breaks ties
    towards the last row, so it runs on the
    rows reversed; once every distance is 0 it re-picks a picked row, so the rest of the picks
    are the unpicked rows in order, as the distance-with-exclusion rule gives.
    """
    n = len(points)
    cloud = points[::-1]
    if anchors is not None and len(anchors):
        cloud, start, extra = np.concatenate([cloud, anchors]), list(range(n, n + len(anchors))), len(anchors)
    else:
        start, extra = n - 1, 0
    order = fpsample.fps_sampling(np.ascontiguousarray(cloud), k + extra, start_idx=start).astype(np.int64)
    rows = n - 1 - order[order < n]
    first = np.zeros(len(rows), dtype=bool)
    first[np.unique(rows, return_index=True)[1]] = True
    distinct = rows[: len(rows) if first.all() else int(np.argmin(first))]
    if len(distinct) == k:
        return distinct
    rest = np.setdiff1d(np.arange(n), distinct, assume_unique=True)
    return np.concatenate([distinct, rest[: k - len(distinct)]])


def graspable_mask(
    objectness_logits: torch.Tensor, graspness: torch.Tensor, threshold: float = GRASPNESS_THRESHOLD
) -> torch.Tensor:
    """GSNet's graspable points: objectness argmax == 1 (object) and graspness > threshold.

    objectness_logits: (B, 2, N) float; graspness: (B, N) float. Returns: (B, N) bool.
    Equal logits count as background (argmax returns the first maximum).
    """
    if objectness_logits.ndim != 3 or objectness_logits.shape[1] != 2:
        raise ValueError(f"objectness_logits must be (B, 2, N), got {tuple(objectness_logits.shape)}")
    if graspness.shape != (objectness_logits.shape[0], objectness_logits.shape[2]):
        raise ValueError(f"graspness must be (B, N), got {tuple(graspness.shape)}")
    return (objectness_logits.argmax(dim=1) == 1) & (graspness > threshold)


def object_quotas(num_objects: int, m: int) -> list[int]:
    """Seeds per object for GBS: N_ps = m // num_objects each, the remainder m % num_objects
    going one each to the first objects in increasing instance id (deterministic)."""
    base, extra = divmod(m, num_objects)
    return [base + (1 if j < extra else 0) for j in range(num_objects)]


def balanced_sample(
    xyz: torch.Tensor, graspable: torch.Tensor, instance: torch.Tensor, m: int
) -> torch.Tensor:
    """Graspable balance sampling (GBS), paper Sec. III-C, Algorithm 1 (inference only).

    xyz: (N, 3) float; graspable: (N,) bool; instance: (N,) int64 segment ids, 0 = background,
    1..K = objects, < 0 = ignored (padding); m: seeds (>= 1).
    Returns: (m,) int64 indices into N, the objects' seeds in increasing id order, then fill.

    Each object j gets a quota q_j (``object_quotas``: m // K, remainder to the lowest ids) and
    N_g graspable points:
      - N_g == 0: FPS over the object's points;
      - N_g < q_j: all its graspable points, then FPS over its other points, continued from the
        graspable ones (each supplement is the point farthest from those already chosen);
      - else: FPS over its graspable points.
    An object with fewer points than its quota gives all it has. Whatever the objects leave
    short is filled by FPS, continued from the seeds chosen so far, over the unchosen
    graspable points (any instance), then over all unchosen points; a cloud with fewer than m
    usable points repeats the whole selection cyclically. With no object segment at all this
    reduces to FPS over the graspable points (GSNet's sampling), then over the rest.
    """
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must be (N, 3), got {tuple(xyz.shape)}")
    N = xyz.shape[0]
    if graspable.shape != (N,) or graspable.dtype != torch.bool:
        raise ValueError(f"graspable must be a ({N},) bool tensor, "
                         f"got {tuple(graspable.shape)} {graspable.dtype}")
    if instance.shape != (N,) or instance.dtype != torch.int64:
        raise ValueError(f"instance must be a ({N},) int64 tensor, "
                         f"got {tuple(instance.shape)} {instance.dtype}")
    if m < 1:
        raise ValueError(f"m must be >= 1, got {m}")
    usable = instance >= 0
    if not bool(usable.any()):
        raise ValueError("balanced_sample needs at least one point with instance id >= 0")

    object_ids = torch.unique(instance[instance > 0]).tolist()  # sorted
    quotas = object_quotas(len(object_ids), m) if object_ids else []
    chosen: list[torch.Tensor] = []
    for obj, quota in zip(object_ids, quotas, strict=True):
        on_object = instance == obj
        good = torch.nonzero(on_object & graspable).squeeze(1)
        if len(good) == 0:
            chosen.append(_fps_from(xyz, torch.nonzero(on_object).squeeze(1), quota, None))
        elif len(good) < quota:
            others = torch.nonzero(on_object & ~graspable).squeeze(1)
            chosen.append(good)
            chosen.append(_fps_from(xyz, others, quota - len(good), xyz.index_select(0, good)))
        else:
            chosen.append(_fps_from(xyz, good, quota, None))

    selected = torch.cat(chosen) if chosen else torch.zeros(0, dtype=torch.int64, device=xyz.device)
    for pool in (usable & graspable, usable):
        short = m - len(selected)
        if short <= 0:
            break
        free = pool.clone()
        free[selected] = False
        extra = _fps_from(xyz, torch.nonzero(free).squeeze(1), short, xyz.index_select(0, selected))
        selected = torch.cat([selected, extra])
    return selected[torch.arange(m, device=xyz.device) % len(selected)]


def balanced_sample_batch(
    xyz: torch.Tensor, graspable: torch.Tensor, instance: torch.Tensor, m: int
) -> torch.Tensor:
    """``balanced_sample`` per batch item: xyz (B, N, 3), graspable (B, N) bool, instance (B, N)
    int64 (padding points < 0). Returns: (B, m) int64. Objects differ per item, so this loops."""
    if xyz.ndim != 3 or graspable.shape != xyz.shape[:2] or instance.shape != xyz.shape[:2]:
        raise ValueError("expected xyz (B, N, 3), graspable (B, N), instance (B, N); got "
                         f"{tuple(xyz.shape)}, {tuple(graspable.shape)}, {tuple(instance.shape)}")
    return torch.stack([balanced_sample(xyz[b], graspable[b], instance[b], m) for b in range(xyz.shape[0])])
