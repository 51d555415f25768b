"""Where GBS puts the seeds, and what the network predicts there: why it does or does not
raise AP_S (small grasps, < 4 cm wide).

    python bench/gbs_diagnostics.py [--checkpoint models/checkpoints/erf-cpu.pt]
                                    [--data data/seen ...] [--max-frames N] [--ycb DIR]
                                    [--num-seeds M]

For every frame, the cloud the evaluator gives the detector (cropped to the objects' box)
goes through the network twice with M seeds (default the detector's), with FPS seeds and
with GBS over the true instance masks (the diagnostic that leaves segmentation errors out).
Per seed: the object it lies on and the width of its best grasp bin (decode_grasps, before
the collision check and NMS). Objects are split into thirds by their visible points in the
network's sample (small objects show few). Prints per split: objects per frame; mean seeds
per object in each third, FPS and GBS; the share of seeds whose grasp is small (< 4 cm),
overall and on the smallest third; the distinct seeds on the smallest third as a share of
its visible points; and the share of objects without a predicted graspable point (GBS then
seeds them by plain FPS).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from common import (  # bench/, beside this script
    FRAME_DATA,
    add_checkpoint_argument,
    add_max_frames_argument,
    add_num_seeds_argument,
    add_ycb_argument,
)

from graspd.core.grasp_set import SCALE_SMALL_MAX
from graspd.datasets.samples import cropped_cloud
from graspd.evaluation.benchmark import SplitReader
from graspd.models.decode import decode_grasps
from graspd.models.detector import GraspDetector

GRASPABLE_THRESH = 0.1  # docs/CONVENTIONS.md "Network": graspness > 0.1 and objectness 1


def frame_stats(detector: GraspDetector, points: np.ndarray, instance: np.ndarray,
                num_seeds: int) -> dict[str, np.ndarray]:
    """Per object of the sample (ids 1..K): visible points, predicted graspable points, and
    per mode the seeds on it and how many of their grasps are small."""
    rng = np.random.default_rng(0)  # the detector's own sampling (DetectOptions.seed 0)
    n = detector.config.num_points
    sample = rng.choice(len(points), n, replace=len(points) < n)
    xyz = torch.from_numpy(points[sample])[None]
    inst = torch.from_numpy(instance[sample])[None]
    ids = np.unique(instance[sample])
    ids = ids[ids > 0]
    out: dict[str, np.ndarray] = {"visible": np.array([(instance[sample] == i).sum() for i in ids])}
    for mode, balanced in (("fps", False), ("gbs", True)):
        with torch.no_grad():
            net = detector.network(xyz, instance=inst if balanced else None, num_seeds=num_seeds)
        seed_ids = torch.gather(inst, 1, net.seed_index)[0].numpy()
        grasps = decode_grasps(net.seed_xyz, net.view_index, net.score, net.width)[0]
        small = grasps.widths < np.float32(SCALE_SMALL_MAX)
        out[f"{mode}_seeds"] = np.array([(seed_ids == i).sum() for i in ids])
        distinct_ids = inst[0, torch.unique(net.seed_index[0])].numpy()  # GBS repeats seeds when short
        out[f"{mode}_distinct"] = np.array([(distinct_ids == i).sum() for i in ids])
        out[f"{mode}_small"] = np.array([(small & (seed_ids == i)).sum() for i in ids])
        if mode == "fps":
            graspable = ((net.objectness_logits[0].argmax(0) == 1)
                         & (net.graspness[0] > GRASPABLE_THRESH)).numpy()
            out["graspable"] = np.array([(graspable & (instance[sample] == i)).sum() for i in ids])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_checkpoint_argument(parser)
    parser.add_argument("--data", type=Path, nargs="+", default=[FRAME_DATA], help="graspd dataset splits")
    add_max_frames_argument(parser)
    add_ycb_argument(parser)
    add_num_seeds_argument(parser)
    args = parser.parse_args()
    torch.set_num_threads(2)
    detector = GraspDetector.from_checkpoint(args.checkpoint)
    for root in args.data:
        reader = SplitReader(root, args.ycb)
        frames = []
        for frame in reader.frames(args.max_frames):
            frames.append(frame_stats(detector, *cropped_cloud(frame.record), args.num_seeds))
        stats = {k: np.concatenate([f[k] for f in frames]) for k in frames[0]}
        third = np.quantile(stats["visible"], [1 / 3, 2 / 3])
        size = np.digitize(stats["visible"], third)  # 0 = the third with the fewest visible points
        per_frame = len(stats["visible"]) / len(frames)
        print(f"{root} ({reader.info.split}): {len(frames)} frames, {per_frame:.1f} objects per frame, "
              f"visible points per third <= {third[0]:.0f} / <= {third[1]:.0f} / more")
        for mode in ("fps", "gbs"):
            seeds = " / ".join(f"{stats[f'{mode}_seeds'][size == k].mean():.1f}" for k in range(3))
            seeds_n, small_n = stats[f"{mode}_seeds"], stats[f"{mode}_small"]
            small_all = small_n.sum() / max(seeds_n.sum(), 1)
            on_small = small_n[size == 0].sum() / max(seeds_n[size == 0].sum(), 1)
            covered = stats[f"{mode}_distinct"][size == 0].sum() / stats["visible"][size == 0].sum()
            print(f"  {mode.upper()}: seeds per object by third {seeds}; seeds with a small (< 4 cm) grasp "
                  f"{100 * small_all:.1f} % of all, {100 * on_small:.1f} % on the smallest third; "
                  f"distinct seeds {100 * covered:.1f} % of the smallest third's visible points")
        none = stats["graspable"] == 0
        print(f"  objects without a predicted graspable point: {100 * none.mean():.1f} % "
              f"({100 * none[size == 0].mean():.1f} % of the smallest third)")


if __name__ == "__main__":
    main()
