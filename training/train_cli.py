"""grasp-train: train a grasp network on a graspd dataset or GraspNet-1Billion.

    grasp-train --data DIR --config NAME --out DIR [--resume] [--epochs E] [--max-steps S]
                [--batch-size B] [--seed S] [--loader-workers W] [--device cpu|cuda] [--init CKPT]
                [--checkpoint-every N] [--snapshot-every N] [--scenes N]
                [--scale-balance [--scale-counts batch|data]] [--camera realsense|kinect]

--data is a graspd dataset folder (grasp-datagen) or a GraspNet-1Billion root (scenes/,
grasp_label/, collision_label/): then the frames of its train split (scenes 0-99, --scenes N
the first N) of --camera.

Data-parallel: torchrun --nproc-per-node 2 -m graspd.training.train_cli ... (gloo on CPU).
Configs: graspd.models.config (gsnet, erf, erf-no-pa, erf-no-mrcg and their -cpu variants).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from graspd.client.argtypes import add_version_flag, reports_os_errors
from graspd.core.files import ensure_writable
from graspd.models.config import MODEL_CONFIGS, model_config
from graspd.models.process_settings import configure_process
from graspd.training.grasp_training import EPOCHS, SCALE_COUNTS, SCALE_PRIOR_FRAMES, TrainConfig, train
from graspd.training.loop import (
    LoopConfig,
    add_camera_argument,
    add_loop_arguments,
    check_new_or_resumed,
    describe_run,
)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="grasp-train", description=__doc__.split("\n")[0])
    add_version_flag(parser)
    parser.add_argument("--data", type=Path, required=True, help="graspd dataset or GraspNet-1Billion root")
    parser.add_argument("--config", required=True,
                        help=f"one of {', '.join(sorted(MODEL_CONFIGS))}, or a ModelConfig .json")
    parser.add_argument("--out", type=Path, required=True)
    add_loop_arguments(parser, epochs=EPOCHS)
    parser.add_argument("--init", type=Path, default=None,
                        help="start a new run from these weights (same config); Adam, schedule start anew")
    parser.add_argument("--scenes", type=int, default=None,
                        help="train on the data's first N scenes, each of which must be complete "
                             "(default: every complete scene; GraspNet-1Billion: its 100 train scenes)")
    parser.add_argument("--scale-balance", action="store_true",
                        help="weigh the score and width losses' seeds by the width class of their best "
                             "label grasp (Ma et al.'s scale-balanced learning: rare narrow grasps "
                             "count more)")
    parser.add_argument("--scale-counts", choices=SCALE_COUNTS, default="batch",
                        help="with --scale-balance: count the width classes per batch, or once over "
                             f"{SCALE_PRIOR_FRAMES} frames of the training data (fixed weights for the run)")
    add_camera_argument(parser)
    args = parser.parse_args(argv)
    if args.scale_counts != "batch" and not args.scale_balance:
        parser.error("--scale-counts needs --scale-balance")
    return args


@reports_os_errors("grasp-train")
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_process()
    try:
        check_new_or_resumed(args.out, args.resume)
        ensure_writable(args.out, "--out", directory=True)
        model_config(args.config)  # fail early with the list of names
        cfg = TrainConfig(args.data, args.config, args.out, LoopConfig.from_args(args), init=args.init,
                          scenes=args.scenes, scale_balanced=args.scale_balance,
                          scale_counts=args.scale_counts, camera=args.camera)
        result = train(cfg)
    except (ValueError, FileNotFoundError) as err:
        print(f"grasp-train: {err}", file=sys.stderr)
        return 2
    print(describe_run(args.config, result, args.out / (model_config(args.config).name + ".pt")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
