"""grasp-eval: score grasps on a graspd dataset split or GraspNet-1Billion with the GraspNet protocol.

    grasp-eval --data DIR --split S (--predictions DIR | --checkpoint CKPT | --oracle | --random)
               --out report.json [--ycb DIR] [--max-frames N] [--seed S] [--camera C]
               [--no-collision | --collision-thresh T] [--num-seeds M]
               [--balanced [--segmentation SEG_CKPT | plane-dbscan | ground-truth]]

--data is a graspd dataset (its split is checked against --split) or a GraspNet-1Billion root
(scenes/, grasp_label/, collision_label/, models/), whose --split scenes it scores (seen
100-129, similar 130-159, novel 160-189) from --camera's frames by graspd's implementation of
the protocol (evaluation/protocol.py: force closure on the object meshes, as graspnetAPI).
--predictions DIR reads DIR/scene_XXXX/XXXX.npy or graspnet-baseline's and GSNet's
DIR/scene_XXXX/<camera>/XXXX.npy (--camera picks one of several; graspnetAPI GraspGroup arrays, camera
frame), so any detector's output can be scored; --checkpoint runs graspd's detector on each
frame's cloud (cropped to the objects' box + 2 cm, GSNet's test-time workspace) with its
collision check on, as the paper evaluates (--collision-thresh: its threshold, default
the detector's; --num-seeds: seed points, default the detector's; the report records both).
--oracle scores the best annotated grasps of the frame's visible objects that are
collision-free in the scene; --random scores random grasps on the frame's cloud: the two
sanity anchors. --segmentation ground-truth seeds GBS
over the frame's true instance masks: a diagnostic that separates what GBS itself does from
what segmentation errors cost, never a result of the product. The report has AP, AP0.8, AP0.4 and the
scale-balanced AP_S / AP_M / AP_L (Ma et al.: widths < 4 cm, 4-7 cm, >= 7 cm), each with
the mean share of a frame's grasps in that width class (grasp_share).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

from graspd.client.argtypes import add_version_flag, at_least, reports_os_errors, unit_interval
from graspd.core.files import ensure_writable, write_text_atomic
from graspd.datasets.graspnet_layout import CAMERAS, DEFAULT_CAMERA
from graspd.evaluation.benchmark import (
    GROUND_TRUTH,
    detector_source,
    evaluate_split,
    open_split,
    oracle_grasps,
    prediction_source,
    random_grasps,
)
from graspd.models.checkpoint_io import file_version
from graspd.models.collision_detector import COLLISION_THRESH, GSNET_COLLISION_THRESH
from graspd.models.decode import RANK_DISCOUNT
from graspd.models.detector import GRASPS_PER_SEED
from graspd.models.process_settings import configure_process
from graspd.models.sampling import NUM_SEEDS
from graspd.models.segmentation import PLANE_DBSCAN


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="grasp-eval", description=__doc__.split("\n")[0])
    add_version_flag(parser)
    parser.add_argument("--data", type=Path, required=True,
                        help="graspd dataset folder or GraspNet-1Billion root")
    parser.add_argument("--split", help="expected split of a graspd dataset (checked); of GraspNet-1Billion, "
                                        "the test split to score: seen, similar or novel")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--predictions", type=Path,
                        help="folder of scene_XXXX/XXXX.npy or scene_XXXX/CAMERA/XXXX.npy grasp files")
    source.add_argument("--checkpoint", type=Path, help="run graspd's detector from this checkpoint")
    source.add_argument("--oracle", action="store_true", help="score the best label grasps")
    source.add_argument("--random", action="store_true", help="score random grasps")
    parser.add_argument("--out", type=Path, required=True, help="report.json")
    parser.add_argument("--ycb", type=Path, default=None, help="YCB folder for novel-split meshes")
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0, help="seed of --random")
    parser.add_argument("--camera", choices=CAMERAS,
                        help="GraspNet-1Billion: whose frames (default realsense); --predictions: the camera "
                             "folder (graspnet-baseline layout)")
    collision = parser.add_mutually_exclusive_group()
    collision.add_argument("--no-collision", action="store_true", help="--checkpoint without collision check")
    collision.add_argument("--collision-thresh", type=at_least(float, 0), default=COLLISION_THRESH,
                           help="--checkpoint: occupied fraction of the gripper that is a collision "
                                f"(default {COLLISION_THRESH:g}; GSNet's is {GSNET_COLLISION_THRESH:g})")
    parser.add_argument("--num-seeds", type=at_least(int, 1), default=NUM_SEEDS,
                        help=f"--checkpoint: seed points the network samples (default {NUM_SEEDS}, "
                             "the detector's)")
    parser.add_argument("--grasps-per-seed", type=at_least(int, 1), default=GRASPS_PER_SEED,
                        help=f"--checkpoint: in-plane angles decoded per seed (default {GRASPS_PER_SEED}, "
                             "the detector's; 1 = GSNet's decode)")
    parser.add_argument("--rank-discount", type=unit_interval, default=RANK_DISCOUNT,
                        help=f"--checkpoint: score factor per rank among a seed's grasps (default "
                             f"{RANK_DISCOUNT:g}; 1 = their own scores)")
    parser.add_argument("--balanced", action="store_true",
                        help="--checkpoint with graspable balance sampling (GBS)")
    parser.add_argument("--segmentation", default=PLANE_DBSCAN,
                        help=f"instances for --balanced: a segmentation checkpoint, {PLANE_DBSCAN!r} "
                             f"(default) or {GROUND_TRUTH!r} (diagnostic)")
    args = parser.parse_args(argv)
    detector_flags = args.no_collision or args.balanced or args.num_seeds != NUM_SEEDS \
        or args.collision_thresh != COLLISION_THRESH or args.grasps_per_seed != GRASPS_PER_SEED \
        or args.rank_discount != RANK_DISCOUNT
    if detector_flags and not args.checkpoint:
        parser.error("--no-collision, --collision-thresh, --num-seeds, --grasps-per-seed, "
                     "--rank-discount and --balanced need --checkpoint")
    return args


@reports_os_errors("grasp-eval")
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_process()
    try:
        ensure_writable(args.out, "--out", directory=False)
        reader = open_split(args.data, args.ycb, args.split, args.camera or DEFAULT_CAMERA)
    except (FileNotFoundError, ValueError) as err:
        print(f"grasp-eval: {err}", file=sys.stderr)
        return 2
    if args.oracle:
        source, grasps_of = "oracle", oracle_grasps
    elif args.random:
        rng = np.random.default_rng(args.seed)
        source, grasps_of = "random", functools.partial(random_grasps, rng=rng)
    elif args.checkpoint:
        source = f"checkpoint:{args.checkpoint}" + (f" +GBS({args.segmentation})" if args.balanced else "")
        grasps_of = detector_source(args.checkpoint, collision_check=not args.no_collision,
                                    balanced=args.balanced, segmentation=args.segmentation,
                                    collision_thresh=args.collision_thresh, num_seeds=args.num_seeds,
                                    grasps_per_seed=args.grasps_per_seed, rank_discount=args.rank_discount)
    else:
        source = f"predictions:{args.predictions}"
        grasps_of = prediction_source(args.predictions, args.camera)
    try:
        report = evaluate_split(reader, grasps_of, args.max_frames)
    except (FileNotFoundError, ValueError) as err:
        print(f"grasp-eval: {err}", file=sys.stderr)
        return 2
    report["source"] = source
    if args.checkpoint:  # a path's file can change (a new shipped model): the report names its bytes
        report["checkpoint_version"] = file_version(args.checkpoint)
        report["collision_thresh"] = None if args.no_collision else args.collision_thresh
        report["num_seeds"] = args.num_seeds
        report["grasps_per_seed"] = args.grasps_per_seed
        report["rank_discount"] = args.rank_discount
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(report, indent=1))
    s = report["scale"]
    print(f"{source} on {reader.split}: AP {report['AP']:.2f}  AP0.8 {report['AP0.8']:.2f}  "
          f"AP0.4 {report['AP0.4']:.2f}  AP_S {s['small']['AP']:.2f}  AP_M {s['medium']['AP']:.2f}  "
          f"AP_L {s['large']['AP']:.2f}  ({report['frames']} frames, "
          f"{report['seconds_per_frame_median']:.2f} s/frame) -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
