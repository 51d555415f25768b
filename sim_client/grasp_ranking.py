"""The order in which the hand tries a planner's grasps: its score, and what holding the object asks.

A detector scores a grasp by whether the fingers would close on the object. Lifting it asks
more: two pads hold the weight of a heavy object, but not the torque of its weight when the
grip is far from the centre of mass, and it turns out of the fingers on the lift; a grasp
from the side carries the weight across the pads' friction instead of against the palm; a
grasp as wide as the stroke leaves no room for the width's error. The hand's rank is the
score discounted by each, so that no penalty lifts a grasp the detector doubts:

    rank = score * (1 - centre * min(d / r, 1) * min(size / SIZE_SCALE, 1))
                 * (1 - gravity * min((1 - cos a) / (1 - cos 60 deg), 1))
                 * (1 - width * max(0, 1 - (stroke - w) / WIDTH_MARGIN))

with d the lever of the weight: the horizontal distance from the grasp's contact point to
the grasped segment's centroid (gravity's torque about the grip is m g d, whichever way the
offset lies: across the closing line the pads resist it by their torsional friction alone,
along it by one pad's friction pulling up and the other's down, mg (1/2 + d / w) on the
busier one), r half the segment's largest box edge and size that edge (a small object's
torque is small whatever the grasp: its term fades below SIZE_SCALE), a the approach's angle
from straight down and w the grasp's width. A centroid straight below the grip hangs from
it and counts nothing. The segment is the one the grasp's object_id names (the server's
segmenter, ``return_objects``); a grasp without one keeps the other terms. The weights were
chosen on scenes of objects no YCB benchmark holds (docs/RESULTS.md "Table VI: grasping in
pybullet"); the lever replaced the closing line's distance when pybullet's contacts showed
that one counting a drill held by its battery as centred
(docs/results/journal/2026-12-25-hand-second-pass.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graspd.client.segments import Segment
from graspd.core.grasp_set import GraspSet
from graspd.sim_client.panda_hand import PANDA_MAX_OPENING

SIZE_SCALE = 0.10  # m: segments this large or larger take the full centre weight
WIDTH_MARGIN = 0.01  # m: widths closer than this to the stroke are penalised, linearly
GRAVITY_SCALE = 1.0 - np.cos(np.radians(60.0))  # the term's full weight at the hand's 60 degree cone


@dataclass(frozen=True)
class RankingWeights:
    """The share of the score each term may take away, in [0, 1] (all 0 = the planner's order)."""

    centre: float = 0.5
    gravity: float = 0.25
    width: float = 0.25

    def __post_init__(self) -> None:
        for name in ("centre", "gravity", "width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and 0 <= value <= 1):
                raise ValueError(f"RankingWeights.{name} must be a number in [0, 1], got {value!r}")


def weight_levers(grasps: GraspSet, segments: Sequence[Segment]) -> np.ndarray:
    """(N,) the horizontal distance (m) from each world-frame grasp's contact point to its
    segment's centroid: the lever of the object's weight about the grip; NaN without one."""
    by_id = {s.id: s for s in segments}
    out = np.full(len(grasps), np.nan)
    contact = grasps.contact_points
    for i, object_id in enumerate(grasps.object_ids.astype(np.int64)):
        segment = by_id.get(int(object_id))
        if segment is not None:
            out[i] = np.linalg.norm((segment.centroid - contact[i])[:2])
    return out


def rank_scores(grasps: GraspSet, segments: Sequence[Segment], weights: RankingWeights = RankingWeights(),
                stroke: float = PANDA_MAX_OPENING) -> np.ndarray:
    """(N,) the hand's rank of each world-frame grasp, higher first (module docstring)."""
    if not len(grasps):
        return np.zeros(0)
    by_id = {s.id: s for s in segments}
    distance = weight_levers(grasps, segments)
    size = np.array([float(by_id[int(i)].extent.max()) if int(i) in by_id else 0.0
                     for i in grasps.object_ids.astype(np.int64)])
    known = np.isfinite(distance) & (size > 0)
    centre = np.zeros(len(grasps))
    centre[known] = (np.minimum(distance[known] / (size[known] / 2), 1.0)
                     * np.minimum(size[known] / SIZE_SCALE, 1.0))
    down = np.clip(-grasps.approaches.astype(np.float64)[:, 2], -1.0, 1.0)
    tilt = np.minimum((1.0 - down) / GRAVITY_SCALE, 1.0)
    margin = np.clip(1.0 - (stroke - grasps.widths.astype(np.float64)) / WIDTH_MARGIN, 0.0, 1.0)
    return (grasps.scores.astype(np.float64) * (1.0 - weights.centre * centre)
            * (1.0 - weights.gravity * tilt) * (1.0 - weights.width * margin))
