"""GSNet's training targets and losses (docs/CONVENTIONS.md "Training").

Seeds take the labels of their point's nearest label point (datasets: label_index):
- view target: per view, the share of its 12 x 4 grasps force-closure at mu <= 0.6 and
  collision-free (the batch's label_good counts, datasets/samples.py), min-max normalised
  over the 300 views of the seed;
- at the view ApproachNet chose: score target log(mu_max / mu) / log(mu_max / mu_min) and
  width target (metres, x 10 in the loss) per angle x depth bin.
Seeds off any object have all-zero targets. Loss = objectness CE x 1 + graspness
SmoothL1 (object points) x 10 + view x 100 + score x 15 + width (where the score target
is > 0) x 10.

Scale-balanced learning (Ma et al., "Towards Scale Balanced 6-DoF Grasp Detection in
Cluttered Scenes": the cost-sensitive loss the paper's Sec. IV-B credits for their AP_S),
optional: the score and width terms weigh each seed by the width class (small < 4 cm <=
medium < 7 cm <= large, of the width the detector reports: label width x WIDTH_MARGIN) of
its best label grasp at the chosen view (of tied best bins, the narrowest), class c by
1 - log(n_c / n_max), scaled to mean 1 over the batch's seeds that have a grasp there, so
rare narrow grasps count more without changing the terms' overall weight. The counts n_c
are the batch's seeds' ("batch"), or fixed for a run from the training data ("data": each
labelled point of a set of frames at its best view, data_class_counts), as Ma et al. weigh
by a width prior of the whole data set: a batch of 4 frames holds few objects, so its
counts, and with them the weights, swing from batch to batch.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812 - the torch convention

from graspd.core.grasp_set import SCALE_LARGE_MIN, SCALE_SMALL_MAX, WIDTH_CLASSES
from graspd.core.gripper import GRASPNET_GRIPPER
from graspd.labels.annotation import WIDTH_CODES
from graspd.labels.force_closure import MU_LABEL
from graspd.models.decode import WIDTH_LABEL_SCALE, WIDTH_MARGIN
from graspd.models.network import NetworkOutput

LOSS_WEIGHTS = {"objectness": 1.0, "graspness": 10.0, "view": 100.0, "score": 15.0, "width": 10.0}  # GSNet
MU_MAX, MU_MIN = MU_LABEL[-1], MU_LABEL[0]
WIDTH_QUANTUM = GRASPNET_GRIPPER.max_width / WIDTH_CODES  # metres per width code of the labels


@dataclass
class GraspTargets:
    """view (B, M, 300); score, width (B, M, 12, 4) metres; has_label (B, M) bool."""

    view: torch.Tensor
    score: torch.Tensor
    width: torch.Tensor
    has_label: torch.Tensor


def grasp_targets(out: NetworkOutput, batch: dict[str, torch.Tensor]) -> GraspTargets:
    rows = torch.gather(batch["label_index"], 1, out.seed_index)  # (B, M)
    has_label = rows >= 0
    flat_rows = rows.clamp(min=0).reshape(-1)
    label_mu = batch["label_mu"]  # (L, V, A, D) uint8
    good_bins = batch["label_good"].index_select(0, flat_rows)  # (B M, V) uint8
    good = good_bins.float() / (label_mu.shape[-1] * label_mu.shape[-2])
    good = good.view(*rows.shape, label_mu.shape[1]) * has_label[..., None]
    lo, hi = good.amin(dim=-1, keepdim=True), good.amax(dim=-1, keepdim=True)
    view = (good - lo) / (hi - lo).clamp(min=1e-8)
    # score and width only at the chosen view: indexing that one view, not all 300, saves
    # gathers of the (B M, 300, 12, 4) tables per step
    chosen_view = out.view_index.reshape(-1)
    chosen = label_mu[flat_rows, chosen_view]
    chosen = chosen.view(*rows.shape, *chosen.shape[1:]).long() * has_label[..., None, None]  # (B, M, A, D)
    score = score_of_codes(chosen)
    width = batch["label_width"][flat_rows, chosen_view].view(chosen.shape).float() * WIDTH_QUANTUM
    return GraspTargets(view, score, width, has_label)


def score_of_codes(codes: torch.Tensor) -> torch.Tensor:
    """Score targets of label codes (0: no grasp, c > 0: force closure at MU_LABEL[c - 1])."""
    codes = codes.long()
    levels = torch.tensor((0.0, *MU_LABEL), device=codes.device)
    mu = levels[codes]
    score_of_mu = torch.log(MU_MAX / mu.clamp(min=MU_MIN)) / float(np.log(MU_MAX / MU_MIN))
    return torch.where(codes > 0, score_of_mu, torch.zeros_like(mu))


def best_width_class(score: torch.Tensor, width: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The width class (0 small, 1 medium, 2 large) of each row's best grasp over the last
    dimension of ``score`` and ``width`` (metres), and whether the row has a grasp at all."""
    best_score = score.max(dim=-1).values
    # scores take 10 levels, so bins tie: a seed is as small as its narrowest best grasp
    best_width = width.masked_fill(score < best_score[..., None], float("inf")).min(dim=-1).values
    # classed by the width the detector reports for that bin (its margin included), as AP_S
    # classes detections; float32 bounds as graspd.core.grasp_set.width_class_masks
    reported = best_width * WIDTH_MARGIN
    bounds = torch.tensor((SCALE_SMALL_MAX, SCALE_LARGE_MIN), dtype=reported.dtype, device=reported.device)
    return torch.bucketize(reported, bounds, right=True), best_score > 0


