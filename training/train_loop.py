"""Training of the grasp network: GSNet's recipe, deterministic, resumable, data-parallel.

Adam at lr 0.001 x 0.95 per epoch, batch 4 (BRIEF.md "Training"). Under ``torchrun`` each
process trains on its shard with DistributedDataParallel (gloo on the CPU, nccl on CUDA).
out/last.pt holds everything needed to resume (model, optimizer, epoch, step, RNG) and is
rewritten every ``checkpoint_every`` steps and at each epoch end; out/curves.csv gets one
row per logged step; out/<config>.pt is the final float16 weights.
"""

from __future__ import annotations

import csv
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, DistributedSampler, Sampler
from tqdm import tqdm

from graspd.models.checkpoints import load_checkpoint, save_checkpoint
from graspd.models.config import model_config
from graspd.models.network import GraspNetwork
from graspd.training.datasets import SampleConfig, SceneDataset, collate
from graspd.training.losses import LOSS_WEIGHTS, grasp_losses

LEARNING_RATE = 1e-3  # GSNet / paper Sec. IV-A
LR_DECAY = 0.95  # per epoch
BATCH_SIZE = 4


@dataclass(frozen=True)
class TrainConfig:
    data: Path
    config_name: str
    out: Path
    epochs: int = 13  # the paper's
    batch_size: int = BATCH_SIZE
    lr: float = LEARNING_RATE
    seed: int = 0
    loader_workers: int = 0
    max_steps: int | None = None  # stop early (smoke tests, equal-budget runs)
    checkpoint_every: int = 100
    log_every: int = 1
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


def _distributed() -> tuple[int, int]:
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def train(cfg: TrainConfig) -> dict:
    """Train (or resume) and return the last logged losses and the totals."""
    rank, world = _distributed()
    torch.manual_seed(cfg.seed + rank)
    model_cfg = model_config(cfg.config_name)
    device = torch.device(cfg.device)
    sample = SampleConfig(num_points=model_cfg.num_points, augment=True)
    dataset = SceneDataset(cfg.data, sample, seed=cfg.seed)
    shard = DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed,
                               drop_last=True)
    sampler = _ResumableSampler(shard)
    loader = DataLoader(dataset, batch_size=cfg.batch_size, sampler=sampler, collate_fn=collate,
                        num_workers=cfg.loader_workers, drop_last=True)
    model = GraspNetwork(model_cfg).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=LR_DECAY)
    cfg.out.mkdir(parents=True, exist_ok=True)
    last = cfg.out / "last.pt"
    epoch, step, wall = 0, 0, 0.0
    if last.is_file():
        state = load_checkpoint(last, kind="grasp")
        model.load_state_dict(state["state_dict"])
        extra = state["extra"]
        optimizer.load_state_dict(extra["optimizer"])
        scheduler.load_state_dict(extra["scheduler"])
        epoch, step, wall = int(extra["epoch"]), int(extra["step"]), float(extra["wall_seconds"])
        torch.set_rng_state(extra["torch_rng"])
    net = DistributedDataParallel(model) if world > 1 else model
    generator = torch.Generator(device=device).manual_seed(cfg.seed * 1000 + rank)
    curves = cfg.out / "curves.csv"
    fields = ["step", "epoch", "lr", "seconds", *LOSS_WEIGHTS, "total"]
    new_curve = rank == 0 and not curves.is_file()
    log = open(curves, "a", newline="") if rank == 0 else None  # noqa: SIM115 - closed below
    writer = csv.DictWriter(log, fieldnames=fields) if log else None
    if new_curve:
        writer.writeheader()
    losses: dict[str, float] = {}
    steps_per_epoch = len(shard) // cfg.batch_size
    if steps_per_epoch == 0:
        raise ValueError(f"{cfg.data} has {len(dataset)} frames: fewer than one batch per process")
    done = cfg.max_steps is not None and step >= cfg.max_steps
    try:
        while epoch < cfg.epochs and not done:
            # Steps of this epoch done before a resume are skipped without loading their data.
            skip = max(step - epoch * steps_per_epoch, 0)
            sampler.set_epoch(epoch, skip * cfg.batch_size)
            dataset.set_epoch(epoch)
            bar = tqdm(total=steps_per_epoch, initial=skip, desc=f"epoch {epoch}", unit="step",
                       disable=rank != 0)
            model.train()
            for batch in loader:
                start = time.perf_counter()
                batch = {k: v.to(device) for k, v in batch.items()}
                out = net(batch["points"], generator=generator)
                terms = grasp_losses(out, batch)
                optimizer.zero_grad(set_to_none=True)
                terms["total"].backward()
                optimizer.step()
                step += 1
                wall += time.perf_counter() - start
                losses = {k: float(v.detach()) for k, v in terms.items()}
                if writer and step % cfg.log_every == 0:
                    writer.writerow({"step": step, "epoch": epoch, "lr": optimizer.param_groups[0]["lr"],
                                     "seconds": round(wall, 2),
                                     **{k: round(v, 6) for k, v in losses.items()}})
                    log.flush()
                bar.update(1)
                bar.set_postfix(loss=f"{losses['total']:.3f}")
                if rank == 0 and step % cfg.checkpoint_every == 0:
                    _save_resume(last, model_cfg, model, optimizer, scheduler, epoch, step, wall, cfg)
                if cfg.max_steps is not None and step >= cfg.max_steps:
                    done = True
                    break
            bar.close()
            if not done:
                epoch += 1
                scheduler.step()
            if rank == 0:
                _save_resume(last, model_cfg, model, optimizer, scheduler, epoch, step, wall, cfg)
    finally:
        if log:
            log.close()
    if rank == 0:
        metadata = {"data": str(cfg.data), "frames": len(dataset), "steps": step, "epochs_completed": epoch,
                    "wall_seconds": round(wall, 1), "world_size": world, "train_config": _jsonable(cfg),
                    "final_losses": losses}
        save_checkpoint(cfg.out / f"{model_cfg.name}.pt", "grasp", model_cfg.to_dict(), model.state_dict(),
                        metadata, half=True)
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
    return {"steps": step, "epoch": epoch, "losses": losses, "wall_seconds": wall}


class _ResumableSampler(Sampler):
    """A DistributedSampler's epoch order, optionally without its first ``skip`` indices."""

    def __init__(self, shard: DistributedSampler) -> None:
        self.shard, self.skip = shard, 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.shard.set_epoch(epoch)
        self.skip = skip

    def __iter__(self):
        return iter(list(self.shard)[self.skip:])

    def __len__(self) -> int:
        return len(self.shard) - self.skip


def _save_resume(path: Path, model_cfg, model, optimizer, scheduler, epoch: int, step: int, wall: float,
                 cfg: TrainConfig) -> None:
    extra = {"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "epoch": epoch,
             "step": step, "wall_seconds": wall, "torch_rng": torch.get_rng_state()}
    save_checkpoint(path, "grasp", model_cfg.to_dict(), model.state_dict(), {"train_config": _jsonable(cfg)},
                    extra=extra)


def _jsonable(cfg: TrainConfig) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}

