"""The training loop that the grasp network (grasp_training.py) and the segmenter
(segmenter_training.py) share: deterministic, resumable, data-parallel under ``torchrun``.

Adam at ``cfg.lr`` x LR_DECAY per epoch (GSNet's schedule), or with ``lr_schedule="cosine"``
annealed per step from ``cfg.lr`` to zero at ``max_steps`` (a continuation that ends a run's
budget at a small step size instead of at a constant one). Each process trains on its shard of a seeded
per-epoch permutation (DistributedDataParallel when the world has several). out/last.pt
holds everything needed to resume (model, optimizer, scheduler, epoch, step, wall time,
the global RNG and the loss's own generators: a resumed run repeats an uninterrupted one
bitwise) and is rewritten every ``checkpoint_every`` steps and at each epoch end; out/curves.csv
gets one row per logged step; the final float16 weights go to ``out/<final_name>``. With
``snapshot_every`` the float16 weights of every such step are also kept, as
out/snapshots/<final stem>-stepNNNNNN.pt, so a run is chosen on a validation split afterwards.
The model-specific part is ``loss(net, batch) -> {name: scalar tensor, ..., "total"}``.
"""

from __future__ import annotations

import argparse
import csv
import os
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler
from tqdm import tqdm

from graspd.client.files import atomic_output
from graspd.datasets.graspnet_layout import CAMERAS, DEFAULT_CAMERA
from graspd.models.checkpoint_io import load_checkpoint, save_checkpoint

LEARNING_RATE = 1e-3  # GSNet / paper Sec. IV-A
LR_DECAY = 0.95  # per epoch
EXPONENTIAL, COSINE = "exponential", "cosine"  # x LR_DECAY per epoch; per step to 0 at max_steps
LR_SCHEDULES = (EXPONENTIAL, COSINE)
BATCH_SIZE = 4

LossFn = Callable[[nn.Module, dict[str, torch.Tensor]], dict[str, torch.Tensor]]


def add_loop_arguments(parser: argparse.ArgumentParser, epochs: int) -> None:
    """The flags of the loop's fields, for the training commands (loop_arguments reads them)."""
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    parser.add_argument("--epochs", type=int, default=epochs)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=BATCH_SIZE)
    parser.add_argument("--lr", type=float, default=LEARNING_RATE)
    parser.add_argument("--lr-schedule", choices=LR_SCHEDULES, default=EXPONENTIAL,
                        help=f"exponential: x {LR_DECAY} per epoch (GSNet); cosine: from --lr to 0 "
                             "at --max-steps, per step (--epochs must not end the run first)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--loader-workers", type=int, default=0)
    parser.add_argument("--checkpoint-every", type=int, default=100, help="rewrite OUT/last.pt every N steps")
    parser.add_argument("--snapshot-every", type=int, default=None,
                        help="also keep the float16 weights every N steps in OUT/snapshots/ "
                             "(to choose a step on a validation split)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")


def add_camera_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--camera", choices=CAMERAS, default=DEFAULT_CAMERA,
                        help="GraspNet-1Billion data: train on this camera's frames")


def loop_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The loop's fields of a training config, from add_loop_arguments' flags."""
    return {name: getattr(args, name) for name in (
        "epochs", "batch_size", "lr", "lr_schedule", "seed", "loader_workers", "max_steps",
        "checkpoint_every", "snapshot_every", "device")}


def validate_loop_config(cfg: Any) -> None:
    """Check the loop's fields of a training config (called from its ``__post_init__``)."""
    for name in ("epochs", "batch_size", "checkpoint_every", "log_every"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    if not cfg.lr > 0:
        raise ValueError(f"lr must be > 0, got {cfg.lr}")
    if cfg.lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {cfg.lr_schedule!r}")
    if cfg.lr_schedule == COSINE and cfg.max_steps is None:
        raise ValueError("lr_schedule 'cosine' anneals to zero at max_steps: give max_steps")
    if cfg.max_steps is not None and cfg.max_steps < 1:
        raise ValueError(f"max_steps must be >= 1 or None, got {cfg.max_steps}")
    if cfg.snapshot_every is not None and cfg.snapshot_every < 1:
        raise ValueError(f"snapshot_every must be >= 1 or None, got {cfg.snapshot_every}")
    if cfg.loader_workers < 0:
        raise ValueError(f"loader_workers must be >= 0, got {cfg.loader_workers}")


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


def jsonable(cfg: Any) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}


def _save_resume(path: Path, kind: str, model_config: dict, model: nn.Module, optimizer, scheduler,
                 epoch: int, step: int, wall: float, cfg: Any, generators: Sequence[torch.Generator],
                 metadata: dict[str, Any]) -> None:
    extra = {"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "epoch": epoch,
             "step": step, "wall_seconds": wall, "torch_rng": torch.get_rng_state(),
             "generator_states": [g.get_state() for g in generators]}
    save_checkpoint(path, kind, model_config, model.state_dict(), {**metadata, "train_config": jsonable(cfg)},
                    extra=extra)


