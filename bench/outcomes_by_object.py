"""What becomes of a detector's evaluated grasps, object by object: which objects of a split
it fails on, and how (a diagnostic beside grasp-eval's split-wide outcomes).

    python bench/outcomes_by_object.py --data data/novel [--checkpoint CKPT ...] [--ycb DIR]
                                       [--max-frames N]

Every frame goes through the detector as grasp-eval runs it (evaluation/benchmark.py's
detector_source, default settings) and graspnetAPI's protocol (evaluate_frame: NMS, the
10 best per object, the 50 best of the scene). Per object, over the grasps the protocol
kept: how many, the share in collision, empty, collision-free but not force-closure at any
mu <= 1.2, and force-closure at mu <= 0.2, <= 0.4 and at all; the mean width and the share
at each approach depth. With several checkpoints, one table each, on the same frames.
"""

from __future__ import annotations

import argparse
import functools
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from common import (  # bench/, beside this script
    add_checkpoint_argument,
    add_max_frames_argument,
    add_ycb_argument,
)

from graspd.core.discretisation import DEPTHS
from graspd.datasets.dataset_format import SceneRecord, scene_dir
from graspd.evaluation.benchmark import SplitReader, detector_source
from graspd.evaluation.protocol import EVAL_CONFIG, evaluate_frame

COLUMNS = ("collision", "empty", "no_fc", "mu<=0.2", "mu<=0.4", "fc")


def outcomes(checkpoint: Path, reader: SplitReader, max_frames: int | None) -> dict[str, dict[str, list]]:
    """object name -> per-grasp columns (COLUMNS as bools, then width and depth)."""
    detect = detector_source(checkpoint)
    rows: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    @functools.lru_cache(maxsize=1)  # a scene's frames come one after another
    def names_of(scene: int) -> dict[int, str]:
        return {o.instance_id: o.name for o in SceneRecord.load(scene_dir(reader.root, scene)).objects}

    for frame in reader.frames(max_frames):
        names = names_of(frame.scene)
        result = evaluate_frame(detect(frame), frame.eval_frame, EVAL_CONFIG)
        mu = result.mu
        columns = {"collision": result.collision, "empty": result.empty, "no_fc": mu == 0,
                   "mu<=0.2": (mu > 0) & (mu <= 0.2), "mu<=0.4": (mu > 0) & (mu <= 0.4), "fc": mu > 0,
                   "width": result.grasps.widths, "depth": result.grasps.depths}
        for k, instance in enumerate(result.object_ids):
            for name, values in columns.items():
                rows[names[int(instance)]][name].append(values[k])
    return rows


def print_table(checkpoint: Path, rows: dict[str, dict[str, list]]) -> None:
    depth_names = [f"d={d * 100:.0f}cm" for d in DEPTHS]
    print(f"\n{checkpoint}")
    print(f"{'object':28s} {'grasps':>6s} " + " ".join(f"{c:>9s}" for c in COLUMNS)
          + f" {'width cm':>8s} " + " ".join(f"{d:>7s}" for d in depth_names))
    everything: dict[str, list] = defaultdict(list)
    for name in [*sorted(rows), "all"]:
        cols = everything if name == "all" else rows[name]
        if name != "all":
            for key, values in cols.items():
                everything[key].extend(values)
        depth = np.asarray(cols["depth"])
        shares = [np.isclose(depth, d).mean() for d in DEPTHS]
        print(f"{name:28s} {len(depth):6d} " + " ".join(f"{np.mean(cols[c]):9.2f}" for c in COLUMNS)
              + f" {100 * np.mean(cols['width']):8.1f} " + " ".join(f"{s:7.2f}" for s in shares))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    add_checkpoint_argument(parser, many=True)
    add_ycb_argument(parser)
    add_max_frames_argument(parser)
    args = parser.parse_args()
    torch.set_num_threads(1)  # as the evaluations of docs/RESULTS.md
    reader = SplitReader(args.data, args.ycb)
    for checkpoint in args.checkpoint:
        print_table(checkpoint, outcomes(checkpoint, reader, args.max_frames))


if __name__ == "__main__":
    main()
