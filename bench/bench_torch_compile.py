"""torch.compile (inductor, CPU) on the sparse backbone against eager, on the detector's frame.

    python bench/bench_torch_compile.py --checkpoint models/checkpoints/erf-cpu.pt [--data data/seen]
                                        [--runs 15] [--threads 2]

Compiles ``ResUNet.forward_ones`` with ``dynamic=True`` (clouds differ in size from frame to
frame), times its first call (the compilation), then eager and compiled calls alternating on
the same voxels, and prints the medians, their ratio, the largest output difference and how
many graphs dynamo made. A measurement of a direction the speed work tried (docs/RESULTS.md,
"Seventh pass"), not a path of the product.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch._dynamo

from graspd.models.detector import GraspDetector
from graspd.models.process_settings import configure_process
from graspd.models.sparse_conv import sparse_quantize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_detector import frame_points  # noqa: E402 - the same frame as the detector's bench
from common import add_checkpoint_argument, add_frame_argument, add_runs_argument, add_threads_argument  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_checkpoint_argument(parser, required=True)
    add_frame_argument(parser)
    add_runs_argument(parser, default=15)
    add_threads_argument(parser)
    args = parser.parse_args()
    configure_process()
    torch.set_num_threads(args.threads)
    network = GraspDetector.from_checkpoint(args.checkpoint).network
    points = frame_points(args.data)
    pick = np.random.default_rng(0).choice(len(points), network.config.num_points, replace=False)
    coords, _ = sparse_quantize(torch.from_numpy(points[pick]).float()[None], network.config.voxel_size)
    eager = network.backbone.forward_ones
    compiled = torch.compile(eager, dynamic=True)
    with torch.inference_mode():
        reference = eager(coords).feats
        start = time.perf_counter()
        output = compiled(coords).feats
        compile_s = time.perf_counter() - start
        for _ in range(2):  # warm both paths
            eager(coords), compiled(coords)
        eager_s, compiled_s = [], []
        for _ in range(args.runs):
            start = time.perf_counter()
            eager(coords)
            middle = time.perf_counter()
            compiled(coords)
            compiled_s.append(time.perf_counter() - middle)
            eager_s.append(middle - start)
    e, c = statistics.median(eager_s) * 1e3, statistics.median(compiled_s) * 1e3
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    breaks = sum(torch._dynamo.utils.counters["graph_break"].values())
    print(f"{len(coords)} voxels, {args.threads} threads: first compiled call {compile_s:.1f} s; "
          f"{graphs} graphs, {breaks} graph breaks")
    print(f"backbone median of {args.runs}: eager {e:.1f} ms, compiled {c:.1f} ms, ratio {c / e:.3f}; "
          f"largest output difference {(output - reference).abs().max().item():.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
