"""The flags several bench scripts share, each defined once: the model a bench's server loads
(--checkpoint and --segmentation, for the benches that start a graspd server) or its detector
reads (--checkpoint), the frame it times (--data), how often (--runs, --repeats), on how many
torch threads (--threads), the seeds (--num-seeds), the YCB meshes (--ycb) and a split's
first frames (--max-frames). The scripts import it from bench/, beside them."""

from __future__ import annotations

import argparse
from pathlib import Path

from graspd.client.argtypes import at_least
from graspd.datasets.dataset_format import default_ycb_dir
from graspd.models.sampling import NUM_SEEDS
from graspd.models.shipped import SHIPPED_GRASP_CHECKPOINT, SHIPPED_SEGMENTATION_CHECKPOINT

FRAME_DATA = Path("data/seen")  # the graspd dataset whose first frame the latency benches time
BENCH_THREADS = 2  # torch threads: the cores of the machine the figures of docs/RESULTS.md ran on

Flags = argparse._ActionsContainer  # what add_argument belongs to: a parser, or a group of one


def add_model_arguments(parser: Flags) -> None:
    """--checkpoint and --segmentation of the graspd server a bench starts (model_flags)."""
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_GRASP_CHECKPOINT,
                        help="grasp network the server loads (default: the shipped erf-cpu)")
    parser.add_argument("--segmentation", default=str(SHIPPED_SEGMENTATION_CHECKPOINT),
                        help="segmentation checkpoint or plane-dbscan (default: the shipped segmenter)")


def model_flags(args: argparse.Namespace) -> list[str]:
    """The graspd-server flags for the parsed --checkpoint and --segmentation."""
    return ["--checkpoint", str(args.checkpoint), "--segmentation", args.segmentation]


def add_checkpoint_argument(parser: Flags, *, required: bool = False, many: bool = False) -> None:
    """--checkpoint: the grasp network a bench detects with (default the shipped erf-cpu);
    ``many``: one or more, each measured in turn."""
    default = None if required else [SHIPPED_GRASP_CHECKPOINT] if many else SHIPPED_GRASP_CHECKPOINT
    parser.add_argument("--checkpoint", type=Path, nargs="+" if many else None, required=required,
                        default=default, help="grasp network checkpoint" + ("s" if many else ""))


def add_frame_argument(parser: Flags) -> None:
    """--data: the dataset whose frame 0 of scene 0 is timed (a rendered scene where it is absent)."""
    parser.add_argument("--data", type=Path, default=FRAME_DATA,
                        help=f"graspd dataset of the timed frame (default {FRAME_DATA}; "
                             "without one, a scene rendered here)")


def add_runs_argument(parser: Flags, default: int) -> None:
    parser.add_argument("--runs", type=at_least(int, 1), default=default, help="timed runs")


def add_repeats_argument(parser: Flags, default: int) -> None:
    parser.add_argument("--repeats", type=at_least(int, 1), default=default,
                        help="timed repeats of each measurement")


def add_threads_argument(parser: Flags) -> None:
    parser.add_argument("--threads", type=at_least(int, 1), default=BENCH_THREADS, help="torch threads")


def add_num_seeds_argument(parser: Flags) -> None:
    parser.add_argument("--num-seeds", type=at_least(int, 1), default=NUM_SEEDS,
                        help=f"seed points (default {NUM_SEEDS}, the detector's)")


def add_ycb_argument(parser: Flags) -> None:
    parser.add_argument("--ycb", type=Path, default=default_ycb_dir(),
                        help="YCB models folder (default $GRASPD_YCB_DIR)")


def add_max_frames_argument(parser: Flags) -> None:
    parser.add_argument("--max-frames", type=int, default=None, help="the split's first N frames only")
