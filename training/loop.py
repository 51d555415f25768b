"""What a training run is, for the grasp network (grasp_training.py) and the segmenter
(segmenter_training.py): the loop's settings (``LoopConfig``) and their flags, GSNet's
recipe, and the rules a resume obeys. training/trainer.py runs the steps.

Adam at ``lr`` x LR_DECAY per epoch (GSNet's schedule), or with ``lr_schedule="cosine"``
annealed per step from ``lr`` to zero at ``max_steps`` (a continuation that ends a run's
budget at a small step size instead of at a constant one).
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol

from graspd.datasets.graspnet_layout import CAMERAS, DEFAULT_CAMERA

LEARNING_RATE = 1e-3  # GSNet / paper Sec. IV-A
LR_DECAY = 0.95  # per epoch
EXPONENTIAL, COSINE = "exponential", "cosine"  # x LR_DECAY per epoch; per step to 0 at max_steps
LR_SCHEDULES = (EXPONENTIAL, COSINE)
BATCH_SIZE = 4


@dataclass(frozen=True)
class LoopConfig:
    """How a run steps, whatever it trains (its flags: add_loop_arguments)."""

    epochs: int
    batch_size: int = BATCH_SIZE
    lr: float = LEARNING_RATE
    lr_schedule: str = EXPONENTIAL  # or COSINE
    seed: int = 0
    loader_workers: int = 0
    max_steps: int | None = None  # stop early (smoke tests, equal-budget runs)
    checkpoint_every: int = 100  # rewrite out/last.pt every N steps
    snapshot_every: int | None = None  # also keep the weights every N steps (out/snapshots/)
    log_every: int = 1
    device: str = "cpu"

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, "
                             f"got {self.lr_schedule!r}")
        if self.lr_schedule == COSINE and self.max_steps is None:
            raise ValueError("lr_schedule 'cosine' anneals to zero at max_steps: give max_steps")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {self.max_steps}")
        if self.snapshot_every is not None and self.snapshot_every < 1:
            raise ValueError(f"snapshot_every must be >= 1 or None, got {self.snapshot_every}")
        if self.loader_workers < 0:
            raise ValueError(f"loader_workers must be >= 0, got {self.loader_workers}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> LoopConfig:
        """The config of add_loop_arguments' parsed flags (log_every has none)."""
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)})


class RunConfig(Protocol):
    """A training's config (a frozen dataclass): its own fields beside these."""

    @property
    def data(self) -> Path: ...

    @property
    def out(self) -> Path: ...

    @property
    def loop(self) -> LoopConfig: ...


def add_loop_arguments(parser: argparse.ArgumentParser, epochs: int) -> None:
    """The flags of LoopConfig's fields (LoopConfig.from_args reads them) and --resume."""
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


def run_settings(cfg: RunConfig) -> dict[str, Any]:
    """A training config as checkpoints record it (metadata "train_config"): one flat mapping,
    the loop's fields in the place of its ``loop`` field, paths as strings."""
    settings: dict[str, Any] = {}
    for name, value in asdict(cfg).items():  # type: ignore[call-overload] - a dataclass
        if name == "loop":
            settings.update(value)
        else:
            settings[name] = str(value) if isinstance(value, Path) else value
    return settings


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


def check_resume_matches(stored_metadata: dict[str, Any], cfg: RunConfig, last: Path,
                         metadata: dict[str, Any]) -> None:
    """Refuse (ValueError) to resume last.pt under settings of RESUME_FIXED it was not trained
    with. The starting weights (``init``) are compared by version where last.pt names one
    (metadata["init"]["version"]): a committed file may move between a run's start and its resume."""
    stored = {**RESUME_DEFAULTS, **stored_metadata.get("train_config", {})}
    now = run_settings(cfg)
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
