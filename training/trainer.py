"""The trainer the grasp network (grasp_training.py) and the segmenter (segmenter_training.py)
share: deterministic, resumable, data-parallel under ``torchrun``.

Each process trains on its shard of a seeded per-epoch permutation (DistributedDataParallel
when the world has several), with Adam and the schedule of training/loop.py. out/last.pt
holds everything needed to resume (model, optimizer, scheduler, epoch, step, wall time, the
global RNG and the loss's own generators: a resumed run repeats an uninterrupted one
bitwise) and is rewritten every ``checkpoint_every`` steps and at each epoch end;
out/curves.csv gets one row per logged step; the final float16 weights go to
``out/<final_name>``. With ``snapshot_every`` the float16 weights of every such step are also
kept, as out/snapshots/<final stem>-stepNNNNNN.pt, so a run is chosen on a validation split
afterwards. What is trained (model, loss, data, checkpoint kind) is a ``TrainingTask``.
"""

from __future__ import annotations

import contextlib
import csv
import os
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler
from tqdm import tqdm

from graspd.core.files import atomic_output
from graspd.models.checkpoint_io import load_checkpoint, save_checkpoint
from graspd.training.loop import COSINE, LR_DECAY, RunConfig, check_resume_matches, run_settings

LossFn = Callable[[nn.Module, dict[str, torch.Tensor]], dict[str, torch.Tensor]]
LogRow = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class TrainingTask:
    """What a run trains: ``loss(net, batch) -> {name: scalar tensor, ..., "total"}`` of
    ``model`` on ``dataset`` (which has ``set_epoch``), saved as checkpoints of ``kind``."""

    model: nn.Module
    loss: LossFn
    dataset: Dataset
    collate_fn: Callable
    kind: str
    model_config: dict
    loss_names: Sequence[str]
    final_name: str  # the final weights: out/<final_name>
    metadata: dict[str, Any] = field(default_factory=dict)
    generators: Sequence[torch.Generator] = ()  # the loss's own RNGs, saved and restored
    check_config: Callable[[dict], None] | None = None  # may reject last.pt's model config


def distributed() -> tuple[int, int]:
    """(rank, world size), initialising the process group under ``torchrun``."""
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def finish_distributed() -> None:
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


class ResumableSampler(Sampler[int]):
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


def snapshot_path(out: Path, final_name: str, step: int) -> Path:
    """Where a run keeps its weights of ``step`` (``snapshot_every``)."""
    return Path(out) / "snapshots" / f"{Path(final_name).stem}-step{step:06d}.pt"


def _scheduler(optimizer: torch.optim.Optimizer, schedule: str,
               max_steps: int | None) -> torch.optim.lr_scheduler.LRScheduler:
    """The lr schedule: stepped per epoch (exponential) or per optimizer step (cosine)."""
    if schedule == COSINE:
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max_steps, eta_min=0.0)
    return torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=LR_DECAY)


@contextlib.contextmanager
def curve_log(curves: Path, fieldnames: Sequence[str], step: int) -> Iterator[LogRow]:
    """Append rows to curves.csv, first dropping those after ``step``: a run stopped after
    its last.pt logged steps that its resume repeats."""
    if curves.is_file():
        with open(curves, newline="") as f:
            rows = list(csv.reader(f))
        kept = rows[:1] + [row for row in rows[1:] if int(row[0]) <= step]
        if len(kept) < len(rows):
            with atomic_output(curves) as tmp, open(tmp, "w", newline="") as f:
                csv.writer(f).writerows(kept)
    new = not curves.is_file()
    with open(curves, "a", newline="") as log:
        writer = csv.DictWriter(log, fieldnames=fieldnames)
        if new:
            writer.writeheader()

        def log_row(row: dict[str, Any]) -> None:
            writer.writerow(row)
            log.flush()

        yield log_row


