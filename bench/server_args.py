"""The model flags of the benches that start a graspd server (bench_grpc, bench_health_under_load,
faults_server, fuzz_server, soak_server): one definition of the flags and of what they pass on."""

from __future__ import annotations

import argparse
from pathlib import Path

from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT, SHIPPED_SEGMENTATION_CHECKPOINT


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_GRASP_CHECKPOINT,
                        help="grasp network the server loads (default: the shipped erf-cpu)")
    parser.add_argument("--segmentation", default=str(SHIPPED_SEGMENTATION_CHECKPOINT),
                        help="segmentation checkpoint or plane-dbscan (default: the shipped segmenter)")


def model_flags(args: argparse.Namespace) -> list[str]:
    """The graspd-server flags for the parsed --checkpoint and --segmentation."""
    return ["--checkpoint", str(args.checkpoint), "--segmentation", args.segmentation]
