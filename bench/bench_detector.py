"""Detection latency per stage on one 640 x 480 frame, FLOPs and achieved FLOP/s.

    python bench/bench_detector.py (--checkpoint CKPT | --config NAME) [--data DIR] [--runs 20]
                                   [--threads 2] [--num-seeds M] [--grasps-per-seed G]
                                   [--malloc-defaults] [--blas-defaults]

The frame is a rendered cluttered scene from a graspd dataset (default data/seen) or, with no
dataset, one built here with sim_client. Prints the median of each stage over the runs, its
share of the total, the network's FLOPs (torch's FlopCounterMode: the matmuls of the sparse
convs and MLPs) and the FLOP/s achieved against a plain float32 matmul on this machine,
the minor page faults per detection and the peak RSS. The process settings are the CLIs'
(models/process_settings.py) unless ``--malloc-defaults`` / ``--blas-defaults``. The sparse
conv runs on its compiled kernel where it builds; GRASPD_NATIVE_CONV=0 runs the torch ops
(models/native_conv.py), for before / after in one checkout.
Target: p50 <= 150 ms for the shipped CPU model on 2 threads (300 ms before the speed work
of docs/RESULTS.md).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from common import (  # bench/, beside this script
    add_checkpoint_argument,
    add_frame_argument,
    add_num_seeds_argument,
    add_runs_argument,
    add_threads_argument,
)
from torch.utils.flop_counter import FlopCounterMode

from graspd.client.argtypes import at_least
from graspd.core.camera import REALSENSE_D435, depth_to_points
from graspd.models import native_conv
from graspd.models.config import model_config
from graspd.models.detector import GRASPS_PER_SEED, DetectOptions, GraspDetector
from graspd.models.network import GraspNetwork
from graspd.models.process_settings import add_default_flags, configure_process


def frame_points(data: Path | None) -> np.ndarray:
    if data is not None and (data / "dataset.json").is_file():
        from graspd.datasets.dataset_format import FrameRecord, frame_path

        record = FrameRecord.load(frame_path(data, 0, 0))
        depth, intrinsics = record.depth_m, record.intrinsics
    else:
        import tempfile

        from graspd.sim_client.objects import object_set
        from graspd.sim_client.rendering import render_frame, sample_camera_poses
        from graspd.sim_client.scene import build_scene

        with tempfile.TemporaryDirectory() as tmp:
            models = object_set("train", cache_dir=Path(tmp), limit=12)
            with build_scene(models, seed=3) as scene:
                pose = sample_camera_poses(1, np.random.default_rng(0))[0]
                depth = render_frame(scene, REALSENSE_D435, pose).depth
        intrinsics = REALSENSE_D435
    points, _ = depth_to_points(depth, intrinsics)
    return points[points[:, 2] < 1.2]  # the table region in front of the camera


@contextlib.contextmanager
def torch_ops_only():
    """The sparse conv and the cylinder query on torch ops (models/native_conv.py off) inside
    the block."""
    applies, queries = native_conv.applies, native_conv.queries_cylinders
    native_conv.applies = native_conv.queries_cylinders = lambda *_: False
    try:
        yield
    finally:
        native_conv.applies, native_conv.queries_cylinders = applies, queries


def matmul_gflops(n: int = 1024, repeats: int = 20) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - start) / 1e9


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    source = parser.add_mutually_exclusive_group(required=True)
    add_checkpoint_argument(source)
    source.add_argument("--config", help="untrained network of this config (latency only)")
    add_frame_argument(parser)
    add_runs_argument(parser, default=20)
    add_threads_argument(parser)
    add_num_seeds_argument(parser)
    parser.add_argument("--grasps-per-seed", type=at_least(int, 1), default=GRASPS_PER_SEED,
                        help=f"in-plane angles decoded per seed (default {GRASPS_PER_SEED}, the detector's)")
    add_default_flags(parser)
    args = parser.parse_args()
    configure_process(malloc=not args.malloc_defaults, blas=not args.blas_defaults)
    torch.set_num_threads(args.threads)
    detector = (GraspDetector(GraspNetwork(model_config(args.config))) if args.config
                else GraspDetector.from_checkpoint(args.checkpoint))
    points = frame_points(args.data)
    options = DetectOptions(max_grasps=100, num_seeds=args.num_seeds, grasps_per_seed=args.grasps_per_seed)
    detector.detect(points, options)  # warm-up
    stages: dict[str, list[float]] = {}
    totals = []
    faults = []
    for run in range(args.runs):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        result = detector.detect(points, dataclasses.replace(options, seed=run))
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        for k, v in result.timings_ms.items():
            stages.setdefault(k, []).append(v)
        totals.append(sum(result.timings_ms.values()))
    pick = np.random.default_rng(0).choice(len(points), detector.config.num_points)
    xyz = torch.from_numpy(points[pick])[None]
    # FlopCounterMode sees torch ops only, so it counts on the torch path: the same multiply-adds.
    with FlopCounterMode(display=False) as counter, torch.no_grad(), torch_ops_only():
        detector.network(xyz, num_seeds=args.num_seeds)
    flops = counter.get_total_flops()
    network_stages = ("backbone", "seeding", "approach", "grouping", "swadnet")
    net_ms = statistics.median([sum(v) for v in zip(*(stages[s] for s in network_stages), strict=True)])
    params = sum(p.numel() for p in detector.network.parameters()) / 1e6
    print(f"model {detector.config.name}: {params:.2f} M parameters, {detector.config.num_points} points, "
          f"{args.num_seeds} seeds, {args.grasps_per_seed} grasps a seed, "
          f"{args.threads} threads, {len(points)} cloud points, {args.runs} runs; sparse conv on "
          f"{'the native kernel' if native_conv.available() else 'torch ops'}")
    total = statistics.median(totals)
    for k, v in stages.items():
        share = 100 * statistics.median(v) / total
        print(f"  {k:<11} median {statistics.median(v):8.1f} ms  ({share:4.1f} %)")
    print(f"  total       median {total:8.1f} ms  (p90 {np.percentile(totals, 90):.1f} ms)")
    print(f"minor page faults per detection: median {statistics.median(faults):.0f}; "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    gflops = matmul_gflops()
    print(f"network FLOPs {flops / 1e9:.2f} G -> {flops / net_ms / 1e6:.1f} GFLOP/s achieved; "
          f"plain 1024^3 matmul {gflops:.1f} GFLOP/s ({100 * flops / net_ms / 1e6 / gflops:.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
