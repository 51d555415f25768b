"""Seconds per clutter-removal attempt by stage: render, detect (the gRPC call), fcl check, physics.

    python bench/bench_sim.py [--checkpoint CKPT] [--scenes pile] [--rounds 3] [--ycb DIR]

Starts a grasp-server (one torch thread, as the benchmark runs it), clears ``--rounds``
scenes of ``--scenes`` with the Panda hand and prints the median and 90th percentile of
each stage over the executed attempts, the share of the total and the wall time per round.
The fcl check is split into building the planning scene (the cloud's BVH) and the grasp
choice (reach, width and swept collision checks over the ranked grasps).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import add_checkpoint_argument, add_ycb_argument  # bench/, beside this script

from graspd.client.local_server import LocalServer
from graspd.client.sdk import GraspClient
from graspd.sim_client import clutter_removal
from graspd.sim_client.clutter_removal import SCENE_KINDS, BenchmarkConfig, run_round, scene_models
from graspd.sim_client.hand_collision import HandCollisionChecker
from graspd.sim_client.planners import ServerPlanner

STAGES = ("render", "detect", "check", "physics")


class TimedChecker(HandCollisionChecker):
    """The real checker, recording how long building its planning scene took."""

    builds: list[float] = []

    def __init__(self, *args, **kwargs) -> None:
        start = time.perf_counter()
        super().__init__(*args, **kwargs)
        TimedChecker.builds.append(time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_checkpoint_argument(parser)
    parser.add_argument("--scenes", choices=SCENE_KINDS, default="pile")
    parser.add_argument("--rounds", type=int, default=3)
    add_ycb_argument(parser)
    args = parser.parse_args()
    models = scene_models(args.scenes, args.ycb)
    clutter_removal.HandCollisionChecker = TimedChecker  # time the scene build inside the real round
    records, walls = [], []
    with LocalServer(["--checkpoint", str(args.checkpoint), "--torch-threads", "1"],
                     env={"OMP_NUM_THREADS": "1"}) as server:
        server.wait_serving()
        with GraspClient(server.target, timeout=120.0) as client:
            planner = ServerPlanner(client)
            for seed in range(args.rounds):
                start = time.perf_counter()
                run_round(args.scenes, seed, planner, models, BenchmarkConfig(scenes=args.scenes),
                          on_attempt=records.append)
                walls.append(time.perf_counter() - start)
    done = [r for r in records if r.grasp is not None]
    builds = TimedChecker.builds
    print(f"{args.scenes}: {args.rounds} rounds, {len(records)} attempts ({len(done)} executed), "
          f"checkpoint {args.checkpoint.name}")
    totals = np.array([sum(r.seconds.values()) for r in done])
    print(f"{'stage':<22} {'p50 (s)':>8} {'p90 (s)':>8} {'share':>6}")
    for stage in STAGES:
        values = np.array([r.seconds[stage] for r in done])
        print(f"{stage:<22} {np.median(values):8.3f} {np.percentile(values, 90):8.3f} "
              f"{values.sum() / totals.sum():6.1%}")
    print(f"{'  check: scene build':<22} {np.median(builds):8.3f} {np.percentile(builds, 90):8.3f}")
    print(f"{'attempt total':<22} {np.median(totals):8.3f} {np.percentile(totals, 90):8.3f}")
    print(f"wall per round: median {np.median(walls):.1f} s, all {sum(walls):.1f} s")


if __name__ == "__main__":
    main()
