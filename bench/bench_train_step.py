"""Seconds per training step of the grasp network (data, forward, backward, optimizer) and peak RSS.

    python bench/bench_train_step.py [--data DIR] [--config erf-cpu] [--steps 12] [--batch-size 4]
                                     [--threads 2] [--loader-workers W] [--malloc-defaults]
                                     [--blas-defaults]

The batches are GSNet's training samples (datasets/samples.py, augmentation on) from a graspd
dataset; without ``--data`` a small one is generated first with grasp-datagen (1 scene x 4
views of 8 training objects at 200 label points, a few minutes), so the bench runs anywhere.
Batches are built as grasp-train builds them (the dataset's ``__getitems__``, on as many
threads as torch's pool). A step is what training/grasp_training.py runs: the network with
view sampling, GSNet's losses, backward, Adam. Prints the median of each part over the steps
after the first (the first builds caches), and the process's peak resident memory. The decoded
object labels (datasets/label_store.py) are stored and paged in before the clock starts (one
untimed pass over the frames the steps read), as after grasp-train's first epoch: "data" is
the steady-state cost. With ``--loader-workers W`` the batches come from a torch DataLoader
with W worker processes, as ``grasp-train --loader-workers W`` loads them, and "data" is the
wait for the next batch. The process settings are grasp-train's (models/process_settings.py)
unless ``--malloc-defaults`` / ``--blas-defaults``.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

import torch
from common import add_threads_argument  # bench/, beside this script
from torch.utils.data import DataLoader, Subset

from graspd.datasets.datagen_cli import main as datagen_main
from graspd.datasets.samples import SampleConfig, SceneDataset, collate
from graspd.models.config import model_config
from graspd.models.network import GraspNetwork
from graspd.models.process_settings import add_default_flags, configure_process
from graspd.training.loop import LEARNING_RATE
from graspd.training.losses import grasp_losses

PARTS = ("data", "forward", "backward", "optimizer")


def small_dataset(root: Path) -> Path:
    args = ["--out", str(root), "--split", "train", "--scenes", "1", "--views", "4", "--objects", "8",
            "--points", "200", "--seed", "0"]
    if datagen_main(args) != 0:
        raise SystemExit("grasp-datagen failed")
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=None)
    parser.add_argument("--config", default="erf-cpu")
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--batch-size", type=int, default=4)
    add_threads_argument(parser)
    parser.add_argument("--loader-workers", type=int, default=0)
    add_default_flags(parser)
    args = parser.parse_args()
    configure_process(malloc=not args.malloc_defaults, blas=not args.blas_defaults)
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data if args.data is not None else small_dataset(Path(tmp) / "data")
        config = model_config(args.config)
        dataset = SceneDataset(data, SampleConfig(num_points=config.num_points, augment=True), seed=0)
        torch.manual_seed(0)
        model = GraspNetwork(config).train()
        optimizer = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)
        generator = torch.Generator().manual_seed(0)
        times: dict[str, list[float]] = {p: [] for p in PARTS}
        # Frames drawn as training's per-epoch permutation draws them: spread over the scenes,
        # so the objects' labels come from across the pool, not from the first few scenes.
        order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0)).tolist()
        picks = [order[i % len(order)] for i in range((args.steps + 1) * args.batch_size)]
        for index in sorted(set(picks)):  # samples are deterministic: this only fills the caches
            dataset[index]
        batches = iter(DataLoader(Subset(dataset, picks), batch_size=args.batch_size, collate_fn=collate,
                                  num_workers=args.loader_workers))
        for step in range(args.steps + 1):
            start = time.perf_counter()
            batch = next(batches)
            loaded = time.perf_counter()
            losses = grasp_losses(model(batch["points"], generator=generator), batch)
            forward = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            backward = time.perf_counter()
            optimizer.step()
            done = time.perf_counter()
            if step:  # the first step builds caches and allocator pools
                for part, seconds in zip(PARTS, (loaded - start, forward - loaded, backward - forward,
                                                 done - backward), strict=True):
                    times[part].append(seconds)
    totals = [sum(parts) for parts in zip(*times.values(), strict=True)]
    print(f"{config.name}: batch {args.batch_size}, {config.num_points} points, {args.threads} threads, "
          f"{args.loader_workers} loader workers, "
          f"{args.steps} steps after one warm-up, {len(dataset)} frames in {data}")
    for part in PARTS:
        print(f"  {part:<10} median {statistics.median(times[part]):7.3f} s")
    print(f"  step       median {statistics.median(totals):7.3f} s  "
          f"(min {min(totals):.3f}, max {max(totals):.3f})")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
