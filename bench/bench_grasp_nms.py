"""Grasp NMS speed on 1k and 10k grasps (graspnetAPI thresholds 0.03 m, 30 deg).

    python bench/bench_grasp_nms.py [--repeats 20]

Grasps are spread over a 0.4 m table-top volume with rotations clustered around 50
approach directions, as a detector's output is; prints the median and spread of the runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import add_repeats_argument  # bench/, beside this script

from graspd.core.discretisation import rotation_from_approach
from graspd.core.grasp_set import GraspSet


def detector_like_grasps(n: int, seed: int = 0) -> GraspSet:
    rng = np.random.default_rng(seed)
    approach = rng.normal(size=(50, 3))[rng.integers(0, 50, n)] + 0.2 * rng.normal(size=(n, 3))
    rotations = rotation_from_approach(approach, rng.uniform(0, np.pi, n))
    return GraspSet.from_components(rng.uniform(-0.2, 0.2, (n, 3)), rotations,
                                    rng.uniform(0.01, 0.1, n), 0.02, rng.uniform(0, 1, n))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_repeats_argument(parser, default=20)
    args = parser.parse_args()
    print(f"{'grasps':>7} {'kept':>6} {'median ms':>10} {'min ms':>8} {'max ms':>8}")
    for n in (1_000, 10_000):
        grasps = detector_like_grasps(n)
        times, kept = [], 0
        for _ in range(args.repeats):
            start = time.perf_counter()
            kept = len(grasps.nms())
            times.append(1e3 * (time.perf_counter() - start))
        print(f"{n:>7} {kept:>6} {np.median(times):>10.1f} {min(times):>8.1f} {max(times):>8.1f}")


if __name__ == "__main__":
    main()
