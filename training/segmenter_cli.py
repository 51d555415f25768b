"""grasp-segtrain: train the point-cloud segmenter for GBS; grasp-segeval: score a segmenter.

    grasp-segtrain --data DIR --out RUN [--resume] [--epochs E] [--eval-data DIR]
    grasp-segeval --data DIR --segmentation (CKPT | plane-dbscan) --out report.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from graspd.client.argtypes import add_version_flag, reports_os_errors
from graspd.core.files import ensure_writable, write_text_atomic
from graspd.datasets.dataset_format import DatasetInfo
from graspd.models.checkpoint_io import CheckpointError
from graspd.models.process_settings import configure_process
from graspd.models.segmentation import (
    PLANE_DBSCAN,
    SegmenterConfig,
    load_segmenter,
)
from graspd.training.loop import (
    LoopConfig,
    add_camera_argument,
    add_loop_arguments,
    check_new_or_resumed,
    describe_run,
)
from graspd.training.segmenter_training import (
    EPOCHS,
    FINAL_WEIGHTS,
    METRIC_KEYS,
    SegTrainConfig,
    evaluate_segmenter,
    train_segmenter,
)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="grasp-segtrain", description=__doc__.split("\n")[0])
    add_version_flag(parser)
    parser.add_argument("--data", type=Path, required=True,
                        help="graspd dataset folder or GraspNet-1Billion root (its train split)")
    parser.add_argument("--out", type=Path, required=True)
    add_loop_arguments(parser, epochs=EPOCHS)
    parser.add_argument("--config", type=Path, default=None, help="a SegmenterConfig .json (to_dict)")
    parser.add_argument("--eval-data", type=Path, default=None,
                        help="after training, score the segmenter on this dataset (OUT/eval.json)")
    parser.add_argument("--eval-frames", type=int, default=None)
    add_camera_argument(parser)
    return parser.parse_args(argv)


@reports_os_errors("grasp-segtrain")
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_process()
    prog = "grasp-segtrain"
    try:
        check_new_or_resumed(args.out, args.resume)
        ensure_writable(args.out, "--out", directory=True)
        seg = SegmenterConfig() if args.config is None else \
            SegmenterConfig.from_dict(json.loads(args.config.read_text()))
        cfg = SegTrainConfig(args.data, args.out, seg, LoopConfig.from_args(args), camera=args.camera)
        result = train_segmenter(cfg)
        if args.eval_data is not None:
            report = evaluate_segmenter(result["model"], args.eval_data, args.eval_frames)
            write_text_atomic(args.out / "eval.json", json.dumps(report, indent=2))
            print(json.dumps(report))
    except (ValueError, FileNotFoundError, TypeError, json.JSONDecodeError) as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 2
    print(describe_run("segmenter", result, args.out / FINAL_WEIGHTS))
    return 0


@reports_os_errors("grasp-segeval")
def eval_main(argv: list[str] | None = None) -> int:
    """grasp-segeval: score a segmenter (a checkpoint or the plane + DBSCAN fallback) on a split."""
    parser = argparse.ArgumentParser(prog="grasp-segeval", description=eval_main.__doc__.split(": ", 1)[1])
    add_version_flag(parser)
    parser.add_argument("--data", type=Path, required=True, help="graspd dataset folder")
    parser.add_argument("--segmentation", required=True, help=f"segmentation checkpoint or {PLANE_DBSCAN!r}")
    parser.add_argument("--out", type=Path, required=True, help="report.json")
    parser.add_argument("--max-frames", type=int, default=None)
    args = parser.parse_args(argv)
    try:
        ensure_writable(args.out, "--out", directory=False)
        report = evaluate_segmenter(load_segmenter(args.segmentation), args.data, args.max_frames)
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        print(f"grasp-segeval: {err}", file=sys.stderr)
        return 2
    report["segmentation"] = args.segmentation
    report["split"] = DatasetInfo.load(args.data).split
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(report, indent=2))
    metrics = "  ".join(f"{k} {report[k]:.3f}" for k in METRIC_KEYS)
    print(f"{args.segmentation} on {report['split']}: {metrics}  ({report['frames']} frames) -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