def _scheduler(optimizer: torch.optim.Optimizer, schedule: str,
               max_steps: int | None) -> torch.optim.lr_scheduler.LRScheduler:
    """The lr schedule: stepped per epoch (exponential) or per optimizer step (cosine)."""
    if schedule == COSINE:
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max_steps, eta_min=0.0)
    return torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=LR_DECAY)


def snapshot_path(out: Path, final_name: str, step: int) -> Path:
    """Where a run keeps its weights of ``step`` (``snapshot_every``)."""
    return Path(out) / "snapshots" / f"{Path(final_name).stem}-step{step:06d}.pt"


def _drop_rows_after(curves: Path, step: int) -> None:
    with open(curves, newline="") as f:
        rows = list(csv.reader(f))
    kept = rows[:1] + [row for row in rows[1:] if int(row[0]) <= step]
    if len(kept) < len(rows):
        with atomic_output(curves) as tmp, open(tmp, "w", newline="") as f:
            csv.writer(f).writerows(kept)


def describe_run(what: str, result: dict[str, Any], weights: Path) -> str:
    """The line the training commands end with: steps, epochs, time, the last loss, the file.
    A resumed run that had already reached its budget runs no step, so has no loss to show."""
    total = result["losses"].get("total")
    loss = "no step run (already at its budget)" if total is None else f"last loss {total:.4f}"
    return (f"trained {what}: {result['steps']} steps, {result['epoch']} epochs, "
            f"{result['wall_seconds']:.0f} s, {loss} -> {weights}")


# What a run trains on and with: a resume that changes one of them would mix two runs (an
# epoch's step count, the loss, the schedule), so it is refused. Budgets and logging may change.
RESUME_FIXED = ("batch_size", "lr", "lr_schedule", "seed", "init", "scenes", "scale_balanced", "scale_counts",
                "camera")
# settings added later: what a last.pt without one trained with
RESUME_DEFAULTS = {"scale_counts": "batch", "lr_schedule": EXPONENTIAL, "camera": DEFAULT_CAMERA}


def check_resume_matches(stored_metadata: dict[str, Any], cfg: Any, last: Path,
                         metadata: dict[str, Any]) -> None:
    """Refuse (ValueError) to resume last.pt under settings of RESUME_FIXED it was not trained
    with. The starting weights (``init``) are compared by version where last.pt names one
    (metadata["init"]["version"]): a committed file may move between a run's start and its resume."""
    stored = {**RESUME_DEFAULTS, **stored_metadata.get("train_config", {})}
    now = jsonable(cfg)
    fixed = RESUME_FIXED + (("max_steps",) if now.get("lr_schedule") == COSINE else ())  # where it ends
    stored_init, now_init = (m.get("init", {}).get("version") for m in (stored_metadata, metadata))
    if stored_init is not None and now_init is not None:
        stored, now = {**stored, "init": stored_init}, {**now, "init": now_init}
    changed = [f"{k}: {stored[k]!r} -> {now[k]!r}" for k in fixed
               if k in stored and k in now and stored[k] != now[k]]
    if changed:
        raise ValueError(f"{last} was trained with other settings ({'; '.join(changed)}): "
                         "resume it with its own, or start another --out")


def check_new_or_resumed(out: Path, resume: bool) -> None:
    """Refuse (ValueError) to start a run over an earlier one's last.pt unless resuming it."""
    if (Path(out) / "last.pt").is_file() and not resume:
        raise ValueError(f"{out}/last.pt exists: pass --resume to continue it, or another --out")


