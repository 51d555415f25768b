"""Training of the grasp network: GSNet's recipe, deterministic, resumable, data-parallel.

Adam at lr 0.001 x 0.95 per epoch, batch 4 (docs/CONVENTIONS.md "Training"). Under ``torchrun`` each
process trains on its shard with DistributedDataParallel (gloo on the CPU, nccl on CUDA).
The trainer is training/trainer.py's: out/last.pt holds everything needed to resume (model,
optimizer, epoch, step, RNG) and is rewritten every ``checkpoint_every`` steps and at each
epoch end; out/curves.csv gets one row per logged step; out/<config>.pt is the final float16
weights. ``init`` starts a new run from trained weights (e.g. committed ones, when the run's
last.pt is gone); the final metadata names them. ``scale_balanced`` trains with
training/losses.py's scale-balanced score and width terms (recorded in train_config), their
class counts per batch or, with ``scale_counts="data"``, counted once on SCALE_PRIOR_FRAMES
frames spread over the training data (the counts go into the metadata).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from graspd.core.grasp_set import WIDTH_CLASSES
from graspd.datasets.graspnet_layout import DEFAULT_CAMERA
from graspd.datasets.samples import SampleConfig, collate, training_frames
from graspd.models.checkpoint_io import file_version, load_checkpoint
from graspd.models.config import ModelConfig, model_config
from graspd.models.network import GraspNetwork
from graspd.training.loop import LoopConfig
from graspd.training.losses import LOSS_WEIGHTS, class_weights, data_class_counts, grasp_losses
from graspd.training.trainer import Trainer, TrainingTask, distributed, finish_distributed

EPOCHS = 13  # the paper's
SCALE_COUNTS = ("batch", "data")  # where scale-balanced learning counts its width classes
SCALE_PRIOR_FRAMES = 64  # frames the "data" counts come from: ~10^5 labelled points, a few seconds


@dataclass(frozen=True)
class TrainConfig:
    data: Path
    config_name: str
    out: Path
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=EPOCHS))
    init: Path | None = None  # start from these weights (a fresh run only; optimizer and schedule start anew)
    scenes: int | None = None  # train on the data's first N scenes (each complete), else on all complete ones
    scale_balanced: bool = False  # Ma et al.'s scale-balanced score and width terms (training/losses.py)
    scale_counts: str = "batch"  # one of SCALE_COUNTS
    camera: str = DEFAULT_CAMERA  # GraspNet-1Billion data: whose frames

    def __post_init__(self) -> None:
        if self.scale_counts not in SCALE_COUNTS:
            raise ValueError(f"scale_counts must be one of {', '.join(SCALE_COUNTS)}, "
                             f"got {self.scale_counts!r}")
        if self.scale_counts != "batch" and not self.scale_balanced:
            raise ValueError(f"scale_counts {self.scale_counts!r} needs scale_balanced")


def prior_frames(frames: int) -> list[int]:
    """SCALE_PRIOR_FRAMES frame indices spread evenly over ``frames`` (all of them if fewer)."""
    count = min(frames, SCALE_PRIOR_FRAMES)
    return sorted({round(i * (frames - 1) / max(count - 1, 1)) for i in range(count)})


def train(cfg: TrainConfig) -> dict:
    """Train (or resume) and return the last logged losses and the totals."""
    rank, world = distributed()
    seed, device = cfg.loop.seed, cfg.loop.device
    torch.manual_seed(seed + rank)
    model_cfg = model_config(cfg.config_name)
    sample = SampleConfig(num_points=model_cfg.num_points, augment=True)
    dataset = training_frames(cfg.data, sample, seed, scenes=cfg.scenes, camera=cfg.camera)
    model = GraspNetwork(model_cfg).to(torch.device(device))
    metadata = {"world_size": world}
    if cfg.init is not None:  # named in the metadata of every run that started from it, resumed or not
        init = load_checkpoint(cfg.init, kind="grasp")
        if ModelConfig.from_dict(init["config"]) != model_cfg:
            raise ValueError(f"--init {cfg.init} holds config {init['config'].get('name')!r}, "
                             f"not {model_cfg.name!r} as trained here")
        model.load_state_dict(init["state_dict"])  # a resume then loads last.pt's over them
        metadata["init"] = {"path": str(cfg.init), "version": file_version(cfg.init),
                            "steps": init["metadata"].get("steps")}
    class_weight = None
    if cfg.scale_balanced and cfg.scale_counts == "data":
        # samples depend on (seed, epoch, index) only, so reading them here moves no RNG
        counts = data_class_counts(dataset[i] for i in prior_frames(len(dataset)))
        class_weight = class_weights(counts).to(device)
        metadata["scale_class_counts"] = dict(zip(WIDTH_CLASSES, counts.tolist(), strict=True))
    generator = torch.Generator(device=device).manual_seed(seed * 1000 + rank)

    def loss(net, batch):
        out = net(batch["points"], generator=generator)
        return grasp_losses(out, batch, scale_balanced=cfg.scale_balanced, class_weight=class_weight)

    task = TrainingTask(model, loss, dataset, collate, kind="grasp", model_config=model_cfg.to_dict(),
                        loss_names=tuple(LOSS_WEIGHTS), final_name=f"{model_cfg.name}.pt", metadata=metadata,
                        generators=(generator,))
    result = Trainer(cfg, task, rank, world).run()
    finish_distributed()
    return result