class Trainer:
    """Trains a task (or resumes it from cfg.out/last.pt) under cfg.loop. Rank 0 writes the files."""

    def __init__(self, cfg: RunConfig, task: TrainingTask, rank: int = 0, world: int = 1) -> None:
        self.cfg, self.task, self.rank = cfg, task, rank
        loop = cfg.loop
        shard = DistributedSampler(task.dataset, num_replicas=world, rank=rank, shuffle=True, seed=loop.seed,
                                   drop_last=True)
        self.steps_per_epoch = len(shard) // loop.batch_size
        if self.steps_per_epoch == 0:
            raise ValueError(f"{cfg.data} has {len(task.dataset)} frames: fewer than one batch of "
                             f"{loop.batch_size} per process")
        self.sampler = ResumableSampler(shard)
        # Its own generator: each new iterator draws a base seed, from the global RNG otherwise.
        self.loader = DataLoader(task.dataset, batch_size=loop.batch_size, sampler=self.sampler,
                                 collate_fn=task.collate_fn, num_workers=loop.loader_workers, drop_last=True,
                                 generator=torch.Generator().manual_seed(loop.seed))
        self.optimizer = torch.optim.Adam(task.model.parameters(), lr=loop.lr)
        self.scheduler = _scheduler(self.optimizer, loop.lr_schedule, loop.max_steps)
        self.per_step = loop.lr_schedule == COSINE
        self.device = torch.device(loop.device)
        self.epoch, self.step, self.wall = 0, 0, 0.0
        self.losses: dict[str, float] = {}
        cfg.out.mkdir(parents=True, exist_ok=True)
        self.last = cfg.out / "last.pt"
        if self.last.is_file():
            self._restore()
        self.net = DistributedDataParallel(task.model) if world > 1 else task.model

    def _restore(self) -> None:
        state = load_checkpoint(self.last, kind=self.task.kind)
        check_resume_matches(state["metadata"], self.cfg, self.last, self.task.metadata)
        if self.task.check_config is not None:
            self.task.check_config(state["config"])
        self.task.model.load_state_dict(state["state_dict"])
        extra = state["extra"]
        self.optimizer.load_state_dict(extra["optimizer"])
        self.scheduler.load_state_dict(extra["scheduler"])
        self.epoch, self.step = int(extra["epoch"]), int(extra["step"])
        self.wall = float(extra["wall_seconds"])
        torch.set_rng_state(extra["torch_rng"])
        for generator, saved in zip(self.task.generators, extra.get("generator_states", []), strict=False):
            generator.set_state(saved)

    def _save_resume(self) -> None:
        extra = {"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                 "epoch": self.epoch, "step": self.step, "wall_seconds": self.wall,
                 "torch_rng": torch.get_rng_state(),
                 "generator_states": [g.get_state() for g in self.task.generators]}
        save_checkpoint(self.last, self.task.kind, self.task.model_config, self.task.model.state_dict(),
                        {**self.task.metadata, "train_config": run_settings(self.cfg)}, extra=extra)

    def _save_weights(self, path: Path) -> None:
        """The final weights, or a snapshot of them at this step."""
        # from the steps: a run that max_steps stops at an epoch's last step has not advanced
        # ``epoch`` yet
        info = {"data": str(self.cfg.data), "frames": len(self.task.dataset), "steps": self.step,
                "epochs_completed": self.step // self.steps_per_epoch, "wall_seconds": round(self.wall, 1),
                **self.task.metadata, "train_config": run_settings(self.cfg), "final_losses": self.losses}
        path.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(path, self.task.kind, self.task.model_config, self.task.model.state_dict(), info,
                        half=True)

    def _budget_reached(self) -> bool:
        return self.cfg.loop.max_steps is not None and self.step >= self.cfg.loop.max_steps

    def _optimise(self, batch: dict[str, torch.Tensor]) -> None:
        start = time.perf_counter()
        terms = self.task.loss(self.net, {k: v.to(self.device) for k, v in batch.items()})
        self.optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        self.optimizer.step()
        self.step += 1
        self.wall += time.perf_counter() - start
        self.losses = {k: float(v.detach()) for k, v in terms.items()}

    def _train_epoch(self, log_row: LogRow | None) -> bool:
        """The rest of this epoch's steps, or those up to the budget; True when it is reached."""
        loop = self.cfg.loop
        # Steps of this epoch done before a resume are skipped without loading their data.
        skip = max(self.step - self.epoch * self.steps_per_epoch, 0)
        self.sampler.set_epoch(self.epoch, skip * loop.batch_size)
        self.task.dataset.set_epoch(self.epoch)
        self.task.model.train()
        with tqdm(total=self.steps_per_epoch, initial=skip, desc=f"epoch {self.epoch}", unit="step",
                  disable=self.rank != 0) as bar:
            for batch in self.loader:
                self._optimise(batch)
                if log_row and self.step % loop.log_every == 0:
                    log_row({"step": self.step, "epoch": self.epoch,
                             "lr": self.optimizer.param_groups[0]["lr"], "seconds": round(self.wall, 2),
                             **{k: round(v, 6) for k, v in self.losses.items()}})
                if self.per_step:  # after the row: it logs the lr this update used
                    self.scheduler.step()
                bar.update(1)
                bar.set_postfix(loss=f"{self.losses['total']:.3f}")
                if self.rank == 0 and self.step % loop.checkpoint_every == 0:
                    self._save_resume()
                if self.rank == 0 and loop.snapshot_every and self.step % loop.snapshot_every == 0:
                    self._save_weights(snapshot_path(self.cfg.out, self.task.final_name, self.step))
                if self._budget_reached():
                    return True
        return False

    def _end_epoch(self) -> None:
        self.epoch += 1
        if not self.per_step:
            with warnings.catch_warnings():
                # a run resumed at an epoch's end steps the schedule before this process's
                # first optimizer step; the lr restored from last.pt makes that step right
                warnings.filterwarnings("ignore", message=r"Detected call of `lr_scheduler\.step\(\)`")
                self.scheduler.step()

    def run(self) -> dict[str, Any]:
        """Train to the budget; the last logged losses and the totals."""
        fieldnames = ["step", "epoch", "lr", "seconds", *self.task.loss_names, "total"]
        done = self._budget_reached()
        with (curve_log(self.cfg.out / "curves.csv", fieldnames, self.step) if self.rank == 0
              else contextlib.nullcontext()) as log_row:
            while self.epoch < self.cfg.loop.epochs and not done:
                done = self._train_epoch(log_row)
                if not done:
                    self._end_epoch()
                if self.rank == 0:
                    self._save_resume()
        if self.rank == 0:
            self._save_weights(self.cfg.out / self.task.final_name)
        return {"steps": self.step, "epoch": self.epoch, "losses": self.losses, "wall_seconds": self.wall}