def run_training(cfg: Any, *, dataset: Dataset, collate_fn: Callable, model: nn.Module, loss: LossFn,
                 kind: str, model_config: dict, loss_names: Iterable[str], final_name: str,
                 rank: int = 0, world: int = 1, metadata: dict[str, Any] | None = None,
                 generators: Sequence[torch.Generator] = (),
                 check_config: Callable[[dict], None] | None = None) -> dict:
    """Train ``model`` (or resume it from cfg.out/last.pt) on ``dataset`` and return the last
    logged losses and the totals. ``cfg`` has the fields that validate_loop_config checks plus
    data, out, seed and device; ``dataset`` has ``set_epoch``. ``check_config`` may reject
    last.pt's stored model config (raise ValueError). ``generators`` (the loss's own RNGs)
    are saved in last.pt and restored, so a resumed run repeats an uninterrupted one. Rank 0
    writes the files."""
    device = torch.device(cfg.device)
    shard = DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed,
                               drop_last=True)
    steps_per_epoch = len(shard) // cfg.batch_size
    if steps_per_epoch == 0:
        raise ValueError(f"{cfg.data} has {len(dataset)} frames: fewer than one batch of "
                         f"{cfg.batch_size} per process")
    sampler = ResumableSampler(shard)
    # Its own generator: each new iterator draws a base seed, from the global RNG otherwise.
    loader = DataLoader(dataset, batch_size=cfg.batch_size, sampler=sampler, collate_fn=collate_fn,
                        num_workers=cfg.loader_workers, drop_last=True,
                        generator=torch.Generator().manual_seed(cfg.seed))
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    scheduler = _scheduler(optimizer, cfg.lr_schedule, cfg.max_steps)
    per_step = cfg.lr_schedule == COSINE
    cfg.out.mkdir(parents=True, exist_ok=True)
    last = cfg.out / "last.pt"
    epoch, step, wall = 0, 0, 0.0
    if last.is_file():
        state = load_checkpoint(last, kind=kind)
        check_resume_matches(state["metadata"], cfg, last, metadata or {})
        if check_config is not None:
            check_config(state["config"])
        model.load_state_dict(state["state_dict"])
        extra = state["extra"]
        optimizer.load_state_dict(extra["optimizer"])
        scheduler.load_state_dict(extra["scheduler"])
        epoch, step, wall = int(extra["epoch"]), int(extra["step"]), float(extra["wall_seconds"])
        torch.set_rng_state(extra["torch_rng"])
        for generator, generator_state in zip(generators, extra.get("generator_states", []), strict=False):
            generator.set_state(generator_state)
    net = DistributedDataParallel(model) if world > 1 else model

    def save_resume() -> None:
        _save_resume(last, kind, model_config, model, optimizer, scheduler, epoch, step, wall, cfg,
                     generators, metadata or {})

    def save_weights(path: Path) -> None:  # the final weights, or a snapshot of them at this step
        # from the steps: a run that --max-steps stops at an epoch's last step has not
        # advanced ``epoch`` yet
        info = {"data": str(cfg.data), "frames": len(dataset), "steps": step,
                "epochs_completed": step // steps_per_epoch,
                "wall_seconds": round(wall, 1), **(metadata or {}), "train_config": jsonable(cfg),
                "final_losses": losses}
        path.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(path, kind, model_config, model.state_dict(), info, half=True)

    curves = cfg.out / "curves.csv"
    if rank == 0 and curves.is_file():
        _drop_rows_after(curves, step)  # logged after last.pt by a run that was then stopped
    new_curve = rank == 0 and not curves.is_file()
    log = open(curves, "a", newline="") if rank == 0 else None  # noqa: SIM115 - closed below
    writer = csv.DictWriter(log, fieldnames=["step", "epoch", "lr", "seconds", *loss_names, "total"]) \
        if log else None
    if new_curve:
        writer.writeheader()
    losses: dict[str, float] = {}
    done = cfg.max_steps is not None and step >= cfg.max_steps
    try:
        while epoch < cfg.epochs and not done:
            # Steps of this epoch done before a resume are skipped without loading their data.
            skip = max(step - epoch * steps_per_epoch, 0)
            sampler.set_epoch(epoch, skip * cfg.batch_size)
            dataset.set_epoch(epoch)
            model.train()
            with tqdm(total=steps_per_epoch, initial=skip, desc=f"epoch {epoch}", unit="step",
                      disable=rank != 0) as bar:
                for batch in loader:
                    start = time.perf_counter()
                    terms = loss(net, {k: v.to(device) for k, v in batch.items()})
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
                    if per_step:  # after the row: it logs the lr this update used
                        scheduler.step()
                    bar.update(1)
                    bar.set_postfix(loss=f"{losses['total']:.3f}")
                    if rank == 0 and step % cfg.checkpoint_every == 0:
                        save_resume()
                    if rank == 0 and cfg.snapshot_every and step % cfg.snapshot_every == 0:
                        save_weights(snapshot_path(cfg.out, final_name, step))
                    if cfg.max_steps is not None and step >= cfg.max_steps:
                        done = True
                        break
            if not done:
                epoch += 1
                if not per_step:
                    with warnings.catch_warnings():
                        # a run resumed at an epoch's end steps the schedule before this process's
                        # first optimizer step; the lr restored from last.pt makes that step right
                        warnings.filterwarnings("ignore",
                                                message=r"Detected call of `lr_scheduler\.step\(\)`")
                        scheduler.step()
            if rank == 0:
                save_resume()
    finally:
        if log:
            log.close()
    if rank == 0:
        save_weights(cfg.out / final_name)
    return {"steps": step, "epoch": epoch, "losses": losses, "wall_seconds": wall}