def class_weights(counts: torch.Tensor) -> torch.Tensor:
    """1 - log(n_c / n_max) per width class; 1 for an empty class (its weight is never used)."""
    counts = counts.to(torch.float32)
    return torch.where(counts > 0, 1.0 - torch.log(counts / counts.max().clamp(min=1.0)),
                       torch.ones_like(counts))


def data_class_counts(samples: Iterable[dict[str, np.ndarray]]) -> torch.Tensor:
    """(3,) counts of the width classes of the labelled points of ``samples`` (datasets/samples.py
    dicts), each at its best view (most good grasps: the view target's peak), as seeds are
    classed in scale_balance_weights."""
    counts = torch.zeros(len(WIDTH_CLASSES), dtype=torch.int64)
    for sample in samples:
        rows = torch.from_numpy(sample["label_index"][sample["label_index"] >= 0])
        view = torch.from_numpy(sample["label_good"]).index_select(0, rows).argmax(dim=1)
        codes = torch.from_numpy(sample["label_mu"])[rows, view].flatten(1)
        width = torch.from_numpy(sample["label_width"])[rows, view].flatten(1).float() * WIDTH_QUANTUM
        width_class, has_grasp = best_width_class(score_of_codes(codes), width)
        counts += torch.bincount(width_class[has_grasp], minlength=len(WIDTH_CLASSES))
    return counts


def scale_balance_weights(targets: GraspTargets, class_weight: torch.Tensor | None = None) -> torch.Tensor:
    """(B, M) seed weights of scale-balanced learning (module docstring); 1 for seeds without a
    grasp. ``class_weight`` (3,): fixed weights of the width classes, else from the batch's counts."""
    width_class, has_grasp = best_width_class(targets.score.flatten(2), targets.width.flatten(2))
    if class_weight is None:
        class_weight = class_weights(torch.bincount(width_class[has_grasp], minlength=len(WIDTH_CLASSES)))
    class_weight = class_weight.to(device=targets.width.device, dtype=targets.width.dtype)
    weights = torch.where(has_grasp, class_weight[width_class], torch.ones_like(targets.width[..., 0, 0]))
    if bool(has_grasp.any()):
        weights[has_grasp] /= weights[has_grasp].mean()
    return weights


def _mean(loss: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    return loss.mean() if weight is None else (loss * weight).sum() / weight.sum()


def grasp_losses(out: NetworkOutput, batch: dict[str, torch.Tensor], scale_balanced: bool = False,
                 class_weight: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The weighted terms and their sum under "total"; each term already times its weight.
    ``scale_balanced`` weighs the score and width terms' seeds (module docstring), by
    ``class_weight`` where given."""
    targets = grasp_targets(out, batch)
    # (B, M, A, D) weights of the score and width elements, or None for the plain mean
    weight = (scale_balance_weights(targets, class_weight)[..., None, None].expand_as(targets.score)
              if scale_balanced else None)
    objectness = batch["objectness"]
    on_object = objectness == 1
    terms = {
        "objectness": F.cross_entropy(out.objectness_logits, objectness),
        "graspness": F.smooth_l1_loss(out.graspness[on_object], batch["graspness"][on_object])
        if bool(on_object.any()) else out.graspness.sum() * 0.0,
        "view": F.smooth_l1_loss(out.view_score, targets.view),
        "score": _mean(F.smooth_l1_loss(out.score, targets.score, reduction="none"), weight),
    }
    positive = targets.score > 0
    terms["width"] = (_mean(F.smooth_l1_loss(out.width[positive], WIDTH_LABEL_SCALE * targets.width[positive],
                                             reduction="none"), None if weight is None else weight[positive])
                      if bool(positive.any()) else out.width.sum() * 0.0)
    weighted = {k: LOSS_WEIGHTS[k] * v for k, v in terms.items()}
    weighted["total"] = sum(weighted.values())
    return weighted
