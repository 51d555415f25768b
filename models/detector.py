"""The grasp detector: a cloud in, ranked collision-free 6-DoF grasps out, timed per stage.

Stages: preprocess (workspace crop, sampling) -> the network (backbone, seeding, approach,
grouping, swadnet) -> decode (``decode``) -> model-free collision check against the full
cloud -> grasp NMS -> top k (``finish``; a caller may change the grasps in between). With
``balanced=True`` and an instance segmentation, seeds come from graspable balance sampling
(paper Algorithm 1) instead of FPS.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from graspd.core.grasp_set import GraspSet
from graspd.core.workspace import inside_box
from graspd.models.checkpoint_io import load_model
from graspd.models.collision_detector import CollisionConfig, ModelFreeCollisionDetector
from graspd.models.config import ModelConfig
from graspd.models.decode import RANK_DISCOUNT, decode_grasps, fit_to_stroke
from graspd.models.network import GraspNetwork
from graspd.models.sampling import NUM_SEEDS
from graspd.models.timing import StageTimer

# In-plane angles decoded per seed by default, chosen on data/val (docs/results/journal/
# 2026-12-23-grasps-per-seed.md); 1 is GSNet's decode.
GRASPS_PER_SEED = 3


@dataclass(frozen=True)
class DetectOptions:
    """max_grasps: top k after NMS; min_score: drop weaker grasps; max_width: a narrower
    gripper's stroke (``fit_to_stroke``: grasps whose width before the decode's margin is
    wider are dropped, the rest clamped to it); collision_check: the model-free detector;
    balanced: GBS (needs an instance segmentation); workspace: (2, 3) min/max corners in the
    cloud's frame, or None;
    num_seeds: seed points the network samples (its heads are per seed, so any count runs the
    same weights): more find better grasps and cost time; grasps_per_seed, rank_discount:
    in-plane angles decoded per seed and the score factor per rank among them
    (``decode_grasps``); keep_object_ids: only grasps on these instance ids (empty = all),
    dropped with the other filters before the collision check, NMS and top k, so the k
    returned are the best on those objects."""

    max_grasps: int = 100
    min_score: float = 0.0
    max_width: float | None = None
    collision_check: bool = True
    balanced: bool = False
    workspace: np.ndarray | None = None
    seed: int = 0
    # GSNet's 1024 seeds, twice what the -cpu networks train with, chosen on data/val against
    # 512, 768, 1536 and 2048 for AP and time (docs/results/journal/2026-12-24-1024-seeds.md).
    num_seeds: int = NUM_SEEDS
    grasps_per_seed: int = GRASPS_PER_SEED
    rank_discount: float = RANK_DISCOUNT
    keep_object_ids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.num_seeds < 1:
            raise ValueError(f"num_seeds must be >= 1, got {self.num_seeds}")
        if self.grasps_per_seed < 1:
            raise ValueError(f"grasps_per_seed must be >= 1, got {self.grasps_per_seed}")
        if not 0 < self.rank_discount <= 1:
            raise ValueError(f"rank_discount must be in (0, 1], got {self.rank_discount}")


@dataclass
class DetectorResult:
    grasps: GraspSet
    timings_ms: dict[str, float] = field(default_factory=dict)


class GraspDetector:
    """A trained GraspNetwork in eval mode with the inference pipeline around it."""

    def __init__(self, network: GraspNetwork, device: str | torch.device = "cpu",
                 collision: CollisionConfig | None = None, metadata: dict | None = None) -> None:
        self.network = network.to(device).eval()
        self.config: ModelConfig = network.config
        self.device = torch.device(device)
        self.collision = collision or CollisionConfig()
        self.metadata = metadata or {}

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu",
                        collision: CollisionConfig | None = None) -> GraspDetector:
        network, state = load_model(path, "grasp", lambda config: GraspNetwork(ModelConfig.from_dict(config)),
                                    map_location=device)
        return cls(network, device, collision, metadata=state["metadata"])

    @torch.no_grad()
    def detect(self, points: np.ndarray, options: DetectOptions = DetectOptions(),
               instance: np.ndarray | None = None,
               between_stages: Callable[[], None] | None = None) -> DetectorResult:
        """points: (N, 3) float32 cloud (camera frame, metres), finite; instance: (N,) int64
        segmentation (0 = background): grasps get its ids as object_id, and GBS (balanced)
        samples seeds over it. ``between_stages`` runs after every stage; an exception it
        raises (a cancelled request) stops the detection there. Returns grasps ranked by score."""
        timer = StageTimer(between_stages)
        cloud, grasps = self.decode(points, options, instance, timer)
        if not len(cloud):
            return DetectorResult(grasps, timer.ms)
        return DetectorResult(self.finish(cloud, grasps, options, timer), timer.ms)

    @torch.no_grad()
    def decode(self, points: np.ndarray, options: DetectOptions = DetectOptions(),
               instance: np.ndarray | None = None,
               timer: StageTimer | None = None) -> tuple[np.ndarray, GraspSet]:
        """detect's first stages: the cloud (cropped to the workspace) and the network's decoded
        grasps that pass min_score and max_width, before the collision check (``finish``)."""
        lap = (timer or StageTimer()).lap
        if options.balanced and instance is None:
            raise ValueError("balanced sampling needs an instance segmentation of the cloud")
        cloud = np.asarray(points, dtype=np.float32)
        if instance is not None:
            instance = np.asarray(instance, dtype=np.int64)
        if options.workspace is not None:  # no copy of the whole cloud without one
            keep = inside_box(cloud, options.workspace)
            cloud = cloud[keep]
            instance = None if instance is None else instance[keep]
        if not len(cloud):
            return cloud, GraspSet()
        rng = np.random.default_rng(options.seed)
        n = self.config.num_points
        sample = rng.choice(len(cloud), n, replace=len(cloud) < n)
        xyz = torch.from_numpy(cloud[sample]).to(self.device)[None]
        inst = None
        if instance is not None:
            inst = torch.from_numpy(instance[sample]).to(self.device)[None]
        lap("preprocess")
        out = self.network(xyz, instance=inst if options.balanced else None, timer=timer,
                           num_seeds=options.num_seeds)
        object_ids = None
        if inst is not None:
            object_ids = torch.gather(inst, 1, out.seed_index)
        grasps = decode_grasps(out.seed_xyz, out.view_index, out.score, out.width, object_ids=object_ids,
                               grasps_per_seed=options.grasps_per_seed,
                               rank_discount=options.rank_discount)[0]
        passing = grasps.scores > options.min_score
        if options.keep_object_ids:
            passing &= np.isin(grasps.object_ids, options.keep_object_ids)
        grasps = grasps[passing]
        if options.max_width is not None:  # a narrower gripper
            grasps = fit_to_stroke(grasps, options.max_width)
        lap("decode")
        return cloud, grasps

    def finish(self, cloud: np.ndarray, grasps: GraspSet, options: DetectOptions = DetectOptions(),
               timer: StageTimer | None = None) -> GraspSet:
        """detect's last stages on decoded grasps: grasp NMS of the grasps that pass the
        model-free collision check against the cloud (checked only where no better grasp
        already suppresses them: the same grasps as checking all first), the top max_grasps."""
        lap = (timer or StageTimer()).lap
        accept = None
        if options.collision_check and len(grasps):
            detector = ModelFreeCollisionDetector(cloud, self.collision, self.device)

            def accept(rows: np.ndarray) -> np.ndarray:
                lap("nms")
                free = ~detector.detect(grasps[rows]).collision
                lap("collision")
                return free

        lap("collision")
        grasps = grasps.nms(accept=accept)
        lap("nms")
        return grasps.top_k(options.max_grasps)
